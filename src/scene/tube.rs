//! # A valve in a straight tube (`kind = "tube"`)
//!
//! The simplest 3D scene with a valve: a circular tube of radius r_t along +z, the valve's
//! annulus `upstream_length` above the inlet face, the outlet on the top face. Box: the tube
//! centred in x and y with `margin` clearance (plus the valve scaffold, which reaches
//! r + 6·ds), z from the inlet (z−) to the outlet (z+). Boundary: every side a wall except the
//! `lv` inlet port (the disk r < r_t on z−) and the `aorta` outlet port (the disk on z+); the
//! paper's penalties with the interior mask r < r_t. Wall: target points in `wall_layers`
//! rings Δx/2 apart (stiffness k·(Δx/0.05)², as for the aorta) or the mask alone
//! (`wall = "penalty"`). Valve frame = box frame shifted to the annulus centre, so the valve
//! axis is +z and the θ = 0 commissure points along +x. Slices: disks at the annulus and at
//! 1, 2, 3, 4 cm downstream (if inside the tube).

use super::budget::{self, Budget};
use super::fsi::{self, Assembly, CirculationSpec, FluidSpec, GridSpec, OutputSpec, TimeSpec};
use crate::error::{Error, Result};
use crate::fluid::{BoundaryBuilder, Penalties};
use crate::grid::{Grid, Side};
use crate::metrics::Slice;
use crate::structure::{Structure, Target};
use crate::valve;
use crate::vessel::{Placement, WallModel};
use lpn::PortKind;
use serde::Deserialize;
use std::path::{Path, PathBuf};

/// The tube scene file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TubeScene {
    pub name: String,
    #[serde(default)]
    pub description: String,
    pub valve: super::aorta::ValveSection,
    pub tube: TubeSection,
    pub grid: GridSpec,
    pub time: TimeSpec,
    pub circulation: CirculationSpec,
    #[serde(default)]
    pub fluid: FluidSpec,
    #[serde(default)]
    pub output: OutputSpec,
    #[serde(skip)]
    pub origin: String,
    #[serde(skip)]
    pub base_dir: PathBuf,
}

/// `[tube]` (cm).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TubeSection {
    #[serde(default = "default_radius")]
    pub radius: f64,
    #[serde(default = "default_up")]
    pub upstream_length: f64,
    #[serde(default = "default_down")]
    pub downstream_length: f64,
    #[serde(default = "default_margin")]
    pub margin: f64,
    #[serde(default)]
    pub wall: WallModel,
    #[serde(default = "default_layers")]
    pub wall_layers: usize,
    /// Per wall point at Δx = 0.05 cm (dyn/cm), scaled by (Δx/0.05)².
    #[serde(default = "default_k")]
    pub wall_target_stiffness: f64,
}

fn default_radius() -> f64 {
    1.35
}
fn default_up() -> f64 {
    2.0
}
fn default_down() -> f64 {
    6.0
}
fn default_margin() -> f64 {
    0.3
}
fn default_layers() -> usize {
    2
}
fn default_k() -> f64 {
    1.165e5
}

impl TubeScene {
    pub fn resolved(mut self, origin: &str, base_dir: &Path) -> Result<TubeScene> {
        self.origin = origin.to_string();
        self.base_dir = base_dir.to_path_buf();
        let err = |m: String| Error::Scene { file: origin.to_string(), message: m };
        if self.name.is_empty() || self.name.contains(['/', '\\']) {
            return Err(err(format!("`name` = {:?}: must be a non-empty name without path separators", self.name)));
        }
        fsi::rung_dx(&self.grid.rung).map_err(|m| err(format!("`grid.rung`: {m}")))?;
        self.circulation.check(origin)?;
        self.time.check(origin)?;
        self.output.check(origin)?;
        let t = &self.tube;
        for (k, v) in [("tube.radius", t.radius), ("tube.upstream_length", t.upstream_length), ("tube.downstream_length", t.downstream_length), ("tube.wall_target_stiffness", t.wall_target_stiffness)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(err(format!("`{k}` = {v}: must be positive (cm, or dyn/cm for the stiffness)")));
            }
        }
        if t.radius <= valve::skeleton::RADIUS {
            return Err(err(format!("`tube.radius` = {}: must exceed the valve radius {} cm", t.radius, valve::skeleton::RADIUS)));
        }
        if !(t.margin.is_finite() && t.margin >= 0.0) || t.wall_layers == 0 {
            return Err(err(format!("`tube.margin` = {} must be ≥ 0 and `tube.wall_layers` = {} ≥ 1", t.margin, t.wall_layers)));
        }
        Ok(self)
    }
}

impl TubeScene {
    /// The valve's N and the box's cells across (x and y) and along (z) at spacing `dx`, as
    /// f64 (an absurd tube gives an absurd but finite figure for the budget to refuse).
    fn cells(&self, dx: f64) -> Result<(usize, [f64; 2])> {
        let t = &self.tube;
        let n_valve = match self.valve.n {
            Some(n) => n,
            None => valve::n_for_dx(dx)?,
        };
        let ds = std::f64::consts::TAU * valve::skeleton::RADIUS / n_valve as f64;
        let reach = t.radius.max(valve::skeleton::RADIUS + 6.0 * ds) + 0.5 * dx * (t.wall_layers - 1) as f64;
        let half = reach + t.margin + 3.0 * dx;
        let up8 = |n: f64| (n / 8.0).ceil() * 8.0;
        let nxy = up8(2.0 * (half / dx).ceil());
        let nz = up8(((t.upstream_length + t.downstream_length) / dx).round().max(4.0));
        Ok((n_valve, [nxy, nz]))
    }
}

impl fsi::Scene3d for TubeScene {
    fsi::scene3d_sections!();

    fn budget(&self, dx: f64) -> Result<Budget> {
        let t = &self.tube;
        let (n_valve, [nxy, nz]) = self.cells(dx)?;
        let valve_markers = budget::valve_markers(n_valve, self.valve.spec(n_valve).layers) as f64;
        let mut markers = 0.0;
        if t.wall == WallModel::Targets {
            // The rings of `build_with`: ⌈zmax/sp⌉ + 1 rings of ⌈2π r_l/sp⌉ points per layer.
            let sp = 0.5 * dx;
            let rings = (nz * dx / sp).ceil() + 1.0;
            let ring = |l: f64| (std::f64::consts::TAU * (t.radius + sp * l) / sp).ceil().max(12.0);
            if t.wall_layers <= 1024 {
                for l in 0..t.wall_layers {
                    markers += rings * ring(l as f64);
                }
            } else {
                // Past any buildable wall: the count in closed form (the loop would not end),
                // for the budget to refuse with.
                let n = t.wall_layers as f64;
                markers += rings * n * (std::f64::consts::TAU * (t.radius + 0.5 * sp * (n - 1.0)) / sp);
            }
        }
        Ok(Budget::new(format!("{} at Δx = {dx} cm", self.name), [nxy, nxy, nz], (n_valve, valve_markers), markers, self.fluid.precision))
    }

    /// Build the assembly at spacing `dx` (module doc).
    fn build_with<T: crate::fluid::Real>(&self, dx: f64) -> Result<Assembly<T>> {
        let t = &self.tube;
        let (n_valve, [nxy, nz]) = self.cells(dx)?;
        let (nxy, nz) = (nxy as usize, nz as usize);
        let grid = Grid::new([nxy, nxy, nz], dx, [-(nxy as f64) * dx / 2.0, -(nxy as f64) * dx / 2.0, 0.0]);
        let zmax = nz as f64 * dx;
        let r = t.radius;
        let disk = move |x: [f64; 3]| x[0] * x[0] + x[1] * x[1] < r * r;
        let boundary = BoundaryBuilder::walls(grid).port(Side::Z_LO, "lv", PortKind::Inlet, disk).port(Side::Z_HI, "aorta", PortKind::Outlet, disk).build()?;
        let mut built = vec![format!("straight tube r = {r} cm, {zmax:.3} cm long, annulus at z = {} cm", t.upstream_length), grid.to_string(), boundary.to_string()];
        let interior: Vec<bool> = (0..grid.cells())
            .map(|c| {
                let i = c % grid.n[0];
                let j = (c / grid.n[0]) % grid.n[1];
                let p = grid.position(crate::grid::Loc::Cell, i, j, 0);
                p[0] * p[0] + p[1] * p[1] < r * r
            })
            .collect();
        let mut structures = Vec::new();
        if t.wall == WallModel::Targets {
            let k = t.wall_target_stiffness * (dx / 0.05).powi(2);
            let sp = 0.5 * dx;
            let mut w = Structure { name: "tube wall".into(), ..Default::default() };
            let nzr = (zmax / sp).ceil() as usize;
            for l in 0..t.wall_layers {
                let rl = r + sp * l as f64;
                let nth = ((std::f64::consts::TAU * rl / sp).ceil() as usize).max(12);
                for iz in 0..=nzr {
                    let z = (iz as f64 * sp).min(zmax);
                    for j in 0..nth {
                        let th = j as f64 * std::f64::consts::TAU / nth as f64;
                        let p = [rl * th.cos(), rl * th.sin(), z];
                        w.targets.push(Target { point: w.points.len() as u32, position: p, stiffness: k });
                        w.points.push(p);
                    }
                }
            }
            let (w, dropped) = fsi::clip_targets(&w, &grid, 0.25 * dx);
            if dropped > 0 {
                built.push(format!("{dropped} wall points within Δx/4 of a box face dropped"));
            }
            structures.push(w);
        }
        let v = valve::build(&self.valve.spec(n_valve))?;
        built.push(v.to_string());
        let placement = Placement { rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], translation: [0.0, 0.0, t.upstream_length] };
        let (mut leaflets, _) = self.valve.leaflets(&v)?;
        let mut scaffold = v.scaffold();
        placement.apply_structure(&mut leaflets);
        placement.apply_structure(&mut scaffold);
        structures.push(leaflets);
        structures.push(scaffold);
        for s in &structures {
            built.push(s.to_string());
        }
        let ib = fsi::immerse(grid, boundary, &self.fluid, Penalties::paper(), Some(&interior), &structures)?;
        let mut slices = Vec::new();
        for (k, dz) in [0.0, 1.0, 2.0, 3.0, 4.0].iter().enumerate() {
            let z = t.upstream_length + dz;
            if z < zmax - dx {
                slices.push(Slice::disk(&format!("S{} z={z:.2}", k + 1), [0.0, 0.0, z], [0.0, 0.0, 1.0], r, 256, 0.5 * dx)?);
            }
        }
        let probes = vec![("P_LV".to_string(), [0.0, 0.0, 1.0f64.min(0.5 * t.upstream_length)]), ("P_Ao".to_string(), [0.0, 0.0, zmax - 0.5 * dx])];
        let valve_ring = Some(Slice::valve_ring(&placement, valve::skeleton::RADIUS, 0.5 * dx)?);
        Ok(Assembly::new(self.name.clone(), ib, probes, slices, valve_ring, built))
    }
}
