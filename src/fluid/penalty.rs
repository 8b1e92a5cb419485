//! # Feedback (penalty) forces of the paper (docs/method.md, "Feedback forces")
//!
//! Every penalty is a body force f = −η w (u − u_goal) with η = κ_f ρ/Δt, κ_f = ¼ in the
//! paper, w ∈ [0, 1] a weight, and u taken at the current time level (one cycle per step).
//! Applied explicitly inside the predictor it changes u* by −κ_f w (u − u_goal), which is
//! stable for any Δt (|1 − κ_f w| < 1).
//!
//! With η = κ_f ρ/Δt the model itself changes with Δt: halving Δt doubles every feedback force.
//! [`Penalties::rate`] instead holds η/ρ = r fixed in physical units (1/s), so the per-step
//! factor is κ = r Δt; the explicit update then needs κ < 2, i.e. Δt < 2/r, and a step past
//! that stops with [`FluidError::Unstable`](super::FluidError::Unstable). r = κ_f/Δt₀ reproduces
//! the paper's penalties at Δt₀ exactly, which makes a Δt-refinement study of one fixed model.
//!
//! - **Boundary layer**: faces within `layer_width` of a side; weight
//!   w(d) = ½[1 + cos(π d / layer_width)] for distance d < `layer_width` (0.1 cm in the paper).
//!   Inside an inlet port's footprint: **flow averaging**, the normal component pulled to
//!   U = Q_in/A_in (Q_in the net flux through the patch), the tangential components to 0. Inside
//!   an outlet port's footprint: **backflow stabilisation (Bertoglio et al. 2018,
//!   doi:10.1002/cnm.2918)**: the normal component damped to 0 only where it opposes the net
//!   outlet flux, Q_out·(u·n) < 0, tangential components untouched. Elsewhere on the six sides
//!   (when `boundary_layer` is on): every component damped to 0.
//! - **Start-up clamp**: for t < `startup_until` every other face is damped to 0.
//! - **Outside the vessel**: faces both of whose cells lie outside the interior mask
//!   (a cell bitmap supplied by the caller) are damped to 0.
//!
//! A face in a boundary layer is governed by the layer's rule only ("where a force has not
//! already been set"); the first layer claiming a face wins, port layers before plain walls.

use super::boundary::{Boundary, PatchRole};
use super::real::Real;
use crate::grid::{Grid, Loc, Side};
use lpn::PortKind;

/// Which feedback forces are on, and their parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct Penalties {
    /// κ_f in η = κ_f ρ/Δt (¼ in the paper).
    pub eta_factor: f64,
    /// η/ρ held fixed (1/s) instead of κ_f ρ/Δt: the per-step factor becomes r Δt. None: the
    /// paper's Δt-scaled penalties.
    pub rate: Option<f64>,
    /// Flow averaging at inlet ports.
    pub inlet_averaging: bool,
    /// Backflow stabilisation at outlet ports.
    pub outlet_backflow: bool,
    /// Damping to 0 near all sides outside the ports.
    pub boundary_layer: bool,
    /// Thickness of the layers (cm).
    pub layer_width: f64,
    /// Whole-domain damping while t < this (s); 0 turns it off.
    pub startup_until: f64,
    /// Damp outside the interior mask (set with `FluidSolver::set_interior_mask`).
    pub exterior_damping: bool,
}

impl Penalties {
    /// No feedback forces.
    pub fn none() -> Self {
        Penalties {
            eta_factor: 0.25,
            rate: None,
            inlet_averaging: false,
            outlet_backflow: false,
            boundary_layer: false,
            layer_width: 0.1,
            startup_until: 0.0,
            exterior_damping: false,
        }
    }

    /// The paper's set (docs/method.md, "Feedback forces"): all on, η = ρ/(4Δt), 0.1 cm
    /// layers, clamp for t < 0.1 s.
    pub fn paper() -> Self {
        Penalties {
            eta_factor: 0.25,
            rate: None,
            inlet_averaging: true,
            outlet_backflow: true,
            boundary_layer: true,
            layer_width: 0.1,
            startup_until: 0.1,
            exterior_damping: true,
        }
    }
}

impl Penalties {
    /// The per-step factor κ (the change of u* is −κ w (u − u_goal)) at time step `dt`.
    pub fn kappa(&self, dt: f64) -> f64 {
        match self.rate {
            Some(r) => r * dt,
            None => self.eta_factor,
        }
    }
}

impl Default for Penalties {
    fn default() -> Self {
        Penalties::none()
    }
}

/// Rule of one layer face.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum LayerRule {
    /// Damp to 0.
    Zero,
    /// Normal component at inlet patch `patch`: pull to the mean inflow; `inward` = sign of the
    /// inward normal along the axis.
    InletNormal { patch: u16, inward: i8 },
    /// Normal component at outlet patch `patch`: damp where it opposes the net outflow.
    OutletNormal { patch: u16, outward: i8 },
    /// A claimed face with no force (tangential components at an outlet).
    Free,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct LayerFace<T> {
    pub idx: u32,
    pub w: T,
    pub rule: LayerRule,
}

/// The layer faces for each component, claimed in priority order.
pub(crate) fn layer_faces<T: Real>(
    grid: &Grid,
    boundary: &Boundary,
    pen: &Penalties,
) -> [Vec<LayerFace<T>>; 3] {
    let h = grid.h;
    let n = grid.n;
    let width = pen.layer_width;
    let mut out: [Vec<LayerFace<T>>; 3] = Default::default();
    if width <= 0.0 || !(pen.boundary_layer || pen.inlet_averaging || pen.outlet_backflow) {
        return out;
    }
    let patches = boundary.patches();
    for (a, out_a) in out.iter_mut().enumerate() {
        let d = grid.dims(Loc::Face(a));
        let mut claimed = vec![false; d[0] * d[1] * d[2]];
        // Two passes: ports first, then plain walls.
        for pass in 0..2 {
            for side in Side::ALL {
                let ax = side.axis;
                let [t0a, t1a] = side.tangential();
                let m = grid.side_dims(side);
                // Layer depth in samples along ax for this component.
                let depth = ((width / h).ceil() as usize + 1).min(d[ax]);
                for layer in 0..depth {
                    let qa = if side.high { d[ax] - 1 - layer } else { layer };
                    // Distance from the side: faces of the normal component sit on integer
                    // multiples of h, the others half a cell in.
                    let dist = if a == ax {
                        layer as f64 * h
                    } else {
                        (layer as f64 + 0.5) * h
                    };
                    if dist >= width {
                        continue;
                    }
                    let w = 0.5 * (1.0 + (std::f64::consts::PI * dist / width).cos());
                    for q1 in 0..d[t1a] {
                        for q0 in 0..d[t0a] {
                            let mut q = [0usize; 3];
                            q[ax] = qa;
                            q[t0a] = q0;
                            q[t1a] = q1;
                            let idx = Grid::index(d, q[0], q[1], q[2]);
                            if claimed[idx] {
                                continue;
                            }
                            let s0 = q0.min(m[0] - 1);
                            let s1 = q1.min(m[1] - 1);
                            let pid = boundary.face(side, s0, s1);
                            let role = pid.map(|p| (p, patches[p].role));
                            let rule = match (pass, role) {
                                (
                                    0,
                                    Some((
                                        p,
                                        PatchRole::Port {
                                            kind: PortKind::Inlet,
                                            ..
                                        },
                                    )),
                                ) if pen.inlet_averaging => {
                                    if a == ax {
                                        LayerRule::InletNormal {
                                            patch: p as u16,
                                            inward: -side.outward_sign() as i8,
                                        }
                                    } else {
                                        LayerRule::Zero
                                    }
                                }
                                (
                                    0,
                                    Some((
                                        p,
                                        PatchRole::Port {
                                            kind: PortKind::Outlet,
                                            ..
                                        },
                                    )),
                                ) if pen.outlet_backflow => {
                                    if a == ax {
                                        LayerRule::OutletNormal {
                                            patch: p as u16,
                                            outward: side.outward_sign() as i8,
                                        }
                                    } else {
                                        LayerRule::Free
                                    }
                                }
                                (1, r) if pen.boundary_layer => {
                                    let is_port = matches!(r, Some((_, PatchRole::Port { .. })));
                                    if is_port {
                                        continue;
                                    }
                                    LayerRule::Zero
                                }
                                _ => continue,
                            };
                            claimed[idx] = true;
                            out_a.push(LayerFace {
                                idx: idx as u32,
                                w: T::from_f64(w),
                                rule,
                            });
                        }
                    }
                }
            }
        }
        let _ = n;
    }
    out
}
