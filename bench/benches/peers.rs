//! bridgeseg's side of the peer comparisons in bench/run (items 1-4 of the benchmarks
//! issue). Each operation runs `runs` times in this process on a file already in the page
//! cache and prints one JSON line: the median and every time, and what it produced, so that
//! bench/run can set it beside Open3D's result (bench/peers.py) on the same data.
//!
//! ```text
//! cargo bench -p bridgeseg-pipeline --bench peers -- read FILE RUNS
//! cargo bench -p bridgeseg-pipeline --bench peers -- visibility FILE X Y Z RUNS   # world coordinates
//! cargo bench -p bridgeseg-pipeline --bench peers -- plane FILE DISTANCE ITERATIONS RUNS
//! cargo bench -p bridgeseg-pipeline --bench peers -- voxel FILE SIZE RUNS
//! cargo bench -p bridgeseg-pipeline --bench peers -- knn FILE K STRIDE RUNS
//! cargo bench -p bridgeseg-pipeline --bench peers -- cluster FILE CELL RUNS
//! ```
//! kNN times what propagation and the outlier pass ask: a k-d tree over every point, then the
//! k nearest of every STRIDE-th point (in parallel), as Open3D's `core.nns` answers it in one
//! batch. Cluster times the component stage of refinement on the scan's own `label` field:
//! every component class's points pooled in cells of CELL metres and split into 26-connected
//! components (`refine::cells`), beside Open3D's `cluster_dbscan` with eps = CELL and
//! min_points 1 per class (Euclidean clustering; cells join points up to 2√3 CELL apart, so
//! the counts are reported, not compared).
//! Visibility times the whole question "which points does this viewpoint see" from a loaded
//! cloud, as hidden_point_removal answers it: voxelisation (at the pipeline's automatic voxel
//! size) + DDA visibility of every voxel + the points of the visible voxels.

use std::time::Instant;

use pipeline::cloud::PointCloud;
use pipeline::geometry::ransac::{segment_plane, RansacParams};
use pipeline::geometry::spatial::kdtree::{estimate_spacing, KdTree};
use pipeline::geometry::spatial::voxel::{voxel_down_sample, VoxelGrid};
use pipeline::labels::Label;
use pipeline::segment3d::refine::cells::CellIndex;
use pipeline::views::auto_voxel_size;
use pipeline::views::visibility::{visible_points, visible_voxels};
use pipeline::views::ViewParams;
use rayon::prelude::*;

fn read(path: &str) -> PointCloud {
    pipeline::io::read_file(std::fs::File::open(path).expect("open the scan"), Some(path), &Default::default()).expect("read the scan")
}

/// Times `f` `runs` times; returns (median, all times, the last result).
fn timed<T>(runs: usize, mut f: impl FnMut() -> T) -> (f64, Vec<f64>, T) {
    let mut times = Vec::new();
    let mut out = None;
    for _ in 0..runs.max(1) {
        let t = Instant::now();
        out = Some(std::hint::black_box(f()));
        times.push(t.elapsed().as_secs_f64());
    }
    let mut s = times.clone();
    s.sort_by(f64::total_cmp);
    (s[s.len() / 2], times, out.expect("runs >= 1"))
}

fn main() {
    let a: Vec<String> = std::env::args().skip(1).filter(|a| a != "--bench").collect();
    let arg = |i: usize| -> &str { a.get(i).map(String::as_str).unwrap_or_else(|| panic!("missing argument {i}; see the file's docs")) };
    let num = |i: usize| -> f64 { arg(i).parse().unwrap_or_else(|_| panic!("argument {i} is not a number")) };
    let (op, path) = (arg(0), arg(1));
    let out = match op {
        "read" => {
            let (med, times, c) = timed(num(2) as usize, || read(path));
            serde_json::json!({"median_s": med, "times_s": times, "points": c.len()})
        }
        "visibility" => {
            let cloud = read(path);
            let eye = (glam::DVec3::new(num(2), num(3), num(4)) - cloud.origin).as_vec3();
            let (med, times, (n, l, occupied)) = timed(num(5) as usize, || {
                let l = auto_voxel_size(&cloud.bounds(), estimate_spacing(&cloud.points, 200_000), &ViewParams::default());
                let grid = VoxelGrid::build(&cloud.points, l);
                let vis = visible_voxels(&grid, eye, ViewParams::default().visibility_skip_voxels);
                (visible_points(&grid, &vis).len(), l, grid.len())
            });
            serde_json::json!({"median_s": med, "times_s": times, "points": cloud.len(), "visible_points": n, "voxel": l, "occupied_voxels": occupied})
        }
        "plane" => {
            let cloud = read(path);
            let p = RansacParams { distance: num(2) as f32, ransac_n: 3, iterations: num(3) as usize, seed: 1 };
            let (med, times, fit) = timed(num(4) as usize, || segment_plane(&cloud.points, &p).expect("a plane"));
            serde_json::json!({"median_s": med, "times_s": times, "points": cloud.len(), "inliers": fit.inliers.len(),
                "normal": [fit.normal.x, fit.normal.y, fit.normal.z], "rmse": fit.rmse})
        }
        "voxel" => {
            let cloud = read(path);
            let size = num(2) as f32;
            let (med, times, d) = timed(num(3) as usize, || voxel_down_sample(&cloud.points, cloud.color.as_deref(), size).expect("a valid voxel size"));
            serde_json::json!({"median_s": med, "times_s": times, "points": cloud.len(), "output_points": d.points.len()})
        }
        "knn" => {
            let cloud = read(path);
            let (k, stride) = (num(2) as usize, num(3) as usize);
            // Each run times its own build too (the tree's share of the run).
            let mut builds = Vec::new();
            let (med, times, mean_kth) = timed(num(4) as usize, || {
                let t = Instant::now();
                let tree = KdTree::build(&cloud.points);
                builds.push(t.elapsed().as_secs_f64());
                let kth: Vec<f64> = (0..cloud.len())
                    .step_by(stride.max(1))
                    .collect::<Vec<_>>()
                    .par_iter()
                    .map_init(Vec::new, |out, &i| {
                        tree.knn(cloud.points[i], k, out);
                        out.last().map_or(0.0, |d| (d.0 as f64).sqrt())
                    })
                    .collect();
                // Summed in order, so the check is the same number every run.
                kth.iter().sum::<f64>() / kth.len().max(1) as f64
            });
            builds.sort_by(f64::total_cmp);
            serde_json::json!({"median_s": med, "times_s": times, "build_median_s": builds[builds.len() / 2], "points": cloud.len(), "queries": cloud.len().div_ceil(stride.max(1)), "mean_kth_distance": mean_kth})
        }
        "cluster" => {
            let cloud = read(path);
            let labels = cloud.labels_from("label").expect("the scan has a label field");
            let cell = num(2) as f32;
            let n_component = labels.iter().filter(|l| Label::components().any(|c| c == **l)).count();
            let (med, times, pieces) = timed(num(3) as usize, || {
                let cells = CellIndex::new(&cloud.points, &labels, cell);
                Label::components().map(|c| cells.components(c).len()).sum::<usize>()
            });
            serde_json::json!({"median_s": med, "times_s": times, "points": cloud.len(), "component_points": n_component, "clusters": pieces})
        }
        other => panic!("unknown operation {other}: read | visibility | plane | voxel | knn | cluster"),
    };
    let mut out = out;
    out["tool"] = "bridgeseg".into();
    out["op"] = op.into();
    println!("{out}");
}
