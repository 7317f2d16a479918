//! Spatial indexes: the k-d tree (neighbours, spacing), the voxel grid (occupancy,
//! per-voxel members, downsampling), connected components of grid cells and the hash of
//! their maps.

pub mod cells;
pub mod hash;
pub mod kdtree;
pub mod voxel;
