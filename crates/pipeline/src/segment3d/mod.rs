//! 3D segmentation (§3.4): back-projection of the views' masks and hard voting, propagation
//! to the points no view decided ([`vote`]), then refinement by class geometry ([`refine`]).

pub mod refine;
pub mod vote;

/// Wall seconds of named steps, in the order they ran (the summary's `voting_steps` and
/// `refinement_steps`).
pub type StepTimings = Vec<(String, f64)>;

/// Run `f`, recording its wall seconds in `t` under `name`.
pub fn timed<R>(t: &mut StepTimings, name: &str, f: impl FnOnce() -> R) -> R {
    let t0 = std::time::Instant::now();
    let r = f();
    t.push((name.to_string(), t0.elapsed().as_secs_f64()));
    r
}
