//! Block parameters: constants, or periodic tables interpolated linearly.
//!
//! A time-dependent parameter is a list of samples `v_i` at times `t_i`. Like svZeroDSolver's
//! `Parameter::get`, it is evaluated at `τ = fmod(t, T)` with `T = t_last − t_first` (periodic
//! parameters) or at `τ = t` (non-periodic external-coupling values), by linear interpolation
//! on the bracketing samples `[t_{k−1}, t_k]`, `t_k` the first sample time `≥ τ`; an exact hit
//! returns the sample. Before the first sample the first two samples extrapolate, after the
//! last sample the last two do.
//!
//! The steady initial condition replaces every table by the arithmetic mean of its samples
//! (not a time-weighted mean: the duplicated end point counts), as upstream does.

/// One parameter of the model.
#[derive(Debug, Clone)]
pub struct Parameter {
    kind: Kind,
    periodic: bool,
    /// Value used while the model is in its steady-initial mode (`Some` only then).
    steady: Option<f64>,
}

#[derive(Debug, Clone)]
enum Kind {
    Const(f64),
    Table {
        t: Vec<f64>,
        v: Vec<f64>,
        period: f64,
    },
}

impl Parameter {
    pub fn constant(v: f64) -> Parameter {
        Parameter {
            kind: Kind::Const(v),
            periodic: true,
            steady: None,
        }
    }

    /// A table; one sample is a constant.
    pub fn table(t: Vec<f64>, v: Vec<f64>, periodic: bool) -> Parameter {
        if v.len() == 1 {
            return Parameter {
                kind: Kind::Const(v[0]),
                periodic,
                steady: None,
            };
        }
        let period = t[t.len() - 1] - t[0];
        Parameter {
            kind: Kind::Table { t, v, period },
            periodic,
            steady: None,
        }
    }

    /// The period `t_last − t_first` of a periodic table; `None` for constants and
    /// non-periodic tables (they do not define the cardiac cycle).
    pub fn period(&self) -> Option<f64> {
        match &self.kind {
            Kind::Table { period, .. } if self.periodic => Some(*period),
            _ => None,
        }
    }

    pub fn is_constant(&self) -> bool {
        matches!(self.kind, Kind::Const(_))
    }

    /// Replace the value by a constant (used by the external-coupling ports).
    pub fn set_constant(&mut self, v: f64) {
        self.kind = Kind::Const(v);
        self.steady = None;
    }

    /// Enter the steady mode: tables become the mean of their samples; `force` overrides the
    /// value (the Windkessel capacitances are set to 0).
    pub fn to_steady(&mut self, force: Option<f64>) {
        self.steady = match (force, &self.kind) {
            (Some(f), _) => Some(f),
            (None, Kind::Const(_)) => None,
            (None, Kind::Table { v, .. }) => Some(v.iter().sum::<f64>() / v.len() as f64),
        };
    }

    pub fn to_unsteady(&mut self) {
        self.steady = None;
    }

    /// The value at time `t` (seconds).
    pub fn get(&self, t: f64) -> f64 {
        if let Some(s) = self.steady {
            return s;
        }
        match &self.kind {
            Kind::Const(v) => *v,
            Kind::Table { t: ts, v, period } => {
                let tau = if self.periodic { t % period } else { t };
                let n = ts.len();
                // First index with ts[k] >= tau.
                let k = ts.partition_point(|&x| x < tau);
                if k < n && ts[k] == tau {
                    return v[k];
                }
                let (m, k) = if k == 0 {
                    (1, 0)
                } else if k == n {
                    (n - 2, n - 1)
                } else {
                    (k - 1, k)
                };
                v[m] + (v[k] - v[m]) / (ts[k] - ts[m]) * (tau - ts[m])
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_interpolates_linearly_and_repeats() {
        // Exact arithmetic on dyadic values: tolerance 0 is justified (every operation is exact
        // or rounds identically on both sides).
        let p = Parameter::table(vec![0.0, 0.5, 1.0], vec![0.0, 2.0, 0.0], true);
        assert_eq!(p.get(0.25), 1.0);
        assert_eq!(p.get(0.5), 2.0);
        assert_eq!(p.get(1.25), 1.0);
        assert_eq!(p.period(), Some(1.0));
    }

    #[test]
    fn steady_mean_counts_the_duplicated_end_point() {
        let mut p = Parameter::table(vec![0.0, 0.5, 1.0], vec![3.0, 0.0, 3.0], true);
        p.to_steady(None);
        assert_eq!(p.get(0.3), 2.0);
        p.to_unsteady();
        assert_eq!(p.get(0.0), 3.0);
    }
}
