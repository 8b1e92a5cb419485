//! # Lagrangian structures
//!
//! Points X (cm) joined by force-generating elements:
//!
//! - [`Link`]: a fibre with the exponential law t = κ(e^{λE} − 1), E = L/R − 1, and t = 0 for
//!   E ≤ 0 (no compression). κ (dyn), λ (dimensionless), R (cm) per link.
//! - [`Spring`]: a linear spring, t = k(L − R), k in dyn/cm.
//! - [`Target`]: a point tethered to a fixed position, F = −k(X − X_target), k in dyn/cm.
//! - [`Bend`]: a bending element on three consecutive points a, b, c of a fibre line, energy
//!   ½k|D − D₀|² with D = X_a − 2X_b + X_c (the discrete second difference) and D₀ its rest
//!   value; k in dyn/cm. Linear in X, so its stiffness does not depend on the configuration.
//!
//! The force on each point is the sum over its elements; structures are neutrally buoyant.
//! Forces are computed in the `forces` code beside this module.

use serde::{Deserialize, Serialize};

pub mod forces;

pub use forces::{FibreLaw, ForceModel, ForceScratch, StructureError};

/// Which fibre family a link belongs to (for the valve: the two material directions).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Family {
    Circumferential,
    Radial,
    Other,
}

/// A fibre with the exponential law. `a`, `b` index the structure's points.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Link {
    pub a: u32,
    pub b: u32,
    /// Rest length R (cm).
    pub rest_length: f64,
    /// κ (dyn).
    pub kappa: f64,
    /// Exponential rate λ (dimensionless).
    pub rate: f64,
    pub family: Family,
}

/// A linear spring, tension k(L − R).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Spring {
    pub a: u32,
    pub b: u32,
    /// Rest length R (cm).
    pub rest_length: f64,
    /// k (dyn/cm).
    pub stiffness: f64,
}

/// A target point: F = −k(X − X_target).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Target {
    pub point: u32,
    /// X_target (cm).
    pub position: [f64; 3],
    /// k (dyn/cm).
    pub stiffness: f64,
}

/// A bending element on consecutive points `a`, `b`, `c` (module doc): the forces are
/// −k(D − D₀) on `a` and `c` and 2k(D − D₀) on `b`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Bend {
    pub a: u32,
    pub b: u32,
    pub c: u32,
    /// D₀ = X_a − 2X_b + X_c at rest (cm).
    pub rest: [f64; 3],
    /// k (dyn/cm).
    pub stiffness: f64,
}

/// One Lagrangian structure: points and the elements between them.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Structure {
    pub name: String,
    /// Point positions X (cm).
    pub points: Vec<[f64; 3]>,
    pub links: Vec<Link>,
    pub springs: Vec<Spring>,
    pub targets: Vec<Target>,
    #[serde(default)]
    pub bends: Vec<Bend>,
}

impl std::fmt::Display for Structure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "structure `{}`: {} points, {} links, {} springs, {} targets",
            self.name,
            self.points.len(),
            self.links.len(),
            self.springs.len(),
            self.targets.len()
        )?;
        if !self.bends.is_empty() {
            write!(f, ", {} bends", self.bends.len())?;
        }
        Ok(())
    }
}
