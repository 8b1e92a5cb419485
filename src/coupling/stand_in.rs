//! A stand-in for the 3D side in tests and benchmarks of the coupling: a rigid tube with a
//! diode-like valve, two ports, one unknown.

use super::scheme::Domain;
use crate::error::{Error, Result};
use lpn::PortInfo;

/// A stand-in for the 3D side: a rigid tube with a diode-like valve between an inlet and an
/// outlet port, `L dQ/dt + (R + R_valve) Q = P_in − P_out`, advanced by backward Euler.
/// `R_valve` is `r_open` while P_in > P_out or Q > 0, `r_closed` otherwise. Both ports carry the
/// same flow Q (incompressible; positive forward at inlet and outlet).
#[derive(Debug, Clone)]
pub struct TubeStandIn {
    ports: Vec<PortInfo>,
    /// Inertance, g/cm⁴.
    pub inertance: f64,
    /// Resistance of the tube, dyn·s/cm⁵.
    pub resistance: f64,
    pub r_open: f64,
    pub r_closed: f64,
    /// Flow, ml/s.
    pub q: f64,
}

impl TubeStandIn {
    pub fn new(inlet: &str, outlet: &str, inertance: f64, resistance: f64) -> TubeStandIn {
        TubeStandIn {
            ports: vec![
                PortInfo { name: inlet.into(), kind: lpn::PortKind::Inlet },
                PortInfo { name: outlet.into(), kind: lpn::PortKind::Outlet },
            ],
            inertance,
            resistance,
            r_open: 0.0,
            r_closed: 0.0,
            q: 0.0,
        }
    }

    /// With a diode-like valve (`r_open` forward, `r_closed` backward).
    pub fn with_valve(mut self, r_open: f64, r_closed: f64) -> TubeStandIn {
        self.r_open = r_open;
        self.r_closed = r_closed;
        self
    }
}

impl Domain for TubeStandIn {
    type State = f64;
    type Report = ();
    type Fail = Error;
    fn ports(&self) -> &[PortInfo] {
        &self.ports
    }
    fn step(&mut self, _t_ns: i64, dt_ns: i64, p: &[f64], flows: &mut [f64]) -> Result<()> {
        let dt = lpn::units::ns_to_s(dt_ns);
        let dp = p[0] - p[1];
        let rv = if dp > 0.0 || self.q > 0.0 { self.r_open } else { self.r_closed };
        let l = self.inertance;
        self.q = (self.q + dt / l * dp) / (1.0 + dt * (self.resistance + rv) / l);
        flows.copy_from_slice(&[self.q, self.q]);
        Ok(())
    }
    fn save(&mut self) -> f64 {
        self.q
    }
    fn restore(&mut self, s: &f64) -> Result<()> {
        self.q = *s;
        Ok(())
    }
}

/// Several [`TubeStandIn`]s in parallel between the same two ports: the port flows are the
/// sum of the tubes' (added in tube order). Split across ranks, each rank holds some of the
/// tubes (`coupling::ranks`).
#[derive(Debug, Clone)]
pub struct TubeBundle {
    pub tubes: Vec<TubeStandIn>,
    ports: Vec<PortInfo>,
}

impl TubeBundle {
    /// `tubes` must share their ports (the first one's are the bundle's); an empty bundle has
    /// the ports `inlet`, `outlet` and no flow.
    pub fn new(inlet: &str, outlet: &str, tubes: Vec<TubeStandIn>) -> TubeBundle {
        let ports = TubeStandIn::new(inlet, outlet, 1.0, 0.0).ports;
        TubeBundle { tubes, ports }
    }
}

impl Domain for TubeBundle {
    type State = Vec<f64>;
    type Report = ();
    type Fail = Error;
    fn ports(&self) -> &[PortInfo] {
        &self.ports
    }
    fn step(&mut self, t_ns: i64, dt_ns: i64, p: &[f64], flows: &mut [f64]) -> Result<()> {
        flows.fill(0.0);
        let mut q = [0.0; 2];
        for t in &mut self.tubes {
            t.step(t_ns, dt_ns, p, &mut q)?;
            flows[0] += q[0];
            flows[1] += q[1];
        }
        Ok(())
    }
    fn save(&mut self) -> Vec<f64> {
        self.tubes.iter().map(|t| t.q).collect()
    }
    fn restore(&mut self, s: &Vec<f64>) -> Result<()> {
        for (t, q) in self.tubes.iter_mut().zip(s) {
            t.q = *q;
        }
        Ok(())
    }
}
