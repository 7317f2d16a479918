//! What the passes changed, counted per pass.

use crate::labels::Label;

/// Points each rule changed.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RefineReport {
    /// Points `far_from_planes` left alone because their class is not made of planes.
    #[serde(default)]
    pub far_stepped_aside: usize,
    /// Far points `far_from_planes` left alone because a smooth surface joins them to their
    /// class's planes (a haunch).
    #[serde(default)]
    pub far_smooth: usize,
    /// Deck points below a bottom that `deck_bottom` left alone because the deck goes deeper
    /// there (a haunch).
    #[serde(default)]
    pub bottom_stepped_aside: usize,
    /// Pier-cap points on a deck bottom re-examined by `deck_bottom`, own class allowed.
    #[serde(default)]
    pub bottom_on_plane: usize,
    /// Relabels undone because the point's vote was stronger (see [`super::protect`]).
    #[serde(default)]
    pub protected: usize,
    /// Statistical outliers re-examined.
    pub outliers: usize,
    /// Deck points above the deck top, parapet/light points below it.
    pub deck_top: usize,
    /// Pier points above a pier cap's bottom face, pier-cap points below it.
    pub cap_bottom: usize,
    /// Deck points below the deck's bottom, pier-cap points above it.
    pub deck_bottom: usize,
    /// Deck points on upright surfaces just above the road (a parapet's foot).
    pub seam: usize,
    /// Road-level deck points on the upright face of the parapet above them (a face's foot).
    #[serde(default)]
    pub face_foot: usize,
    /// Parapet points off the deck's footprint.
    pub off_deck: usize,
    /// Pier points on horizontal surfaces.
    pub pier_horizontal: usize,
    /// Points far from every plane of their class.
    pub far_from_planes: usize,
    /// Points of short linear fragments.
    pub short_lines: usize,
    /// Points of components too small.
    pub small_components: usize,
    /// Points of pier components lower than `pier_min_height`.
    pub low_piers: usize,
    /// Points of pier components standing mostly off the deck's footprint (set to other).
    #[serde(default)]
    pub off_deck_piers: usize,
    /// Points of suspender components too thick for a hanger, touching a tower (set to tower).
    #[serde(default)]
    pub thick_hangers: usize,
    /// Points of components that touch no carrying class (set to other).
    pub unsupported: usize,
    /// Points of compact parapet components (a vehicle on the deck, a kiosk), set to other.
    pub compact_parapets: usize,
    /// Points set to light by growing light poles down to the road.
    pub pole_extended: usize,
    /// Cable points set to suspender by growing hangers up to the cable.
    pub suspender_top: usize,
    /// Parapet points set to cable on an inclined cable's line (a stay's end).
    pub stay_ends: usize,
    /// Points set to pier by the column rule (inside a column's footprint, below its cap).
    pub column_to_pier: usize,
    /// Pier points set to pier cap by the column rule (at or above the cap's bottom).
    pub column_to_cap: usize,
    /// Pier points outside every column footprint of their component, re-examined.
    pub column_outside: usize,
    /// Of all re-examined points, those whose label changed.
    pub changed: usize,
    /// Planes found per class id.
    pub planes: Vec<(Label, usize)>,
}
