//! # The valve in the aorta (`kind = "aorta"`): the paper's four cases
//!
//! Reads top-down: the valve variant, the resolution rung, time, the circulation, the vessel
//! (the synthetic aorta of `vessel::synthetic`, every dimension in `[aorta]`, or a user's STL/VTP
//! surface in `[mesh]`), the fluid and the outputs. It builds exactly what it names:
//!
//! - the box of `Aorta::suggest_grid` at the rung's Δx, inlet on x+, outlet on z+;
//! - boundary (docs/method.md, "Boundary conditions"): x−, y−, z− zero-pressure faces, x+ and
//!   z+ walls except the `lv` inlet port and the `aorta` outlet port, cut from the vessel's
//!   inlet/outlet polygons;
//! - the paper's feedback forces with the vessel's interior mask driving the exterior damping;
//! - structures: the wall (target points in layers, or none for `wall = "penalty"`), the valve
//!   leaflets (N from `valve::n_for_dx` unless given) and the scaffold, both placed by
//!   `Aorta::placement` (valve axis = annulus normal, commissures where the sinus bulges vanish);
//! - probes P_LV / P_Ao and the five slices S1…S5 (docs/method.md, "What is measured"), the
//!   valve-ring flow meter.
//!
//! Target stiffnesses follow the resolution: the valve's κ_t = (8/N)(192/N)·(p/0.00477)/layers
//! (docs/method.md, "The valve"; in `valve::layers`), the wall's k·(Δx/0.05)² (in
//! `vessel::synthetic`).

use super::budget::{self, Budget};
use super::fsi::{self, Assembly, CirculationSpec, FluidSpec, GridSpec, OutputSpec, TimeSpec};
use crate::error::{Error, Result};
use crate::fluid::{BoundaryBuilder, Penalties};
use crate::grid::Side;
use crate::metrics::Slice;
use crate::valve::{self, ValveSpec, Variant};
use crate::vessel::import::ImportOptions;
use crate::vessel::{Aorta, AortaParams, Placement};
use lpn::PortKind;
use serde::Deserialize;
use std::path::{Path, PathBuf};

/// The aorta scene file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AortaScene {
    pub name: String,
    #[serde(default)]
    pub description: String,
    pub valve: ValveSection,
    pub grid: GridSpec,
    pub time: TimeSpec,
    pub circulation: CirculationSpec,
    /// The synthetic aorta (every key optional; defaults of `vessel::synthetic`). Ignored if
    /// `[mesh]` is given.
    #[serde(default)]
    pub aorta: AortaParams,
    /// A user's surface instead of the synthetic aorta.
    #[serde(default)]
    pub mesh: Option<MeshSection>,
    #[serde(default)]
    pub fluid: FluidSpec,
    #[serde(default)]
    pub output: OutputSpec,
    #[serde(skip)]
    pub origin: String,
    #[serde(skip)]
    pub base_dir: PathBuf,
}

/// `[valve]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ValveSection {
    /// "tricuspid", "fused_lc_rc", "fused_rc_nc", "fused_nc_lc".
    pub variant: Variant,
    /// Points around the annulus; default from Δx (`valve::n_for_dx`).
    #[serde(default)]
    pub n: Option<usize>,
    /// Leaflet layers across the 0.044 cm thickness (paper: 3; 1 is the cheap option).
    #[serde(default)]
    pub layers: Option<usize>,
    /// The leaflets' configuration at t = 0: `open` (default; the FSI initial configuration,
    /// fused for the bicuspid variants) or `loaded` (the design's loaded equilibrium, for
    /// stability trials in the stiffest state: the design solve has no contact, so neighbouring
    /// leaflets overlap where a real valve's coapt, and the valve holds a diastolic load but
    /// cannot open — a run that must eject starts `open`).
    #[serde(default)]
    pub start: ValveStart,
    /// Leaflet bending stiffness B (dyn/cm at N = 192; `valve::layers`, "Bending"): 0, the
    /// default, as in the paper's runs; the later designs use 1e4.
    #[serde(default)]
    pub bending: f64,
}

/// `valve.start`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ValveStart {
    #[default]
    Open,
    Loaded,
}

impl ValveSection {
    /// The leaflet structure of the built valve `v` in the configuration of `valve.start`.
    pub fn leaflets(&self, v: &valve::Valve) -> Result<(crate::structure::Structure, valve::layers::Relaxed)> {
        Ok(match self.start {
            ValveStart::Open => v.structure_counted()?,
            ValveStart::Loaded => v.structure_counted_at(&v.loaded)?,
        })
    }

    /// The valve to build with `n` points around the annulus.
    pub fn spec(&self, n: usize) -> ValveSpec {
        let mut s = ValveSpec::new(self.variant, n);
        if let Some(l) = self.layers {
            s.layers = l;
        }
        s.bending = self.bending;
        s
    }
}

/// `[mesh]`: an imported lumen surface.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MeshSection {
    /// STL or VTP file, relative to the scene.
    pub path: String,
    /// Box size in cells is chosen to hold the mesh: the box's low corner (cm) and extent (cm).
    pub box_origin: [f64; 3],
    pub box_extent: [f64; 3],
    /// Annulus centre (cm, box coordinates) and the valve axis (downstream).
    pub annulus_centre: [f64; 3],
    pub valve_axis: [f64; 3],
    /// Direction (perpendicular to the axis) of the valve frame's θ = 0 commissure.
    pub commissure_direction: [f64; 3],
    #[serde(default)]
    pub import: ImportOptions,
    /// Metric slices across the lumen (the paper's S1…S5 or any others), each the section of
    /// the surface by a plane (`vessel::Surface::section`): `{ name, centre, normal }` in box coordinates,
    /// the centre inside the lumen, the normal downstream.
    #[serde(default)]
    pub slices: Vec<MeshSlice>,
}

/// One `[[mesh.slices]]` entry.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MeshSlice {
    pub name: String,
    pub centre: [f64; 3],
    pub normal: [f64; 3],
}

impl AortaScene {
    pub fn resolved(mut self, origin: &str, base_dir: &Path) -> Result<AortaScene> {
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
        self.aorta.validate()?;
        Ok(self)
    }
}

impl AortaScene {
    fn label(&self, dx: f64) -> String {
        format!("{} at Δx = {dx} cm", self.name)
    }
}

impl fsi::Scene3d for AortaScene {
    fsi::scene3d_sections!();

    fn budget(&self, dx: f64) -> Result<Budget> {
        let n = match self.valve.n {
            Some(n) => n,
            None => valve::n_for_dx(dx)?,
        };
        let valve_markers = budget::valve_markers(n, self.valve.spec(n).layers) as f64;
        let up8 = |n: f64| (n / 8.0).ceil() * 8.0;
        let (cells, wall) = match &self.mesh {
            None => {
                let (c, wall) = Aorta::estimate(&self.aorta, dx)?;
                (c.map(up8), wall)
            }
            Some(m) => {
                let cells = m.box_extent.map(|e| up8((e / dx).round().max(1.0)));
                let wall = match m.import.wall {
                    crate::vessel::WallModel::Penalty => 0.0,
                    crate::vessel::WallModel::Targets => {
                        // The wall is counted on the surface itself: refuse a box that cannot fit
                        // before reading it.
                        Budget::new(self.label(dx), cells, (n, valve_markers), 0.0, self.fluid.precision).check(&self.origin)?;
                        let s = crate::vessel::import::read_placed(&self.base_dir.join(&m.path), &m.import)?;
                        crate::vessel::import::wall_count_estimate(&s, dx, m.import.wall_layers)
                    }
                };
                (cells, wall)
            }
        };
        Ok(Budget::new(self.label(dx), cells, (n, valve_markers), wall, self.fluid.precision))
    }

    /// Build the assembly at spacing `dx` (module doc).
    fn build_with<T: crate::fluid::Real>(&self, dx: f64) -> Result<Assembly<T>> {
        let mut built = Vec::new();
        let (grid, vessel, placement, slices, probes) = match &self.mesh {
            None => {
                let grid = fsi::multigrid_friendly(Aorta::suggest_grid(&self.aorta, dx)?);
                let aorta = Aorta::new(&self.aorta, &grid)?;
                built.push(aorta.to_string());
                let vessel = aorta.vessel()?;
                let slices = aorta.slices().iter().map(|s| Slice::from_spec(s, 0.5 * dx)).collect::<std::result::Result<Vec<_>, _>>()?;
                let probes = aorta.probes().iter().map(|(n, x)| (n.to_string(), *x)).collect::<Vec<_>>();
                (grid, vessel, aorta.placement(), slices, probes)
            }
            Some(m) => {
                let n = [0, 1, 2].map(|a| (m.box_extent[a] / dx).round().max(1.0) as usize);
                let grid0 = crate::grid::Grid::new(n, dx, m.box_origin);
                let path = self.base_dir.join(&m.path);
                let vessel0 = crate::vessel::import::import_vessel(&path, &grid0, &m.import)?;
                // The pressure multigrid wants cell counts that are multiples of 8: grow the
                // box on the side of each axis that carries no port (the ports' faces stay
                // where the mesh meets them), then import onto the grown box.
                let ports = [&vessel0.lumen.inlet, &vessel0.lumen.outlet];
                let mut origin = m.box_origin;
                let mut n8 = n;
                for a in 0..3 {
                    let extra = fsi::round_up8(n[a]) - n[a];
                    if extra == 0 {
                        continue;
                    }
                    let (lo, hi) = (ports.iter().any(|p| p.axis == a && !p.high), ports.iter().any(|p| p.axis == a && p.high));
                    if lo && hi {
                        return Err(Error::Scene {
                            file: self.origin.clone(),
                            message: format!("`mesh.box_extent` gives {} cells along axis {a} at Δx = {dx} cm, with ports on both its faces; the pressure multigrid needs a multiple of 8 there, so choose that extent as a multiple of {} cm", n[a], 8.0 * dx),
                        });
                    }
                    n8[a] = n[a] + extra;
                    if hi {
                        origin[a] -= extra as f64 * dx;
                    }
                }
                let (grid, vessel) = if n8 == n {
                    (grid0, vessel0)
                } else {
                    built.push(format!("box grown from {}×{}×{} to {}×{}×{} cells on the faces without ports (multigrid)", n[0], n[1], n[2], n8[0], n8[1], n8[2]));
                    let g = crate::grid::Grid::new(n8, dx, origin);
                    // The surface is already read and in box coordinates: rebuild on the new grid
                    // without reading the file again.
                    (g, crate::vessel::import::vessel_from_surface(&vessel0.name, vessel0.surface, &g, &m.import)?)
                };
                let placement = placement_from(m).map_err(|msg| Error::Scene { file: self.origin.clone(), message: msg })?;
                let l = &vessel.lumen;
                let inward = |p: &crate::vessel::Patch, d: f64| {
                    let nrm = p.outward_normal();
                    [0, 1, 2].map(|k| p.centroid[k] - d * nrm[k])
                };
                let probes = vec![("P_LV".to_string(), inward(&l.inlet, 1.0)), ("P_Ao".to_string(), inward(&l.outlet, 0.5 * dx))];
                let mut slices = Vec::new();
                for sl in &m.slices {
                    let polygon = vessel.surface.section(sl.centre, sl.normal).ok_or_else(|| Error::Scene {
                        file: self.origin.clone(),
                        message: format!(
                            "`mesh.slices` `{}`: the plane through {:?} with normal {:?} has no closed section of the surface around that point; put the centre inside the lumen and the plane across it",
                            sl.name, sl.centre, sl.normal
                        ),
                    })?;
                    slices.push(Slice::new(&sl.name, sl.centre, sl.normal, polygon, 0.5 * dx)?);
                }
                built.push(format!("imported vessel {} with {} slice(s) from plane sections", path.display(), slices.len()));
                (grid, vessel, placement, slices, probes)
            }
        };
        built.push(grid.to_string());
        built.push(vessel.to_string());
        let lumen = &vessel.lumen;
        let side = |p: &crate::vessel::Patch| Side { axis: p.axis, high: p.high };
        // The paper's box has zero-pressure lower faces, fed only through the damped exterior
        // (a compliant target-point wall moves fluid there). A penalised wall is rigid and its
        // exterior damping (η = ρ/(4Δt)) is a porous medium, not a seal: with open faces the
        // outlet drains through it (measured: −530 ml/s backflow at the outlet in diastole and a
        // CFL stop at 0.175 s, Δx = 0.2). So with `wall = "penalty"` every face is a wall
        // except the two ports.
        let base = if vessel.wall.is_some() { BoundaryBuilder::paper(grid) } else { BoundaryBuilder::walls(grid) };
        let boundary = base
            .port(side(&lumen.inlet), "lv", PortKind::Inlet, fsi::patch_faces_predicate(&grid, &lumen.inlet))
            .port(side(&lumen.outlet), "aorta", PortKind::Outlet, fsi::patch_faces_predicate(&grid, &lumen.outlet))
            .build()?;
        built.push(boundary.to_string());
        let n = match self.valve.n {
            Some(n) => n,
            None => valve::n_for_dx(dx)?,
        };
        let v = valve::build(&self.valve.spec(n))?;
        built.push(v.to_string());
        let (mut leaflets, relaxed) = self.valve.leaflets(&v)?;
        if self.valve.start == ValveStart::Loaded {
            built.push("valve.start = \"loaded\": the leaflets start at the design's loaded equilibrium, where they overlap (no contact in that solve); the valve holds a diastolic load but will not open".into());
        }
        if relaxed.links > 0 {
            built.push(format!(
                "{} outer-layer leaflet links started at their family's largest mid-surface strain (rest lengths up to {:.1} % longer)",
                relaxed.links,
                100.0 * relaxed.max_lengthening
            ));
        }
        let mut scaffold = v.scaffold();
        placement.apply_structure(&mut leaflets);
        placement.apply_structure(&mut scaffold);
        built.push(placement.to_string());
        let mut structures = Vec::new();
        if let Some(w) = &vessel.wall {
            let c = self.mesh.as_ref().map_or(self.aorta.wall_face_clearance, |m| m.import.wall_face_clearance);
            crate::vessel::synthetic::check_face_clearance(c)?;
            let (w, dropped) = fsi::clip_targets(w, &grid, c * dx);
            if dropped > 0 {
                built.push(format!("{dropped} wall points within {c} Δx of a box face dropped (the box wall or a port is there)"));
            }
            structures.push(w);
        }
        structures.push(leaflets);
        structures.push(scaffold);
        for s in &structures {
            built.push(s.to_string());
        }
        let interior = lumen.mask.interior();
        let ib = fsi::immerse(grid, boundary, &self.fluid, Penalties::paper(), Some(&interior), &structures)?;
        let valve_ring = Some(Slice::valve_ring(&placement, valve::skeleton::RADIUS, 0.5 * dx)?);
        Ok(Assembly::new(self.name.clone(), ib, probes, slices, valve_ring, built))
    }
}

/// The valve placement of a `[mesh]` section: a proper rotation taking +z to the axis and +x to
/// the commissure direction (made perpendicular to the axis).
fn placement_from(m: &MeshSection) -> std::result::Result<Placement, String> {
    let nrm = |v: [f64; 3]| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    let a = m.valve_axis;
    let la = nrm(a);
    if !(la > 0.0) {
        return Err(format!("`mesh.valve_axis` = {a:?} must be a non-zero vector"));
    }
    let z = a.map(|c| c / la);
    let c = m.commissure_direction;
    let d = c[0] * z[0] + c[1] * z[1] + c[2] * z[2];
    let x0 = [c[0] - d * z[0], c[1] - d * z[1], c[2] - d * z[2]];
    let lx = nrm(x0);
    if !(lx > 1e-9) {
        return Err(format!("`mesh.commissure_direction` = {c:?} must not be parallel to the valve axis"));
    }
    let x = x0.map(|v| v / lx);
    let y = [z[1] * x[2] - z[2] * x[1], z[2] * x[0] - z[0] * x[2], z[0] * x[1] - z[1] * x[0]];
    Ok(Placement { rotation: [0, 1, 2].map(|i| [x[i], y[i], z[i]]), translation: m.annulus_centre })
}
