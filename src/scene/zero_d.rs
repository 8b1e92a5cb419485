//! The 0D scene: a circulation closed by a 0D aortic valve standing in for the 3D side.
//!
//! ## Equation
//!
//! The valve carries the flow `Q` from the circulation's inlet port (the ventricle) to its
//! outlet port (the aorta):
//!
//! ```text
//!   L dQ/dt = P_LV − P_Ao − R·Q,     Q ≥ 0  (closed, Q = 0, when it would go negative)
//! ```
//!
//! with `R` the forward resistance and `L = ρℓ/A` the inertance of the blood in the valve
//! (ρ = 1 g/cm³, ℓ ≈ 2 cm, A ≈ 4.9 cm² for a 25 mm annulus give L ≈ 0.4 g/cm⁴).
//!
//! ## Scheme and coupling
//!
//! Each step, like the 3D solver it stands in for, the valve advances with the pressures the
//! circulation returned at the end of the previous step, `Q_{n+1} = (Q_n + (dt/L)(P_LV,n − P_Ao,n)) / (1 + dt·R/L)`
//! (backward Euler in the resistance, explicit in the pressures), clipped at 0; then the
//! circulation advances over the same step with `Q_{n+1}` at both ports (explicit coupling, as
//! in Kaiser et al.: "the pressure for step n+1 comes from the flow of step n"). The loop calls
//! nothing but [`lpn::Circulation`], so any transport can stand in for the in-process model.
//!
//! With an RCR outlet the explicit loop feeds `P_Ao = P_c + R_p·Q` back with one step of lag;
//! the flow's amplification factor is `(1 − dt·R_p/L)/(1 + dt·R/L)`, so the coupling is stable
//! for `dt < 2L/(R_p − R)` (≈ 10 ms for the default scene) and monotone for `dt < L/R_p`.
//!
//! ## What it reports
//!
//! Per beat: systolic / diastolic / mean aortic pressure, stroke volume and cardiac output.
//! The run stops once two consecutive beats differ by less than `periodic_tolerance_mmHg` in
//! all three pressures (after `min_beats`), or at `max_beats`.

use crate::error::{Error, Result};
use crate::output::{chart_grid, Chart, CsvWriter, Series};
use lpn::units::{s_to_ns, MMHG};
use lpn::{Circulation, Model, PortKind};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The 0D scene file (`kind = "0d"`).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ZeroDScene {
    pub name: String,
    #[serde(default)]
    pub description: String,
    pub circulation: CirculationSpec,
    pub valve: ValveSpec,
    pub time: TimeSpec,
    #[serde(default)]
    pub output: OutputSpec,
    /// The scene file (for errors).
    #[serde(skip)]
    pub origin: String,
    /// The circulation model file, resolved against the scene's directory (`None`: built-in).
    #[serde(skip)]
    pub model_path: Option<PathBuf>,
    /// The scene's directory, which the circulation's paths start from.
    #[serde(skip)]
    pub base_dir: PathBuf,
}

/// `[circulation]`: which circulation closes the valve, in the forms of the 3D scenes'
/// `[circulation]` (`coupling::compose::Table`: a model, a running peer, port tables; `inlet`
/// and `outlet` by kind, one of each).
pub type CirculationSpec = crate::coupling::compose::Table;

/// `[valve]`: the 0D aortic valve.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ValveSpec {
    /// Forward resistance R, dyn·s/cm⁵.
    pub resistance: f64,
    /// Inertance L, g/cm⁴.
    pub inertance: f64,
}

/// `[time]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TimeSpec {
    /// Step, s (a whole number of steps per beat).
    pub dt: f64,
    /// Beat length, s.
    pub period: f64,
    /// Stop after this many beats even if not periodic.
    pub max_beats: u32,
    /// Run at least this many beats.
    #[serde(default = "default_min_beats")]
    pub min_beats: u32,
    /// Periodic once consecutive beats differ by less than this (systolic, diastolic, mean), mmHg.
    #[serde(rename = "periodic_tolerance_mmHg")]
    pub periodic_tolerance_mmhg: f64,
    /// Run with a `period` that is not the circulation's (`scene::consistency`); refused otherwise.
    #[serde(default)]
    pub period_unlike_model: bool,
}

fn default_min_beats() -> u32 {
    3
}

/// `[output]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutputSpec {
    /// Write a CSV row every this many steps.
    #[serde(default = "default_every")]
    pub every: u32,
}

fn default_every() -> u32 {
    10
}

impl Default for OutputSpec {
    fn default() -> Self {
        OutputSpec { every: default_every() }
    }
}

impl ZeroDScene {
    /// Check values and resolve paths against the scene's directory.
    pub fn resolved(mut self, origin: &str, base_dir: &Path) -> Result<ZeroDScene> {
        let err = |key: &str, value: String, what: &str| Error::Scene {
            file: origin.to_string(),
            message: format!("`{key}` = {value}: {what}"),
        };
        self.origin = origin.to_string();
        if self.name.is_empty() || self.name.contains(['/', '\\']) {
            return Err(err("name", format!("{:?}", self.name), "must be a non-empty name without path separators"));
        }
        let pos = |key: &str, v: f64, unit: &str| -> Result<()> {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(err(key, v.to_string(), &format!("must be positive ({unit})")))
            }
        };
        pos("valve.inertance", self.valve.inertance, "g/cm4")?;
        pos("time.dt", self.time.dt, "s")?;
        pos("time.period", self.time.period, "s")?;
        pos("time.periodic_tolerance_mmHg", self.time.periodic_tolerance_mmhg, "mmHg")?;
        if !(self.valve.resistance.is_finite() && self.valve.resistance >= 0.0) {
            return Err(err("valve.resistance", self.valve.resistance.to_string(), "must be zero or positive (dyn.s/cm5)"));
        }
        let (dt_ns, period_ns) = (s_to_ns(self.time.dt), s_to_ns(self.time.period));
        if dt_ns <= 0 || period_ns % dt_ns != 0 {
            return Err(err(
                "time.dt",
                self.time.dt.to_string(),
                &format!("the period {} s must be a whole number of steps", self.time.period),
            ));
        }
        if self.time.max_beats < 2 || self.time.min_beats > self.time.max_beats {
            return Err(err(
                "time.max_beats",
                self.time.max_beats.to_string(),
                &format!("need max_beats ≥ 2 and ≥ min_beats = {}", self.time.min_beats),
            ));
        }
        if self.output.every == 0 {
            return Err(err("output.every", "0".into(), "must be at least 1 step"));
        }
        crate::coupling::compose::check(&self.circulation, origin)?;
        self.model_path = if self.circulation.model == "default" || self.circulation.model.is_empty() { None } else { Some(base_dir.join(&self.circulation.model)) };
        self.base_dir = base_dir.to_path_buf();
        Ok(self)
    }

    /// Whether the circulation is one lpn model (a .toml file or the built-in default), which
    /// [`Self::circulation`] loads.
    pub fn is_lpn_model(&self) -> bool {
        self.circulation.port.is_empty() && self.circulation.peer.is_none() && self.model_path.as_ref().is_none_or(|p| p.extension().is_some_and(|e| e == "toml"))
    }

    /// Load the circulation the scene names when it is one lpn model ([`Self::is_lpn_model`]);
    /// any other is [`Self::open_circulation`]'s.
    pub fn circulation(&self) -> Result<Model> {
        if !self.is_lpn_model() {
            return Err(Error::Scene { file: self.origin.clone(), message: "the circulation is not one lpn model (its ports have their own models, or it is an svZeroD model or an FMU); open it as any circulation".into() });
        }
        match &self.model_path {
            None => Ok(Model::default_circulation()),
            Some(p) => Ok(Model::from_file(p)?),
        }
    }

    /// Load the circulation the scene names, in any of its forms (`coupling::compose`).
    pub fn open_circulation(&self) -> Result<Box<dyn Circulation>> {
        if self.is_lpn_model() {
            return Ok(Box::new(self.circulation()?));
        }
        crate::coupling::compose::build(&self.circulation, &self.base_dir, &self.origin)
    }
}

/// The 0D valve: state and one explicit-coupling step (module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ZeroDValve {
    pub resistance: f64,
    pub inertance: f64,
    /// Flow, ml/s (≥ 0).
    pub q: f64,
}

impl ZeroDValve {
    pub fn new(resistance: f64, inertance: f64) -> ZeroDValve {
        ZeroDValve { resistance, inertance, q: 0.0 }
    }

    /// Advance over `dt` s with the pressures (dyn/cm²) known at the start of the step.
    pub fn step(&mut self, p_lv: f64, p_ao: f64, dt: f64) -> f64 {
        let l = self.inertance;
        let q = (self.q + dt / l * (p_lv - p_ao)) / (1.0 + dt * self.resistance / l);
        self.q = q.max(0.0);
        self.q
    }
}

/// Numbers of one beat.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct BeatStats {
    pub beat: u32,
    pub systolic_mmhg: f64,
    pub diastolic_mmhg: f64,
    pub mean_mmhg: f64,
    pub p_lv_max_mmhg: f64,
    pub stroke_volume_ml: f64,
    pub cardiac_output_l_min: f64,
    pub peak_flow_ml_s: f64,
}

/// What a 0D run produced.
#[derive(Debug, Clone, Serialize)]
pub struct ZeroDSummary {
    pub scene: String,
    pub model: String,
    pub beats: u32,
    pub periodic: bool,
    /// Largest change of systolic / diastolic / mean pressure between the last two beats, mmHg.
    pub last_change_mmhg: f64,
    pub last_beat: BeatStats,
    pub per_beat: Vec<BeatStats>,
    pub steps: u64,
    pub wall_s: f64,
    pub files: Vec<PathBuf>,
}

impl ZeroDSummary {
    pub fn steps_per_second(&self) -> f64 {
        self.steps as f64 / self.wall_s.max(1e-12)
    }
}

impl fmt::Display for ZeroDSummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let b = &self.last_beat;
        writeln!(
            f,
            "{}: {} after {} beats (last-beat change {:.4} mmHg), circulation `{}`",
            self.scene,
            if self.periodic { "periodic" } else { "NOT periodic" },
            self.beats,
            self.last_change_mmhg,
            self.model
        )?;
        writeln!(
            f,
            "cardiac output {:.2} L/min (stroke volume {:.1} ml, peak flow {:.0} ml/s)",
            b.cardiac_output_l_min, b.stroke_volume_ml, b.peak_flow_ml_s
        )?;
        writeln!(
            f,
            "aortic pressure {:.1}/{:.1} mmHg (systolic/diastolic), mean {:.1} mmHg; design 120/80, mean 96; P_LV max {:.1} mmHg",
            b.systolic_mmhg, b.diastolic_mmhg, b.mean_mmhg, b.p_lv_max_mmhg
        )?;
        write!(f, "{} steps in {:.3} s ({:.0} steps/s)", self.steps, self.wall_s, self.steps_per_second())
    }
}

struct Accum {
    max_ao: f64,
    min_ao: f64,
    sum_ao: f64,
    max_lv: f64,
    volume: f64,
    peak_q: f64,
}

impl Accum {
    fn new() -> Accum {
        Accum { max_ao: f64::MIN, min_ao: f64::MAX, sum_ao: 0.0, max_lv: f64::MIN, volume: 0.0, peak_q: 0.0 }
    }
}

/// Run the scene against any circulation with one inlet and one outlet port, writing outputs
/// into `out_dir` when given (CSV of every `output.every`-th step, `last_beat.png`,
/// `summary.json`).
pub fn run(scene: &ZeroDScene, circ: &mut dyn Circulation, out_dir: Option<&Path>) -> Result<ZeroDSummary> {
    let ports = circ.ports().to_vec();
    let find = |kind: PortKind| -> Result<usize> {
        let idx: Vec<usize> = ports.iter().enumerate().filter(|(_, p)| p.kind == kind).map(|(i, _)| i).collect();
        match idx.as_slice() {
            [i] => Ok(*i),
            _ => Err(Error::Scene {
                file: scene.origin.clone(),
                message: format!(
                    "the 0D scene needs a circulation with exactly one inlet and one outlet port; `{}` has {:?}",
                    circ.name(),
                    ports.iter().map(|p| format!("{} ({:?})", p.name, p.kind)).collect::<Vec<_>>()
                ),
            }),
        }
    };
    let (i_in, i_out) = (find(PortKind::Inlet)?, find(PortKind::Outlet)?);
    let dt_ns = s_to_ns(scene.time.dt);
    let period_ns = s_to_ns(scene.time.period);
    let steps_per_beat = period_ns / dt_ns;
    let dt = dt_ns as f64 * 1e-9;

    let mut csv = match out_dir {
        Some(d) => {
            std::fs::create_dir_all(d).map_err(|e| Error::io(d, e))?;
            // The CSV of a run to max_beats, about 64 bytes a row: refused up front when the disk
            // cannot take it, rather than filling it.
            let rows = steps_per_beat as f64 * scene.time.max_beats as f64 / scene.output.every as f64;
            let bytes = 64.0 * rows;
            if let Some(free) = crate::memory::disk_free(d) {
                if bytes > 0.9 * free as f64 {
                    return Err(Error::Scene {
                        file: scene.origin.clone(),
                        message: format!(
                            "time.dt = {} s over up to time.max_beats = {} beats writes up to {:.3e} rows ({}) every output.every = {} steps, more than the {} free in {}; raise time.dt or output.every, or lower time.max_beats",
                            scene.time.dt,
                            scene.time.max_beats,
                            rows,
                            crate::memory::Bytes(bytes),
                            scene.output.every,
                            crate::memory::Bytes(free as f64),
                            d.display()
                        ),
                    });
                }
            }
            Some(CsvWriter::create(d.join(format!("{}.csv", scene.name)), &["t_s", "P_LV_mmHg", "P_Ao_mmHg", "Q_valve_ml_per_s"])?)
        }
        None => None,
    };
    let mut valve = ZeroDValve::new(scene.valve.resistance, scene.valve.inertance);
    let mut flows = vec![0.0; ports.len()];
    let started = Instant::now();
    let p0 = circ.initialize(0)?;
    let (mut p_lv, mut p_ao) = (p0[i_in], p0[i_out]);
    if let Some(w) = csv.as_mut() {
        w.row(&[0.0, p_lv / MMHG, p_ao / MMHG, 0.0])?;
    }
    let mut per_beat: Vec<BeatStats> = Vec::new();
    let mut last_change = f64::INFINITY;
    let mut periodic = false;
    let mut steps: u64 = 0;
    let plot_stride = (steps_per_beat / 2000).max(1);
    crate::interrupt::install();
    let mut last_note = Instant::now();
    let total_steps = steps_per_beat as f64 * scene.time.max_beats as f64;
    let mut trace: [Vec<f64>; 4] = Default::default();
    for beat in 0..scene.time.max_beats {
        let mut acc = Accum::new();
        trace.iter_mut().for_each(Vec::clear);
        for k in 0..steps_per_beat {
            let t_ns = (beat as i64 * steps_per_beat + k) * dt_ns;
            let q = valve.step(p_lv, p_ao, dt);
            flows[i_in] = q;
            flows[i_out] = q;
            let p = circ.advance(t_ns, dt_ns, &flows)?;
            (p_lv, p_ao) = (p[i_in], p[i_out]);
            if !(p_lv.is_finite() && p_ao.is_finite() && q.is_finite()) {
                return Err(Error::Scene {
                    file: scene.origin.clone(),
                    message: format!("non-finite state at t = {} s: P_LV {p_lv}, P_Ao {p_ao}, Q {q}", (t_ns + dt_ns) as f64 * 1e-9),
                });
            }
            steps += 1;
            let t1 = (t_ns + dt_ns) as f64 * 1e-9;
            if steps % 65536 == 0 {
                if crate::interrupt::requested() {
                    if let Some(w) = csv.as_mut() {
                        w.flush()?;
                    }
                    return Err(Error::Interrupted(format!(
                        "{}: stopped at t = {t1} s (beat {}, step {steps}); {}",
                        scene.name,
                        beat + 1,
                        out_dir.map_or("nothing was written".to_string(), |d| format!("{} holds the rows up to there", d.join(format!("{}.csv", scene.name)).display()))
                    )));
                }
                if last_note.elapsed().as_secs_f64() >= 2.0 {
                    last_note = Instant::now();
                    let rate = steps as f64 / started.elapsed().as_secs_f64();
                    eprintln!("  beat {} of at most {}, t = {t1:.4} s, {rate:.0} steps/s, at most {:.0} s to go", beat + 1, scene.time.max_beats, (total_steps - steps as f64) / rate);
                }
            }
            let (lv, ao) = (p_lv / MMHG, p_ao / MMHG);
            acc.max_ao = acc.max_ao.max(ao);
            acc.min_ao = acc.min_ao.min(ao);
            acc.sum_ao += ao * dt;
            acc.max_lv = acc.max_lv.max(lv);
            acc.volume += q * dt;
            acc.peak_q = acc.peak_q.max(q);
            if let Some(w) = csv.as_mut() {
                if steps % scene.output.every as u64 == 0 {
                    w.row(&[t1, lv, ao, q])?;
                }
            }
            if k % plot_stride == 0 || k + 1 == steps_per_beat {
                trace[0].push(t1);
                trace[1].push(lv);
                trace[2].push(ao);
                trace[3].push(q);
            }
        }
        let period = scene.time.period;
        let stats = BeatStats {
            beat: beat + 1,
            systolic_mmhg: acc.max_ao,
            diastolic_mmhg: acc.min_ao,
            mean_mmhg: acc.sum_ao / period,
            p_lv_max_mmhg: acc.max_lv,
            stroke_volume_ml: acc.volume,
            cardiac_output_l_min: acc.volume * 60.0 / period / 1000.0,
            peak_flow_ml_s: acc.peak_q,
        };
        if let Some(prev) = per_beat.last() {
            last_change = (stats.systolic_mmhg - prev.systolic_mmhg)
                .abs()
                .max((stats.diastolic_mmhg - prev.diastolic_mmhg).abs())
                .max((stats.mean_mmhg - prev.mean_mmhg).abs());
        }
        per_beat.push(stats);
        if beat + 1 >= scene.time.min_beats && last_change < scene.time.periodic_tolerance_mmhg {
            periodic = true;
            break;
        }
    }
    let wall_s = started.elapsed().as_secs_f64();
    let mut files = Vec::new();
    if let (Some(d), Some(mut w)) = (out_dir, csv) {
        w.flush()?;
        files.push(w.path().to_path_buf());
        let png = d.join("last_beat.png");
        let [t, lv, ao, q] = trace;
        let pressures = Chart {
            title: format!("{}: pressures over the last beat", scene.name),
            x_label: "t (s)".into(),
            y_label: "pressure (mmHg)".into(),
            series: vec![Series::new("P_LV", t.clone(), lv), Series::new("P_Ao", t.clone(), ao)],
        };
        let flow = Chart {
            title: "valve flow over the last beat".into(),
            x_label: "t (s)".into(),
            y_label: "Q (ml/s)".into(),
            series: vec![Series::new("Q_valve", t, q)],
        };
        chart_grid(&png, &[pressures, flow], 1)?;
        files.push(png);
    }
    let last_beat = *per_beat.last().ok_or_else(|| Error::Scene { file: scene.origin.clone(), message: "no beat was run".into() })?;
    let summary = ZeroDSummary {
        scene: scene.name.clone(),
        model: circ.name().to_string(),
        beats: per_beat.len() as u32,
        periodic,
        last_change_mmhg: last_change,
        last_beat,
        per_beat,
        steps,
        wall_s,
        files,
    };
    if let Some(d) = out_dir {
        let path = d.join("summary.json");
        let mut s = summary.clone();
        s.files.push(path.clone());
        let text = serde_json::to_string_pretty(&s).map_err(|e| Error::Output(format!("summary.json: {e}")))?;
        std::fs::write(&path, text).map_err(|e| Error::io(&path, e))?;
        return Ok(s);
    }
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    // The valve's step is exact for its linear ODE's backward-Euler form: with constant driving
    // ΔP it converges to Q = ΔP/R, and it never returns a negative flow.
    #[test]
    fn valve_reaches_poiseuille_limit_and_stays_closed_backwards() {
        let mut v = ZeroDValve::new(10.0, 0.4);
        for _ in 0..20000 {
            v.step(1000.0, 0.0, 1e-4);
        }
        assert!((v.q - 100.0).abs() < 1e-9, "{}", v.q);
        // Reversed ΔP: L dQ/dt = ΔP − RQ from Q = 100 gives Q(t) = −100 + 200·e^{−tR/L}, zero at
        // t = (L/R)·ln 2 = 277.3 steps of 1e-4 s. The backward-Euler flow must fall monotonically,
        // stop exactly at 0 within ±2 steps of that (first-order time error), and stay closed.
        let mut prev = v.q;
        let mut closed_at = None;
        for n in 0..1000 {
            let q = v.step(0.0, 1000.0, 1e-4);
            assert!(q >= 0.0 && q <= prev, "step {n}: {q} after {prev}");
            if q == 0.0 && closed_at.is_none() {
                closed_at = Some(n);
            }
            prev = q;
        }
        let n = closed_at.expect("the valve never closed under a reversed gradient");
        let expected = 0.4 / 10.0 * std::f64::consts::LN_2 / 1e-4;
        assert!((n as f64 - expected).abs() <= 2.0, "closed after {n} steps, expected ≈ {expected:.1}");
        assert_eq!(v.q, 0.0);
    }
}
