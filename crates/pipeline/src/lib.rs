//! bridgeseg's pipeline: zero-training semantic segmentation of bridge point clouds.
//!
//! This crate is pure: geometry and the segmentation method, no async, no database, no
//! network. It reads and writes through `impl Read` / `impl Write`.
//!
//! # Data flow (paper: Zeng et al., view consensus + cross-view self-prompt fusion)
//! 1. [`io`] reads PLY / LAS / LAZ / XYZ / PTS into a [`cloud::PointCloud`]: local f32
//!    coordinates around an f64 origin, every input property kept.
//! 2. Multi-view projection (§3.2): voxelise, find visible voxels per candidate viewpoint by
//!    3D DDA, score views by component visibility, keep the views with consensus, render
//!    them with pixel <-> point index maps. (Later stages land with their issues.)
//! 3. 2D in-context inference (§3.3) with cross-view self-prompt fusion.
//! 4. 3D segmentation (§3.4): back-projection, hard voting, refinement.
//!
//! [`synth`] builds procedural bridges and scans them by simulated terrestrial laser
//! scanning; it is the project's own test and benchmark data.
//!
//! Conventions: metres; +z is up; label ids are those of [`labels`].
#![deny(missing_docs)]

pub mod budget;
pub mod cloud;
pub mod columns;
pub mod error;
pub mod features;
pub mod fusion;
pub mod io;
pub mod kdtree;
pub mod labels;
pub mod math;
pub mod metrics;
pub mod params;
pub mod progress;
pub mod ransac;
pub mod refine;
pub mod render;
pub mod run;
pub mod segmenter;
pub mod synth;
pub mod viewpoints;
pub mod visibility;
pub mod vote;
pub mod voxel;
