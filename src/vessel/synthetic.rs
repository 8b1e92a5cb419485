//! # A synthetic, anatomically sized aortic root and ascending aorta
//!
//! The lumen is a tube around a planar centreline c(s) (see [`super::centreline`]) with a
//! cross-section radius that depends on arc length and on the angle θ around the axis:
//!
//!     P(s, θ) = c(s) + ρ(s, θ)·(cos θ e₁(s) + sin θ e₂),
//!
//! Centreline pieces, from the inlet face (x+) to the outlet face (z+), heading φ measured from
//! +z toward −x (docs/method.md, "The aorta"):
//!
//! | piece | default | note |
//! | --- | --- | --- |
//! | inlet flow extender, straight, φ = 90° | 1 cm | meets the x+ face at a right angle |
//! | LVOT bend 90° → tilt | radius 1.6 cm | |
//! | straight LVOT | 1.2 cm | ends at the annulus |
//! | straight root, φ = tilt = 40° | 2.0 cm | valve axis = annulus normal; patient normal (−0.644, 0.008, 0.765) is 40° off vertical |
//! | ascending bend −55° | 4.5 cm | the patient's centreline turns ≈ 56° in the x–z plane |
//! | return to vertical, +15° | 1.5 cm | so the outlet extender can be vertical |
//! | outlet flow extender, straight, φ = 0 | 1 cm | meets the z+ face at a right angle |
//!
//! Annulus to outlet: 2.0 + 4.5 + 1.5 + 1.0 = 9.0 cm (the patient's ≈ 9 cm). Radius with
//! z = s − s_annulus and the smoothstep S(u) = 3u² − 2u³ (u clamped to [0, 1]):
//!
//! - LVOT: r_lvot = 1.1 cm (diameter 2.2; literature 2.0–2.4), blending to the annulus wall
//!   radius r_w = 1.25 + 0.1 cm over the last 0.8 cm: the 0.1 cm gap between the valve ring
//!   (r = 1.25 cm, the valve's) and the wall is where the valve's scaffold sits;
//! - root, 0 ≤ z ≤ h_stj = 2.0 cm (literature 1.8–2.1, above the 1.75 cm commissure tips):
//!   base r_w → r_stj = 1.4 cm (STJ diameter 2.8 ≈ 1.1 × annulus) by S(z/h_stj), plus three
//!   sinus bulges A·sin²(πz/h_stj)·|sin(3(θ − ψ)/2)|, zero at the commissures θ = ψ + 2πm/3 and
//!   largest on the cusps, with A set so that the maximum radius is r_sinus = 1.6 cm (sinus
//!   diameter 3.2; literature 3.0–3.4);
//! - ascending: r_stj → r_asc = 1.45 cm (diameter 2.9; literature 2.8–3.0) over 1 cm.
//!
//! ψ (`valve_rotation_deg`) turns the valve about its axis. The default 240° puts the right
//! coronary cusp (valve θ = 300°, see `valve`) on the greater curvature (−e₁), the usual
//! anatomy (RC anterior-right); it is a parameter because the authors' orientation is not
//! recorded (docs/method.md, "The aorta").
//!
//! Sampling: rings are placed at equal steps of the *largest* wall arc length
//! W(s) = ∫ max_θ |∂P/∂s| ds, and every ring has the same number of points, chosen from
//! max |∂P/∂θ|, so no neighbouring wall points are farther apart than the requested spacing.

use serde::{Deserialize, Serialize};

use super::centreline::Centreline;
use super::lumen::{build_lumen, Lumen};
use super::error::VesselError;
use super::{Placement, Result, Surface, Vessel, WallModel};
use crate::geometry::{norm, sub};
use crate::grid::Grid;
use crate::structure::{Structure, Target};

/// Every dimension of the synthetic aorta (cm, degrees). Defaults: module table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AortaParams {
    /// Valve annulus radius (cm): the valve's r = 1.25 (docs/method.md, "The valve").
    pub annulus_radius: f64,
    /// Radial gap between the valve ring and the vessel wall at the annulus (cm), for the
    /// valve's scaffold (≈ 0.12 cm there).
    pub annulus_wall_gap: f64,
    /// LVOT (inflow) radius (cm), literature diameter 2.0–2.4.
    pub lvot_radius: f64,
    /// Length over which the LVOT widens to the annulus (cm).
    pub lvot_taper_length: f64,
    /// Largest radius of the sinuses of Valsalva (cm), literature diameter 3.0–3.4.
    pub sinus_radius: f64,
    /// Height of the sinotubular junction above the nadirs (cm), literature 1.8–2.1.
    pub stj_height: f64,
    /// STJ radius (cm), literature diameter 2.6–2.9.
    pub stj_radius: f64,
    /// Tubular ascending aorta radius (cm), literature diameter 2.8–3.0.
    pub ascending_radius: f64,
    /// Length over which the STJ widens to the ascending radius (cm).
    pub ascending_taper_length: f64,
    /// Inlet flow extender (cm), straight and normal to the x+ face.
    pub inlet_extender_length: f64,
    /// Centreline radius of the LVOT bend (cm); must exceed the LVOT radius.
    pub lvot_bend_radius: f64,
    /// Straight LVOT before the annulus (cm).
    pub lvot_length: f64,
    /// Angle of the annulus normal from +z toward −x (degrees); patient ≈ 40.
    pub annulus_tilt_deg: f64,
    /// Straight root above the annulus, along the valve axis (cm).
    pub root_length: f64,
    /// Turn of the ascending aorta (degrees); patient ≈ 56.
    pub bend_deg: f64,
    /// Arc length of the ascending bend (cm).
    pub ascending_length: f64,
    /// Arc length of the bend back to vertical before the outlet extender (cm).
    pub return_length: f64,
    /// Outlet flow extender (cm), straight and normal to the z+ face.
    pub outlet_extender_length: f64,
    /// Rotation of the valve about its axis, ψ (degrees): valve θ = 0 points along
    /// cos ψ e₁ + sin ψ e₂.
    pub valve_rotation_deg: f64,
    /// Target-point wall or mask-only penalised wall.
    pub wall: WallModel,
    /// Layers of wall points, Δx/2 apart outward from the lumen surface.
    pub wall_layers: usize,
    /// Largest spacing of the wall points on each layer (in Δx). Default ½, the IB rule for a
    /// surface the fluid must not cross. Each point's target stiffness scales with the area it
    /// stands for, (spacing/½)², so the wall's stiffness per area does not change; a larger
    /// spacing is fewer markers (the wall is ¾ of them at Δx = 0.2 cm), a leakier wall. Valid:
    /// (0, 1].
    pub wall_spacing: f64,
    /// Target stiffness per wall point at Δx = 0.05 cm (dyn/cm), scaled by (Δx/0.05)² like the
    /// valve's targets. Default 1.165e5, the value of the authors' later scripts (indicative only;
    /// docs/method.md, "The aorta").
    pub wall_target_stiffness: f64,
    /// Wall points closer than this to a box face are dropped (in Δx): the face (a no-slip wall
    /// or a port) is there. Default ½: the outlet flow carries the rim of the wall along the
    /// extender, and at ¼ a rim point was carried out of the box (tricuspid beat, Δx = 0.2 cm).
    pub wall_face_clearance: f64,
    /// Clearance between the outermost wall layer and the box faces without patches (cm), for
    /// [`Aorta::suggest_grid`].
    pub box_margin: f64,
}

/// `wall_face_clearance` must lie in [0, 2.5] Δx (beyond 2.5 Δx the kernel no longer reaches the
/// face, so nothing is gained by dropping more of the wall).
pub fn check_face_clearance(c: f64) -> Result<()> {
    if c.is_finite() && (0.0..=2.5).contains(&c) {
        Ok(())
    } else {
        Err(VesselError::BadParameter { name: "wall_face_clearance", value: c, valid: "a fraction of Δx in [0, 2.5] (default 0.5)".into() })
    }
}

impl Default for AortaParams {
    fn default() -> Self {
        AortaParams {
            annulus_radius: 1.25,
            annulus_wall_gap: 0.1,
            lvot_radius: 1.1,
            lvot_taper_length: 0.8,
            sinus_radius: 1.6,
            stj_height: 2.0,
            stj_radius: 1.4,
            ascending_radius: 1.45,
            ascending_taper_length: 1.0,
            inlet_extender_length: 1.0,
            lvot_bend_radius: 1.6,
            lvot_length: 1.2,
            annulus_tilt_deg: 40.0,
            root_length: 2.0,
            bend_deg: 55.0,
            ascending_length: 4.5,
            return_length: 1.5,
            outlet_extender_length: 1.0,
            valve_rotation_deg: 240.0,
            wall: WallModel::Targets,
            wall_layers: 2,
            wall_spacing: 0.5,
            wall_target_stiffness: 1.165e5,
            wall_face_clearance: 0.5,
            box_margin: 0.3,
        }
    }
}

/// A planar slice normal to the vessel axis, for the metrics.
#[derive(Debug, Clone, PartialEq)]
pub struct SliceSpec {
    pub name: String,
    /// Arc length along the centreline (cm).
    pub s: f64,
    pub centre: [f64; 3],
    /// Unit normal, downstream.
    pub normal: [f64; 3],
    /// The lumen's cross-section polygon in the slice plane (cm).
    pub polygon: Vec<[f64; 3]>,
    /// Unit direction of the greater curvature in the slice plane ([`Aorta::greater_curvature`]).
    pub greater_curvature: [f64; 3],
}

impl AortaParams {
    /// Parse from TOML (strict: unknown keys are an error listing the valid ones).
    pub fn from_toml(text: &str) -> Result<AortaParams> {
        let p: AortaParams = toml::from_str(text)
            .map_err(|e| VesselError::Mesh { path: "aorta parameters".into(), message: e.to_string() })?;
        p.validate()?;
        Ok(p)
    }

    pub fn validate(&self) -> Result<()> {
        let pos = |name: &'static str, v: f64| -> Result<()> {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(VesselError::BadParameter { name, value: v, valid: "a positive length in cm".into() })
            }
        };
        pos("annulus_radius", self.annulus_radius)?;
        pos("lvot_radius", self.lvot_radius)?;
        pos("lvot_taper_length", self.lvot_taper_length)?;
        pos("stj_height", self.stj_height)?;
        pos("stj_radius", self.stj_radius)?;
        pos("ascending_radius", self.ascending_radius)?;
        pos("ascending_taper_length", self.ascending_taper_length)?;
        pos("inlet_extender_length", self.inlet_extender_length)?;
        pos("outlet_extender_length", self.outlet_extender_length)?;
        pos("lvot_length", self.lvot_length)?;
        pos("root_length", self.root_length)?;
        pos("ascending_length", self.ascending_length)?;
        pos("return_length", self.return_length)?;
        pos("lvot_bend_radius", self.lvot_bend_radius)?;
        if !(self.wall_target_stiffness.is_finite() && self.wall_target_stiffness > 0.0) {
            return Err(VesselError::BadParameter { name: "wall_target_stiffness", value: self.wall_target_stiffness, valid: "a positive stiffness in dyn/cm per wall point at Δx = 0.05 cm (default 1.165e5)".into() });
        }
        check_face_clearance(self.wall_face_clearance)?;
        if !(self.wall_spacing.is_finite() && self.wall_spacing > 0.0 && self.wall_spacing <= 1.0) {
            return Err(VesselError::BadParameter {
                name: "wall_spacing",
                value: self.wall_spacing,
                valid: "a fraction of Δx in (0, 1] (default 0.5: the IB rule for a surface the fluid must not cross)".into(),
            });
        }
        if !(self.annulus_wall_gap.is_finite() && self.annulus_wall_gap >= 0.0) {
            return Err(VesselError::BadParameter {
                name: "annulus_wall_gap",
                value: self.annulus_wall_gap,
                valid: "≥ 0 cm".into(),
            });
        }
        if !(self.box_margin.is_finite() && self.box_margin >= 0.0) {
            return Err(VesselError::BadParameter {
                name: "box_margin",
                value: self.box_margin,
                valid: "≥ 0 cm".into(),
            });
        }
        // The sinotubular junction and the slices above it lie on the centreline between the
        // annulus and the outlet extender.
        let above = self.root_length + self.ascending_length + self.return_length;
        if self.stj_height >= above {
            return Err(VesselError::BadParameter {
                name: "stj_height",
                value: self.stj_height,
                valid: format!("below {above} cm, the centreline from the annulus to the outlet extender (root_length + ascending_length + return_length)"),
            });
        }
        let rw = self.annulus_radius + self.annulus_wall_gap;
        let mid = 0.5 * (rw + self.stj_radius);
        if !(self.sinus_radius >= mid) {
            return Err(VesselError::BadParameter {
                name: "sinus_radius",
                value: self.sinus_radius,
                valid: format!("≥ {mid:.4} cm, the mean of the annulus wall radius and the STJ radius"),
            });
        }
        if self.lvot_taper_length
            > self.lvot_length + self.lvot_bend_radius * (90.0 - self.annulus_tilt_deg).to_radians()
        {
            return Err(VesselError::BadParameter {
                name: "lvot_taper_length",
                value: self.lvot_taper_length,
                valid: "no longer than the LVOT (bend + straight)".into(),
            });
        }
        if !(self.lvot_bend_radius > self.lvot_radius.max(rw)) {
            return Err(VesselError::BadParameter {
                name: "lvot_bend_radius",
                value: self.lvot_bend_radius,
                valid: format!(
                    "> {:.4} cm, the largest LVOT radius (else the inner wall folds over)",
                    self.lvot_radius.max(rw)
                ),
            });
        }
        if !(self.annulus_tilt_deg >= 0.0 && self.annulus_tilt_deg < 90.0) {
            return Err(VesselError::BadParameter {
                name: "annulus_tilt_deg",
                value: self.annulus_tilt_deg,
                valid: "[0, 90) degrees".into(),
            });
        }
        if !(self.bend_deg >= 0.0 && self.bend_deg <= 120.0) {
            return Err(VesselError::BadParameter {
                name: "bend_deg",
                value: self.bend_deg,
                valid: "[0, 120] degrees".into(),
            });
        }
        let rmax = self.sinus_radius.max(self.ascending_radius).max(self.stj_radius);
        let kmax = (self.bend_deg.to_radians() / self.ascending_length)
            .max((self.bend_deg - self.annulus_tilt_deg).abs().to_radians() / self.return_length);
        if kmax * rmax >= 1.0 {
            return Err(VesselError::BadParameter {
                name: "ascending_length",
                value: self.ascending_length,
                valid: format!("long enough that the bend radius exceeds the vessel radius {rmax:.3} cm"),
            });
        }
        if !self.valve_rotation_deg.is_finite() {
            return Err(VesselError::BadParameter {
                name: "valve_rotation_deg",
                value: self.valve_rotation_deg,
                valid: "a finite angle".into(),
            });
        }
        if self.wall_layers == 0 && self.wall == WallModel::Targets {
            return Err(VesselError::BadParameter {
                name: "wall_layers",
                value: 0.0,
                valid: "≥ 1 for the target-point wall".into(),
            });
        }
        Ok(())
    }
}

fn smooth(u: f64) -> f64 {
    let u = u.clamp(0.0, 1.0);
    u * u * (3.0 - 2.0 * u)
}

/// The synthetic aorta placed in a box: x+ face through the inlet end, z+ face through the
/// outlet end, centred in y.
#[derive(Debug, Clone)]
pub struct Aorta {
    pub params: AortaParams,
    pub centreline: Centreline,
    pub grid: Grid,
    /// Arc length of the annulus (cm).
    pub s_annulus: f64,
    /// Shift from the construction frame (inlet centre at the origin) to the box.
    offset: [f64; 3],
}

impl Aorta {
    fn centreline(p: &AortaParams) -> (Centreline, f64) {
        let tilt = p.annulus_tilt_deg.to_radians();
        let bend = p.bend_deg.to_radians();
        let lvot_turn = tilt - std::f64::consts::FRAC_PI_2;
        let pieces = [
            (p.inlet_extender_length, 0.0),
            (p.lvot_bend_radius * lvot_turn.abs(), lvot_turn),
            (p.lvot_length, 0.0),
            (p.root_length, 0.0),
            (p.ascending_length, -bend),
            (p.return_length, bend - tilt),
            (p.outlet_extender_length, 0.0),
        ];
        let c = Centreline::from_turns([0.0; 3], std::f64::consts::FRAC_PI_2, &pieces);
        let s_annulus = c.pieces[3].s0;
        (c, s_annulus)
    }

    /// The smallest box at spacing `h` that holds the aorta with `box_margin` clearance, the
    /// inlet on its x+ face and the outlet on its z+ face.
    pub fn suggest_grid(params: &AortaParams, h: f64) -> Result<Grid> {
        params.validate()?;
        if !(h.is_finite() && h > 0.0) {
            return Err(VesselError::BadParameter { name: "h", value: h, valid: "a positive cell size in cm".into() });
        }
        let (c, sa) = Self::centreline(params);
        let probe = Aorta {
            params: params.clone(),
            centreline: c,
            grid: Grid::new([1, 1, 1], h, [0.0; 3]),
            s_annulus: sa,
            offset: [0.0; 3],
        };
        let outer = h * 0.5 * (params.wall_layers.max(1) - 1) as f64;
        let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
        let ns = (probe.centreline.length() / (0.25 * h)).ceil() as usize;
        for i in 0..=ns {
            let s = probe.centreline.length() * i as f64 / ns as f64;
            for j in 0..180 {
                let th = j as f64 * std::f64::consts::TAU / 180.0;
                let p = probe.local_point(s, th, outer);
                for a in 0..3 {
                    lo[a] = lo[a].min(p[a]);
                    hi[a] = hi[a].max(p[a]);
                }
            }
        }
        let m = params.box_margin + 2.0 * h;
        let top = probe.centreline.position(probe.centreline.length())[2];
        let n0 = ((0.0 - (lo[0] - m)) / h).ceil() as usize;
        let half_y = hi[1].max(-lo[1]) + m;
        let n1 = 2 * (half_y / h).ceil() as usize;
        let n2 = ((top - (lo[2] - m)) / h).ceil() as usize;
        Ok(Grid::new([n0, n1, n2], h, [-(n0 as f64) * h, -(n1 as f64) * h / 2.0, top - n2 as f64 * h]))
    }

    /// The box (cells per axis, before rounding for the multigrid) and the number of wall
    /// points a build at spacing `h` implies, from a fixed number of samples along and around
    /// the centreline, so its cost depends neither on `h` nor on the aorta's size: the input of
    /// the scene's memory budget, computed before anything is allocated. The box is the one
    /// [`Aorta::suggest_grid`] gives, sampled more coarsely (it may be a cell smaller); the wall
    /// count is [`Aorta::wall_structure`]'s rings × points per ring × layers, with the ring
    /// length and the perimeter measured at the fixed sampling. Counts are f64: an absurd
    /// aorta gives an absurd but finite figure, never an overflow.
    pub fn estimate(params: &AortaParams, h: f64) -> Result<([f64; 3], f64)> {
        params.validate()?;
        if !(h.is_finite() && h > 0.0) {
            return Err(VesselError::BadParameter { name: "h", value: h, valid: "a positive cell size in cm".into() });
        }
        let (c, sa) = Self::centreline(params);
        let probe = Aorta { params: params.clone(), centreline: c, grid: Grid::new([1, 1, 1], h, [0.0; 3]), s_annulus: sa, offset: [0.0; 3] };
        let len = probe.centreline.length();
        let outer = h * 0.5 * (params.wall_layers.max(1) - 1) as f64;
        let (ns, nth) = (2000usize, 72usize);
        let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
        let mut ring_length: f64 = 0.0;
        let mut along = vec![0.0f64; nth];
        let mut prev: Vec<[f64; 3]> = Vec::new();
        let mut perimeter_rate: f64 = 0.0;
        for i in 0..=ns {
            let s = len * i as f64 / ns as f64;
            let ring: Vec<[f64; 3]> = (0..nth).map(|j| probe.local_point(s, j as f64 * std::f64::consts::TAU / nth as f64, 0.0)).collect();
            for j in 0..nth {
                let p = probe.local_point(s, j as f64 * std::f64::consts::TAU / nth as f64, outer);
                for a in 0..3 {
                    lo[a] = lo[a].min(p[a]);
                    hi[a] = hi[a].max(p[a]);
                }
                if let Some(q) = prev.get(j) {
                    along[j] += norm(sub(ring[j], *q));
                }
                let next = ring[(j + 1) % nth];
                perimeter_rate = perimeter_rate.max(norm(sub(next, ring[j])) * nth as f64);
            }
            prev = ring;
        }
        for a in along {
            ring_length = ring_length.max(a);
        }
        let m = params.box_margin + 2.0 * h;
        let top = probe.centreline.position(len)[2];
        let cells = [(-(lo[0] - m) / h).ceil(), 2.0 * ((hi[1].max(-lo[1]) + m) / h).ceil(), ((top - (lo[2] - m)) / h).ceil()];
        let wall = match params.wall {
            WallModel::Penalty => 0.0,
            WallModel::Targets => {
                let sp = params.wall_spacing * h;
                params.wall_layers as f64 * ((ring_length / sp).ceil() + 1.0) * (perimeter_rate / sp).ceil().max(12.0)
            }
        };
        Ok((cells, wall))
    }

    /// Place the aorta in `grid`: the inlet end on the x+ face, the outlet end on the z+ face,
    /// centred in y. Fails if any part of it leaves the box.
    pub fn new(params: &AortaParams, grid: &Grid) -> Result<Aorta> {
        params.validate()?;
        if grid.n.contains(&0) || !(grid.h.is_finite() && grid.h > 0.0) {
            return Err(VesselError::DoesNotFit {
                what: "the grid has no cells or a non-positive h".into(),
                grid: grid.to_string(),
            });
        }
        let (c, sa) = Self::centreline(params);
        let e = grid.extent();
        let top = c.position(c.length())[2];
        let offset = [grid.origin[0] + e[0], grid.origin[1] + 0.5 * e[1], grid.origin[2] + e[2] - top];
        let a = Aorta { params: params.clone(), centreline: c, grid: *grid, s_annulus: sa, offset };
        // Fit check on the outermost layer: inside the box, and clear of the faces (by 2h)
        // except the two patch faces.
        let outer = grid.h * 0.5 * (params.wall_layers.max(1) - 1) as f64;
        let len = a.centreline.length();
        let ns = (len / (0.5 * grid.h)).ceil() as usize;
        for i in 0..=ns {
            let s = len * i as f64 / ns as f64;
            for j in 0..120 {
                let p = a.point(s, j as f64 * std::f64::consts::TAU / 120.0, outer);
                for ax in 0..3 {
                    let lo = grid.origin[ax];
                    let hi = lo + e[ax];
                    let tol = 1e-9 * (1.0 + hi.abs());
                    let clear = 2.0 * grid.h;
                    let ok_lo = p[ax] >= lo + clear;
                    let ok_hi = p[ax] <= hi - clear || ((ax == 0 || ax == 2) && p[ax] <= hi + tol);
                    if !(ok_lo && ok_hi) {
                        return Err(VesselError::DoesNotFit {
                            what: format!(
                                "wall point ({:.3}, {:.3}, {:.3}) cm at s = {s:.3} cm is within {clear} cm (2h) of, or beyond, a box face along {}; Aorta::suggest_grid gives a box that fits",
                                p[0], p[1], p[2], ["x", "y", "z"][ax]
                            ),
                            grid: grid.to_string(),
                        });
                    }
                }
            }
        }
        Ok(a)
    }

    fn wall_radius(&self) -> f64 {
        self.params.annulus_radius + self.params.annulus_wall_gap
    }

    /// Lumen radius ρ(s, θ) (cm).
    pub fn radius(&self, s: f64, theta: f64) -> f64 {
        let p = &self.params;
        let rw = self.wall_radius();
        let z = s - self.s_annulus;
        if z < 0.0 {
            let u = (z + p.lvot_taper_length) / p.lvot_taper_length;
            return p.lvot_radius + (rw - p.lvot_radius) * smooth(u);
        }
        if z <= p.stj_height {
            let base = rw + (p.stj_radius - rw) * smooth(z / p.stj_height);
            let amp = p.sinus_radius - 0.5 * (rw + p.stj_radius);
            let psi = p.valve_rotation_deg.to_radians();
            let sz = (std::f64::consts::PI * z / p.stj_height).sin();
            return base + amp * sz * sz * (1.5 * (theta - psi)).sin().abs();
        }
        p.stj_radius + (p.ascending_radius - p.stj_radius) * smooth((z - p.stj_height) / p.ascending_taper_length)
    }

    fn local_point(&self, s: f64, theta: f64, extra: f64) -> [f64; 3] {
        let c = self.centreline.position(s);
        let (e1, e2, _) = self.centreline.frame(s);
        let r = self.radius(s, theta) + extra;
        let (sn, cs) = theta.sin_cos();
        [0, 1, 2].map(|k| c[k] + r * (cs * e1[k] + sn * e2[k]))
    }

    /// A wall point in the box, `extra` cm radially outside the lumen surface.
    pub fn point(&self, s: f64, theta: f64, extra: f64) -> [f64; 3] {
        let p = self.local_point(s, theta, extra);
        [p[0] + self.offset[0], p[1] + self.offset[1], p[2] + self.offset[2]]
    }

    /// Centreline position in the box.
    pub fn centre(&self, s: f64) -> [f64; 3] {
        let p = self.centreline.position(s);
        [p[0] + self.offset[0], p[1] + self.offset[1], p[2] + self.offset[2]]
    }

    /// Ring arc lengths and the number of points per ring for wall spacing ≤ `spacing`.
    pub fn sampling(&self, spacing: f64) -> (Vec<f64>, usize) {
        let len = self.centreline.length();
        let nf = ((len / (0.25 * spacing.min(0.04))).ceil() as usize).max(8);
        let nth = 96;
        let mut w = vec![0.0; nf + 1];
        let mut max_dth: f64 = 0.0;
        for i in 0..nf {
            let (s0, s1) = (len * i as f64 / nf as f64, len * (i + 1) as f64 / nf as f64);
            let mut m: f64 = 0.0;
            for j in 0..nth {
                let th = j as f64 * std::f64::consts::TAU / nth as f64;
                m = m.max(norm(sub(self.local_point(s1, th, 0.0), self.local_point(s0, th, 0.0))));
            }
            w[i + 1] = w[i] + m;
        }
        // Angular spacing: finest angular sampling of the largest |∂P/∂θ|.
        let nfth = 1440;
        for i in (0..=nf).step_by((nf / 400).max(1)) {
            let s = len * i as f64 / nf as f64;
            let mut prev = self.local_point(s, 0.0, 0.0);
            for j in 1..=nfth {
                let p = self.local_point(s, j as f64 * std::f64::consts::TAU / nfth as f64, 0.0);
                max_dth = max_dth.max(norm(sub(p, prev)) * nfth as f64);
                prev = p;
            }
        }
        let n_rings = ((w[nf] / spacing).ceil() as usize).max(1);
        let mut rings = Vec::with_capacity(n_rings + 1);
        let mut i = 0;
        for r in 0..=n_rings {
            let target = w[nf] * r as f64 / n_rings as f64;
            while i < nf - 1 && w[i + 1] < target {
                i += 1;
            }
            let f = if w[i + 1] > w[i] { ((target - w[i]) / (w[i + 1] - w[i])).clamp(0.0, 1.0) } else { 0.0 };
            rings.push(len * (i as f64 + f) / nf as f64);
        }
        rings[0] = 0.0;
        rings[n_rings] = len;
        let n_theta = ((max_dth / spacing).ceil() as usize).max(12);
        (rings, n_theta)
    }

    /// The lumen surface, open at the inlet (`loops[0]`) and the outlet (`loops[1]`), with no
    /// neighbouring vertices farther apart than `spacing`; normals point out of the lumen.
    pub fn surface(&self, spacing: f64) -> Surface {
        let (rings, nt) = self.sampling(spacing);
        let mut points = Vec::with_capacity(rings.len() * nt);
        for &s in &rings {
            for j in 0..nt {
                points.push(self.point(s, j as f64 * std::f64::consts::TAU / nt as f64, 0.0));
            }
        }
        let mut triangles = Vec::with_capacity(2 * (rings.len() - 1) * nt);
        for i in 0..rings.len() - 1 {
            for j in 0..nt {
                let a = (i * nt + j) as u32;
                let b = (i * nt + (j + 1) % nt) as u32;
                let c = ((i + 1) * nt + j) as u32;
                let d = ((i + 1) * nt + (j + 1) % nt) as u32;
                triangles.push([a, b, c]);
                triangles.push([b, d, c]);
            }
        }
        let last = rings.len() - 1;
        // Loops in the orientation of their triangles' boundary edges: the inlet ring runs in
        // +θ (edge a → b of the first row), the outlet ring in −θ (edge d → c of the last row).
        let inlet: Vec<u32> = (0..nt as u32).collect();
        let outlet: Vec<u32> = (0..nt).rev().map(|j| (last * nt + j) as u32).collect();
        Surface { points, triangles, loops: vec![inlet, outlet] }
    }

    /// The wall as target points: `wall_layers` layers, Δx/2 apart, spacing ≤ `wall_spacing`·Δx
    /// on each, target stiffness `wall_target_stiffness`·(Δx/0.05)²·(`wall_spacing`/½)².
    pub fn wall_structure(&self) -> Structure {
        let h = self.grid.h;
        let spacing = self.params.wall_spacing;
        let (rings, nt) = self.sampling(spacing * h);
        let k = self.params.wall_target_stiffness * (h / 0.05).powi(2) * (spacing / 0.5).powi(2);
        let mut st = Structure { name: "aorta".into(), ..Default::default() };
        for l in 0..self.params.wall_layers {
            for &s in &rings {
                for j in 0..nt {
                    let p = self.point(s, j as f64 * std::f64::consts::TAU / nt as f64, 0.5 * h * l as f64);
                    st.targets.push(Target { point: st.points.len() as u32, position: p, stiffness: k });
                    st.points.push(p);
                }
            }
        }
        st
    }

    /// Interior mask and patches, from the surface sampled at h/2.
    pub fn lumen(&self) -> Result<Lumen> {
        build_lumen(&self.grid, &self.surface(0.5 * self.grid.h), 0, 1)
    }

    /// Surface, wall (per [`WallModel`]) and lumen.
    pub fn vessel(&self) -> Result<Vessel> {
        let surface = self.surface(0.5 * self.grid.h);
        let lumen = build_lumen(&self.grid, &surface, 0, 1)?;
        let wall = match self.params.wall {
            WallModel::Targets => Some(self.wall_structure()),
            WallModel::Penalty => None,
        };
        Ok(Vessel { name: "synthetic aorta".into(), surface, wall, lumen })
    }

    /// The valve-frame → box map: valve axis along the root's axis (the annulus normal),
    /// annulus centre at the root's centreline point, valve θ = 0 along cos ψ e₁ + sin ψ e₂, so
    /// the commissures (θ = 0, 2π/3, 4π/3) sit where the sinus bulges vanish.
    pub fn placement(&self) -> Placement {
        let (e1, e2, t) = self.centreline.frame(self.s_annulus);
        let psi = self.params.valve_rotation_deg.to_radians();
        let (sn, cs) = psi.sin_cos();
        let d0 = [0, 1, 2].map(|k| cs * e1[k] + sn * e2[k]);
        let d1 = [0, 1, 2].map(|k| -sn * e1[k] + cs * e2[k]);
        let rotation = [0, 1, 2].map(|i| [d0[i], d1[i], t[i]]);
        Placement { rotation, translation: self.centre(self.s_annulus) }
    }

    /// Pressure probe points (docs/method.md, "What is measured"): P_LV on the centreline 1 cm
    /// inside the inlet (downstream of the inlet extender), P_Ao on the centreline half a cell
    /// inside the outlet.
    pub fn probes(&self) -> [(&'static str, [f64; 3]); 2] {
        let len = self.centreline.length();
        [("P_LV", self.centre(1.0f64.min(len))), ("P_Ao", self.centre(len - 0.5 * self.grid.h))]
    }

    /// The direction of the greater curvature at arc length `s`: in the bend's plane (x–z),
    /// normal to the centreline, away from the ascending bend's centre of curvature. The
    /// centreline frame is (e₁, e₂, t) with t = (−sin φ, 0, cos φ) for heading φ, so
    /// dt/ds = −φ′ e₁: the ascending bend turns φ by −bend_deg (φ′ < 0), its centre lies along
    /// +e₁, and the greater curvature is −e₁. One direction for every slice, carried along the
    /// centreline, so S1…S5 share a side.
    pub fn greater_curvature(&self, s: f64) -> [f64; 3] {
        self.centreline.frame(s).0.map(|c| -c)
    }

    /// The five slices S1…S5 normal to the axis: annulus, STJ, then three in the ascending
    /// aorta at ¼, ½, ¾ of the way from the STJ to the outlet extender.
    pub fn slices(&self) -> Vec<SliceSpec> {
        let p = &self.params;
        let s_stj = self.s_annulus + p.stj_height;
        let s_ext = self.centreline.length() - p.outlet_extender_length;
        let mut ss = vec![("S1 annulus".to_string(), self.s_annulus), ("S2 sinotubular junction".to_string(), s_stj)];
        for (i, f) in [0.25, 0.5, 0.75].iter().enumerate() {
            ss.push((format!("S{} ascending", i + 3), s_stj + f * (s_ext - s_stj)));
        }
        ss.into_iter()
            .map(|(name, s)| {
                let n = 256;
                let polygon = (0..n).map(|j| self.point(s, j as f64 * std::f64::consts::TAU / n as f64, 0.0)).collect();
                SliceSpec { name, s, centre: self.centre(s), normal: self.centreline.frame(s).2, polygon, greater_curvature: self.greater_curvature(s) }
            })
            .collect()
    }
}

impl std::fmt::Display for Aorta {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let p = &self.params;
        write!(
            f,
            "synthetic aorta: {:.2} cm centreline, annulus r = {} cm (+{} gap), sinus r = {} cm, STJ r = {} cm at {} cm, ascending r = {} cm, {}° bend; in {}",
            self.centreline.length(),
            p.annulus_radius,
            p.annulus_wall_gap,
            p.sinus_radius,
            p.stj_radius,
            p.stj_height,
            p.ascending_radius,
            p.bend_deg,
            self.grid
        )
    }
}
