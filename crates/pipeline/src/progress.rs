//! Progress reporting from long pipeline work, without the pipeline knowing who listens
//! (the CLI draws a bar, the service writes throttled progress rows).

/// A sink for progress of one long task. Implementations must be cheap to call often.
pub trait Progress: Sync {
    /// Start a stage of `total` units.
    fn start(&self, stage: &str, total: u64);
    /// `n` more units done.
    fn advance(&self, n: u64);
}

/// Progress that goes nowhere.
#[derive(Clone, Copy, Debug, Default)]
pub struct Silent;

impl Progress for Silent {
    fn start(&self, _stage: &str, _total: u64) {}
    fn advance(&self, _n: u64) {}
}
