//! docs/params.md lists the range of every numeric parameter; each documented bound must be
//! the one `Params::validate` enforces (a value just outside it is refused, naming the field).

use pipeline::params::{Params, MAX_LENGTH_M};

fn value(text: &str) -> f64 {
    if text == "MAX_LENGTH_M" {
        return MAX_LENGTH_M as f64;
    }
    text.replace('_', "").parse().unwrap_or_else(|_| panic!("bound {text:?} is not a number"))
}

#[test]
fn every_documented_range_is_enforced() {
    let doc = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../docs/params.md")).unwrap();
    let mut checked = 0;
    for line in doc.lines().filter(|l| l.starts_with("| `")) {
        let cells: Vec<&str> = line.split('|').map(str::trim).collect();
        let name = cells[1].trim_matches('`');
        if name.contains("(count)") {
            continue;
        }
        let field = name.trim_end_matches(" (when set)");
        let (lo, hi) = (value(cells[2]), value(cells[3].split_whitespace().next().unwrap_or("")));
        let hi_text = cells[3].split_whitespace().next().unwrap_or("");
        let integer = !cells[2].contains(['.', 'e']) && !hi_text.contains(['.', 'e']) && hi_text != "MAX_LENGTH_M";
        let (stage, key) = field.split_once('.').unwrap();
        let mut outside = vec![hi * 2.0 + 1.0];
        if lo > 0.0 {
            outside.push(if integer { lo - 1.0 } else { lo / 2.0 });
        }
        for x in outside {
            let v = if integer { serde_json::json!(x as u64) } else { serde_json::json!(x) };
            let v = if key.ends_with("elevations_deg") { serde_json::json!([v]) } else { v };
            let json = serde_json::json!({ stage: { key: v } }).to_string();
            let err = Params::from_json(&json).expect_err(&format!("{json} is outside the documented range"));
            assert!(err.contains(field), "{json}: the message names {field}: {err}");
        }
        // The documented bounds themselves are inside.
        for x in [lo, hi] {
            let v = if integer { serde_json::json!(x as u64) } else { serde_json::json!(x) };
            let v = if key.ends_with("elevations_deg") { serde_json::json!([v]) } else { v };
            let json = serde_json::json!({ stage: { key: v } }).to_string();
            if let Err(e) = Params::from_json(&json) {
                assert!(!e.contains(&format!("{field} must be in")), "{json}: a documented bound is refused: {e}");
            }
        }
        checked += 1;
    }
    assert!(checked >= 60, "only {checked} rows checked");
}
