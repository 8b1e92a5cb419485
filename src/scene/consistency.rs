//! # Consistency: the parts a run joins must agree
//!
//! A scene joins a beat (`time.period`), a step (`time.dt`, or `cusp lpn run --dt`), output
//! cadences and snapshot times to a circulation model that has time features of its own
//! ([`lpn::Model::time_features`]: table and activation periods, the elastance's rise and fall,
//! the start-up ramp). Each is checked before anything is built:
//!
//! - **The beat against the model's periods.** A scene's beat must be the period its model
//!   repeats with: a 1.0 s beat over a 0.8 s table averages each "beat" over 1¼ cycles of the
//!   table, and every per-beat figure (stroke volume, cardiac output, periodicity) is then
//!   meaningless. Refused, naming both periods and the model key that sets the model's;
//!   `time.period_unlike_model = true` runs it anyway (a warning then says so), e.g. for a beat
//!   shortened to a few steps in a test of the beat accounting.
//! - **The step against the features.** A step longer than half a feature cannot resolve it
//!   (fewer than two steps across a ramp or a period): refused. Fewer than
//!   [`STEPS_PER_FEATURE`] steps across one is allowed with a warning. Both name the feature,
//!   its key and a step that resolves every feature.
//! - **Output against the run.** Snapshot times after the run's end are never written, and a
//!   cadence longer than a fixed-step run writes only its first row: warned, with the run's end.
//!
//! Only native lpn models (`.toml`) are read here; svZeroD JSON and FMU models carry their own
//! timing and are taken as they are.

use crate::error::{Error, Result};
use crate::scene::fsi::{DtSpec, Scene3d};
use lpn::units::s_to_ns;
use lpn::{Model, TimeFeature};
use std::path::Path;

/// Steps across a model's shortest time feature below which a step is warned about.
pub const STEPS_PER_FEATURE: f64 = 20.0;

/// The native lpn model at `path`, or `None` for svZeroD JSON and FMU models.
pub fn native_model(path: &Path) -> Result<Option<Model>> {
    if path.extension().and_then(|e| e.to_str()).is_some_and(|e| e.eq_ignore_ascii_case("toml")) {
        Ok(Some(Model::from_file(path)?))
    } else {
        Ok(None)
    }
}

/// `time.period` of the scene in `origin` against every period of `model` (from `model_file`):
/// refused unless `allowed` (`time.period_unlike_model = true`), then a warning.
pub fn period_against_model(origin: &str, period: f64, model_file: &Path, model: &Model, allowed: bool) -> Result<()> {
    for f in model.time_features().iter().filter(|f| f.periodic) {
        if s_to_ns(f.seconds) != s_to_ns(period) {
            let what = format!("`time.period` = {period} s, but the circulation {} repeats every {} s ({}, `{}`)", model_file.display(), f.seconds, f.what, f.key);
            if allowed {
                eprintln!("warning: {origin}: {what}; run as asked (`time.period_unlike_model = true`): per-beat figures are over {period} s, not the model's cycle");
                return Ok(());
            }
            return Err(Error::Scene {
                file: origin.to_string(),
                message: format!(
                    "{what}: the beats would not be the model's cycles and every per-beat figure would mix cycles; valid: time.period = {}, or a model whose periods are {period} s (`time.period_unlike_model = true` runs it anyway)",
                    f.seconds
                ),
            });
        }
    }
    Ok(())
}

/// A round step that puts at least [`STEPS_PER_FEATURE`] steps across `seconds`: 1, 2 or 5
/// times a power of ten.
pub fn resolving_step(seconds: f64) -> f64 {
    let target = seconds / STEPS_PER_FEATURE;
    let decade = 10f64.powf(target.log10().floor());
    let m = [5.0, 2.0, 1.0].into_iter().find(|m| m * decade <= target * (1.0 + 1e-12)).unwrap_or(1.0);
    round9(m * decade)
}

/// `x` at nine significant digits, so that it prints as the decimal a user wrote (0.00008, not
/// 0.00008000000000000001).
fn round9(x: f64) -> f64 {
    format!("{x:.8e}").parse().unwrap_or(x)
}

/// A step `dt` (named `what`, e.g. "--dt" or "`time.dt`") against the time features of the
/// model `model_name`: `Err` with the message when a feature gets fewer than two steps, else
/// the warnings (fewer than [`STEPS_PER_FEATURE`]).
pub fn step_against_features(what: &str, dt: f64, model_name: &str, features: &[TimeFeature]) -> std::result::Result<Vec<String>, String> {
    let Some(shortest) = features.iter().map(|f| f.seconds).filter(|s| *s > 0.0).reduce(f64::min) else {
        return Ok(Vec::new());
    };
    let good = resolving_step(shortest);
    let name = |f: &TimeFeature| format!("{} (`{}` = {} s, {:.1} steps)", f.what, f.key, f.seconds, f.seconds / dt);
    let unresolved: Vec<String> = features.iter().filter(|f| dt > 0.5 * f.seconds).map(name).collect();
    if !unresolved.is_empty() {
        return Err(format!(
            "{what} {dt} s cannot resolve the time features of the circulation {model_name}: {} {} fewer than 2 steps; valid: {what} ≤ {good} s ({} steps across the shortest, {shortest} s)",
            unresolved.join(" and "),
            if unresolved.len() == 1 { "gets" } else { "get" },
            STEPS_PER_FEATURE
        ));
    }
    Ok(features
        .iter()
        .filter(|f| dt * STEPS_PER_FEATURE > f.seconds * (1.0 + 1e-12))
        .map(|f| format!("{what} {dt} s puts only {:.1} steps across {} of {model_name} (`{}` = {} s); {what} ≤ {good} s resolves it with {} or more", f.seconds / dt, f.what, f.key, f.seconds, STEPS_PER_FEATURE))
        .collect())
}

/// Snapshot times after `end` s (the run's last instant) and cadences longer than a fixed-step
/// run of `steps` steps: warnings naming the key and the run's end.
pub fn output_against_run(vtk_times: &[f64], end: f64, cadences: &[(&str, u64)], steps: Option<u64>) -> Vec<String> {
    let mut out = Vec::new();
    let late: Vec<String> = vtk_times.iter().filter(|t| **t > end * (1.0 + 1e-9)).map(|t| format!("{t}")).collect();
    if !late.is_empty() {
        out.push(format!("`output.vtk_times` {} s come after the run's end at {end} s (beats × period): no snapshot is written for them", late.join(", ")));
    }
    if let Some(n) = steps {
        for (key, every) in cadences {
            if *every > n {
                out.push(format!("`{key}` = {every} steps, but the run is {n} steps: only its first row is written; valid: 1 to {n}"));
            }
        }
    }
    out
}

/// A 3D scene before its build: the beat and a fixed step against the circulation, the snapshot
/// times and cadences against the run's end (`beats`: `--beats`, else the scene's). Prints the
/// warnings; returns the refusals.
pub fn check_3d(s: &impl Scene3d, beats: Option<f64>) -> Result<()> {
    let (time, output, circulation) = (s.time(), s.output(), s.circulation());
    let beats = beats.unwrap_or(time.beats);
    let mut warnings = Vec::new();
    let fixed = match time.dt {
        DtSpec::Seconds(d) => Some(d),
        _ => None,
    };
    // The model files: the one model, or, for a circulation composed port by port, the shared
    // model (if any) and each port's own. A running peer's beat is its own: nothing to read.
    let paths: Vec<std::path::PathBuf> =
        std::iter::once(&circulation.model).chain(circulation.port.values().map(|p| &p.model)).filter(|m| !m.trim().is_empty()).map(|m| s.base_dir().join(m)).collect();
    for path in paths {
        if let Some(model) = native_model(&path)? {
            period_against_model(s.origin(), time.period, &path, &model, time.period_unlike_model)?;
            if let Some(dt) = fixed {
                let w = step_against_features("`time.dt`", dt, &path.display().to_string(), &model.time_features())
                    .map_err(|message| Error::Scene { file: s.origin().to_string(), message })?;
                warnings.extend(w);
            }
        }
    }
    let end = round9(beats * time.period);
    let steps = fixed.map(|d| (end / d).ceil() as u64);
    warnings.extend(output_against_run(&output.vtk_times, end, &[("output.every", output.every), ("output.metrics_every", output.metrics_every)], steps));
    for w in warnings {
        eprintln!("warning: {}: {w}", s.origin());
    }
    Ok(())
}

/// The 0D scene against its loaded circulation: the beat, the step, and the CSV cadence against
/// the longest run (`time.max_beats`).
pub fn check_zero_d(s: &crate::scene::zero_d::ZeroDScene, model: &Model) -> Result<()> {
    let file = s.model_path.as_ref().map_or_else(|| "(the built-in default circulation)".to_string(), |p| p.display().to_string());
    period_against_model(&s.origin, s.time.period, Path::new(&file), model, s.time.period_unlike_model)?;
    let mut warnings = step_against_features("`time.dt`", s.time.dt, &file, &model.time_features()).map_err(|message| Error::Scene { file: s.origin.clone(), message })?;
    let steps = ((s.time.period / s.time.dt).round() as u64).saturating_mul(s.time.max_beats as u64);
    warnings.extend(output_against_run(&[], f64::INFINITY, &[("output.every", s.output.every as u64)], Some(steps)));
    for w in warnings {
        eprintln!("warning: {}: {w}", s.origin);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn f(key: &str, seconds: f64, periodic: bool) -> TimeFeature {
        TimeFeature { key: key.into(), seconds, periodic, what: key.into() }
    }

    #[test]
    fn a_resolving_step_is_round_and_gives_twenty_steps() {
        for (s, want) in [(0.1, 5e-3), (0.8, 0.02), (0.12, 5e-3), (1.0, 0.05), (0.22, 0.01)] {
            let got = resolving_step(s);
            assert_eq!(got, want, "{s}");
            assert!(s / got >= STEPS_PER_FEATURE);
        }
    }

    #[test]
    fn a_step_past_half_a_feature_is_refused_and_a_coarse_one_warned() {
        let feats = [f("lv_pressure.table", 0.8, true), f("startup_ramp.duration", 0.1, false)];
        let e = step_against_features("--dt", 1.0, "m.toml", &feats).unwrap_err();
        for n in ["--dt 1 s", "`startup_ramp.duration` = 0.1 s", "`lv_pressure.table` = 0.8 s", "--dt ≤ 0.005 s"] {
            assert!(e.contains(n), "`{n}` missing from {e}");
        }
        // 0.04 s: 2.5 steps across the ramp, 20 across the table: only the ramp is warned.
        let w = step_against_features("--dt", 0.04, "m.toml", &feats).unwrap();
        assert_eq!(w.len(), 1, "{w:?}");
        assert!(w[0].contains("2.5 steps") && w[0].contains("startup_ramp.duration"), "{w:?}");
        assert!(step_against_features("--dt", 0.005, "m.toml", &feats).unwrap().is_empty());
        assert!(step_against_features("--dt", 1.0, "m.toml", &[]).unwrap().is_empty());
    }

    #[test]
    fn late_snapshots_and_long_cadences_are_warned() {
        let w = output_against_run(&[0.2, 0.4, 0.9], 0.8, &[("output.every", 10)], Some(5));
        assert_eq!(w.len(), 2, "{w:?}");
        assert!(w[0].contains("0.9 s") && !w[0].contains("0.4") && w[0].contains("0.8 s"), "{w:?}");
        assert!(w[1].contains("`output.every` = 10") && w[1].contains("1 to 5"), "{w:?}");
        assert!(output_against_run(&[0.2, 0.8], 0.8, &[("output.every", 10)], None).is_empty());
    }
}
