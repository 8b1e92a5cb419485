//! Unit conversions at the user's edge. Everything inside cusp is CGS.

/// 1 mmHg in dyn/cm² (CGS pressure).
pub const MMHG: f64 = 1333.22368;

/// Nanoseconds per second: time crosses every interface as integer nanoseconds.
pub const NS_PER_S: i64 = 1_000_000_000;

/// Integer nanoseconds to seconds (computed from the integer, never accumulated).
pub fn ns_to_s(t_ns: i64) -> f64 {
    t_ns as f64 * 1e-9
}

/// Seconds to integer nanoseconds, rounded to the nearest nanosecond.
pub fn s_to_ns(t_s: f64) -> i64 {
    (t_s * 1e9).round() as i64
}

pub fn mmhg_to_cgs(p_mmhg: f64) -> f64 {
    p_mmhg * MMHG
}

pub fn cgs_to_mmhg(p_cgs: f64) -> f64 {
    p_cgs / MMHG
}
