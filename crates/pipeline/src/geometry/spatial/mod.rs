//! Spatial indexes: the k-d tree (neighbours, spacing), the voxel grid (occupancy,
//! per-voxel members, downsampling) and connected components of grid cells.

pub mod cells;
pub mod kdtree;
pub mod voxel;
