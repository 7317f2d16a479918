//! Split each class into component instances and name them in the bridge's frame.
//!
//! The rules and what each assumes:
//! 1. **Connectivity.** A class's points fall in cubic cells of `gap` (frame coordinates); two
//!    cells are connected when they are among each other's 26 neighbours, so two pieces are one
//!    when their points come within about `gap` of each other (and never when they are more
//!    than `2 sqrt(3) gap` apart). Pieces of fewer than `min_points` points are fragments
//!    (misclassified specks, a few points of a railing seen through foliage): they get no
//!    instance and are counted in `unassigned`. The gap must be larger than the point
//!    spacing (else one member shatters) and smaller than the clear distance between members
//!    (columns of one bent, suspenders): the default is the largest of 0.5 m, four point
//!    spacings and the view grid's voxel (on a long bridge the median spacing is the dense
//!    scan near the stations, and far members are sampled at about the voxel: a 585 m
//!    cable-stayed scan at 400 000 points has 0.04 m median spacing and 1 m voxels, and at a
//!    0.5 m gap its pylon piers fell into a dozen pieces each).
//! 2. **Pier lines.** Columns (pier pieces) that touch the same cap are one line; so are
//!    columns whose station ranges come within `line_tolerance` of each other (a wall pier,
//!    a bent whose cap is not labelled). A cap that touches no column joins the line within
//!    `line_tolerance` of its station, or is a line of its own (its pier may be unlabelled).
//!    This assumes supports are further apart along the axis than `line_tolerance` (spans
//!    under 3 m are culverts, not bridges); a skewed bent is one line because its cap joins it.
//! 3. **Deck spans.** Deck points in pieces holding at least 1 % of the deck (smaller pieces
//!    are misclassified clutter, not a span) are split at the support lines: every pier line
//!    and tower is a line in plan (through its members' centroids: the bent's skew, fitted
//!    from its columns or its cap's long axis, else square to the axis), and a span is the deck
//!    between two consecutive lines (the end spans run to the abutments). So a continuous deck
//!    is cut at the pier centrelines, where a simply supported one has its joints.
//! 4. **Towers** are pieces merged by station like pier lines (a portal tower's legs are one
//!    tower even where its crossbeam is not labelled tower).
//! 5. **Sides.** Parapets, cables, suspenders and lights are left or right of the deck's
//!    centreline (the median across coordinate of the deck points; the frame's centre without
//!    a deck), looking along increasing station, and numbered by station on each side.
//!
//! Touching: two instances touch when their cells are neighbours; one rests `on` the other when
//! where they meet its points are higher by more than half a gap (and they are of different
//! classes), which is how a cap rests on its columns and a span on its caps.

use std::collections::{BTreeMap, HashSet};

use serde::{Deserialize, Serialize};

use super::{upright_box, Instance, Inventory, PierLine, Side};
use crate::cloud::PointCloud;
use crate::geometry::Vec3;
use crate::labels::{self, Label};

/// Parameters of the instance split.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct InventoryParams {
    /// Connection gap, metres (`null`: the largest of 0.5 m, four point spacings and the view
    /// grid's voxel).
    pub gap: Option<f32>,
    /// Fewest points of an instance; smaller pieces are fragments.
    pub min_points: usize,
    /// Supports (pier lines, towers) closer than this along the axis are one, metres.
    pub line_tolerance: f32,
}

impl Default for InventoryParams {
    fn default() -> Self {
        InventoryParams { gap: None, min_points: 30, line_tolerance: 3.0 }
    }
}

impl InventoryParams {
    /// Check ranges; the message names the field.
    pub fn validate(&self) -> Result<(), String> {
        use crate::checks::{check_count, check_range};
        if let Some(g) = self.gap {
            check_range("inventory.gap", g, 0.01, 100.0)?;
        }
        check_count("inventory.min_points", self.min_points, 1, 1_000_000)?;
        check_range("inventory.line_tolerance", self.line_tolerance, 0.0, 1000.0)?;
        Ok(())
    }

    /// The gap for a cloud of median spacing `spacing` whose view grid has voxels of `voxel`.
    pub fn gap_for(&self, spacing: f32, voxel: f32) -> f32 {
        self.gap.unwrap_or((4.0 * spacing).max(0.5).max(voxel))
    }
}

/// The inventory of an already labelled cloud (no views at hand): its bridge frame and point
/// spacing estimated as the multi-view stage would ([`crate::views::BridgeFrame`] on the
/// default voxel grid of `params.views`), then [`build`].
pub fn build_for_labelled(cloud: &PointCloud, labels: &[Label], params: &crate::params::Params) -> (Inventory, Vec<i32>) {
    use crate::geometry::spatial::{kdtree::estimate_spacing, voxel::VoxelGrid};
    let bounds = cloud.bounds();
    let spacing = estimate_spacing(&cloud.points, 200_000).max(bounds.size().length() * 1e-5);
    let voxel = crate::views::auto_voxel_size(&bounds, spacing, &params.views);
    let grid = VoxelGrid::build(&cloud.points, voxel);
    let (frame, _) = crate::views::BridgeFrame::estimate_with_structure(&grid, &bounds, Vec3::from_array(params.views.up));
    build(cloud, labels, frame.up, frame.axis, spacing, voxel, &params.inventory)
}

/// (axis, across, up): `up` normalised, `axis` made normal to it, `across = up x axis`.
pub fn orthonormal(up: Vec3, axis: Vec3) -> (Vec3, Vec3, Vec3) {
    let up = up.normalize_or(Vec3::Z);
    let mut a = axis - up * axis.dot(up);
    if a.length() < 1e-6 {
        a = up.any_orthonormal_vector();
    }
    let a = a.normalize();
    (a, up.cross(a), up)
}

type Cell = (i32, i32, i32);

/// The inventory's hash map ([`crate::geometry::spatial::hash`]: SipHash was a third of the
/// inventory's time on a 5M-point scan).
type HashMap<K, V> = crate::geometry::spatial::hash::FastMap<K, V>;

/// A piece of one class: its points (indexes into the cloud).
struct Piece {
    label: Label,
    points: Vec<usize>,
}

/// Connected pieces of each class except `other`, in cells of `gap` of frame coordinates `q`.
fn pieces(labels: &[Label], q: &[Vec3], gap: f32) -> Vec<Piece> {
    let cell = |p: Vec3| -> Cell { ((p.x / gap).floor() as i32, (p.y / gap).floor() as i32, (p.z / gap).floor() as i32) };
    let mut out = Vec::new();
    for c in Label::components() {
        let idx: Vec<usize> = (0..labels.len()).filter(|&i| labels[i] == c).collect();
        if idx.is_empty() {
            continue;
        }
        let mut cells: HashMap<Cell, usize> = HashMap::default();
        let mut point_cell = Vec::with_capacity(idx.len());
        for &i in &idx {
            let n = cells.len();
            point_cell.push(*cells.entry(cell(q[i])).or_insert(n));
        }
        let mut parent: Vec<usize> = (0..cells.len()).collect();
        fn find(p: &mut [usize], mut x: usize) -> usize {
            while p[x] != x {
                p[x] = p[p[x]];
                x = p[x];
            }
            x
        }
        for (&(x, y, z), &k) in &cells {
            for dx in -1..=1 {
                for dy in -1..=1 {
                    for dz in -1..=1 {
                        if let Some(&m) = cells.get(&(x + dx, y + dy, z + dz)) {
                            let (a, b) = (find(&mut parent, k), find(&mut parent, m));
                            if a != b {
                                parent[a.max(b)] = a.min(b);
                            }
                        }
                    }
                }
            }
        }
        let mut root_piece: HashMap<usize, usize> = HashMap::default();
        let first = out.len();
        for (j, &i) in idx.iter().enumerate() {
            let r = find(&mut parent, point_cell[j]);
            let n = out.len();
            let k = *root_piece.entry(r).or_insert(n);
            if k == out.len() {
                out.push(Piece { label: c, points: Vec::new() });
            }
            out[k].points.push(i);
        }
        debug_assert!(out[first..].iter().all(|p| p.label == c));
    }
    out
}

/// The points that become one instance, with its name.
struct Draft {
    label: Label,
    points: Vec<usize>,
    id: String,
    side: Option<Side>,
    group: Option<String>,
}

/// Station interval of a piece.
fn station_range(p: &Piece, q: &[Vec3]) -> (f32, f32) {
    p.points.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &i| (lo.min(q[i].x), hi.max(q[i].x)))
}

fn mean_of(points: &[usize], q: &[Vec3]) -> Vec3 {
    points.iter().fold(Vec3::ZERO, |s, &i| s + q[i]) / points.len().max(1) as f32
}

/// Merge items whose station intervals come within `tol` (a chain of overlaps is one group).
fn merge_by_station(mut items: Vec<(usize, (f32, f32))>, tol: f32) -> Vec<Vec<usize>> {
    items.sort_by(|a, b| a.1 .0.total_cmp(&b.1 .0));
    let mut groups: Vec<(Vec<usize>, f32)> = Vec::new();
    for (k, (lo, hi)) in items {
        match groups.last_mut() {
            Some((g, end)) if lo <= *end + tol => {
                g.push(k);
                *end = end.max(hi);
            }
            _ => groups.push((vec![k], hi)),
        }
    }
    groups.into_iter().map(|(g, _)| g).collect()
}

/// Build the inventory of `labels` over `cloud`: class summaries and instances, and the
/// per-point instance index (-1: none). `up` and `axis` are the bridge frame's
/// ([`crate::views::BridgeFrame`]); `spacing` the median point spacing, `voxel` the view grid's.
pub fn build(cloud: &PointCloud, labels: &[Label], up: Vec3, axis: Vec3, spacing: f32, voxel: f32, params: &InventoryParams) -> (Inventory, Vec<i32>) {
    let (axis, across, up) = orthonormal(up, axis);
    let gap = params.gap_for(spacing, voxel);
    let q: Vec<Vec3> = cloud.points.iter().map(|p| Vec3::new(p.dot(axis), p.dot(across), p.dot(up))).collect();
    let all = pieces(labels, &q, gap);
    let big: Vec<bool> = all.iter().map(|p| p.points.len() >= params.min_points).collect();
    let by_class = |c: Label| -> Vec<usize> { (0..all.len()).filter(|&k| all[k].label == c && big[k]).collect() };
    let centroids: Vec<Vec3> = all.iter().map(|p| mean_of(&p.points, &q)).collect();
    let centroid = |k: usize| centroids[k];

    // Touching columns and caps, for caps joining columns into lines.
    let touching = touching_pairs(&all, |k| big[k] && [labels::PIER, labels::PIER_CAP].contains(&all[k].label), &q, gap);
    let touches = |a: usize, b: usize| touching.contains(&(a.min(b), a.max(b)));

    let mut drafts: Vec<Draft> = Vec::new();
    let mut lines: Vec<PierLine> = Vec::new();
    // Pier lines: columns joined by a shared cap or by station; caps joined to their columns.
    let (columns, caps) = (by_class(labels::PIER), by_class(labels::PIER_CAP));
    let tol = params.line_tolerance;
    let mut parent: Vec<usize> = (0..columns.len()).collect();
    fn find(p: &mut [usize], mut x: usize) -> usize {
        while p[x] != x {
            p[x] = p[p[x]];
            x = p[x];
        }
        x
    }
    for &cap in &caps {
        let under: Vec<usize> = (0..columns.len()).filter(|&j| touches(cap, columns[j])).collect();
        for w in under.windows(2) {
            let (a, b) = (find(&mut parent, w[0]), find(&mut parent, w[1]));
            parent[a.max(b)] = a.min(b);
        }
    }
    let mut by_root: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
    for (j, &c) in columns.iter().enumerate() {
        let r = find(&mut parent, j);
        by_root.entry(r).or_default().push(c);
    }
    // Station ranges of the cap-joined groups, then merged by station.
    let group_range =
        |ks: &[usize]| ks.iter().map(|&k| station_range(&all[k], &q)).fold((f32::INFINITY, f32::NEG_INFINITY), |a, b| (a.0.min(b.0), a.1.max(b.1)));
    let groups: Vec<Vec<usize>> = by_root.into_values().collect();
    let merged = merge_by_station(groups.iter().enumerate().map(|(g, ks)| (g, group_range(ks))).collect(), tol);
    let mut line_members: Vec<(Vec<usize>, Vec<usize>)> =
        merged.into_iter().map(|gs| (gs.iter().flat_map(|&g| groups[g].clone()).collect(), Vec::new())).collect();
    for &cap in &caps {
        let joined = line_members.iter().position(|(cols, _)| cols.iter().any(|&c| touches(cap, c)));
        let (lo, hi) = station_range(&all[cap], &q);
        let near = || {
            line_members.iter().position(|(cols, _)| {
                !cols.is_empty() && {
                    let r = group_range(cols);
                    lo <= r.1 + tol && r.0 <= hi + tol
                }
            })
        };
        match joined.or_else(near) {
            Some(l) => line_members[l].1.push(cap),
            None => line_members.push((Vec::new(), vec![cap])),
        }
    }
    let station_of = |ks: &[usize]| ks.iter().map(|&k| centroid(k).x).sum::<f32>() / ks.len().max(1) as f32;
    let mut line_members: Vec<(f32, Vec<usize>, Vec<usize>)> =
        line_members.into_iter().map(|(cols, caps)| (station_of(&[cols.as_slice(), caps.as_slice()].concat()), cols, caps)).collect();
    line_members.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut supports: Vec<SupportLine> = Vec::new();
    for (n, (station, mut cols, caps_of)) in line_members.into_iter().enumerate() {
        let line_id = format!("P{}", n + 1);
        // Left to right looking along the axis: decreasing across.
        cols.sort_by(|&a, &b| centroid(b).y.total_cmp(&centroid(a).y));
        let mut line = PierLine { id: line_id.clone(), station: 0.0, columns: Vec::new(), caps: Vec::new() };
        for (j, &c) in cols.iter().enumerate() {
            let id = format!("{line_id}.{}", j + 1);
            line.columns.push(id.clone());
            drafts.push(Draft { label: labels::PIER, points: all[c].points.clone(), id, side: None, group: Some(line_id.clone()) });
        }
        for (j, &c) in caps_of.iter().enumerate() {
            let id = if caps_of.len() == 1 { format!("{line_id}.C") } else { format!("{line_id}.C{}", j + 1) };
            line.caps.push(id.clone());
            drafts.push(Draft { label: labels::PIER_CAP, points: all[c].points.clone(), id, side: None, group: Some(line_id.clone()) });
        }
        supports.push(SupportLine::fit(&cols, &caps_of, &all, &centroids, &q));
        line.station = station as f64;
        lines.push(line);
    }
    // Towers: merged by station.
    let towers = by_class(labels::TOWER);
    let tower_groups = merge_by_station(towers.iter().map(|&k| (k, station_range(&all[k], &q))).collect(), tol);
    let mut tower_groups: Vec<Vec<usize>> = tower_groups;
    tower_groups.sort_by(|a, b| station_of(a).total_cmp(&station_of(b)));
    for (n, g) in tower_groups.iter().enumerate() {
        supports.push(SupportLine::fit(&[], g, &all, &centroids, &q));
        drafts.push(Draft {
            label: labels::TOWER,
            points: g.iter().flat_map(|&k| all[k].points.iter().copied()).collect(),
            id: format!("T{}", n + 1),
            side: None,
            group: None,
        });
    }
    supports.sort_by(|a, b| a.s0.total_cmp(&b.s0));

    // Deck spans.
    let deck_pieces = by_class(labels::DECK);
    let deck_total: usize = deck_pieces.iter().map(|&k| all[k].points.len()).sum();
    let main_deck: Vec<usize> = deck_pieces.iter().copied().filter(|&k| all[k].points.len() * 100 >= deck_total).collect();
    let mut span_points: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
    for &k in &main_deck {
        for &i in &all[k].points {
            let s = supports.iter().filter(|l| l.behind(q[i])).count();
            span_points.entry(s).or_default().push(i);
        }
    }
    let deck_points: Vec<usize> = main_deck.iter().flat_map(|&k| all[k].points.iter().copied()).collect();
    let centre = if deck_points.is_empty() {
        0.0
    } else {
        let mut a: Vec<f32> = deck_points.iter().map(|&i| q[i].y).collect();
        let m = a.len() / 2;
        *a.select_nth_unstable_by(m, f32::total_cmp).1
    };
    let mut spans: Vec<Draft> = Vec::new();
    for points in span_points.into_values() {
        if points.len() >= params.min_points {
            spans.push(Draft { label: labels::DECK, points, id: format!("S{}", spans.len() + 1), side: None, group: None });
        }
    }
    // Sided classes.
    for (class, prefix) in [(labels::PARAPET, "P"), (labels::CABLE, "C"), (labels::SUSPENDER, "H"), (labels::LIGHT, "L")] {
        let mut ks = by_class(class);
        ks.sort_by(|&a, &b| centroid(a).x.total_cmp(&centroid(b).x));
        // Left side first, each side by station.
        for (side, letter) in [(Side::Left, 'L'), (Side::Right, 'R')] {
            let on_side = ks.iter().copied().filter(|&k| (centroid(k).y > centre) == (side == Side::Left));
            for (n, k) in on_side.enumerate() {
                drafts.push(Draft { label: class, points: all[k].points.clone(), id: format!("{prefix}{letter}{}", n + 1), side: Some(side), group: None });
            }
        }
    }

    // Instances in a fixed order: pier lines, towers, spans, the sided classes.
    let is_support = |d: &Draft| [labels::PIER, labels::PIER_CAP, labels::TOWER].contains(&d.label);
    let (supports_d, sided): (Vec<Draft>, Vec<Draft>) = drafts.into_iter().partition(is_support);
    let members: Vec<Draft> = supports_d.into_iter().chain(spans).chain(sided).collect();
    let mut instance = vec![-1i32; labels.len()];
    for (n, m) in members.iter().enumerate() {
        for &i in &m.points {
            instance[i] = n as i32;
        }
    }
    let s_ref = members.iter().flat_map(|m| m.points.iter()).map(|&i| q[i].x).fold(f32::INFINITY, f32::min);
    let contacts = instance_contacts(&instance, &q, gap);
    let instances: Vec<Instance> = members
        .iter()
        .enumerate()
        .map(|(n, Draft { label, points: pts, id, side, group })| {
            let (obb, dimensions) = upright_box(cloud, pts, axis, across, up);
            let c = pts.iter().fold(crate::geometry::DVec3::ZERO, |s, &i| s + cloud.points[i].as_dvec3()) / pts.len() as f64;
            let (lo, hi) = pts.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &i| (lo.min(q[i].x), hi.max(q[i].x)));
            let mut touches = Vec::new();
            let mut on = Vec::new();
            for (&(a, b), &(ha, hb)) in &contacts {
                let (other, mine, theirs) = if a == n {
                    (b, ha, hb)
                } else if b == n {
                    (a, hb, ha)
                } else {
                    continue;
                };
                touches.push(other);
                if members[other].label != *label && mine > theirs + gap * 0.5 {
                    on.push(other);
                }
            }
            touches.sort_unstable();
            on.sort_unstable();
            Instance {
                id: id.clone(),
                class: label.to_string(),
                label: label.id(),
                points: pts.len(),
                centroid: (cloud.origin + c).to_array(),
                obb,
                dimensions,
                station: [(lo - s_ref) as f64, (hi - s_ref) as f64],
                side: *side,
                group: group.clone(),
                touches: touches.into_iter().map(|k| members[k].id.clone()).collect(),
                on: on.into_iter().map(|k| members[k].id.clone()).collect(),
            }
        })
        .collect();
    for l in &mut lines {
        l.station -= s_ref as f64;
    }
    let mut unassigned = BTreeMap::new();
    for (i, &l) in labels.iter().enumerate() {
        if l != labels::OTHER && instance[i] < 0 {
            *unassigned.entry(l.to_string()).or_insert(0) += 1;
        }
    }
    let inventory = Inventory {
        points: labels.len(),
        units: "metres".into(),
        coordinates: "world (the scan's own)".into(),
        crs: cloud.source.crs(),
        gap: gap as f64,
        classes: super::class_summaries(cloud, labels, up, axis),
        pier_lines: lines,
        instances,
        unassigned,
    };
    (inventory, instance)
}

/// A support's line in plan: station `s0 + slope * (across - a0)`.
struct SupportLine {
    s0: f32,
    a0: f32,
    slope: f32,
}

/// Steepest skew a support line may have: 60 degrees (tan 60 = 1.73); steeper fits are noise.
const MAX_SKEW_SLOPE: f32 = 1.732;

impl SupportLine {
    /// Through the members' centroids; the slope from the columns' centroids when there are
    /// two or more across the bridge, else from the first cap's long horizontal axis, else 0.
    fn fit(cols: &[usize], caps: &[usize], all: &[Piece], centroids: &[Vec3], q: &[Vec3]) -> SupportLine {
        let cs: Vec<Vec3> = cols.iter().chain(caps).map(|&k| centroids[k]).collect();
        let (s0, a0) = (cs.iter().map(|c| c.x).sum::<f32>() / cs.len() as f32, cs.iter().map(|c| c.y).sum::<f32>() / cs.len() as f32);
        let mut slope = 0.0;
        let col_c: Vec<Vec3> = cols.iter().map(|&k| centroids[k]).collect();
        let spread = col_c.iter().map(|c| (c.y - a0).powi(2)).sum::<f32>();
        if col_c.len() >= 2 && spread > 1.0 {
            let (ms, ma) = (col_c.iter().map(|c| c.x).sum::<f32>() / col_c.len() as f32, col_c.iter().map(|c| c.y).sum::<f32>() / col_c.len() as f32);
            let (sas, saa) = col_c.iter().fold((0.0, 0.0), |(sas, saa), c| (sas + (c.y - ma) * (c.x - ms), saa + (c.y - ma).powi(2)));
            slope = sas / saa.max(1e-6);
        } else if let Some(&cap) = caps.first() {
            // The cap's long horizontal axis in plan: PCA of (station, across). Direction of the
            // larger eigenvector; the cap lies across the bridge, so its across component
            // dominates when the skew is below 45 degrees.
            let (_, angle, sxx, syy) = super::plan_pca(all[cap].points.iter().map(|&i| (q[i].x as f64, q[i].y as f64)));
            let (dx, dy) = (angle.cos(), angle.sin());
            if dy.abs() > 1e-3 && syy > sxx {
                slope = (dx / dy) as f32;
            }
        }
        SupportLine { s0, a0, slope: slope.clamp(-MAX_SKEW_SLOPE, MAX_SKEW_SLOPE) }
    }

    /// `p` (frame coordinates) is past this line in station.
    fn behind(&self, p: Vec3) -> bool {
        p.x > self.s0 + self.slope * (p.y - self.a0)
    }
}

/// Pairs of the pieces `wanted` (lower index first) whose cells are neighbours.
fn touching_pairs(all: &[Piece], wanted: impl Fn(usize) -> bool, q: &[Vec3], gap: f32) -> HashSet<(usize, usize)> {
    let mut owner = vec![-1i32; q.len()];
    for (k, p) in all.iter().enumerate().filter(|(k, _)| wanted(*k)) {
        for &i in &p.points {
            owner[i] = k as i32;
        }
    }
    instance_contacts(&owner, q, gap).into_keys().collect()
}

/// For every pair of owners (lower first) whose cells are neighbours: the mean height of each
/// one's cells where they meet (its cells that have a cell of the other among their 26
/// neighbours or in themselves).
fn instance_contacts(owner: &[i32], q: &[Vec3], gap: f32) -> HashMap<(usize, usize), (f32, f32)> {
    let cell = |p: Vec3| -> Cell { ((p.x / gap).floor() as i32, (p.y / gap).floor() as i32, (p.z / gap).floor() as i32) };
    // Per cell: owners present with their height sums.
    let mut cells: HashMap<Cell, Vec<(usize, f32, u32)>> = HashMap::default();
    for (i, &o) in owner.iter().enumerate() {
        if o < 0 {
            continue;
        }
        let e = cells.entry(cell(q[i])).or_default();
        match e.iter_mut().find(|x| x.0 == o as usize) {
            Some(x) => {
                x.1 += q[i].z;
                x.2 += 1;
            }
            None => e.push((o as usize, q[i].z, 1)),
        }
    }
    // (a, b) -> (sum of a's cell heights, cells of a, sum of b's, cells of b).
    let mut acc: HashMap<(usize, usize), (f64, u32, f64, u32)> = HashMap::default();
    for (&(x, y, z), here) in &cells {
        let mut met: Vec<usize> = Vec::new();
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    if let Some(there) = cells.get(&(x + dx, y + dy, z + dz)) {
                        met.extend(there.iter().map(|t| t.0));
                    }
                }
            }
        }
        met.sort_unstable();
        met.dedup();
        for &(a, sum, n) in here {
            let h = (sum / n as f32) as f64;
            for &b in &met {
                if b == a {
                    continue;
                }
                let e = acc.entry((a.min(b), a.max(b))).or_insert((0.0, 0, 0.0, 0));
                if a < b {
                    e.0 += h;
                    e.1 += 1;
                } else {
                    e.2 += h;
                    e.3 += 1;
                }
            }
        }
    }
    acc.into_iter().map(|(k, (sa, na, sb, nb))| (k, ((sa / na.max(1) as f64) as f32, (sb / nb.max(1) as f64) as f32))).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::DVec3;
    use crate::inventory::tests::cloud_of;

    /// Points filling the box `lo..hi` on a grid of `step`, labelled `l`.
    fn block(points: &mut Vec<Vec3>, labels: &mut Vec<Label>, lo: Vec3, hi: Vec3, step: f32, l: Label) {
        let n = ((hi - lo) / step).ceil().as_uvec3();
        for i in 0..=n.x {
            for j in 0..=n.y {
                for k in 0..=n.z {
                    points.push((lo + Vec3::new(i as f32, j as f32, k as f32) * step).min(hi));
                    labels.push(l);
                }
            }
        }
    }

    /// A two-span beam bridge along +x: one bent of two columns under a cap at x = 20, a deck
    /// from 0 to 40, two parapets, and a speck of pier labels on the deck.
    fn two_spans(skew: f32) -> (Vec<Vec3>, Vec<Label>) {
        let (mut p, mut l) = (Vec::new(), Vec::new());
        let s = 0.25;
        block(&mut p, &mut l, Vec3::new(0.0, -5.0, 7.0), Vec3::new(40.0, 5.0, 7.5), s, labels::DECK);
        for y in [-4.0f32, 4.0] {
            let x = 20.0 + skew.tan() * y;
            block(&mut p, &mut l, Vec3::new(x - 0.5, y - 0.5, 0.0), Vec3::new(x + 0.5, y + 0.5, 5.75), s, labels::PIER);
        }
        // The cap, skewed with the bent: slices along y.
        for j in 0..=48 {
            let y = -6.0 + j as f32 * s;
            let x = 20.0 + skew.tan() * y;
            block(&mut p, &mut l, Vec3::new(x - 0.75, y, 6.0), Vec3::new(x + 0.75, y, 6.75), s, labels::PIER_CAP);
        }
        for y in [-4.75f32, 4.75] {
            block(&mut p, &mut l, Vec3::new(0.0, y - 0.1, 7.75), Vec3::new(40.0, y + 0.1, 8.75), s, labels::PARAPET);
        }
        // A misclassified speck: 4 pier points on the deck.
        for k in 0..4 {
            p.push(Vec3::new(30.0 + k as f32 * 0.1, 0.0, 7.6));
            l.push(labels::PIER);
        }
        (p, l)
    }

    #[test]
    fn a_two_span_bridge_has_one_bent_two_spans_and_two_parapet_runs() {
        for skew in [0f32, 25f32.to_radians()] {
            let (p, l) = two_spans(skew);
            let cloud = cloud_of(p, DVec3::new(1000.0, 2000.0, 0.0));
            let (inv, per_point) = build(&cloud, &l, Vec3::Z, Vec3::X, 0.25, 0.0, &InventoryParams { gap: Some(0.5), ..Default::default() });
            let ids: Vec<&str> = inv.instances.iter().map(|i| i.id.as_str()).collect();
            assert_eq!(ids, ["P1.1", "P1.2", "P1.C", "S1", "S2", "PL1", "PR1"], "skew {skew}");
            assert_eq!(inv.pier_lines.len(), 1);
            let by_id = |id: &str| inv.instances.iter().find(|i| i.id == id).unwrap();
            // Left (+y) column first.
            assert!(by_id("P1.1").centroid[1] > by_id("P1.2").centroid[1]);
            assert!(by_id("P1.C").on.contains(&"P1.1".to_string()) && by_id("P1.C").on.contains(&"P1.2".to_string()), "{:?}", by_id("P1.C"));
            assert!(by_id("S1").on.contains(&"P1.C".to_string()) && by_id("S2").on.contains(&"P1.C".to_string()), "{:?}", by_id("S1").on);
            assert!(by_id("PL1").on.contains(&"S1".to_string()));
            assert_eq!(by_id("PL1").side, Some(Side::Left));
            // The spans meet at the bent's centreline: along the skewed line, not at x = 20.
            let s1 = by_id("S1");
            assert!((s1.station[1] - 20.0 - 5.0 * skew.tan() as f64).abs() < 0.3, "{:?}", s1.station);
            assert!(by_id("S1").points + by_id("S2").points == l.iter().filter(|&&x| x == labels::DECK).count());
            // The speck is unassigned, its points get -1; every other labelled point an instance.
            assert_eq!(inv.unassigned.get("pier"), Some(&4));
            assert_eq!(per_point.iter().filter(|&&k| k < 0).count(), 4);
            let col = by_id("P1.1");
            assert!((col.dimensions.height - 5.75).abs() < 1e-3 && (col.dimensions.length - 1.0).abs() < 1e-3, "{:?}", col.dimensions);
            assert!((col.obb.center[0] - 1000.0 - 20.0 - 4.0 * skew.tan() as f64).abs() < 1e-3);
        }
    }

    #[test]
    fn columns_without_a_cap_are_one_line_by_station_and_far_ones_are_two() {
        let (mut p, mut l) = (Vec::new(), Vec::new());
        for (x, y) in [(10.0f32, -3.0f32), (10.5, 3.0), (30.0, 0.0)] {
            block(&mut p, &mut l, Vec3::new(x - 0.4, y - 0.4, 0.0), Vec3::new(x + 0.4, y + 0.4, 5.0), 0.25, labels::PIER);
        }
        let cloud = cloud_of(p, DVec3::ZERO);
        let (inv, _) = build(&cloud, &l, Vec3::Z, Vec3::X, 0.25, 0.0, &InventoryParams::default());
        let lines: Vec<(&str, usize)> = inv.pier_lines.iter().map(|x| (x.id.as_str(), x.columns.len())).collect();
        assert_eq!(lines, [("P1", 2), ("P2", 1)]);
    }

    #[test]
    fn towers_legs_are_one_tower_and_suspenders_are_numbered_per_side() {
        let (mut p, mut l) = (Vec::new(), Vec::new());
        for y in [-6.0f32, 6.0] {
            block(&mut p, &mut l, Vec3::new(-1.0, y - 1.0, 0.0), Vec3::new(1.0, y + 1.0, 40.0), 0.5, labels::TOWER);
        }
        for x in [10.0f32, 20.0, 30.0] {
            for y in [-5.5f32, 5.5] {
                block(&mut p, &mut l, Vec3::new(x, y, 12.0), Vec3::new(x, y, 30.0), 0.25, labels::SUSPENDER);
            }
        }
        let cloud = cloud_of(p, DVec3::ZERO);
        let (inv, _) = build(&cloud, &l, Vec3::Z, Vec3::X, 0.25, 0.0, &InventoryParams::default());
        let ids: Vec<&str> = inv.instances.iter().map(|i| i.id.as_str()).collect();
        assert_eq!(ids, ["T1", "HL1", "HL2", "HL3", "HR1", "HR2", "HR3"]);
        assert!((inv.instances[0].dimensions.length - 14.0).abs() < 1e-3, "{:?}", inv.instances[0].dimensions);
    }
}
