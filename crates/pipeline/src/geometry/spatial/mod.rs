//! Spatial indexes: the k-d tree (neighbours, spacing) and the voxel grid (occupancy,
//! per-voxel members, downsampling).

pub mod kdtree;
pub mod voxel;
