//! Range checks shared by every stage's parameters.

/// `Ok` when `x` is finite and within `lo..=hi`; the message names the field and the range.
///
/// Every numeric parameter has such a range (see each `validate`). The bounds are far beyond
/// any useful value; they exist so that no parameter can ask for unbounded work or memory
/// (a service takes parameters from clients): the largest values are chosen so that one
/// stage stays within minutes and gigabytes on the largest scan a server accepts.
pub fn check_range(name: &str, x: f32, lo: f32, hi: f32) -> Result<(), String> {
    if x.is_finite() && (lo..=hi).contains(&x) {
        Ok(())
    } else {
        Err(format!("{name} must be in {lo}..={hi}, got {x}"))
    }
}

/// [`check_range`] for counts.
pub fn check_count(name: &str, x: usize, lo: usize, hi: usize) -> Result<(), String> {
    if (lo..=hi).contains(&x) {
        Ok(())
    } else {
        Err(format!("{name} must be in {lo}..={hi}, got {x}"))
    }
}

/// Largest length parameter, metres: far beyond any component of a bridge, small enough that
/// no neighbourhood or cell count derived from it overflows.
pub const MAX_LENGTH_M: f32 = 1000.0;
