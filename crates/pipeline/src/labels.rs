//! The label vocabulary shared by prompt masks, outputs and metrics, and the mapping of
//! labels to LAS classification codes.
//!
//! Ids are fixed: 0 other, 1 deck, 2 parapet, 3 pier, 4 pier_cap, 5 tower, 6 cable,
//! 7 suspender, 8 light. In a prompt mask 255 means "not annotated".

use std::fmt;

/// A point's or a pixel's label.
///
/// The type keeps labels apart from the other bytes the pipeline handles (colours, LAS codes,
/// counts); [`Label::id`] and [`Label::from_id`] are for I/O. Any byte can be held: ground-truth
/// files may carry ids outside the vocabulary (scored as `id_N`), and prompt masks use
/// [`UNANNOTATED`]. [`Label::class`] says whether an id is in the vocabulary.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize)]
#[serde(transparent)]
#[repr(transparent)]
pub struct Label(u8);

impl Label {
    /// The label with this id (any byte; see the type's doc).
    pub const fn from_id(id: u8) -> Label {
        Label(id)
    }

    /// The id, for I/O and for tables indexed by label.
    pub const fn id(self) -> u8 {
        self.0
    }

    /// The id as an index into per-class tables (`[_; NUM_CLASSES]` or `[_; 256]`).
    pub const fn index(self) -> usize {
        self.0 as usize
    }

    /// The class, when the id is in the vocabulary.
    pub fn class(self) -> Option<Class> {
        Class::from_id(self.0)
    }

    /// The labels of a list of ids (a label column read from a file).
    pub fn from_ids(ids: &[u8]) -> Vec<Label> {
        ids.iter().map(|&id| Label(id)).collect()
    }

    /// The ids of a list of labels (to write a label column or a class-id image).
    pub fn ids(labels: &[Label]) -> Vec<u8> {
        labels.iter().map(|l| l.0).collect()
    }

    /// Every label of the vocabulary, [`OTHER`] first.
    pub fn all() -> impl Iterator<Item = Label> {
        (0..NUM_CLASSES as u8).map(Label)
    }

    /// The component labels (every label of the vocabulary but [`OTHER`]).
    pub fn components() -> impl Iterator<Item = Label> {
        (1..NUM_CLASSES as u8).map(Label)
    }
}

impl From<Class> for Label {
    fn from(c: Class) -> Label {
        c.label()
    }
}

impl fmt::Display for Label {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.class() {
            Some(c) => f.write_str(c.name()),
            None => write!(f, "id_{}", self.0),
        }
    }
}

/// Everything that is not a bridge component (ground, vegetation, abutments).
pub const OTHER: Label = Class::Other.label();
/// [`Class::Deck`].
pub const DECK: Label = Class::Deck.label();
/// [`Class::Parapet`].
pub const PARAPET: Label = Class::Parapet.label();
/// [`Class::Pier`].
pub const PIER: Label = Class::Pier.label();
/// [`Class::PierCap`].
pub const PIER_CAP: Label = Class::PierCap.label();
/// [`Class::Tower`].
pub const TOWER: Label = Class::Tower.label();
/// [`Class::Cable`].
pub const CABLE: Label = Class::Cable.label();
/// [`Class::Suspender`].
pub const SUSPENDER: Label = Class::Suspender.label();
/// [`Class::Light`].
pub const LIGHT: Label = Class::Light.label();
/// Prompt-mask value for "not annotated" (id 255).
pub const UNANNOTATED: Label = Label(255);
/// Number of label ids in the vocabulary (0..NUM_CLASSES).
pub const NUM_CLASSES: usize = 9;

/// Lowercase class names, indexed by label id.
pub const CLASS_NAMES: [&str; NUM_CLASSES] = ["other", "deck", "parapet", "pier", "pier_cap", "tower", "cable", "suspender", "light"];

/// Colours of the RGB form of masks (prompts, dumps), indexed by label id; unannotated
/// pixels are black. Chosen to be distinct for colour-blind readers (Okabe-Ito based).
pub const PALETTE: [[u8; 3]; NUM_CLASSES] = [
    [128, 128, 128], // other
    [0, 114, 178],   // deck
    [230, 159, 0],   // parapet
    [213, 94, 0],    // pier
    [0, 158, 115],   // pier_cap
    [204, 121, 167], // tower
    [86, 180, 233],  // cable
    [240, 228, 66],  // suspender
    [255, 255, 255], // light
];

/// Colour of unannotated pixels in RGB masks.
pub const UNANNOTATED_COLOR: [u8; 3] = [0, 0, 0];

/// A bridge component class (or `Other`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[repr(u8)]
pub enum Class {
    /// Ground, vegetation, abutments, vehicles, everything that is not a component.
    Other = 0,
    /// Deck slab and the girders beneath it.
    Deck = 1,
    /// Solid or railing parapet.
    Parapet = 2,
    /// Pier column or wall.
    Pier = 3,
    /// Pier cap (cross-head) on top of the piers.
    PierCap = 4,
    /// Suspension-bridge tower.
    Tower = 5,
    /// Main cable or backstay.
    Cable = 6,
    /// Vertical hanger between cable and deck.
    Suspender = 7,
    /// Street light (pole, arm, lantern).
    Light = 8,
}

impl Class {
    /// Every class, in id order.
    pub const ALL: [Class; NUM_CLASSES] =
        [Class::Other, Class::Deck, Class::Parapet, Class::Pier, Class::PierCap, Class::Tower, Class::Cable, Class::Suspender, Class::Light];

    /// The class's label.
    pub const fn label(self) -> Label {
        Label(self as u8)
    }

    /// The class of a label id, if the id is in the vocabulary.
    pub fn from_id(id: u8) -> Option<Class> {
        Class::ALL.get(id as usize).copied()
    }

    /// The lowercase name.
    pub fn name(self) -> &'static str {
        CLASS_NAMES[self as usize]
    }

    /// Parse a lowercase name (also accepts "pier-cap" and "piercap").
    pub fn from_name(name: &str) -> Option<Class> {
        let n = name.trim().to_ascii_lowercase().replace('-', "_");
        if n == "piercap" {
            return Some(Class::PierCap);
        }
        CLASS_NAMES.iter().position(|c| *c == n).and_then(|i| Class::from_id(i as u8))
    }
}

impl fmt::Display for Class {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Label id -> LAS classification code.
///
/// Default table (ASPRS LAS 1.4 R15, Table 17): other -> 1 (unclassified), deck -> 17
/// (bridge deck); the components that ASPRS has no code for go to the user-definable range
/// 64..=255: parapet 64, pier 65, pier_cap 66, tower 67, cable 68, suspender 69, light 70.
/// Codes >= 32 need LAS point formats 6..=10, which is why the writer emits format 6/7.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LasClassMap {
    codes: [u8; NUM_CLASSES],
}

impl Default for LasClassMap {
    fn default() -> Self {
        LasClassMap { codes: [1, 17, 64, 65, 66, 67, 68, 69, 70] }
    }
}

impl LasClassMap {
    /// The LAS code for a label (labels outside the vocabulary map to 1, unclassified).
    pub fn code(&self, label: Label) -> u8 {
        self.codes.get(label.index()).copied().unwrap_or(1)
    }

    /// The label for a LAS code, when the table has it.
    pub fn label(&self, code: u8) -> Option<Label> {
        self.codes.iter().position(|&c| c == code).map(|i| Label(i as u8))
    }

    /// Override codes from `"parapet=80,pier=81"`. Codes must be unique.
    pub fn with_overrides(mut self, spec: &str) -> Result<Self, String> {
        for part in spec.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            let (name, code) = part.split_once('=').ok_or_else(|| format!("expected class=code, got {part:?}"))?;
            let class = Class::from_name(name).ok_or_else(|| format!("unknown class {name:?}; known: {}", CLASS_NAMES.join(", ")))?;
            let code: u8 = code.trim().parse().map_err(|_| format!("LAS code for {name} must be 0..=255, got {code:?}"))?;
            self.codes[class as usize] = code;
        }
        let mut seen = [false; 256];
        for &c in &self.codes {
            if std::mem::replace(&mut seen[c as usize], true) {
                return Err(format!("LAS code {c} is used by two classes"));
            }
        }
        Ok(self)
    }

    /// (class, code) pairs in id order.
    pub fn entries(&self) -> impl Iterator<Item = (Class, u8)> + '_ {
        Class::ALL.iter().map(|&c| (c, self.codes[c as usize]))
    }
}

/// Points per label (index = [`Label::index`], every byte id has its slot).
pub fn histogram(labels: &[Label]) -> [u64; 256] {
    let mut h = [0u64; 256];
    for &l in labels {
        h[l.index()] += 1;
    }
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_and_ids_round_trip() {
        for c in Class::ALL {
            assert_eq!(Class::from_id(c.label().id()), Some(c));
            assert_eq!(c.label().class(), Some(c));
            assert_eq!(Class::from_name(c.name()), Some(c));
        }
        assert_eq!(Class::from_name("Pier-Cap"), Some(Class::PierCap));
        assert_eq!(Class::from_id(9), None);
        assert_eq!(Class::from_name("girder"), None);
    }

    #[test]
    fn las_table_defaults_and_overrides() {
        let m = LasClassMap::default();
        assert_eq!(m.code(OTHER), 1);
        assert_eq!(m.code(DECK), 17);
        assert!(Class::ALL[2..].iter().all(|c| m.code(c.label()) >= 64));
        assert_eq!(m.label(17), Some(DECK));
        let m = m.with_overrides("parapet=90, light=91").unwrap();
        assert_eq!(m.code(PARAPET), 90);
        assert_eq!(m.label(91), Some(LIGHT));
        assert_eq!(m.code(UNANNOTATED), 1);
        assert!(LasClassMap::default().with_overrides("pier=17").is_err());
        assert!(LasClassMap::default().with_overrides("girder=80").is_err());
        assert!(LasClassMap::default().with_overrides("pier=300").is_err());
    }
}
