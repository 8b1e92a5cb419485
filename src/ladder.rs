//! # The speed–accuracy ladder (`cusp bench ladder SCENE`)
//!
//! One scene, run several times, each run differing from a baseline in one thing; every run is
//! a child process (`cusp run SCENE --quiet --set … -o DIR/<variant>`), so its peak resident
//! memory (`ru_maxrss` from `wait4`) and its wall time are its own. The variants:
//!
//! - a baseline at each listed rung; the finest listed is the *reference*;
//! - at the coarsest listed rung, one variant per knob: `wall` (the mask-only penalised wall),
//!   `layers` (one leaflet layer), `dt` (half the time step: `time.dt_safety`, or `time.dt` when
//!   fixed; two variants, η held and the paper's η), `wall_stiffness` (wall target stiffness
//!   × 10), `wall_spacing` (wall points ½ Δx apart where the scene has 1, else 1 Δx; synthetic aorta), `transport` (in process
//!   instead of over Zenoh, or the reverse), `precision` (grid fields in f32 instead of f64, or
//!   the reverse), `coupling` (implicit 3D–0D coupling, or the reverse), `penalty` (feedback
//!   penalties × 2), `pressure_rtol` (the pressure solve stopped at 100× the scene's relative
//!   residual, 10⁻⁵ for the default 10⁻⁷).
//! - The paper's penalties scale with the step (η = ρ/(4Δt)), and a structure knob can move the
//!   IB's stable Δt. So, when the scene uses the paper's rule, the structure knobs (`wall`,
//!   `layers`, `wall_stiffness`, `wall_spacing`) hold η at the coarsest baseline's, and
//!   `layers` and `wall_stiffness`, which do change Δt, also run a `-paper-penalty` twin with
//!   the paper's η at their own Δt (as `dt` does).
//!
//! ## Errors against the reference
//!
//! All comparisons use the *common window* [max(t₀, t₀ʳ), min(t₁, t₁ʳ)] of the two series (the
//! CSV rows begin after the first `output.every` steps, whose time depends on Δt).
//!
//! - Cumulative inlet flow V = ∫ q_lv dt by the trapezoid rule over the samples inside the
//!   window, with the series linearly interpolated at the window's ends (exact for a q linear
//!   in t). Error: 100 (V − Vʳ)/|Vʳ| %.
//! - Peak transvalvular gradient (from `summary.json`): the difference in mmHg.
//! - I1, I2, IR per slice: the relative L2 error
//!
//!   e = ‖x̃ − xʳ‖₂ / ‖xʳ‖₂ = √(Σᵢ (x̃(tᵢ) − xʳᵢ)²) / √(Σᵢ (xʳᵢ)²),
//!
//!   over the reference's sample times tᵢ inside the common window, x̃ the variant's series
//!   linearly interpolated there; the maximum over the slices both runs have. NaN (shown
//!   "n/a") when a series is missing, the window holds no reference sample, or ‖xʳ‖₂ = 0.
//!
//! Reference for the quadrature: the composite trapezoid rule, exact for piecewise-linear
//! integrands (Süli & Mayers, *An Introduction to Numerical Analysis*, 2003, §7.1).

use crate::error::{Error, Result};
use crate::output::{chart_grid, Chart, Series};
use crate::scene::fsi::{self, DtSpec, TimeSpec, Transport};
use crate::scene::Scene;
use crate::vessel::WallModel;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// One way a variant differs from the baseline at the coarsest rung.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Knob {
    Wall,
    Layers,
    Dt,
    WallStiffness,
    WallSpacing,
    Transport,
    Precision,
    Coupling,
    Penalty,
    PressureRtol,
}

impl Knob {
    pub const ALL: [Knob; 10] = [Knob::Wall, Knob::Layers, Knob::Dt, Knob::WallStiffness, Knob::WallSpacing, Knob::Transport, Knob::Precision, Knob::Coupling, Knob::Penalty, Knob::PressureRtol];

    pub fn name(self) -> &'static str {
        match self {
            Knob::Wall => "wall",
            Knob::Layers => "layers",
            Knob::Dt => "dt",
            Knob::WallStiffness => "wall_stiffness",
            Knob::WallSpacing => "wall_spacing",
            Knob::Transport => "transport",
            Knob::Precision => "precision",
            Knob::Coupling => "coupling",
            Knob::Penalty => "penalty",
            Knob::PressureRtol => "pressure_rtol",
        }
    }

    fn valid() -> String {
        Knob::ALL.iter().map(|k| k.name()).collect::<Vec<_>>().join(", ")
    }
}

/// `--knobs wall,layers,…` (order kept, repeats dropped; `all`: every knob in [`Knob::ALL`]
/// order, where it stands in the list; `none` or empty: no knob variants).
pub fn parse_knobs(list: &str) -> Result<Vec<Knob>> {
    let mut out = Vec::new();
    let list = list.trim();
    if list.is_empty() || list == "none" {
        return Ok(out);
    }
    for part in list.split(',').map(str::trim) {
        let picked: Vec<Knob> = if part == "all" {
            Knob::ALL.to_vec()
        } else {
            let k = Knob::ALL
                .iter()
                .copied()
                .find(|k| k.name() == part)
                .ok_or_else(|| Error::Usage(format!("--knobs: `{part}` is not a knob; valid knobs: {} (or all, or none)", Knob::valid())))?;
            vec![k]
        };
        for k in picked {
            if !out.contains(&k) {
                out.push(k);
            }
        }
    }
    Ok(out)
}

/// `--rungs coarsest,coarse` → (name, Δx) sorted coarsest first, repeats dropped. A rung may be
/// given by name or by Δx (see [`fsi::rung_dx`]).
pub fn parse_rungs(list: &str) -> Result<Vec<(String, f64)>> {
    let mut out: Vec<(String, f64)> = Vec::new();
    for part in list.split(',').map(str::trim) {
        let dx = fsi::rung_dx(part).map_err(|m| Error::Usage(format!("--rungs: {m}")))?;
        let name = fsi::RUNGS.iter().find(|(_, d)| *d == dx).map(|(n, _)| n.to_string()).unwrap_or_else(|| part.to_string());
        if !out.iter().any(|(_, d)| *d == dx) {
            out.push((name, dx));
        }
    }
    if out.is_empty() {
        return Err(Error::Usage("--rungs: give at least one rung".into()));
    }
    out.sort_by(|a, b| b.1.total_cmp(&a.1));
    Ok(out)
}

/// One run of the ladder.
#[derive(Debug, Clone, PartialEq)]
pub struct Variant {
    /// Also its output sub-directory.
    pub name: String,
    /// What differs from the baseline, in words.
    pub what: String,
    pub rung: String,
    pub dx: f64,
    /// `--set` overrides: the common ones, then the variant's own.
    pub sets: Vec<String>,
    pub in_process: bool,
    pub is_reference: bool,
    /// Hold the feedback penalties at this multiple of the coarsest baseline's η = ρ/(4Δt)
    /// (`fluid.penalty_rate`, set when the baseline has run: its Δt is known only then).
    pub penalty_from_baseline: Option<f64>,
}

impl Variant {
    /// Whether this is a rung's baseline (named `baseline-<rung>` by [`plan`]) rather than a
    /// knob variant.
    pub fn is_baseline(&self) -> bool {
        self.name.starts_with("baseline-")
    }

    /// The variant with its baseline-dependent override resolved from the coarsest baseline's
    /// Δt (`None`: that baseline has no Δt, e.g. it failed).
    pub fn resolved(&self, baseline_dt: Option<f64>) -> std::result::Result<Variant, String> {
        let Some(m) = self.penalty_from_baseline else { return Ok(self.clone()) };
        match baseline_dt {
            Some(dt) if dt.is_finite() && dt > 0.0 => {
                let mut v = self.clone();
                v.sets.push(format!("fluid.penalty_rate={:?}", m * crate::fluid::Penalties::paper().eta_factor / dt));
                v.penalty_from_baseline = None;
                Ok(v)
            }
            _ => Err("not run: it needs the coarsest baseline's Δt, and that baseline has none".into()),
        }
    }
}

/// The variants to run and the knobs skipped (with why).
#[derive(Debug, Clone)]
pub struct Plan {
    pub variants: Vec<Variant>,
    pub notes: Vec<String>,
}

/// A scene's vessel wall, as the knobs see it.
#[derive(Clone, Copy)]
struct WallFacts {
    /// The key table that holds the wall's settings (`aorta`, `mesh.import` or `tube`).
    table: &'static str,
    model: WallModel,
    target_stiffness: f64,
    /// The wall-point spacing (Δx) where the table has `wall_spacing` (only the synthetic aorta
    /// samples its own wall).
    spacing: Option<f64>,
}

/// What the knobs need to know about a 3D scene.
struct SceneFacts {
    wall: Option<WallFacts>,
    layers: Option<usize>,
    time: TimeSpec,
    transport: Transport,
    precision: fsi::Precision,
    coupling: fsi::Coupling,
    penalty_rate: Option<f64>,
    /// The pressure solve's relative residual the scene asks for (unset: the solver's default).
    pressure_rtol: Option<f64>,
}

fn facts(scene: &Scene) -> Result<SceneFacts> {
    match scene {
        Scene::ZeroD(s) => Err(Error::Usage(format!("scene `{}` is a 0D scene; the ladder needs a 3D scene (kind aorta or tube)", s.name))),
        Scene::Aorta(s) => {
            let wall = match &s.mesh {
                Some(m) => WallFacts { table: "mesh.import", model: m.import.wall, target_stiffness: m.import.wall_target_stiffness, spacing: None },
                None => WallFacts { table: "aorta", model: s.aorta.wall, target_stiffness: s.aorta.wall_target_stiffness, spacing: Some(s.aorta.wall_spacing) },
            };
            Ok(SceneFacts { wall: Some(wall), layers: s.valve.layers, time: s.time.clone(), transport: s.circulation.transport, precision: s.fluid.precision, coupling: s.circulation.coupling, penalty_rate: s.fluid.penalty_rate, pressure_rtol: s.fluid.pressure_rtol })
        }
        Scene::Tube(s) => Ok(SceneFacts {
            wall: Some(WallFacts { table: "tube", model: s.tube.wall, target_stiffness: s.tube.wall_target_stiffness, spacing: None }),
            layers: s.valve.layers,
            time: s.time.clone(),
            transport: s.circulation.transport,
            precision: s.fluid.precision,
            coupling: s.circulation.coupling,
            penalty_rate: s.fluid.penalty_rate,
            pressure_rtol: s.fluid.pressure_rtol,
        }),
    }
}

/// The ladder for `scene` (parsed with the `common` overrides applied): a baseline per rung,
/// then one variant per knob at the coarsest rung.
pub fn plan(scene: &Scene, rungs: &[(String, f64)], knobs: &[Knob], common: &[String]) -> Result<Plan> {
    let f = facts(scene)?;
    let Some((coarse_name, coarse_dx)) = rungs.first().cloned() else {
        return Err(Error::Usage("--rungs: give at least one rung".into()));
    };
    let finest = rungs.len() - 1;
    let mut variants: Vec<Variant> = rungs
        .iter()
        .enumerate()
        .map(|(i, (n, dx))| Variant {
            name: format!("baseline-{n}"),
            what: if i == finest { "baseline (reference)".into() } else { "baseline".into() },
            rung: n.clone(),
            dx: *dx,
            sets: common.to_vec(),
            in_process: false,
            is_reference: i == finest,
            penalty_from_baseline: None,
        })
        .collect();
    let mut notes = Vec::new();
    let knob_variant = |name: String, what: String, set: Option<String>, in_process: bool| Variant {
        name,
        what,
        rung: coarse_name.clone(),
        dx: coarse_dx,
        sets: common.iter().cloned().chain(set).collect(),
        in_process,
        is_reference: false,
        penalty_from_baseline: None,
    };
    // A structure knob can move the IB's stable Δt, and the paper's penalties follow it
    // (η = ρ/(4Δt)). With the scene on the paper's rule, such a variant holds η at the
    // baseline's, so that it differs from the baseline in its structure alone; the knobs
    // known to change Δt (layers, wall stiffness) also get a `-paper-penalty` twin.
    let eta_held = |mut v: Variant| {
        if f.penalty_rate.is_none() {
            v.penalty_from_baseline = Some(1.0);
            v.what.push_str(", η held at the baseline's ρ/(4Δt)");
        }
        v
    };
    let paper_twin = |name: &str, what: &str, set: String| {
        f.penalty_rate.is_none().then(|| knob_variant(format!("{name}-paper-penalty"), format!("{what} with the paper's η = ρ/(4Δt) at its own Δt"), Some(set), false))
    };
    for &k in knobs {
        match k {
            Knob::Wall => match f.wall {
                None => notes.push("knob wall skipped: this scene kind has no vessel wall".into()),
                Some(WallFacts { model: WallModel::Penalty, .. }) => notes.push("knob wall skipped: the scene's wall is already `penalty`".into()),
                Some(WallFacts { table, model: WallModel::Targets, .. }) => {
                    variants.push(eta_held(knob_variant("wall-penalty".into(), "mask-only penalised wall".into(), Some(format!("{table}.wall=penalty")), false)))
                }
            },
            Knob::Layers => {
                if f.layers == Some(1) {
                    notes.push("knob layers skipped: the scene's valve already has 1 layer".into());
                } else {
                    let set = "valve.layers=1".to_string();
                    variants.push(eta_held(knob_variant("layers-1".into(), "one leaflet layer".into(), Some(set.clone()), false)));
                    variants.extend(paper_twin("layers-1", "one leaflet layer", set));
                }
            }
            Knob::Dt => {
                let set = match f.time.dt {
                    DtSpec::Seconds(d) => format!("time.dt={:?}", 0.5 * d),
                    DtSpec::Word(_) => format!("time.dt_safety={:?}", 0.5 * f.time.dt_safety),
                };
                // The paper's penalties scale as 1/Δt, so halving Δt also doubles them: the
                // time-step error proper is measured with η held at the baseline's.
                match f.penalty_rate {
                    Some(_) => variants.push(knob_variant("dt-half".into(), format!("half the time step ({set}); η fixed by the scene"), Some(set), false)),
                    None => {
                        let mut v = knob_variant("dt-half".into(), format!("half the time step ({set}), η held at the baseline's ρ/(4Δt)"), Some(set.clone()), false);
                        v.penalty_from_baseline = Some(1.0);
                        variants.push(v);
                        variants.push(knob_variant("dt-half-paper-penalty".into(), format!("half the time step ({set}) with the paper's η = ρ/(4Δt), i.e. twice the penalty"), Some(set), false));
                    }
                }
            }
            Knob::Penalty => match f.penalty_rate {
                Some(r) => {
                    let set = format!("fluid.penalty_rate={:?}", 2.0 * r);
                    variants.push(knob_variant("penalty-x2".into(), format!("feedback penalties × 2 ({set})"), Some(set), false));
                }
                None => {
                    let mut v = knob_variant("penalty-x2".into(), "feedback penalties × 2 (η = ρ/(2Δt) at the baseline's Δt)".into(), None, false);
                    v.penalty_from_baseline = Some(2.0);
                    variants.push(v);
                }
            },
            Knob::WallStiffness => match f.wall {
                None => notes.push("knob wall_stiffness skipped: this scene kind has no vessel wall".into()),
                Some(WallFacts { model: WallModel::Penalty, .. }) => notes.push("knob wall_stiffness skipped: the scene's wall is `penalty` (no target points)".into()),
                Some(WallFacts { table, model: WallModel::Targets, target_stiffness, .. }) => {
                    let set = format!("{table}.wall_target_stiffness={:?}", 10.0 * target_stiffness);
                    let what = format!("wall target stiffness × 10 ({set})");
                    variants.push(eta_held(knob_variant("wall-stiffness-10".into(), what.clone(), Some(set.clone()), false)));
                    variants.extend(paper_twin("wall-stiffness-10", &what, set));
                }
            },
            Knob::WallSpacing => match f.wall {
                // The other side of the baseline: a wall at 1 Δx is compared with the IB rule's
                // ½ Δx, any finer wall with 1 Δx.
                Some(WallFacts { table, model: WallModel::Targets, spacing: Some(w), .. }) if w >= 1.0 => variants.push(eta_held(knob_variant(
                    "wall-spacing-0.5".into(),
                    format!("wall points ½ Δx apart instead of {w} ({table}.wall_spacing=0.5, the IB rule; stiffness per area kept)"),
                    Some(format!("{table}.wall_spacing=0.5")),
                    false,
                ))),
                Some(WallFacts { table, model: WallModel::Targets, spacing: Some(w), .. }) => variants.push(eta_held(knob_variant(
                    "wall-spacing-1".into(),
                    format!("wall points 1 Δx apart instead of {w} ({table}.wall_spacing=1.0; stiffness per area kept)"),
                    Some(format!("{table}.wall_spacing=1.0")),
                    false,
                ))),
                Some(WallFacts { model: WallModel::Penalty, spacing: Some(_), .. }) => notes.push("knob wall_spacing skipped: the scene's wall is `penalty` (no target points)".into()),
                _ => notes.push("knob wall_spacing skipped: only the synthetic aorta's wall has `wall_spacing`".into()),
            },
            Knob::Transport => match f.transport {
                Transport::Zenoh => variants.push(knob_variant("transport-in-process".into(), "circulation in process (scene: zenoh)".into(), None, true)),
                Transport::InProcess => variants.push(knob_variant(
                    "transport-zenoh".into(),
                    "circulation over zenoh (scene: in process)".into(),
                    Some("circulation.transport=zenoh".into()),
                    false,
                )),
            },
            Knob::Precision => {
                let (name, to) = match f.precision {
                    fsi::Precision::F64 => ("precision-f32", "f32"),
                    fsi::Precision::F32 => ("precision-f64", "f64"),
                };
                let set = format!("fluid.precision={to}");
                variants.push(knob_variant(name.into(), format!("grid fields in {to} ({set})"), Some(set), false));
            }
            Knob::Coupling => {
                let (name, to) = match f.coupling {
                    fsi::Coupling::Explicit => ("coupling-implicit", "implicit"),
                    fsi::Coupling::Implicit => ("coupling-explicit", "explicit"),
                };
                let set = format!("circulation.coupling={to}");
                variants.push(knob_variant(name.into(), format!("{to} 3D–0D coupling ({set})"), Some(set), false));
            }
            Knob::PressureRtol => {
                let now = f.pressure_rtol.unwrap_or(crate::fluid::FluidParams::default().poisson_rtol);
                let loose = 100.0 * now;
                if loose > fsi::PRESSURE_RTOL_RANGE.1 {
                    notes.push(format!("knob pressure_rtol skipped: 100 × the scene's {now:e} is above the largest valid {:e}", fsi::PRESSURE_RTOL_RANGE.1));
                } else {
                    // One significant digit: 100 × 1e-7 is 9.999999999999999e-6 in binary.
                    let loose = format!("{loose:.0e}");
                    let set = format!("fluid.pressure_rtol={loose}");
                    variants.push(knob_variant(format!("pressure-rtol-{loose}"), format!("pressure solve stopped at ≈ 100× the relative residual ({set})"), Some(set), false));
                }
            }
        }
    }
    Ok(Plan { variants, notes })
}

/// `--only a,b`: the plan with its baselines and the named knob variants only (in the plan's
/// order). A name not in the plan is an error that lists the knob variants there are.
pub fn select(mut plan: Plan, only: &str) -> Result<Plan> {
    let names: Vec<&str> = only.split(',').map(str::trim).filter(|n| !n.is_empty()).collect();
    let is_base = |v: &Variant| v.name.starts_with("baseline-");
    let valid: Vec<&str> = plan.variants.iter().filter(|v| !is_base(v)).map(|v| v.name.as_str()).collect();
    if names.is_empty() {
        return Err(Error::Usage(format!("--only: give at least one variant name; this plan has: {}", valid.join(", "))));
    }
    if let Some(bad) = names.iter().find(|n| !valid.contains(n)) {
        return Err(Error::Usage(format!("--only: `{bad}` is not a variant of this ladder (its --knobs); valid: {}", valid.join(", "))));
    }
    plan.variants.retain(|v| is_base(v) || names.contains(&v.name.as_str()));
    Ok(plan)
}

/// The arguments after the executable for one variant's `cusp run`.
pub fn run_args(scene: &Path, v: &Variant, beats: Option<f64>, out: &Path) -> Vec<String> {
    let mut a = vec!["run".to_string(), scene.display().to_string(), "--quiet".into(), "--rung".into(), v.rung.clone()];
    if let Some(b) = beats {
        a.push("--beats".into());
        a.push(format!("{b:?}"));
    }
    if v.in_process {
        a.push("--in-process".into());
    }
    for s in &v.sets {
        a.push("--set".into());
        a.push(s.clone());
    }
    a.push("-o".into());
    a.push(out.display().to_string());
    a
}

/// A shell-readable command line.
pub fn shell_line(exe: &str, args: &[String]) -> String {
    let q = |s: &str| {
        if !s.is_empty() && s.chars().all(|c| c.is_ascii_alphanumeric() || "-_./=,:+".contains(c)) {
            s.to_string()
        } else {
            format!("'{}'", s.replace('\'', "'\\''"))
        }
    };
    std::iter::once(exe).chain(args.iter().map(String::as_str)).map(q).collect::<Vec<_>>().join(" ")
}

// ---------------------------------------------------------------------------------------------
// Error maths.

/// Linear interpolation of the samples (t, x) (t strictly increasing) at `at`; NaN outside
/// [t₀, t_last] or for no samples.
pub fn interp(t: &[f64], x: &[f64], at: f64) -> f64 {
    let n = t.len().min(x.len());
    if n == 0 || !(at >= t[0] && at <= t[n - 1]) {
        return f64::NAN;
    }
    // First index with t[j] ≥ at.
    let j = t[..n].partition_point(|&s| s < at);
    if t[j] == at {
        return x[j];
    }
    let (t0, t1, x0, x1) = (t[j - 1], t[j], x[j - 1], x[j]);
    x0 + (x1 - x0) * (at - t0) / (t1 - t0)
}

/// [max of the starts, min of the ends] of two sample-time lists, or None if they do not overlap.
pub fn common_window(a: &[f64], b: &[f64]) -> Option<(f64, f64)> {
    let (a0, a1, b0, b1) = (a.first()?, a.last()?, b.first()?, b.last()?);
    let (lo, hi) = (a0.max(*b0), a1.min(*b1));
    (lo <= hi).then_some((lo, hi))
}

/// ∫_lo^hi x dt by the trapezoid rule on the samples inside [lo, hi] and the interpolated ends;
/// NaN if [lo, hi] is not inside the samples' range.
pub fn integral(t: &[f64], x: &[f64], lo: f64, hi: f64) -> f64 {
    let (xl, xh) = (interp(t, x, lo), interp(t, x, hi));
    if !(xl.is_finite() && xh.is_finite()) || hi < lo {
        return f64::NAN;
    }
    let mut pts = vec![(lo, xl)];
    pts.extend(t.iter().zip(x).filter(|(s, _)| **s > lo && **s < hi).map(|(s, v)| (*s, *v)));
    pts.push((hi, xh));
    pts.windows(2).map(|w| 0.5 * (w[1].0 - w[0].0) * (w[0].1 + w[1].1)).sum()
}

/// Relative L2 error of the series (t, x) against (t_ref, x_ref) over the reference's sample
/// times in the common window (module doc); NaN when undefined.
pub fn rel_l2(t: &[f64], x: &[f64], t_ref: &[f64], x_ref: &[f64]) -> f64 {
    let Some((lo, hi)) = common_window(t, t_ref) else {
        return f64::NAN;
    };
    let (mut num, mut den, mut n) = (0.0, 0.0, 0usize);
    for (&s, &r) in t_ref.iter().zip(x_ref) {
        if s < lo || s > hi {
            continue;
        }
        let v = interp(t, x, s);
        num += (v - r) * (v - r);
        den += r * r;
        n += 1;
    }
    if n == 0 || den == 0.0 || !num.is_finite() {
        return f64::NAN;
    }
    (num / den).sqrt()
}

/// Relative error of the cumulative flow of (t, q) against (t_ref, q_ref), in %.
pub fn cumulative_flow_error_pct(t: &[f64], q: &[f64], t_ref: &[f64], q_ref: &[f64]) -> f64 {
    let Some((lo, hi)) = common_window(t, t_ref) else {
        return f64::NAN;
    };
    let (v, r) = (integral(t, q, lo, hi), integral(t_ref, q_ref, lo, hi));
    if r == 0.0 {
        return f64::NAN;
    }
    100.0 * (v - r) / r.abs()
}

// ---------------------------------------------------------------------------------------------
// Reading a run's outputs.

/// A CSV table of numbers: header and columns.
#[derive(Debug, Clone)]
pub struct Table {
    pub header: Vec<String>,
    pub columns: Vec<Vec<f64>>,
}

impl Table {
    pub fn read(path: &Path) -> Result<Table> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        Table::parse(&text).map_err(|m| Error::Output(format!("{}: {m}", path.display())))
    }

    pub fn parse(text: &str) -> std::result::Result<Table, String> {
        let mut lines = text.lines().filter(|l| !l.trim().is_empty());
        let header: Vec<String> = lines.next().ok_or("empty file")?.split(',').map(|s| s.trim().to_string()).collect();
        let mut columns = vec![Vec::new(); header.len()];
        for (i, line) in lines.enumerate() {
            let vals: Vec<&str> = line.split(',').collect();
            if vals.len() != header.len() {
                return Err(format!("row {} has {} values, the header {}", i + 1, vals.len(), header.len()));
            }
            for (c, v) in columns.iter_mut().zip(vals) {
                c.push(v.trim().parse::<f64>().map_err(|_| format!("row {}: `{v}` is not a number", i + 1))?);
            }
        }
        Ok(Table { header, columns })
    }

    pub fn column(&self, name: &str) -> Option<&[f64]> {
        self.header.iter().position(|h| h == name).map(|i| self.columns[i].as_slice())
    }
}

/// What one variant's run left behind, as the ladder needs it.
#[derive(Debug, Clone, Default)]
pub struct RunData {
    pub steps: f64,
    pub dt: f64,
    pub simulated: f64,
    pub run_wall_seconds: f64,
    pub cells: f64,
    pub markers: f64,
    pub peak_gradient_mmhg: f64,
    /// The run's command line and peak memory, from its summary (empty / NaN for runs of
    /// builds before they were recorded).
    pub command: Vec<String>,
    pub peak_mib: f64,
    /// (t, q) of the inlet port.
    pub inlet: (Vec<f64>, Vec<f64>),
    /// Per slice index: (t, I1, I2, IR).
    pub slices: Vec<(usize, Vec<f64>, [Vec<f64>; 3])>,
}

impl RunData {
    /// Read `summary.json`, `pressures_flows.csv` and (if present) `slice_metrics.csv` in `dir`.
    pub fn read(dir: &Path) -> Result<RunData> {
        let sp = dir.join("summary.json");
        let text = std::fs::read_to_string(&sp).map_err(|e| Error::io(&sp, e))?;
        let j: serde_json::Value = serde_json::from_str(&text).map_err(|e| Error::Output(format!("{}: {e}", sp.display())))?;
        let num = |k: &str| j.get(k).and_then(serde_json::Value::as_f64).unwrap_or(f64::NAN);
        let pf = Table::read(&dir.join("pressures_flows.csv"))?;
        let t = pf.column("t_s").ok_or_else(|| Error::Output(format!("{}: no column t_s", dir.join("pressures_flows.csv").display())))?;
        let qname = if pf.column("q_lv_ml_s").is_some() {
            Some("q_lv_ml_s".to_string())
        } else {
            pf.header.iter().find(|h| h.starts_with("q_") && h.ends_with("_ml_s") && *h != "q_valve_ring_ml_s").cloned()
        };
        let q = qname.as_deref().and_then(|n| pf.column(n)).ok_or_else(|| Error::Output(format!("{}: no inlet flow column q_lv_ml_s; columns: {}", dir.join("pressures_flows.csv").display(), pf.header.join(", "))))?;
        let mut slices = Vec::new();
        let mp = dir.join("slice_metrics.csv");
        if mp.exists() {
            let m = Table::read(&mp)?;
            let col = |n: &str| m.column(n).ok_or_else(|| Error::Output(format!("{}: no column {n}", mp.display())));
            let (k, tt, i1, i2, ir) = (col("slice")?, col("t_s")?, col("I1")?, col("I2")?, col("IR")?);
            let mut ids: Vec<usize> = k.iter().map(|v| *v as usize).collect();
            ids.sort_unstable();
            ids.dedup();
            for id in ids {
                let pick = |c: &[f64]| k.iter().zip(c).filter(|(s, _)| **s as usize == id).map(|(_, v)| *v).collect::<Vec<f64>>();
                slices.push((id, pick(tt), [pick(i1), pick(i2), pick(ir)]));
            }
        }
        Ok(RunData {
            steps: num("steps"),
            dt: num("dt"),
            simulated: num("simulated"),
            run_wall_seconds: num("wall_seconds"),
            cells: num("cells"),
            markers: num("markers"),
            peak_gradient_mmhg: num("peak_gradient_mmhg"),
            command: j.get("command").and_then(serde_json::Value::as_array).map(|a| a.iter().filter_map(|v| v.as_str().map(String::from)).collect()).unwrap_or_default(),
            peak_mib: num("peak_mib"),
            inlet: (t.to_vec(), q.to_vec()),
            slices,
        })
    }
}

/// Max over the slices both runs have of the relative L2 error of metric `m` (0 = I1, 1 = I2,
/// 2 = IR); NaN if no slice pair gives a defined error.
pub fn slice_error(run: &RunData, reference: &RunData, m: usize) -> f64 {
    let mut worst = f64::NAN;
    for (id, t, x) in &run.slices {
        if let Some((_, tr, xr)) = reference.slices.iter().find(|(i, _, _)| i == id) {
            let e = rel_l2(t, &x[m], tr, &xr[m]);
            if e.is_finite() && !(worst >= e) {
                worst = e;
            }
        }
    }
    worst
}

// ---------------------------------------------------------------------------------------------
// Running a variant.

/// `cusp bench ladder --reuse`: a finished run in `dir` that is the same run as `args`
/// (everything after the executable), with its own wall time and peak memory as the outcome.
/// None when there is none, or it was run differently. See [`same_run`].
pub fn reused(dir: &Path, args: &[String]) -> Option<(Outcome, RunData)> {
    let d = RunData::read(dir).ok()?;
    if !same_run(d.command.get(1..)?, args) {
        return None;
    }
    Some((Outcome { wall_seconds: d.run_wall_seconds, peak_mib: d.peak_mib, result: Ok(()) }, d))
}

/// Whether two `cusp run` argument lists make the same run: the same scene file, rung (by name
/// or Δx), `--beats`, transport and `--set` list in order. What does not change the numbers is
/// ignored: the argument order, the output directory (a run moved or copied into a ladder's
/// directory is reused there), `--quiet`, `--resume` (a run continued from its checkpoint) and
/// `--checkpoint-every`. Anything that does not parse as `cusp run` is not the same run.
pub fn same_run(a: &[String], b: &[String]) -> bool {
    #[derive(clap::Parser)]
    struct Run {
        #[command(flatten)]
        args: crate::scene::request::RunArgs,
    }
    use clap::Parser as _;
    let key = |v: &[String]| {
        let (first, rest) = v.split_first()?;
        if first != "run" {
            return None;
        }
        let r = Run::try_parse_from(std::iter::once("run").chain(rest.iter().map(String::as_str))).ok()?.args;
        let scene = std::fs::canonicalize(&r.scene).unwrap_or(r.scene);
        let rung = r.rung.map(|g| crate::scene::fsi::rung_dx(&g).map(|dx| format!("{dx:e}")).unwrap_or(g));
        Some((scene, rung, r.beats.map(f64::to_bits), r.in_process, r.set))
    };
    matches!((key(a), key(b)), (Some(x), Some(y)) if x == y)
}

/// How a child run went: measured around the child, and its outcome.
#[derive(Debug, Clone)]
pub struct Outcome {
    pub wall_seconds: f64,
    /// Peak resident set of the child (MiB; NaN where the platform does not report it).
    pub peak_mib: f64,
    /// Ok, or the failure in words (exit status and the tail of its stderr).
    pub result: std::result::Result<(), String>,
}

/// An interrupted run in `dir` that `--reuse` continues: a checkpoint and no summary.
pub fn resumable(dir: &Path) -> bool {
    dir.join(crate::scene::checkpoint::FILE).exists() && !dir.join("summary.json").exists()
}

/// Run `exe args…` with stdout/stderr to `dir/stdout.txt` / `dir/stderr.txt`; wait for it,
/// measuring its wall time and peak memory. `resuming`: the child continues the tables in
/// `dir` (`cusp run --resume`), so only the summary is cleared first.
pub fn run_child(exe: &Path, args: &[String], dir: &Path, resuming: bool) -> Result<Outcome> {
    spawn_child(exe, args, dir, resuming, &[])?.wait()
}

/// A child `cusp run` started by [`spawn_child`].
pub struct Spawned {
    child: std::process::Child,
    started: std::time::Instant,
    stderr: PathBuf,
}

/// Start `exe args…` as [`run_child`] does, with `env` added to its environment, and return
/// without waiting. Its output files are appended to when `resuming` (the log of every
/// segment of a run is kept), else started afresh. On Linux the child is killed when the
/// thread that started it ends: a killed ladder or study leaves no orphan computing on, and
/// the run resumes from its checkpoint.
pub fn spawn_child(exe: &Path, args: &[String], dir: &Path, resuming: bool, env: &[(&str, String)]) -> Result<Spawned> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    // Stale outputs of an earlier ladder must not pass for this run's.
    let stale: &[&str] = if resuming { &["summary.json"] } else { &["summary.json", "pressures_flows.csv", "slice_metrics.csv"] };
    for f in stale {
        let p = dir.join(f);
        if p.exists() {
            std::fs::remove_file(&p).map_err(|e| Error::io(&p, e))?;
        }
    }
    let (so, se) = (dir.join("stdout.txt"), dir.join("stderr.txt"));
    let open = |p: &Path| std::fs::OpenOptions::new().create(true).write(true).append(resuming).truncate(!resuming).open(p).map_err(|e| Error::io(p, e));
    let (fo, fe) = (open(&so)?, open(&se)?);
    let mut cmd = std::process::Command::new(exe);
    cmd.args(args).stdin(std::process::Stdio::null()).stdout(fo).stderr(fe);
    for (k, v) in env {
        cmd.env(k, v);
    }
    #[cfg(target_os = "linux")]
    {
        use std::os::unix::process::CommandExt as _;
        // SAFETY: prctl(PR_SET_PDEATHSIG) is async-signal-safe and touches no memory of the parent.
        unsafe {
            cmd.pre_exec(|| {
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
                Ok(())
            });
        }
    }
    let started = std::time::Instant::now();
    let child = cmd.spawn().map_err(|e| Error::io(exe, e))?;
    Ok(Spawned { child, started, stderr: se })
}

impl Spawned {
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Wait for the child: its wall time, peak memory and outcome.
    pub fn wait(self) -> Result<Outcome> {
        let (status, peak_mib) = wait_child(self.child)?;
        let wall_seconds = self.started.elapsed().as_secs_f64();
        let result = match status {
            Ok(()) => Ok(()),
            Err(how) => {
                let text = std::fs::read_to_string(&self.stderr).unwrap_or_default();
                let lines: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
                Err(format!("{how}: {}", stderr_tail(&lines)))
            }
        };
        Ok(Outcome { wall_seconds, peak_mib, result })
    }
}

/// The part of a failed child's stderr worth a table cell: from its last `error:` line on, or
/// else its last three lines; at most 400 characters.
pub fn stderr_tail(lines: &[&str]) -> String {
    let from = lines.iter().rposition(|l| l.trim_start().starts_with("error")).unwrap_or(lines.len().saturating_sub(3));
    let s = lines[from..].iter().map(|l| l.trim()).collect::<Vec<_>>().join(" | ");
    if s.is_empty() {
        return "no stderr".into();
    }
    match s.char_indices().nth(400) {
        Some((i, _)) => format!("{}…", &s[..i]),
        None => s,
    }
}

#[cfg(unix)]
fn wait_child(child: std::process::Child) -> Result<(std::result::Result<(), String>, f64)> {
    let pid = child.id() as libc::pid_t;
    let mut status: libc::c_int = 0;
    // SAFETY: an all-zero rusage is a valid value of this plain C struct.
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    loop {
        // SAFETY: `pid` is our own un-reaped child (std's `Child` has not waited on it), and
        // both out-pointers point at live locals.
        let r = unsafe { libc::wait4(pid, &mut status, 0, &mut ru) };
        if r == pid {
            break;
        }
        let e = std::io::Error::last_os_error();
        if e.kind() != std::io::ErrorKind::Interrupted {
            return Err(Error::Usage(format!("waiting for child {pid}: {e}")));
        }
    }
    // Linux reports ru_maxrss in KiB, macOS in bytes.
    let kib = if cfg!(target_os = "macos") { ru.ru_maxrss as f64 / 1024.0 } else { ru.ru_maxrss as f64 };
    let outcome = if libc::WIFEXITED(status) {
        match libc::WEXITSTATUS(status) {
            0 => Ok(()),
            c => Err(format!("exit status {c}")),
        }
    } else if libc::WIFSIGNALED(status) {
        Err(format!("killed by signal {}", libc::WTERMSIG(status)))
    } else {
        Err(format!("wait status {status}"))
    };
    Ok((outcome, kib / 1024.0))
}

#[cfg(not(unix))]
fn wait_child(mut child: std::process::Child) -> Result<(std::result::Result<(), String>, f64)> {
    let s = child.wait().map_err(|e| Error::Usage(format!("waiting for child: {e}")))?;
    Ok((if s.success() { Ok(()) } else { Err(format!("{s}")) }, f64::NAN))
}

// ---------------------------------------------------------------------------------------------
// The table.

/// One row of the ladder.
#[derive(Debug, Clone)]
pub struct Row {
    pub variant: String,
    pub what: String,
    pub dx: f64,
    pub dt: f64,
    pub steps: f64,
    pub cells: f64,
    pub markers: f64,
    pub wall_s: f64,
    pub wall_per_simulated: f64,
    pub peak_mib: f64,
    pub cell_steps_per_s: f64,
    pub flow_err_pct: f64,
    pub peak_gradient_diff_mmhg: f64,
    pub i1_err: f64,
    pub i2_err: f64,
    pub ir_err: f64,
    /// A knob variant against the baseline at its own rung (the coarsest): its wall seconds per
    /// simulated second over the baseline's, then the five errors as above (flow %, gradient
    /// mmHg, I1, I2, IR). NaN for the baselines. This is the knob's own price; the errors
    /// against the reference add the rung's.
    pub vs_rung_baseline: [f64; 6],
    /// A rung's baseline ([`Variant::is_baseline`]), not a knob variant.
    pub is_baseline: bool,
    /// "ok" or the failure.
    pub outcome: String,
}

/// The row of a variant from its outcome and data (None if it failed or left no data), against
/// the reference's data.
pub fn row(v: &Variant, o: &Outcome, data: Option<&RunData>, reference: Option<&RunData>, outcome: String) -> Row {
    let nan = f64::NAN;
    let mut r = Row {
        variant: v.name.clone(),
        what: v.what.clone(),
        dx: v.dx,
        dt: nan,
        steps: nan,
        cells: nan,
        markers: nan,
        wall_s: o.wall_seconds,
        wall_per_simulated: nan,
        peak_mib: o.peak_mib,
        cell_steps_per_s: nan,
        flow_err_pct: nan,
        peak_gradient_diff_mmhg: nan,
        i1_err: nan,
        i2_err: nan,
        ir_err: nan,
        vs_rung_baseline: [nan; 6],
        is_baseline: v.is_baseline(),
        outcome,
    };
    if let Some(d) = data {
        r.dt = d.dt;
        r.steps = d.steps;
        r.cells = d.cells;
        r.markers = d.markers;
        r.wall_per_simulated = if d.simulated > 0.0 { o.wall_seconds / d.simulated } else { nan };
        r.cell_steps_per_s = if d.run_wall_seconds > 0.0 { d.cells * d.steps / d.run_wall_seconds } else { nan };
        if let Some(rf) = reference {
            [r.flow_err_pct, r.peak_gradient_diff_mmhg, r.i1_err, r.i2_err, r.ir_err] = errors(d, rf);
        }
    }
    r
}

/// Cumulative inlet flow error (%), peak gradient difference (mmHg) and the I1, I2, IR
/// relative L2 errors (max over slices) of `d` against `rf` (module doc).
pub fn errors(d: &RunData, rf: &RunData) -> [f64; 5] {
    [
        cumulative_flow_error_pct(&d.inlet.0, &d.inlet.1, &rf.inlet.0, &rf.inlet.1),
        d.peak_gradient_mmhg - rf.peak_gradient_mmhg,
        slice_error(d, rf, 0),
        slice_error(d, rf, 1),
        slice_error(d, rf, 2),
    ]
}

/// Fills `r.vs_rung_baseline` of a knob variant with data `d` against the baseline at its rung
/// (its row `base_row` and data `base_data`).
pub fn compare_with_rung_baseline(r: &mut Row, d: &RunData, base_row: &Row, base_data: &RunData) {
    let e = errors(d, base_data);
    r.vs_rung_baseline = [r.wall_per_simulated / base_row.wall_per_simulated, e[0], e[1], e[2], e[3], e[4]];
}

/// The second Markdown table: each knob variant against the baseline at its rung. Empty when
/// no row has such a comparison.
pub fn knob_table(rows: &[Row], baseline: &str) -> String {
    let knob_rows: Vec<&Row> = rows.iter().filter(|r| !r.is_baseline).collect();
    if knob_rows.is_empty() {
        return String::new();
    }
    let mut s = String::new();
    let _ = writeln!(s, "Each knob against `{baseline}`, the baseline at its rung (the knob's own price; n/a where either run failed):\n");
    let _ = writeln!(s, "| variant | time × baseline | ∫q_lv Δ % | peak grad Δ mmHg | I1 rel L2 | I2 rel L2 | IR rel L2 | outcome |");
    let _ = writeln!(s, "|{}", "---|".repeat(8));
    for r in knob_rows {
        let b = &r.vs_rung_baseline;
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} | {} |",
            r.variant,
            cell(b[0], 2),
            err(b[1], 2),
            err(b[2], 3),
            err(b[3], 3),
            err(b[4], 3),
            err(b[5], 3),
            r.outcome.replace('|', "\\|"),
        );
    }
    s
}

fn cell(v: f64, prec: usize) -> String {
    if v.is_finite() {
        format!("{v:.prec$}")
    } else {
        "n/a".into()
    }
}

/// An error column: fixed to `prec` decimals, or two significant digits where that would
/// round a nonzero error to 0 (a knob whose price is 10⁻⁵ must not read as free).
fn err(v: f64, prec: usize) -> String {
    if v.is_finite() && v != 0.0 && v.abs() < 0.5 * 10f64.powi(-(prec as i32)) {
        format!("{v:.1e}")
    } else {
        cell(v, prec)
    }
}

fn sci(v: f64) -> String {
    if v.is_finite() {
        format!("{v:.3e}")
    } else {
        "n/a".into()
    }
}

const COLUMNS: [&str; 23] = [
    "variant",
    "dx_cm",
    "dt_s",
    "steps",
    "cells",
    "markers",
    "wall_s",
    "wall_s_per_simulated_s",
    "peak_MiB",
    "cell_steps_per_s",
    "cumulative_inlet_flow_err_pct",
    "peak_gradient_diff_mmHg",
    "I1_rel_L2_max",
    "I2_rel_L2_max",
    "IR_rel_L2_max",
    "time_ratio_vs_rung_baseline",
    "cumulative_inlet_flow_err_pct_vs_rung_baseline",
    "peak_gradient_diff_mmHg_vs_rung_baseline",
    "I1_rel_L2_max_vs_rung_baseline",
    "I2_rel_L2_max_vs_rung_baseline",
    "IR_rel_L2_max_vs_rung_baseline",
    "what",
    "outcome",
];

/// The Markdown table.
pub fn markdown_table(rows: &[Row]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "| variant | Δx (cm) | Δt (s) | steps | cells | markers | wall s | wall s / sim s | peak MiB | cell-steps/s | ∫q_lv err % | peak grad Δ mmHg | I1 rel L2 | I2 rel L2 | IR rel L2 | outcome |"
    );
    let _ = writeln!(s, "|{}", "---|".repeat(16));
    for r in rows {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            r.variant,
            r.dx,
            sci(r.dt),
            cell(r.steps, 0),
            cell(r.cells, 0),
            cell(r.markers, 0),
            cell(r.wall_s, 1),
            sci(r.wall_per_simulated),
            cell(r.peak_mib, 0),
            sci(r.cell_steps_per_s),
            err(r.flow_err_pct, 2),
            err(r.peak_gradient_diff_mmhg, 3),
            err(r.i1_err, 3),
            err(r.i2_err, 3),
            err(r.ir_err, 3),
            r.outcome.replace('|', "\\|"),
        );
    }
    s
}

/// The CSV table (NaN written as `NaN`, text fields quoted).
pub fn csv_table(rows: &[Row]) -> String {
    let q = |s: &str| format!("\"{}\"", s.replace('"', "\"\"").replace(['\n', '\r'], " "));
    let n = |v: f64| if v.is_finite() { format!("{v:?}") } else { "NaN".into() };
    let mut s = COLUMNS.join(",");
    s.push('\n');
    for r in rows {
        let nums = [
            r.dx,
            r.dt,
            r.steps,
            r.cells,
            r.markers,
            r.wall_s,
            r.wall_per_simulated,
            r.peak_mib,
            r.cell_steps_per_s,
            r.flow_err_pct,
            r.peak_gradient_diff_mmhg,
            r.i1_err,
            r.i2_err,
            r.ir_err,
        ];
        let nums = nums.iter().chain(&r.vs_rung_baseline).map(|v| n(*v)).collect::<Vec<_>>().join(",");
        let _ = writeln!(s, "{},{},{},{}", r.variant, nums, q(&r.what), q(&r.outcome));
    }
    s
}

/// `ladder.png`: |error| against wall seconds per simulated second, one point per variant,
/// for the cumulative inlet flow and for I1. Returns false (nothing written) when no variant
/// has a finite point to draw.
pub fn plot(path: &Path, rows: &[Row]) -> Result<bool> {
    let chart = |title: &str, y_label: &str, f: &dyn Fn(&Row) -> f64| Chart {
        title: title.into(),
        x_label: "wall s per simulated s".into(),
        y_label: y_label.into(),
        series: rows
            .iter()
            .filter(|r| r.wall_per_simulated.is_finite() && f(r).is_finite())
            .map(|r| Series::new(r.variant.clone(), vec![r.wall_per_simulated], vec![f(r).abs()]))
            .collect(),
    };
    let charts: Vec<Chart> = [
        chart("Cumulative inlet flow", "|error| (%)", &|r| r.flow_err_pct),
        chart("I1 (max over slices)", "relative L2 error", &|r| r.i1_err),
    ]
    .into_iter()
    .filter(|c| !c.series.is_empty())
    .collect();
    if charts.is_empty() {
        return Ok(false);
    }
    let n = charts.len();
    chart_grid(path, &charts, n)?;
    Ok(true)
}

/// The machine: `nproc` (available parallelism), the CPU model from /proc/cpuinfo and the load.
pub fn machine_note() -> String {
    let nproc = std::thread::available_parallelism().map(|n| n.get().to_string()).unwrap_or_else(|_| "?".into());
    let model = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|c| c.lines().find(|l| l.starts_with("model name")).and_then(|l| l.split_once(':')).map(|(_, m)| m.trim().to_string()))
        .unwrap_or_else(|| "unknown CPU".into());
    let load = std::fs::read_to_string("/proc/loadavg").ok().map(|l| l.split_whitespace().take(3).collect::<Vec<_>>().join(" ")).unwrap_or_else(|| "n/a".into());
    format!("nproc {nproc}, {model}, load average at start {load}")
}

/// Output paths of a ladder in `dir`.
pub fn output_paths(dir: &Path) -> [PathBuf; 3] {
    [dir.join("ladder.md"), dir.join("ladder.csv"), dir.join("ladder.png")]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scene(name: &str) -> Scene {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes");
        Scene::from_file(&dir.join(name)).unwrap()
    }

    /// `--reuse` recognises a run by what it computes, not by how its command was spelled.
    #[test]
    fn the_same_run_is_recognised_whatever_the_spelling() {
        let v = |s: &str| s.split_whitespace().map(String::from).collect::<Vec<_>>();
        let base = v("run scenes/aorta-tricuspid.toml --quiet --rung coarse --set aorta.wall_spacing=1.0 -o L/baseline-coarse");
        for same in [
            "run scenes/aorta-tricuspid.toml --quiet --rung coarse --set aorta.wall_spacing=1.0 -o L/baseline-coarse",
            "run scenes/aorta-tricuspid.toml --rung coarse --set aorta.wall_spacing=1.0 -o /elsewhere/tav --resume",
            "run scenes/aorta-tricuspid.toml --rung 0.1 --checkpoint-every 60 --set aorta.wall_spacing=1.0",
        ] {
            assert!(same_run(&base, &v(same)), "{same}");
        }
        for other in [
            "run scenes/aorta-lc-rc.toml --quiet --rung coarse --set aorta.wall_spacing=1.0",
            "run scenes/aorta-tricuspid.toml --quiet --rung coarsest --set aorta.wall_spacing=1.0",
            "run scenes/aorta-tricuspid.toml --quiet --rung coarse --set aorta.wall_spacing=0.5",
            "run scenes/aorta-tricuspid.toml --quiet --rung coarse --set aorta.wall_spacing=1.0 --set fluid.precision=f32",
            "run scenes/aorta-tricuspid.toml --quiet --rung coarse --set aorta.wall_spacing=1.0 --in-process",
            "run scenes/aorta-tricuspid.toml --quiet --rung coarse --set aorta.wall_spacing=1.0 --beats 0.5",
            "run scenes/aorta-tricuspid.toml --quiet --rung coarse --set aorta.wall_spacing=1.0 --no-such-flag",
            "lpn run scenes/aorta-tricuspid.toml",
        ] {
            assert!(!same_run(&base, &v(other)), "{other}");
        }
    }

    #[test]
    fn identical_series_have_zero_error() {
        let t: Vec<f64> = (0..20).map(|i| 0.01 * i as f64).collect();
        let x: Vec<f64> = t.iter().map(|s| (30.0 * s).sin() + 2.0).collect();
        // x − x is exactly 0 in floating point.
        assert_eq!(rel_l2(&t, &x, &t, &x), 0.0);
        assert_eq!(cumulative_flow_error_pct(&t, &x, &t, &x), 0.0);
    }

    #[test]
    fn constant_offset_gives_known_relative_l2() {
        // x_ref = 2 everywhere, x = 2.5: e = √(n·0.25)/√(n·4) = 0.25 exactly up to round-off.
        let t: Vec<f64> = (0..11).map(|i| 0.1 * i as f64).collect();
        let r = vec![2.0; t.len()];
        let x = vec![2.5; t.len()];
        let e = rel_l2(&t, &x, &t, &r);
        assert!((e - 0.25).abs() < 1e-14, "{e}");
        // x_ref = 1 + t, x = x_ref + c: e = c √n / √Σ(1+tᵢ)².
        let r: Vec<f64> = t.iter().map(|s| 1.0 + s).collect();
        let x: Vec<f64> = r.iter().map(|v| v + 0.3).collect();
        let exact = 0.3 * (t.len() as f64).sqrt() / r.iter().map(|v| v * v).sum::<f64>().sqrt();
        assert!((rel_l2(&t, &x, &t, &r) - exact).abs() < 1e-14);
        // A zero reference: undefined, not infinite.
        assert!(rel_l2(&t, &x, &t, &vec![0.0; t.len()]).is_nan());
    }

    #[test]
    fn interpolation_onto_other_times_is_exact_for_lines() {
        // Variant sampled every 0.1 s, reference every 0.03 s, both the same line 3 − 2t:
        // linear interpolation reproduces a line, so the error is round-off only (≤ 1e-14).
        let tv: Vec<f64> = (0..11).map(|i| 0.1 * i as f64).collect();
        let xv: Vec<f64> = tv.iter().map(|s| 3.0 - 2.0 * s).collect();
        let tr: Vec<f64> = (0..40).map(|i| 0.05 + 0.03 * i as f64).collect();
        let xr: Vec<f64> = tr.iter().map(|s| 3.0 - 2.0 * s).collect();
        assert!((interp(&tv, &xv, 0.37) - (3.0 - 0.74)).abs() < 1e-14);
        assert!(interp(&tv, &xv, 1.2).is_nan() && interp(&tv, &xv, -0.1).is_nan());
        assert_eq!(common_window(&tv, &tr), Some((0.05, 1.0)));
        assert!(rel_l2(&tv, &xv, &tr, &xr) < 1e-14);
        // A kink the coarse samples miss: variant = |t − 0.5| sampled at 0, 0.5, 1 is exact at
        // every reference time; sampled at 0 and 1 only it is the constant 0.5, error known.
        let tk = [0.0, 1.0];
        let xk = [0.5, 0.5];
        let trk = [0.0, 0.25, 0.5, 0.75, 1.0];
        let xrk: Vec<f64> = trk.iter().map(|s: &f64| (s - 0.5).abs()).collect();
        let num: f64 = xrk.iter().map(|r| (0.5 - r) * (0.5 - r)).sum::<f64>().sqrt();
        let den: f64 = xrk.iter().map(|r| r * r).sum::<f64>().sqrt();
        assert!((rel_l2(&tk, &xk, &trk, &xrk) - num / den).abs() < 1e-14);
        // No overlap: undefined.
        assert!(rel_l2(&[2.0, 3.0], &[1.0, 1.0], &tv, &xv).is_nan());
    }

    #[test]
    fn cumulative_flow_is_exact_for_linear_q() {
        // q = 4 + 6t on [0.2, 0.9]: ∫ = 4·0.7 + 3(0.81 − 0.04) = 5.11; the trapezoid rule is
        // exact for a line (to round-off, 1e-12), whatever the uneven sample times.
        let t = [0.0, 0.13, 0.2, 0.47, 0.5, 0.88, 1.0];
        let q: Vec<f64> = t.iter().map(|s| 4.0 + 6.0 * s).collect();
        assert!((integral(&t, &q, 0.2, 0.9) - 5.11).abs() < 1e-12);
        assert!((integral(&t, &q, 0.0, 1.0) - 7.0).abs() < 1e-12);
        // Variant q' = 1.1 q on other samples: error +10 % over the common window.
        let tv = [0.1, 0.35, 0.6, 0.95];
        let qv: Vec<f64> = tv.iter().map(|s| 1.1 * (4.0 + 6.0 * s)).collect();
        let e = cumulative_flow_error_pct(&tv, &qv, &t, &q);
        assert!((e - 10.0).abs() < 1e-10, "{e}");
        assert!(integral(&t, &q, 0.5, 1.5).is_nan());
    }

    #[test]
    fn slice_error_is_the_max_over_shared_slices() {
        let t = vec![0.0, 1.0];
        let mk = |k: f64| [vec![k, k], vec![1.0, 1.0], vec![1.0, 1.0]];
        let reference = RunData { slices: vec![(1, t.clone(), mk(1.0)), (2, t.clone(), mk(1.0))], ..Default::default() };
        // Slice 1 off by 10 %, slice 2 by 30 %, slice 3 not in the reference (ignored).
        let run = RunData { slices: vec![(1, t.clone(), mk(1.1)), (2, t.clone(), mk(1.3)), (3, t.clone(), mk(9.0))], ..Default::default() };
        assert!((slice_error(&run, &reference, 0) - 0.3).abs() < 1e-12);
        assert_eq!(slice_error(&run, &reference, 1), 0.0);
        assert!(slice_error(&RunData::default(), &reference, 0).is_nan());
    }

    #[test]
    fn unknown_knob_or_rung_names_it_and_lists_the_valid_ones() {
        let e = parse_knobs("wall,stifness").unwrap_err().to_string();
        assert!(e.contains("stifness") && e.contains("wall_stiffness") && e.contains("transport"), "{e}");
        let e = parse_rungs("coarsest,medum").unwrap_err().to_string();
        assert!(e.contains("medum") && e.contains("finest (0.0375)"), "{e}");
        let e = parse_rungs("0.3").unwrap_err().to_string();
        assert!(e.contains("0.3") && e.contains("coarse (0.1)"), "{e}");
        assert_eq!(parse_knobs("dt,layers,dt").unwrap(), vec![Knob::Dt, Knob::Layers]);
        assert!(parse_knobs("none").unwrap().is_empty());
        // `all` is every knob in its order; a name before it keeps its place.
        assert_eq!(parse_knobs("all").unwrap(), Knob::ALL.to_vec());
        let wa = parse_knobs("penalty,all").unwrap();
        assert_eq!(wa.len(), Knob::ALL.len());
        assert_eq!(wa[0], Knob::Penalty);
        assert!(parse_knobs("al").unwrap_err().to_string().contains("or all, or none"));
        // Sorted coarsest first, numbers resolved to names.
        let r = parse_rungs("0.1,coarsest").unwrap();
        assert_eq!(r, vec![("coarsest".to_string(), 0.2), ("coarse".to_string(), 0.1)]);
    }

    #[test]
    fn only_keeps_the_baselines_and_the_named_variants() {
        let s = scene("aorta-tricuspid.toml");
        let rungs = parse_rungs("coarsest,coarse").unwrap();
        let p = plan(&s, &rungs, &[Knob::WallStiffness, Knob::Layers], &[]).unwrap();
        let kept = select(p.clone(), "layers-1, wall-stiffness-10").unwrap();
        let names: Vec<&str> = kept.variants.iter().map(|v| v.name.as_str()).collect();
        assert_eq!(names, ["baseline-coarsest", "baseline-coarse", "wall-stiffness-10", "layers-1"]);
        let e = select(p.clone(), "wall-stiffness-100").unwrap_err().to_string();
        assert!(e.contains("`wall-stiffness-100`") && e.contains("wall-stiffness-10-paper-penalty") && e.contains("layers-1"), "{e}");
        // Baselines are not knob variants; an empty list is refused.
        assert!(select(p.clone(), "baseline-coarse").is_err());
        assert!(select(p, " , ").unwrap_err().to_string().contains("at least one"));
    }

    #[test]
    fn plan_varies_one_thing_per_knob_at_the_coarsest_rung() {
        let s = scene("aorta-tricuspid.toml");
        let rungs = parse_rungs("coarsest,coarse").unwrap();
        let common = vec!["output.plots=false".to_string()];
        let p = plan(&s, &rungs, &Knob::ALL, &common).unwrap();
        let names: Vec<&str> = p.variants.iter().map(|v| v.name.as_str()).collect();
        assert_eq!(names, ["baseline-coarsest", "baseline-coarse", "wall-penalty", "layers-1", "layers-1-paper-penalty", "dt-half", "dt-half-paper-penalty", "wall-stiffness-10", "wall-stiffness-10-paper-penalty", "wall-spacing-0.5", "transport-in-process", "precision-f32", "coupling-implicit", "penalty-x2", "pressure-rtol-1e-5"]);
        assert!(p.variants[1].is_reference && !p.variants[0].is_reference);
        let base = &p.variants[0];
        for v in &p.variants[2..] {
            assert_eq!(v.rung, "coarsest");
            assert_eq!(v.sets[0], "output.plots=false");
            // Exactly one difference from the coarsest baseline.
            // (η held at the baseline's, m = 1, is the same model, not a difference)
            let extra = v.sets.len() - base.sets.len() + usize::from(v.in_process) + usize::from(v.penalty_from_baseline.is_some_and(|m| m != 1.0));
            assert_eq!(extra, 1, "{v:?}");
        }
        // The baseline-dependent rate: ¼/Δt (dt-half) and ½/Δt (penalty-x2) of the baseline's Δt.
        let by = |n: &str| p.variants.iter().find(|v| v.name == n).unwrap();
        let half = by("dt-half").resolved(Some(2.5e-5)).unwrap();
        assert_eq!(half.sets.last().unwrap(), "fluid.penalty_rate=10000.0");
        assert_eq!(half.penalty_from_baseline, None);
        assert_eq!(by("penalty-x2").resolved(Some(2.5e-5)).unwrap().sets.last().unwrap(), "fluid.penalty_rate=20000.0");
        assert!(by("penalty-x2").resolved(None).unwrap_err().contains("baseline"));
        // The structure knobs hold η at the baseline's; their twins and the other knobs do not.
        for n in ["wall-penalty", "layers-1", "wall-stiffness-10", "wall-spacing-0.5"] {
            assert_eq!(by(n).penalty_from_baseline, Some(1.0), "{n}");
            assert_eq!(by(n).resolved(Some(2.5e-5)).unwrap().sets.last().unwrap(), "fluid.penalty_rate=10000.0", "{n}");
        }
        for n in ["layers-1-paper-penalty", "wall-stiffness-10-paper-penalty", "precision-f32", "coupling-implicit"] {
            assert_eq!(by(n).resolved(None).unwrap(), *by(n), "{n}");
        }
        let sets: Vec<&str> = p.variants.iter().flat_map(|v| v.sets.iter().skip(1).map(String::as_str)).collect();
        // The scene's dt_safety is 0.5; its wall stiffness 3.5e4 dyn/cm.
        assert_eq!(
            sets,
            ["aorta.wall=penalty", "valve.layers=1", "valve.layers=1", "time.dt_safety=0.25", "time.dt_safety=0.25", "aorta.wall_target_stiffness=350000.0", "aorta.wall_target_stiffness=350000.0", "aorta.wall_spacing=0.5", "fluid.precision=f32", "circulation.coupling=implicit", "fluid.pressure_rtol=1e-5"]
        );
        // Each knob variant's overrides are accepted by the strict scene reader.
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/aorta-tricuspid.toml");
        for v in &p.variants {
            Scene::from_file_with(&path, &v.sets).unwrap();
        }
        // The tube's keys are under [tube]; an in-process scene's transport knob goes to zenoh.
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/valve-in-tube.toml");
        let sets = vec!["circulation.transport=in_process".to_string()];
        let t = Scene::from_file_with(&path, &sets).unwrap();
        let p = plan(&t, &parse_rungs("coarsest").unwrap(), &[Knob::Wall, Knob::Transport], &sets).unwrap();
        assert_eq!(p.variants[1].sets[1], "tube.wall=penalty");
        assert_eq!(p.variants[2].sets[1], "circulation.transport=zenoh");
        for v in &p.variants {
            Scene::from_file_with(&path, &v.sets).unwrap();
        }
        // A penalty wall already: the wall knobs are skipped with a note.
        let sets = vec!["tube.wall=penalty".to_string()];
        let t = Scene::from_file_with(&path, &sets).unwrap();
        let p = plan(&t, &parse_rungs("coarsest").unwrap(), &[Knob::Wall, Knob::WallStiffness, Knob::WallSpacing], &sets).unwrap();
        assert_eq!(p.variants.len(), 1);
        assert_eq!(p.notes.len(), 3, "{:?}", p.notes);
        // A wall finer than 1 Δx for the whole ladder: the spacing knob goes to 1 Δx.
        let path_a = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/aorta-tricuspid.toml");
        let sets = vec!["aorta.wall_spacing=0.5".to_string()];
        let t = Scene::from_file_with(&path_a, &sets).unwrap();
        let p = plan(&t, &parse_rungs("coarsest").unwrap(), &[Knob::WallSpacing], &sets).unwrap();
        assert_eq!((p.variants.len(), p.notes.len()), (2, 0), "{:?}", p.notes);
        assert_eq!(p.variants[1].name, "wall-spacing-1");
        assert_eq!(p.variants[1].sets.last().unwrap(), "aorta.wall_spacing=1.0");
        // The tolerance knob is relative to the scene's; one too loose to loosen is skipped.
        let sets = vec!["fluid.pressure_rtol=2e-9".to_string()];
        let t = Scene::from_file_with(&path, &sets).unwrap();
        let p = plan(&t, &parse_rungs("coarsest").unwrap(), &[Knob::PressureRtol], &sets).unwrap();
        assert_eq!(p.variants[1].sets.last().unwrap(), "fluid.pressure_rtol=2e-7");
        let sets = vec!["fluid.pressure_rtol=1e-4".to_string()];
        let t = Scene::from_file_with(&path, &sets).unwrap();
        let p = plan(&t, &parse_rungs("coarsest").unwrap(), &[Knob::PressureRtol], &sets).unwrap();
        assert_eq!((p.variants.len(), p.notes.len()), (1, 1), "{:?}", p.notes);
        assert!(p.notes[0].contains("1e-3"), "{:?}", p.notes);
    }

    #[test]
    fn run_args_pass_rung_beats_transport_and_sets() {
        let v = Variant {
            name: "dt-half".into(),
            what: String::new(),
            rung: "coarsest".into(),
            dx: 0.2,
            sets: vec!["time.dt_safety=0.25".into()],
            in_process: true,
            is_reference: false,
            penalty_from_baseline: None,
        };
        let a = run_args(Path::new("s.toml"), &v, Some(0.5), Path::new("out/x"));
        assert_eq!(a.join(" "), "run s.toml --quiet --rung coarsest --beats 0.5 --in-process --set time.dt_safety=0.25 -o out/x");
        assert_eq!(shell_line("cusp", &["a b".into(), "x=1".into()]), "cusp 'a b' x=1");
    }

    #[cfg(unix)]
    #[test]
    fn a_failing_child_is_an_outcome_with_its_error_not_an_abort() {
        let dir = lpn::scratch::ScratchDir::new("ladder-child");
        let args = vec!["-c".to_string(), "echo built: x >&2; echo 'error: boom 42' >&2; exit 3".to_string()];
        let o = run_child(Path::new("/bin/sh"), &args, &dir, false).unwrap();
        let e = o.result.unwrap_err();
        assert!(e.contains("exit status 3") && e.contains("boom 42") && !e.contains("built"), "{e}");
        // The shell's own resident set: some MiB, surely between 0.1 and 1000.
        assert!(o.peak_mib > 0.1 && o.peak_mib < 1000.0, "{}", o.peak_mib);
        let ok = run_child(Path::new("/bin/sh"), &["-c".to_string(), "exit 0".to_string()], &dir, false).unwrap();
        assert!(ok.result.is_ok() && ok.wall_seconds >= 0.0);
        let _ = std::fs::remove_dir_all(&dir);
        assert_eq!(stderr_tail(&["a", "b", "c", "d"]), "b | c | d");
        assert_eq!(stderr_tail(&[]), "no stderr");
    }

    #[test]
    fn tables_show_missing_numbers_as_n_a() {
        let o = Outcome { wall_seconds: 2.0, peak_mib: 100.0, result: Ok(()) };
        let v = Variant { name: "x".into(), what: "w, with comma".into(), rung: "coarsest".into(), dx: 0.2, sets: vec![], in_process: false, is_reference: false, penalty_from_baseline: None };
        let r = row(&v, &o, None, None, "failed: boom".into());
        let md = markdown_table(std::slice::from_ref(&r));
        assert!(md.contains("| x | 0.2 | n/a |") && md.contains("failed: boom"), "{md}");
        let csv = csv_table(&[r]);
        let line = csv.lines().nth(1).unwrap();
        assert!(line.starts_with("x,0.2,NaN,") && line.ends_with("\"w, with comma\",\"failed: boom\""), "{line}");
        assert_eq!(csv.lines().next().unwrap().split(',').count(), COLUMNS.len());
        // Errors too small for the column's decimals keep two significant digits; zero stays 0.
        assert_eq!((err(8.1e-4, 2), err(-9.0e-5, 3), err(0.0, 2), err(-2.77, 2), err(0.0012, 3)), ("8.1e-4".into(), "-9.0e-5".into(), "0.00".into(), "-2.77".into(), "0.001".into()));
    }
}
