//! bridgeseg's pipeline: zero-training semantic segmentation of bridge point clouds.
//!
//! This crate is pure: geometry and the segmentation method, no async, no database, no
//! network. It reads and writes through `impl Read` / `impl Write`.
//!
//! # The stages in order (paper: Zeng et al., view consensus + cross-view self-prompt fusion)
//! 1. [`io`] reads PLY / LAS / LAZ / XYZ / PTS into a [`cloud::PointCloud`]: local f32
//!    coordinates around an f64 origin, every input property kept; coordinates must be
//!    finite and span at most [`io::ReadOptions::max_extent`].
//! 2. [`views`], multi-view projection (§3.2): the bridge frame ([`views::frame`]), candidate
//!    cameras ([`mod@views::candidates`], [`views::camera`]), visible voxels by 3D DDA
//!    ([`views::visibility`]), visibility rates and view-consensus selection
//!    ([`views::selection`]), rendering with pixel <-> point index maps ([`views::render`]).
//! 3. [`infer`], 2D in-context inference (§3.3): the [`infer::Segmenter`] trait, the builtin
//!    segmenter ([`infer::builtin`], with its per-voxel [`infer::builtin::features`]) and
//!    cross-view self-prompt fusion ([`infer::fusion`]).
//! 4. [`segment3d`], 3D segmentation (§3.4): back-projection, hard voting and propagation
//!    ([`segment3d::vote`]), refinement by class geometry ([`segment3d::refine`]).
//!
//! After the stages, [`inventory`] splits the labelled points into component instances (pier
//! lines and their columns and caps, deck spans, parapet runs, towers, cables, suspenders,
//! lights) and writes them as JSON, IFC 4.3 and GeoJSON.
//!
//! [`run`] puts the stages together ([`run::multiview`], [`run::segment`]); [`params`]
//! aggregates each stage's parameters (range checks in [`checks`]); [`budget`] estimates a
//! run's memory and time before it starts; [`metrics`] scores labels (Eqs. 11-14);
//! [`progress`] reports long work; [`error`] is the pipeline's error type.
//!
//! Shared by every stage and owned by none: [`geometry`] (vector types, PRNG, boxes, the
//! symmetric eigen-solver, PCA and plane fits, RANSAC planes, the k-d tree and the voxel
//! grid) and [`labels`] (the class table and the [`labels::Label`] type every stage labels
//! points and pixels with). Dependencies point down: `run` → stages → `geometry` / `labels`.
//!
//! The `bridgeseg-synth` crate (`crates/synth`) builds procedural bridges and scans them by
//! simulated terrestrial laser scanning; it is the project's own test and benchmark data.
//!
//! Conventions: metres; +z is up; labels are [`labels::Label`]s (their byte ids appear only
//! in I/O: files, PNG masks, the service's stored rows).
#![deny(missing_docs)]

pub mod budget;
pub mod checks;
pub mod cloud;
pub mod error;
pub mod geometry;
pub mod infer;
pub mod inventory;
pub mod io;
pub mod labels;
pub mod metrics;
pub mod params;
pub mod progress;
pub mod run;
pub mod segment3d;
pub mod views;
