//! Visibility from one viewpoint on a PLY cloud: voxelise once, then the DDA visibility of
//! every occupied voxel from the given position (median of runs). Prints the points in the
//! visible voxels. Used by bench/views beside Open3D's hidden_point_removal.
//!
//! `cargo bench -p bridgeseg-pipeline --bench visibility_one -- FILE.ply X Y Z [runs]`

use std::time::Instant;

use pipeline::geometry::spatial::kdtree::estimate_spacing;
use pipeline::geometry::spatial::voxel::VoxelGrid;
use pipeline::views::auto_voxel_size;
use pipeline::views::visibility::{visible_points, visible_voxels};
use pipeline::views::ViewParams;

fn main() {
    let a: Vec<String> = std::env::args().skip(1).filter(|a| a != "--bench").collect();
    let cloud = pipeline::io::read_file(std::fs::File::open(&a[0]).unwrap(), Some(&a[0]), &Default::default()).unwrap();
    let eye_world = glam::DVec3::new(a[1].parse().unwrap(), a[2].parse().unwrap(), a[3].parse().unwrap());
    let runs: usize = a.get(4).and_then(|s| s.parse().ok()).unwrap_or(5);
    let eye = (eye_world - cloud.origin).as_vec3();
    let t = Instant::now();
    let b = cloud.bounds();
    let l = auto_voxel_size(&b, estimate_spacing(&cloud.points, 200_000), &ViewParams::default());
    let grid = VoxelGrid::build(&cloud.points, l);
    let t_vox = t.elapsed().as_secs_f64();
    let mut times = Vec::new();
    let mut n = 0;
    for _ in 0..runs {
        let t = Instant::now();
        let vis = visible_voxels(&grid, eye, ViewParams::default().visibility_skip_voxels);
        n = visible_points(&grid, &vis).len();
        times.push(t.elapsed().as_secs_f64());
    }
    times.sort_by(f64::total_cmp);
    println!(
        "bridgeseg points={} voxel={l:.3} occupied={} voxelise_s={t_vox:.3} visibility_median_s={:.4} visible_points={n}",
        cloud.len(),
        grid.len(),
        times[times.len() / 2]
    );
}
