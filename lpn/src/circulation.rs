//! The one notion of "a circulation" that every transport and the FMU export share.
//!
//! ## Call order (who calls what, and when)
//!
//! ```text
//!   initialize(t0)                      -> pressures at t0          (once, before any step)
//!   advance(t_n, dt, flows over [t_n, t_n+dt]) -> pressures at t_n+dt   (once per step, in order)
//!   save() / restore(&snapshot)         (any time after initialize; restore rolls back exactly)
//! ```
//!
//! Not every circulation can roll back (an FMU without `canGetAndSetFMUstate`, a peer that
//! announces `can_roll_back: false`). [`Circulation::can_roll_back`] says so before anything
//! relies on it: implicit coupling and checkpoints ask first, and `restore` on such a
//! circulation is an error rather than a silent no-op.
//!
//! Time is integer nanoseconds on every interface (`t_ns`, `dt_ns`); models convert to
//! seconds from the integer, never by accumulating floats.
//!
//! ## Sign convention at ports
//!
//! Each port is an `Inlet` or an `Outlet` *of the 3D domain*. Port flow is positive in the
//! forward direction: into the 3D domain at an inlet (ventricle → valve), out of the 3D domain
//! at an outlet (aorta → Windkessel). So during systole both the inlet and the outlet flow are
//! positive. Pressures are in dyn/cm², flows in ml/s.

use crate::LpnError;
use serde::{Deserialize, Serialize};

/// Which side of the 3D domain a port sits on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PortKind {
    /// Flow enters the 3D domain here (e.g. the left ventricle / LVOT inlet).
    Inlet,
    /// Flow leaves the 3D domain here (e.g. the ascending-aorta outlet).
    Outlet,
}

/// A port: where a 3D boundary attaches. The 3D side gives a flow, the port returns a pressure.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PortInfo {
    pub name: String,
    pub kind: PortKind,
}

/// An exact copy of a circulation's state. `restore` of a snapshot followed by the same calls
/// gives bitwise identical results.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Snapshot {
    /// Identifies the model the snapshot belongs to (checked on restore).
    pub model: String,
    /// Time of the state, integer nanoseconds.
    pub t_ns: i64,
    /// Number of steps taken so far.
    pub step: u64,
    /// Every floating-point state value, in a model-defined order.
    pub values: Vec<f64>,
}

impl Snapshot {
    /// Self-describing little-endian byte form (for FMU state serialisation).
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(32 + self.model.len() + 8 * self.values.len());
        out.extend_from_slice(b"LPNS");
        out.extend_from_slice(&(self.model.len() as u64).to_le_bytes());
        out.extend_from_slice(self.model.as_bytes());
        out.extend_from_slice(&self.t_ns.to_le_bytes());
        out.extend_from_slice(&self.step.to_le_bytes());
        out.extend_from_slice(&(self.values.len() as u64).to_le_bytes());
        for v in &self.values {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out
    }

    /// Inverse of [`Snapshot::to_bytes`]; a truncated or foreign buffer is an error.
    pub fn from_bytes(bytes: &[u8]) -> Result<Snapshot, LpnError> {
        let bad = |m: &str| LpnError::BadSnapshot(m.to_string());
        let mut pos = 0usize;
        let mut take = |n: usize| -> Result<&[u8], LpnError> {
            if pos + n > bytes.len() {
                return Err(bad("buffer too short"));
            }
            let s = &bytes[pos..pos + n];
            pos += n;
            Ok(s)
        };
        if take(4)? != b"LPNS" {
            return Err(bad("missing LPNS magic"));
        }
        let u64_at = |s: &[u8]| u64::from_le_bytes(s.try_into().expect("8 bytes"));
        let name_len = u64_at(take(8)?) as usize;
        if name_len > bytes.len() {
            return Err(bad("model name length out of range"));
        }
        let model = String::from_utf8(take(name_len)?.to_vec()).map_err(|_| bad("model name not UTF-8"))?;
        let t_ns = i64::from_le_bytes(take(8)?.try_into().expect("8 bytes"));
        let step = u64_at(take(8)?);
        let n = u64_at(take(8)?) as usize;
        if n > bytes.len() / 8 {
            return Err(bad("value count out of range"));
        }
        let mut values = Vec::with_capacity(n);
        for _ in 0..n {
            values.push(f64::from_le_bytes(take(8)?.try_into().expect("8 bytes")));
        }
        Ok(Snapshot { model, t_ns, step, values })
    }
}

/// A 0D circulation as the 3D side (and the FMU, and the Zenoh server) sees it.
pub trait Circulation: Send {
    /// A short model name (used in recordings and snapshots).
    fn name(&self) -> &str;
    /// The ports, in the order of every `flows` / pressures slice.
    fn ports(&self) -> &[PortInfo];
    /// Set the state to the model's initial condition at `t0_ns` and return the port pressures
    /// (dyn/cm²) at `t0_ns`.
    fn initialize(&mut self, t0_ns: i64) -> Result<Vec<f64>, LpnError>;
    /// Advance from `t_ns` to `t_ns + dt_ns` with the given port flows (ml/s, one per port,
    /// held over the step) and return the port pressures (dyn/cm²) at the end of the step.
    /// `t_ns` must equal the model's current time; `dt_ns` must be positive.
    fn advance(&mut self, t_ns: i64, dt_ns: i64, flows: &[f64]) -> Result<Vec<f64>, LpnError>;
    /// Exact copy of the state. A circulation that cannot roll back (see
    /// [`Circulation::can_roll_back`]) returns an empty snapshot (no model name, no values),
    /// which every `restore` refuses.
    fn save(&self) -> Snapshot;
    /// Roll back to a snapshot taken from this model.
    fn restore(&mut self, snapshot: &Snapshot) -> Result<(), LpnError>;
    /// Whether `save`/`restore` roll this circulation back exactly: `Ok(())`, or the error that
    /// names the model and why it cannot ([`crate::protocol::ProtocolError::NoRollback`]).
    /// Default: it can.
    fn can_roll_back(&self) -> Result<(), LpnError> {
        Ok(())
    }
    /// Make everything done so far durable: a recording wrapper closes its chunk and flushes
    /// its file (called when the 3D side writes a checkpoint). Default: nothing to do.
    fn flush(&mut self) -> Result<(), LpnError> {
        Ok(())
    }
    /// Named internal quantities at the current time (CGS), for recording and plots,
    /// e.g. `("P_c", ..)`. Default: none.
    fn observables(&self) -> Vec<(String, f64)> {
        Vec::new()
    }
}
