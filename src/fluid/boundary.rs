//! # Boundary conditions on the six faces of the box
//!
//! Every boundary face sample (one per boundary cell face, indexed per [`Side`] by its two
//! tangential cell indices) is either a **wall** or belongs to a **pressure patch**:
//!
//! - wall: no slip, u = 0 (normal and tangential);
//! - pressure patch with value P (dyn/cm²): tangential velocity 0 and normal traction
//!   −p + 2μ ∂u_n/∂n = −P. Because u_t = 0 along the patch, ∂u_t/∂t = 0 there and ∇·u = 0
//!   gives ∂u_n/∂n = 0, so the traction condition reduces to the Dirichlet condition p = P with
//!   ∂u_n/∂n = 0 for the (free) normal velocity. This is the condition of the authors'
//!   set-up (IBAMR's `VelocityBcCoefs_aorta`; docs/method.md, "Boundary conditions").
//!
//! A patch is either *fixed* (a constant pressure, e.g. the paper's zero-pressure lower faces)
//! or a *port* (its pressure is set by the circulation every step and its flow is reported,
//! forward positive: into the domain at an inlet port, out of it at an outlet port, the
//! convention of `lpn::circulation`). Ports are numbered in the order they are added.
//!
//! [`BoundaryBuilder`] starts from all walls; later assignments override earlier ones.

use super::error::FluidError;
use crate::grid::{Grid, Side};
use lpn::PortKind;

/// Marker for a wall sample in the per-side arrays.
pub const WALL: u16 = u16::MAX;

/// Whether a patch's pressure is fixed or set through a port.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PatchRole {
    /// Constant pressure (e.g. the paper's zero-pressure open faces).
    Fixed,
    /// Coupled to the circulation: pressure in, flow out. Carries the port index.
    Port { kind: PortKind, port: usize },
}

/// A pressure patch: a set of boundary face samples on one side sharing one pressure.
#[derive(Debug, Clone, PartialEq)]
pub struct Patch {
    pub name: String,
    pub side: Side,
    pub role: PatchRole,
    /// Current pressure (dyn/cm²).
    pub pressure: f64,
    /// Number of boundary face samples in the patch (area = count·h²).
    pub count: usize,
}

/// The boundary description: per side, one entry per boundary face sample (`WALL` or a patch
/// index), and the patches.
#[derive(Debug, Clone, PartialEq)]
pub struct Boundary {
    grid: Grid,
    /// Per side (order of [`Side::ALL`]), `side_dims[0]·side_dims[1]` entries.
    pub(crate) faces: [Vec<u16>; 6],
    pub(crate) patches: Vec<Patch>,
}

impl Boundary {
    pub fn grid(&self) -> &Grid {
        &self.grid
    }

    pub fn patches(&self) -> &[Patch] {
        &self.patches
    }

    /// Patch index (or `None` for a wall) of the boundary face sample (t0, t1) on `side`.
    pub fn face(&self, side: Side, t0: usize, t1: usize) -> Option<usize> {
        let m = self.grid.side_dims(side);
        let v = self.faces[side.id()][t0 + m[0] * t1];
        (v != WALL).then_some(v as usize)
    }

    /// Per side, one flag per boundary face sample: true where a pressure patch prescribes
    /// the pressure (the pressure solve's Dirichlet faces), false on a wall.
    pub fn dirichlet_flags(&self) -> [Vec<bool>; 6] {
        std::array::from_fn(|s| self.faces[s].iter().map(|&v| v != WALL).collect())
    }

    /// The per-side array of patch indices (`WALL` for walls).
    pub fn side_faces(&self, side: Side) -> &[u16] {
        &self.faces[side.id()]
    }

    /// Number of ports.
    pub fn port_count(&self) -> usize {
        self.patches
            .iter()
            .filter(|p| matches!(p.role, PatchRole::Port { .. }))
            .count()
    }

    /// Patch index of port `port`.
    pub fn port_patch(&self, port: usize) -> Option<usize> {
        self.patches
            .iter()
            .position(|p| matches!(p.role, PatchRole::Port { port: q, .. } if q == port))
    }

    /// True when at least one boundary face carries a pressure (the Poisson problem is then
    /// non-singular).
    pub fn has_pressure_faces(&self) -> bool {
        self.patches.iter().any(|p| p.count > 0)
    }
}

impl std::fmt::Display for Boundary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "boundary: {} patches", self.patches.len())?;
        for p in &self.patches {
            let role = match p.role {
                PatchRole::Fixed => "fixed".to_string(),
                PatchRole::Port { kind, port } => format!("port {port} ({kind:?})"),
            };
            write!(
                f,
                "; `{}` on {} ({role}, {} faces, {:.1} dyn/cm²)",
                p.name, p.side, p.count, p.pressure
            )?;
        }
        Ok(())
    }
}

/// Builds a [`Boundary`]: starts with walls everywhere.
#[derive(Debug, Clone)]
pub struct BoundaryBuilder {
    b: Boundary,
}

impl BoundaryBuilder {
    /// All six sides no-slip walls.
    pub fn walls(grid: Grid) -> Self {
        let faces = Side::ALL.map(|s| {
            let m = grid.side_dims(s);
            vec![WALL; m[0] * m[1]]
        });
        BoundaryBuilder {
            b: Boundary {
                grid,
                faces,
                patches: Vec::new(),
            },
        }
    }

    /// The paper's layout before the ports are cut in (docs/method.md, "Boundary conditions"):
    /// the three lower sides x−, y−, z− are zero-pressure patches, the upper three walls.
    pub fn paper(grid: Grid) -> Self {
        BoundaryBuilder::walls(grid)
            .fixed_pressure_side(Side::X_LO, "open x-", 0.0)
            .fixed_pressure_side(Side::Y_LO, "open y-", 0.0)
            .fixed_pressure_side(Side::Z_LO, "open z-", 0.0)
    }

    /// A whole side becomes a fixed-pressure patch.
    pub fn fixed_pressure_side(self, side: Side, name: &str, pressure: f64) -> Self {
        self.patch(side, name, PatchRole::Fixed, pressure, |_| true)
    }

    /// A whole side becomes a wall (removes any patch samples there).
    pub fn wall_side(mut self, side: Side) -> Self {
        self.b.faces[side.id()].iter_mut().for_each(|v| *v = WALL);
        self
    }

    /// A whole side becomes a port.
    pub fn port_side(self, side: Side, name: &str, kind: PortKind) -> Self {
        self.port(side, name, kind, |_| true)
    }

    /// A port made of the boundary face samples on `side` whose centre (cm) satisfies
    /// `inside` (e.g. a point-in-polygon test for the inlet or outlet polygon).
    pub fn port(
        self,
        side: Side,
        name: &str,
        kind: PortKind,
        inside: impl Fn([f64; 3]) -> bool,
    ) -> Self {
        let port = self.b.port_count();
        self.patch(side, name, PatchRole::Port { kind, port }, 0.0, inside)
    }

    /// A fixed-pressure patch made of the samples on `side` whose centre satisfies `inside`.
    pub fn fixed_pressure(
        self,
        side: Side,
        name: &str,
        pressure: f64,
        inside: impl Fn([f64; 3]) -> bool,
    ) -> Self {
        self.patch(side, name, PatchRole::Fixed, pressure, inside)
    }

    fn patch(
        mut self,
        side: Side,
        name: &str,
        role: PatchRole,
        pressure: f64,
        inside: impl Fn([f64; 3]) -> bool,
    ) -> Self {
        let id = self.b.patches.len();
        let g = self.b.grid;
        let m = g.side_dims(side);
        if id < WALL as usize {
            for t1 in 0..m[1] {
                for t0 in 0..m[0] {
                    if inside(g.side_face_position(side, t0, t1)) {
                        self.b.faces[side.id()][t0 + m[0] * t1] = id as u16;
                    }
                }
            }
        }
        self.b.patches.push(Patch {
            name: name.to_string(),
            side,
            role,
            pressure,
            count: 0,
        });
        self
    }

    /// Check and finish: counts samples per patch; a port with no samples, a non-finite
    /// pressure or too many patches is an error.
    pub fn build(mut self) -> Result<Boundary, FluidError> {
        if self.b.patches.len() >= WALL as usize {
            return Err(FluidError::BadBoundary(format!(
                "{} patches; at most {} are supported",
                self.b.patches.len(),
                WALL as usize - 1
            )));
        }
        for p in &mut self.b.patches {
            p.count = 0;
        }
        for s in Side::ALL {
            for &v in &self.b.faces[s.id()] {
                if v != WALL {
                    self.b.patches[v as usize].count += 1;
                }
            }
        }
        for p in &self.b.patches {
            if !p.pressure.is_finite() {
                return Err(FluidError::BadBoundary(format!(
                    "patch `{}` has pressure {}",
                    p.name, p.pressure
                )));
            }
            if matches!(p.role, PatchRole::Port { .. }) && p.count == 0 {
                return Err(FluidError::BadBoundary(format!(
                    "port `{}` on side {} covers no boundary face (its region misses every face centre of that side, or later patches replaced it)",
                    p.name, p.side
                )));
            }
        }
        Ok(self.b)
    }
}
