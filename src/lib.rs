//! bridgeseg's service and command line as a library; `main.rs` only calls [`cli::run`].
//!
//! - [`cli`]: the subcommands (`synth`, `views`, `segment`, `eval`, `demo`, `serve`, …).
//! - [`server`]: the HTTP service: routes, workers, the task processes they start.
//! - [`store`]: every SQL statement of the service, with typed rows and statuses.
//! - [`segment`], [`views`]: the pipeline's outputs as the CLI and the service write them.
//! - [`files`], [`imageio`]: atomic file writes, PNG and .npy.
//! - [`preview`], [`surface`], [`web`]: the web page, its 3D viewer's decimated cloud and its
//!   painter's fill-surface tool.
//!
//! The segmentation method itself lives in the `bridgeseg-pipeline` crate.

pub mod cli;
pub mod files;
pub mod imageio;
pub mod preview;
pub mod segment;
pub mod server;
pub mod storage;
pub mod store;
pub mod surface;
pub mod testing;
pub mod views;
pub mod web;
