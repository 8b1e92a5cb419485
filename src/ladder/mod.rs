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

mod child;
mod report;
mod series;
#[cfg(test)]
mod tests;

pub use child::{resumable, reused, run_child, same_run, spawn_child, stderr_tail, Outcome, Spawned};
pub use report::{compare_with_rung_baseline, csv_table, errors, knob_table, machine_note, markdown_table, output_paths, plot, row, Row};
pub use series::{common_window, cumulative_flow_error_pct, integral, interp, rel_l2, slice_error, RunData, Table};

use crate::error::{Error, Result};
use crate::scene::fsi::{self, DtSpec, TimeSpec, Transport};
use crate::scene::Scene;
use crate::vessel::WallModel;
use std::path::Path;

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
                    DtSpec::Word(_) => format!("time.dt_safety={:?}", 0.5 * f.time.dt_safety.at(coarse_dx)),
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
