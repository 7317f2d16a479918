//! The web page `bridgeseg serve` serves at `/`: scans, the prompt painter, jobs and the 3D
//! result viewer, as static files embedded in the binary (no CDN: the page works offline).
//! It uses only the public `/v1` API. The files are in `assets/web/`.

/// One embedded file.
pub struct Asset {
    /// Its name under `/assets/`.
    pub name: &'static str,
    /// Its `Content-Type`.
    pub content_type: &'static str,
    /// Its bytes.
    pub body: &'static [u8],
}

/// The page's template; [`index_html`] fills in the label table.
const INDEX_HTML: &str = include_str!("../assets/web/index.html");

/// The page served at `/`, with the label table (ids, names, palette colours, the sparse-class
/// threshold) from the pipeline, so that the painter and the service cannot disagree.
pub fn index_html() -> String {
    use pipeline::labels::{CLASS_NAMES, PALETTE};
    let classes: Vec<serde_json::Value> =
        CLASS_NAMES.iter().zip(PALETTE).enumerate().map(|(id, (name, color))| serde_json::json!({"id": id, "name": name, "color": color})).collect();
    let table = serde_json::json!({"classes": classes, "few_prompt_pixels": pipeline::run::FEW_PROMPT_PIXELS});
    // `<` cannot occur in the JSON of names and numbers, so it cannot close the script element.
    INDEX_HTML.replace("__LABELS__", &table.to_string())
}

/// Every file under `/assets/`.
pub const ASSETS: &[Asset] = &[
    Asset { name: "app.js", content_type: "text/javascript; charset=utf-8", body: include_bytes!("../assets/web/app.js") },
    Asset { name: "viewer.js", content_type: "text/javascript; charset=utf-8", body: include_bytes!("../assets/web/viewer.js") },
    Asset { name: "app.css", content_type: "text/css; charset=utf-8", body: include_bytes!("../assets/web/app.css") },
];

/// The asset called `name`.
pub fn asset(name: &str) -> Option<&'static Asset> {
    ASSETS.iter().find(|a| a.name == name)
}
