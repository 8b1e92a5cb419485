//! svZeroD's result layouts and their CSV form (`src/solve/csv_writer.cpp`).
//!
//! - Vessel layout: `name,time,flow_in,flow_out,pressure_in,pressure_out` (+ `d_` columns
//!   with `output_derivative`), one row per vessel-like block and time, grouped by block.
//! - Variable layout: `name,time,y` (+ `ydot`), one row per unknown and time, grouped by unknown.
//! - `output_mean_only`: one row per block or unknown with an empty time.
//!
//! Numbers are written as C's `%.16e` writes them (17 significant digits, round-trip exact).

use super::solver::Run;
use super::Model;

/// One output row.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    pub name: String,
    /// `None` for the mean-only layouts.
    pub time: Option<f64>,
    /// Values, in `columns[2..]` order.
    pub values: Vec<f64>,
}

/// A result table: column names (the first two are `name`, `time`) and rows.
#[derive(Debug, Clone, PartialEq)]
pub struct Table {
    pub columns: Vec<String>,
    pub rows: Vec<Row>,
}

impl Table {
    /// Build the table that svZeroD would write for this run.
    pub fn from_run(model: &Model, run: &Run) -> Table {
        let sp = &model.sim;
        let (mean, deriv) = (sp.output_mean_only, sp.output_derivative);
        let ns = run.states.len().max(1) as f64;
        let mut rows = vec![];
        let columns: Vec<String>;
        if sp.output_variable_based {
            columns = if deriv {
                vec!["name", "time", "y", "ydot"]
            } else {
                vec!["name", "time", "y"]
            }
            .into_iter()
            .map(String::from)
            .collect();
            for (i, name) in model.var_names.iter().enumerate() {
                if mean {
                    let my = run.states.iter().map(|s| s.y[i]).sum::<f64>() / ns;
                    let myd = run.states.iter().map(|s| s.yd[i]).sum::<f64>() / ns;
                    rows.push(Row {
                        name: name.clone(),
                        time: None,
                        values: if deriv { vec![my, myd] } else { vec![my] },
                    });
                } else {
                    for (t, s) in run.times.iter().zip(&run.states) {
                        let values = if deriv {
                            vec![s.y[i], s.yd[i]]
                        } else {
                            vec![s.y[i]]
                        };
                        rows.push(Row {
                            name: name.clone(),
                            time: Some(*t),
                            values,
                        });
                    }
                }
            }
        } else {
            let mut c = vec![
                "name",
                "time",
                "flow_in",
                "flow_out",
                "pressure_in",
                "pressure_out",
            ];
            if deriv {
                c.extend_from_slice(&[
                    "d_flow_in",
                    "d_flow_out",
                    "d_pressure_in",
                    "d_pressure_out",
                ]);
            }
            columns = c.into_iter().map(String::from).collect();
            for b in &model.blocks {
                if !b.kind.in_vessel_output() {
                    continue;
                }
                let (ni, no) = (&model.nodes[b.inlets[0]], &model.nodes[b.outlets[0]]);
                let dofs = [ni.flow, no.flow, ni.pres, no.pres];
                let pick = |s: &super::solver::State| -> Vec<f64> {
                    let mut v: Vec<f64> = dofs.iter().map(|&d| s.y[d]).collect();
                    if deriv {
                        v.extend(dofs.iter().map(|&d| s.yd[d]));
                    }
                    v
                };
                if mean {
                    let mut acc = vec![0.0; if deriv { 8 } else { 4 }];
                    for s in &run.states {
                        for (a, v) in acc.iter_mut().zip(pick(s)) {
                            *a += v;
                        }
                    }
                    acc.iter_mut().for_each(|a| *a /= ns);
                    rows.push(Row {
                        name: b.name.clone(),
                        time: None,
                        values: acc,
                    });
                } else {
                    for (t, s) in run.times.iter().zip(&run.states) {
                        rows.push(Row {
                            name: b.name.clone(),
                            time: Some(*t),
                            values: pick(s),
                        });
                    }
                }
            }
        }
        Table { columns, rows }
    }

    /// The CSV text svZeroD's command line writes.
    pub fn to_csv(&self) -> String {
        let mut out = String::with_capacity(64 * (self.rows.len() + 1));
        out.push_str(&self.columns.join(","));
        out.push('\n');
        for r in &self.rows {
            out.push_str(&r.name);
            out.push(',');
            if let Some(t) = r.time {
                out.push_str(&c_exp(t));
            }
            for v in &r.values {
                out.push(',');
                out.push_str(&c_exp(*v));
            }
            out.push('\n');
        }
        out
    }

    /// The index of a value column (`flow_in`, `y`, …) in [`Row::values`].
    pub fn column(&self, name: &str) -> Option<usize> {
        self.columns.iter().skip(2).position(|c| c == name)
    }
}

/// `x` formatted like C's `printf("%.16e", x)`: `-1.2345678901234567e+05`.
pub fn c_exp(x: f64) -> String {
    if !x.is_finite() {
        return if x.is_nan() {
            "nan".into()
        } else if x > 0.0 {
            "inf".into()
        } else {
            "-inf".into()
        };
    }
    let s = format!("{x:.16e}");
    match s.split_once('e') {
        Some((m, e)) => {
            let (sign, digits) = match e.strip_prefix('-') {
                Some(d) => ('-', d),
                None => ('+', e),
            };
            if digits.len() < 2 {
                format!("{m}e{sign}0{digits}")
            } else {
                format!("{m}e{sign}{digits}")
            }
        }
        None => s,
    }
}

#[cfg(test)]
mod tests {
    use super::c_exp;

    #[test]
    fn formats_like_printf() {
        assert_eq!(c_exp(0.0), "0.0000000000000000e+00");
        assert_eq!(c_exp(-1234.5), "-1.2345000000000000e+03");
        assert_eq!(c_exp(0.1), "1.0000000000000001e-01");
    }
}
