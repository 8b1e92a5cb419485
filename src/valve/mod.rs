//! # The design-based aortic valve
//!
//! (Kaiser, Shad, Hiesinger, Marsden, BMMB 2021; docs/method.md, "The valve".)
//!
//! Pipeline, each step a module:
//!
//! 1. [`skeleton`] — the (j, k) lattice, annulus, commissure posts, initial guess;
//! 2. [`loaded`] — the closed equilibrium under p = 60 mmHg with the decreasing-tension law,
//!    Newton with an analytic sparse Jacobian (faer LU), pressure continuation;
//! 3. [`reference`] — rest length R = L/(1 + ε*) and κ = t/(e^{λε*} − 1) per link;
//! 4. [`open`] — the open (FSI initial) configuration with the exponential law;
//! 5. [`fusion`] — the bicuspid variants: half of two leaflets' free edges fused; and
//!    [`fusion::solve_closed`], any valve's closed state under the load through its material
//!    (for the tricuspid valve it returns the designed loaded shape — the end-to-end check);
//! 6. [`layers`] — three layers over 0.044 cm, cross-layer springs, target points, the scaffold
//!    (docs/method.md, "The valve"); [`pictures`] — VTK polydata and PNG pictures.
//!
//! ## Cusp naming convention (valve frame)
//!
//! Valve frame: axis +z points downstream (ventricle → aorta), cusp nadirs at z = 0, θ measured
//! counter-clockwise seen from +z (i.e. from the aorta looking into the ventricle, the
//! surgeon's view). Commissures at θ = 0, 2π/3, 4π/3. Leaflet m spans θ ∈ (2πm/3, 2π(m+1)/3):
//!
//! | leaflet | θ centre | cusp | commissure at its lower-θ edge |
//! | --- | --- | --- | --- |
//! | 0 | π/3  (60°)  | LC (left coronary)  | θ = 0: RC/LC |
//! | 1 | π    (180°) | NC (non-coronary)   | θ = 2π/3: LC/NC |
//! | 2 | 5π/3 (300°) | RC (right coronary) | θ = 4π/3: NC/RC |
//!
//! Seen from the aorta with the patient's anterior up, the anatomical order clockwise is
//! RC → NC → LC (RC anterior, NC right-posterior, LC left-posterior), which is LC → NC → RC
//! counter-clockwise: the table above. A placement in the patient must therefore be a proper
//! rotation (no mirror) taking +z to the downstream valve axis and turning the valve about its
//! axis so that leaflet 0's centre (θ = 60°) faces the left coronary ostium and leaflet 2's
//! (θ = 300°) the right coronary ostium. The variants fuse the commissure between the named
//! cusps: `FusedLcRc` → θ = 0, `FusedNcLc` → θ = 2π/3, `FusedRcNc` → θ = 4π/3. The cusp labels
//! never move in the valve frame, so one placement rotation serves all four valves. (The
//! authors instead fused one commissure and rotated the whole valve by c·2π/3; which c was
//! which pair is not recorded; docs/method.md, "The valve": fusion.)

mod error;
pub use error::ValveError;
pub mod fusion;
pub mod layers;
pub mod loaded;
pub mod open;
pub mod pictures;
pub mod reference;
pub mod skeleton;

use serde::{Deserialize, Serialize};

use crate::structure::{Family, Structure};
pub use layers::{LayerParams, Scaffold};
pub use loaded::{NewtonOptions, SolveStats};
pub use reference::Material;
pub use skeleton::{n_for_dx, Lattice};



/// Which valve: the tricuspid valve or one of the three bicuspid fusions (named by the fused
/// cusps; see the module doc for where each commissure lies).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Variant {
    Tricuspid,
    /// Left and right coronary cusps fused (commissure at θ = 0).
    FusedLcRc,
    /// Right and non-coronary cusps fused (commissure at θ = 4π/3).
    FusedRcNc,
    /// Non- and left coronary cusps fused (commissure at θ = 2π/3).
    FusedNcLc,
}

impl Variant {
    pub const ALL: [Variant; 4] = [Variant::Tricuspid, Variant::FusedLcRc, Variant::FusedRcNc, Variant::FusedNcLc];

    /// The fused commissure index c (θ = 2πc/3), None for the tricuspid valve.
    pub fn fused_commissure(&self) -> Option<usize> {
        match self {
            Variant::Tricuspid => None,
            Variant::FusedLcRc => Some(0),
            Variant::FusedNcLc => Some(1),
            Variant::FusedRcNc => Some(2),
        }
    }

    pub fn name(&self) -> &'static str {
        match self {
            Variant::Tricuspid => "tricuspid",
            Variant::FusedLcRc => "fused_lc_rc",
            Variant::FusedRcNc => "fused_rc_nc",
            Variant::FusedNcLc => "fused_nc_lc",
        }
    }
}

impl std::fmt::Display for Variant {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// The anatomical cusp of each leaflet index (valve-frame convention of the module doc).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Cusp {
    LeftCoronary,
    NonCoronary,
    RightCoronary,
}

impl Cusp {
    /// Cusp of leaflet m (0, 1, 2).
    pub fn of_leaflet(m: usize) -> Cusp {
        match m % 3 {
            0 => Cusp::LeftCoronary,
            1 => Cusp::NonCoronary,
            _ => Cusp::RightCoronary,
        }
    }

    /// Angle (rad) of the cusp centre in the valve frame.
    pub fn centre_angle(&self) -> f64 {
        let m = match self {
            Cusp::LeftCoronary => 0.0,
            Cusp::NonCoronary => 1.0,
            Cusp::RightCoronary => 2.0,
        };
        (2.0 * m + 1.0) * std::f64::consts::PI / 3.0
    }
}

/// What to build. Defaults are the paper's (docs/method.md, "The valve").
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ValveSpec {
    pub variant: Variant,
    /// Points around the annulus N (multiple of 3, N/3 a power of two); see [`n_for_dx`].
    pub n: usize,
    /// Load pressure of the closed equilibrium (dyn/cm²); 60 mmHg.
    pub load_pressure: f64,
    /// Prescribed loaded strains ε* (circumferential, radial).
    pub strain_circ: f64,
    pub strain_rad: f64,
    /// Exponential rates λ (circumferential, radial), May-Newman 2009 fits.
    pub rate_circ: f64,
    pub rate_rad: f64,
    /// Leaflet layers and total thickness (cm).
    pub layers: usize,
    pub thickness: f64,
    /// Radial layers of the scaffold.
    pub scaffold_layers: usize,
    /// Newton tolerance on ‖F‖₂ (dyn).
    pub tol: f64,
    /// Bending stiffness of the leaflets (dyn/cm) at N = 192, scaled by 192/N and divided among
    /// the layers: each layer's fibre lines carry bends k_b = bending·(192/N)/layers on every
    /// three consecutive points (`layers` module doc). 0 (the paper's runs) has none.
    pub bending: f64,
}

impl Default for ValveSpec {
    fn default() -> Self {
        ValveSpec {
            variant: Variant::Tricuspid,
            n: 192,
            load_pressure: 60.0 * lpn::units::MMHG,
            strain_circ: 0.15,
            strain_rad: 0.54,
            rate_circ: 57.456509400487398,
            rate_rad: 22.397200094241359,
            layers: 3,
            thickness: 0.044,
            scaffold_layers: 7,
            tol: 1e-3,
            bending: 0.0,
        }
    }
}

impl ValveSpec {
    pub fn new(variant: Variant, n: usize) -> ValveSpec {
        ValveSpec { variant, n, ..Default::default() }
    }

    /// The spec for a fluid spacing Δx (cm): N from [`n_for_dx`].
    pub fn for_dx(variant: Variant, dx: f64) -> Result<ValveSpec, ValveError> {
        Ok(ValveSpec::new(variant, n_for_dx(dx)?))
    }

    /// Checks every parameter; names the bad one and what would be valid.
    pub fn validate(&self) -> Result<Lattice, ValveError> {
        let lat = Lattice::new(self.n)?;
        let pos = |name: &'static str, v: f64, valid: &str| -> Result<(), ValveError> {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(ValveError::BadParameter { name, value: v, valid: valid.into() })
            }
        };
        pos("load_pressure", self.load_pressure, "a finite pressure > 0 dyn/cm² (60 mmHg = 79993 dyn/cm²)")?;
        pos("strain_circ", self.strain_circ, "a finite strain > 0 (paper: 0.15)")?;
        pos("strain_rad", self.strain_rad, "a finite strain > 0 (paper: 0.54)")?;
        pos("rate_circ", self.rate_circ, "a finite rate > 0 (paper: 57.4565)")?;
        pos("rate_rad", self.rate_rad, "a finite rate > 0 (paper: 22.3972)")?;
        pos("thickness", self.thickness, "a finite thickness > 0 cm (paper: 0.044)")?;
        pos("tol", self.tol, "a finite tolerance > 0 dyn (paper: 1e-3)")?;
        if !(self.bending.is_finite() && self.bending >= 0.0) {
            return Err(ValveError::BadParameter {
                name: "bending",
                value: self.bending,
                valid: "a finite stiffness ≥ 0 dyn/cm (0: no bending, as in the paper's runs; 1e4 is the later designs' value)".into(),
            });
        }
        if self.strain_circ > 2.0 || self.strain_rad > 2.0 {
            return Err(ValveError::BadParameter {
                name: "strain",
                value: self.strain_circ.max(self.strain_rad),
                valid: "strains ≤ 2 (paper: 0.15 and 0.54)".into(),
            });
        }
        if self.layers == 0 || self.layers > 16 {
            return Err(ValveError::BadParameter {
                name: "layers",
                value: self.layers as f64,
                valid: "1 ≤ layers ≤ 16 (paper: 3)".into(),
            });
        }
        if self.scaffold_layers > 64 {
            return Err(ValveError::BadParameter {
                name: "scaffold_layers",
                value: self.scaffold_layers as f64,
                valid: "0 ≤ scaffold_layers ≤ 64 (paper: 7)".into(),
            });
        }
        Ok(lat)
    }
}

/// Builder over [`ValveSpec`]: `ValveBuilder::new(Variant::FusedLcRc).dx(0.1).build()`.
#[derive(Debug, Clone, Default)]
pub struct ValveBuilder {
    spec: ValveSpec,
    dx: Option<f64>,
}

impl ValveBuilder {
    pub fn new(variant: Variant) -> ValveBuilder {
        ValveBuilder { spec: ValveSpec { variant, ..Default::default() }, dx: None }
    }
    pub fn n(mut self, n: usize) -> Self {
        self.spec.n = n;
        self.dx = None;
        self
    }
    /// Choose N from the fluid spacing (overrides `n`).
    pub fn dx(mut self, dx: f64) -> Self {
        self.dx = Some(dx);
        self
    }
    pub fn load_pressure(mut self, p: f64) -> Self {
        self.spec.load_pressure = p;
        self
    }
    pub fn layers(mut self, layers: usize, thickness: f64) -> Self {
        self.spec.layers = layers;
        self.spec.thickness = thickness;
        self
    }
    pub fn spec(&self) -> Result<ValveSpec, ValveError> {
        let mut s = self.spec;
        if let Some(dx) = self.dx {
            s.n = n_for_dx(dx)?;
        }
        Ok(s)
    }
    pub fn build(&self) -> Result<Valve, ValveError> {
        build(&self.spec()?)
    }
}

/// Timings of a build (s).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct BuildTimes {
    pub loaded: f64,
    pub open: f64,
    pub total: f64,
}

/// A built valve: every stage's geometry, the material, the export structures.
#[derive(Debug, Clone)]
pub struct Valve {
    pub spec: ValveSpec,
    pub lattice: Lattice,
    /// The closed equilibrium under the load (one layer, N·k_max points).
    pub loaded: Vec<[f64; 3]>,
    /// Per-link loaded tension t (dyn), same order as `material.links`.
    pub loaded_tension: Vec<f64>,
    /// Rest lengths, κ, rates per link (identical for all four variants).
    pub material: Material,
    /// The FSI initial configuration (one layer): open for the tricuspid valve, the fused
    /// configuration for the bicuspid ones.
    pub initial: Vec<[f64; 3]>,
    /// Pairs of nodes (a, b) of `initial` that coincide exactly (bicuspid fused free edge).
    pub fused_pairs: Vec<(usize, usize)>,
    pub loaded_stats: SolveStats,
    pub open_stats: SolveStats,
    pub times: BuildTimes,
}

impl std::fmt::Display for Valve {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} valve, N = {} ({}×{} per layer, {} layers), {} links; loaded ‖F‖ = {:.1e} in {} Newton steps; built in {:.2} s",
            self.spec.variant,
            self.lattice.n,
            self.lattice.n,
            self.lattice.kmax,
            self.spec.layers,
            self.material.links.len(),
            self.loaded_stats.residual,
            self.loaded_stats.iterations,
            self.times.total
        )
    }
}

/// Build a valve: loaded solve → material → open (or fused) configuration.
pub fn build(spec: &ValveSpec) -> Result<Valve, ValveError> {
    let t0 = std::time::Instant::now();
    let lat = spec.validate()?;
    let loaded = loaded::solve_loaded(&lat, spec)?;
    let t_loaded = t0.elapsed().as_secs_f64();
    let material = reference::Material::from_loaded(&lat, spec, &loaded.x, &loaded.tension);
    let t1 = std::time::Instant::now();
    let (initial, fused_pairs, open_stats) = match spec.variant.fused_commissure() {
        None => {
            let (x, s) = open::solve_open(&lat, spec, &material)?;
            (x, Vec::new(), s)
        }
        Some(c) => fusion::solve_fused(&lat, spec, &material, c)?,
    };
    let t_open = t1.elapsed().as_secs_f64();
    Ok(Valve {
        spec: *spec,
        lattice: lat,
        loaded: loaded.x,
        loaded_tension: loaded.tension,
        material,
        initial,
        fused_pairs,
        loaded_stats: loaded.stats,
        open_stats,
        times: BuildTimes { loaded: t_loaded, open: t_open, total: t0.elapsed().as_secs_f64() },
    })
}

impl Valve {
    /// The leaflet structure (all layers) at the FSI initial configuration.
    pub fn structure(&self) -> Result<Structure, ValveError> {
        self.structure_counted().map(|(s, _)| s)
    }

    /// [`Valve::structure`] and the outer-layer links started at their family's largest
    /// mid-surface strain (`valve::layers`).
    pub fn structure_counted(&self) -> Result<(Structure, layers::Relaxed), ValveError> {
        self.structure_counted_at(&self.initial)
    }

    /// [`Valve::structure_counted`] with the mid-surface at `x` (one layer, as `initial`):
    /// `loaded` gives the closed valve under its load.
    pub fn structure_counted_at(&self, x: &[[f64; 3]]) -> Result<(Structure, layers::Relaxed), ValveError> {
        layers::leaflet_structure_counted(self, x, &LayerParams::from_spec(&self.spec, &self.lattice))
    }

    /// The scaffold sealing the valve to the vessel (target points and linear springs).
    pub fn scaffold(&self) -> Structure {
        layers::scaffold(&self.lattice, &self.spec).structure
    }

    /// The closed state under the load pressure with the exponential law (fused pairs kept one
    /// point); for the tricuspid valve this reproduces [`Valve::loaded`]. See
    /// [`fusion::solve_closed`].
    pub fn closed(&self) -> Result<Vec<[f64; 3]>, ValveError> {
        fusion::solve_closed(self).map(|(x, _)| x)
    }

    /// Number of links of each family.
    pub fn family_counts(&self) -> (usize, usize) {
        let c = self.material.links.iter().filter(|l| l.family == Family::Circumferential).count();
        (c, self.material.links.len() - c)
    }
}

impl TryFrom<&Valve> for Structure {
    type Error = ValveError;
    fn try_from(v: &Valve) -> Result<Structure, ValveError> {
        v.structure()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    // Each variant fuses the commissure between exactly the two cusps it names
    // (commissure c lies between leaflets c−1 and c), and the cusp order is LC → NC → RC
    // counter-clockwise seen from the aorta (the module-doc convention the vessel relies on).
    #[test]
    fn variant_names_match_the_fused_cusps() {
        use Cusp::*;
        let named = |v: Variant| -> [Cusp; 2] {
            match v {
                Variant::FusedLcRc => [LeftCoronary, RightCoronary],
                Variant::FusedRcNc => [RightCoronary, NonCoronary],
                Variant::FusedNcLc => [NonCoronary, LeftCoronary],
                Variant::Tricuspid => unreachable!(),
            }
        };
        let mut seen = Vec::new();
        for v in [Variant::FusedLcRc, Variant::FusedRcNc, Variant::FusedNcLc] {
            let c = v.fused_commissure().unwrap();
            let pair = [Cusp::of_leaflet((c + 2) % 3), Cusp::of_leaflet(c)];
            let want = named(v);
            assert!(pair.contains(&want[0]) && pair.contains(&want[1]), "{v}: commissure {c} joins {pair:?}");
            seen.push(c);
        }
        seen.sort();
        assert_eq!(seen, vec![0, 1, 2]);
        assert_eq!(Variant::Tricuspid.fused_commissure(), None);
        // counter-clockwise order of centres: LC (60°) < NC (180°) < RC (300°)
        let deg = |c: Cusp| c.centre_angle().to_degrees();
        assert!((deg(LeftCoronary) - 60.0).abs() < 1e-12);
        assert!((deg(NonCoronary) - 180.0).abs() < 1e-12);
        assert!((deg(RightCoronary) - 300.0).abs() < 1e-12);
        // the builder picks N from Δx
        assert_eq!(ValveBuilder::new(Variant::Tricuspid).dx(0.05).spec().unwrap().n, 384);
        assert_eq!(ValveBuilder::new(Variant::Tricuspid).n(96).spec().unwrap().n, 96);
    }
}
