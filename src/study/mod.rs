//! # Studies: a matrix of runs, continued across days, and its report (`cusp study FILE`)
//!
//! A study file (TOML) names groups of runs; each group is the product of its scenes and rungs,
//! with a number of beats and its own `--set` overrides (a circulation model, a knob). Every run
//! is a child `cusp run` (the same mechanism as the speed–accuracy ladder, `ladder`): its
//! output directory `<runs_dir>/<scene name>-<rung>[-<label>]` holds its tables, its checkpoint
//! and a log of the segments that computed it. A second invocation reuses finished runs,
//! continues interrupted ones from their checkpoints (bitwise: `cusp run --resume`), extends
//! finished ones whose beats were raised, and leaves alone a directory that holds a different
//! run. The report ([`report`]) is written from whatever the runs hold at the time.
//!
//! ```toml
//! name = "valves"
//! runs_dir = "/data/cusp-runs/valves"   # default: $CUSP_RUNS/<name>, else ~/cusp-runs/<name>
//! reference = "aorta-tricuspid"         # the valve the others are compared to (default: the first)
//! convergence = "aorta-lc-rc"           # the valve whose rungs measure the resolution error
//!
//! [[group]]
//! scenes = ["../scenes/aorta-tricuspid.toml", "../scenes/aorta-lc-rc.toml"]
//! rungs = ["coarse"]
//! beats = 3                             # or: until_periodic_pct = 2 with beats the most to run
//!
//! [[group]]
//! scenes = ["../scenes/aorta-lc-rc.toml"]
//! rungs = ["fine"]
//! beats = 1
//! start_from = "coarse"                 # the circulation from where aorta-lc-rc-coarse ended
//! ```
//!
//! A run with `start_from` waits for the run it starts from to finish its beats (the runner
//! computes other runs meanwhile), then starts its circulation from the state that run's
//! circulation ended its last beat in (`circulation.start`, `coupling::start`).

pub mod convergence;
pub mod report;
pub mod runner;
pub mod state;

use crate::error::{Error, Result};
use crate::scene::Scene;
use std::path::{Path, PathBuf};

/// The study file as written.
#[derive(Debug, Clone, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StudyFile {
    pub name: String,
    #[serde(default)]
    pub description: String,
    /// Where the runs live (relative to the study file); see [`default_runs_dir`].
    pub runs_dir: Option<PathBuf>,
    /// Seconds of wall time between checkpoints of each run.
    #[serde(default = "default_checkpoint_every")]
    pub checkpoint_every: f64,
    /// Run the circulation in each run's process (true) or as its scene says (over Zenoh).
    #[serde(default = "yes")]
    pub in_process: bool,
    /// The scene name the other valves are compared to (default: the first scene).
    pub reference: Option<String>,
    /// The scene name whose rungs give the resolution error (default: the scene with most rungs).
    pub convergence: Option<String>,
    #[serde(default)]
    pub group: Vec<Group>,
}

fn default_checkpoint_every() -> f64 {
    600.0
}

fn yes() -> bool {
    true
}

/// One group of runs: every scene at every rung.
#[derive(Debug, Clone, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Group {
    /// Appended to the run names (`aorta-lc-rc-coarse-closed-loop`); empty for none.
    #[serde(default)]
    pub label: String,
    pub scenes: Vec<PathBuf>,
    pub rungs: Vec<String>,
    /// Beats to run; with `until_periodic_pct`, the most to run.
    pub beats: f64,
    /// Stop a run once two successive complete beats differ by at most this in stroke volume (%).
    pub until_periodic_pct: Option<f64>,
    #[serde(default)]
    pub set: Vec<String>,
    /// Start each run's circulation from the state the same scene's run at this rung (same
    /// label) ended its last beat in (`circulation.start`); that run must be planned earlier.
    pub start_from: Option<String>,
}

/// One planned run.
#[derive(Debug, Clone, PartialEq)]
pub struct Planned {
    /// Also its directory under the runs directory.
    pub name: String,
    pub scene_file: PathBuf,
    pub scene: String,
    pub label: String,
    pub rung: String,
    pub dx: f64,
    pub beats: f64,
    pub until_periodic_pct: Option<f64>,
    pub sets: Vec<String>,
    pub in_process: bool,
    pub period: f64,
    /// The run (name) whose circulation state this one starts from, when it does.
    pub start_from: Option<String>,
}

/// A checked study: its runs in file order.
#[derive(Debug, Clone)]
pub struct Study {
    pub file: PathBuf,
    pub name: String,
    pub description: String,
    pub runs_dir: PathBuf,
    pub checkpoint_every: f64,
    pub reference: String,
    pub convergence: String,
    pub runs: Vec<Planned>,
}

/// `$CUSP_RUNS/<name>`, else `$HOME/cusp-runs/<name>`, else `cusp-runs/<name>` beside the study
/// file: outside the source tree, so a fresh checkout does not lose days of runs.
pub fn default_runs_dir(name: &str, base: &Path) -> PathBuf {
    if let Some(r) = std::env::var_os("CUSP_RUNS").filter(|v| !v.is_empty()) {
        return PathBuf::from(r).join(name);
    }
    match std::env::var_os("HOME").filter(|v| !v.is_empty()) {
        Some(h) => PathBuf::from(h).join("cusp-runs").join(name),
        None => base.join("cusp-runs").join(name),
    }
}

impl Study {
    /// Read and check a study file; `runs_dir` overrides the file's.
    pub fn load(path: &Path, runs_dir: Option<&Path>) -> Result<Study> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let base = path.parent().filter(|p| !p.as_os_str().is_empty()).map(Path::to_path_buf).unwrap_or_else(|| PathBuf::from("."));
        Study::parse(&text, path, &base, runs_dir)
    }

    pub fn parse(text: &str, path: &Path, base: &Path, runs_dir: Option<&Path>) -> Result<Study> {
        let origin = path.display().to_string();
        let bad = |message: String| Error::Scene { file: origin.clone(), message };
        let f: StudyFile = toml::from_str(text).map_err(|e| bad(e.to_string()))?;
        if f.name.trim().is_empty() || !f.name.chars().all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c)) {
            return Err(bad(format!("name = {:?}: give a non-empty name of letters, digits, `-`, `_` or `.` (it names the runs directory)", f.name)));
        }
        if !(f.checkpoint_every.is_finite() && f.checkpoint_every >= 0.0) {
            return Err(bad(format!("checkpoint_every = {}: give seconds of wall time, ≥ 0 (0: no checkpoints but the final one)", f.checkpoint_every)));
        }
        if f.group.is_empty() {
            return Err(bad("no [[group]]: a study needs at least one group of runs (scenes, rungs, beats)".into()));
        }
        let mut runs: Vec<Planned> = Vec::new();
        for (gi, g) in f.group.iter().enumerate() {
            let at = format!("group {} (the {} [[group]])", gi + 1, ordinal(gi + 1));
            if g.scenes.is_empty() || g.rungs.is_empty() {
                return Err(bad(format!("{at}: `scenes` and `rungs` must each name at least one")));
            }
            if !(g.beats.is_finite() && g.beats > 0.0) {
                return Err(bad(format!("{at}: beats = {}: must be a positive number of beats", g.beats)));
            }
            if let Some(p) = g.until_periodic_pct {
                if !(p.is_finite() && p > 0.0) {
                    return Err(bad(format!("{at}: until_periodic_pct = {p}: give a positive tolerance in percent (e.g. 2)")));
                }
                if g.beats < 2.0 {
                    return Err(bad(format!("{at}: until_periodic_pct needs beats ≥ 2 (two beats to compare), got {}", g.beats)));
                }
            }
            if !g.label.chars().all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c)) {
                return Err(bad(format!("{at}: label = {:?}: letters, digits, `-`, `_` or `.` only (it is part of a directory name)", g.label)));
            }
            for sf in &g.scenes {
                let scene_file = std::fs::canonicalize(base.join(sf)).map_err(|e| bad(format!("{at}: scene {}: {e}", base.join(sf).display())))?;
                let scene = Scene::from_file_with(&scene_file, &g.set)?;
                let period = match &scene {
                    Scene::Aorta(s) => crate::scene::fsi::Scene3d::time(s.as_ref()).period,
                    Scene::Tube(s) => crate::scene::fsi::Scene3d::time(s.as_ref()).period,
                    Scene::ZeroD(_) => return Err(bad(format!("{at}: {} is a 0D scene; a study runs 3D scenes (aorta, tube)", scene_file.display()))),
                };
                for rung in &g.rungs {
                    let dx = crate::scene::fsi::rung_dx(rung).map_err(|m| bad(format!("{at}: rung `{rung}`: {m}")))?;
                    let mut name = format!("{}-{rung}", scene.name());
                    if !g.label.is_empty() {
                        name = format!("{name}-{}", g.label);
                    }
                    if runs.iter().any(|r| r.name == name) {
                        return Err(bad(format!("{at}: the run `{name}` is planned twice; give one of the groups a `label`")));
                    }
                    let start_from = match &g.start_from {
                        None => None,
                        Some(src) => {
                            let mut from = format!("{}-{src}", scene.name());
                            if !g.label.is_empty() {
                                from = format!("{from}-{}", g.label);
                            }
                            if !runs.iter().any(|r| r.name == from) {
                                let earlier: Vec<&str> = runs.iter().filter(|r| r.scene == scene.name()).map(|r| r.name.as_str()).collect();
                                return Err(bad(format!(
                                    "{at}: start_from = {src:?}: the run `{from}` is not planned before `{name}`; start_from names a rung of the same scene (and label) in an earlier group{}",
                                    if earlier.is_empty() { String::new() } else { format!(" (planned before it: {})", earlier.join(", ")) }
                                )));
                            }
                            Some(from)
                        }
                    };
                    runs.push(Planned {
                        name,
                        scene_file: scene_file.clone(),
                        scene: scene.name().to_string(),
                        label: g.label.clone(),
                        rung: rung.clone(),
                        dx,
                        beats: g.beats,
                        until_periodic_pct: g.until_periodic_pct,
                        sets: g.set.clone(),
                        in_process: f.in_process,
                        period,
                        start_from,
                    });
                }
            }
        }
        let scenes: Vec<&str> = {
            let mut v: Vec<&str> = Vec::new();
            for r in &runs {
                if !v.contains(&r.scene.as_str()) {
                    v.push(&r.scene);
                }
            }
            v
        };
        let pick = |key: &str, given: &Option<String>, default: String| -> Result<String> {
            match given {
                Some(s) if scenes.contains(&s.as_str()) => Ok(s.clone()),
                Some(s) => Err(bad(format!("{key} = {s:?} is not a scene of this study; its scenes: {}", scenes.join(", ")))),
                None => Ok(default),
            }
        };
        let reference = pick("reference", &f.reference, scenes[0].to_string())?;
        let most_rungs = scenes.iter().max_by_key(|s| runs.iter().filter(|r| r.scene == **s && r.label.is_empty()).count()).map_or(String::new(), |s| s.to_string());
        let convergence = pick("convergence", &f.convergence, most_rungs)?;
        let runs_dir = match (runs_dir, &f.runs_dir) {
            (Some(d), _) => d.to_path_buf(),
            (None, Some(d)) => base.join(d),
            (None, None) => default_runs_dir(&f.name, base),
        };
        Ok(Study { file: path.to_path_buf(), name: f.name, description: f.description, runs_dir, checkpoint_every: f.checkpoint_every, reference, convergence, runs })
    }

    pub fn dir(&self, r: &Planned) -> PathBuf {
        self.runs_dir.join(&r.name)
    }

    /// The `cusp run` arguments (after the executable) that compute `r` to `beats` beats.
    pub fn args(&self, r: &Planned, beats: f64) -> Vec<String> {
        let mut v = crate::ladder::Variant {
            name: r.name.clone(),
            what: String::new(),
            rung: r.rung.clone(),
            dx: r.dx,
            sets: r.sets.clone(),
            in_process: r.in_process,
            is_reference: false,
            penalty_from_baseline: None,
        };
        if let Some(src) = &r.start_from {
            v.sets.push(format!("circulation.start.run={:?}", self.runs_dir.join(src).display().to_string()));
        }
        let mut a = crate::ladder::run_args(&r.scene_file, &v, Some(beats), &self.dir(r));
        a.push("--checkpoint-every".into());
        a.push(format!("{:?}", self.checkpoint_every));
        a
    }

    /// The runs selected by `--only` (comma-separated run names); all when None.
    pub fn select(&self, only: Option<&str>) -> Result<Vec<&Planned>> {
        let Some(list) = only else { return Ok(self.runs.iter().collect()) };
        let names: Vec<&str> = list.split(',').map(str::trim).filter(|s| !s.is_empty()).collect();
        let valid: Vec<&str> = self.runs.iter().map(|r| r.name.as_str()).collect();
        if let Some(bad) = names.iter().find(|n| !valid.contains(n)) {
            return Err(Error::Usage(format!("--only: `{bad}` is not a run of this study; its runs: {}", valid.join(", "))));
        }
        if names.is_empty() {
            return Err(Error::Usage(format!("--only: give at least one run name; this study has: {}", valid.join(", "))));
        }
        Ok(self.runs.iter().filter(|r| names.contains(&r.name.as_str())).collect())
    }
}

fn ordinal(n: usize) -> String {
    let suffix = match (n % 10, n % 100) {
        (1, 11) | (2, 12) | (3, 13) => "th",
        (1, _) => "st",
        (2, _) => "nd",
        (3, _) => "rd",
        _ => "th",
    };
    format!("{n}{suffix}")
}
