//! The circulation side of the protocol as a transport-free state machine.
//!
//! [`Server`] owns a circulation and turns each request (bytes or a parsed
//! [`Request`]) into exactly one [`Reply`], enforcing the lockstep rules of
//! docs/protocol.md §4.3: `step == n + 1`, `t_ns == t_n`, `dt_ns > 0`, every port named once,
//! finite values. A refused request leaves the circulation untouched. The Zenoh serve loop
//! (`coupling::bus::serve`) and the in-process loopback transport both drive this one machine,
//! so everything except moving bytes is tested without a network.

use lpn::protocol::{self, PortValues, ProtocolError, Reply, Request, PROTOCOL_VERSION};
use lpn::{Circulation, LpnError, PortInfo};
use std::collections::BTreeMap;

/// What the serve loop does after sending a reply.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Control {
    Continue,
    /// The solver sent `shutdown`: reply, then exit cleanly.
    Shutdown,
}

/// A circulation behind the protocol.
pub struct Server {
    circ: Box<dyn Circulation>,
    ports: Vec<PortInfo>,
    /// `(steps taken, current time in ns)`; `None` before `initialize`.
    position: Option<(u64, i64)>,
    /// Include `observables` in each `pressures` reply.
    pub send_observables: bool,
}

impl Server {
    pub fn new(circ: Box<dyn Circulation>) -> Server {
        let ports = circ.ports().to_vec();
        Server { circ, ports, position: None, send_observables: true }
    }

    /// The `announce` reply (also published on `<prefix>/announce` at start-up).
    pub fn announce(&self) -> Reply {
        Reply::Announce {
            protocol: PROTOCOL_VERSION.to_string(),
            model: self.circ.name().to_string(),
            ports: self.ports.clone(),
            step: self.position.map_or(0, |p| p.0),
            t_ns: self.position.map(|p| p.1),
            can_roll_back: self.circ.can_roll_back().is_ok(),
        }
    }

    /// `(steps taken, t_ns)`, `None` before `initialize`.
    pub fn position(&self) -> Option<(u64, i64)> {
        self.position
    }

    pub fn circulation(&self) -> &dyn Circulation {
        self.circ.as_ref()
    }

    /// Decode and answer one request payload. Never fails: a bad payload gets an error reply.
    pub fn handle_bytes(&mut self, bytes: &[u8]) -> (Reply, Control) {
        match protocol::decode_request(bytes) {
            Ok(req) => self.handle(req),
            Err(e) => (Reply::Error(e.to_reply()), Control::Continue),
        }
    }

    /// Answer one request.
    pub fn handle(&mut self, req: Request) -> (Reply, Control) {
        let kind = req.kind();
        let result = match req {
            Request::Hello { protocol, .. } => {
                if protocol == PROTOCOL_VERSION {
                    Ok(self.announce())
                } else {
                    Err(ProtocolError::ProtocolMismatch { ours: PROTOCOL_VERSION.into(), theirs: protocol })
                }
            }
            Request::Initialize { t0_ns } => self.initialize(t0_ns),
            Request::Step { step, t_ns, dt_ns, flows } => self.step(step, t_ns, dt_ns, &flows),
            // A circulation that cannot roll back says so instead of handing out a snapshot
            // that would not restore.
            Request::Save {} => match self.position {
                None => Err(ProtocolError::NotInitialized { request: kind.into() }),
                Some(_) => match self.circ.can_roll_back() {
                    Ok(()) => Ok(Reply::Saved { snapshot: self.circ.save() }),
                    Err(e) => Err(model_failed(e)),
                },
            },
            Request::Restore { snapshot } => match self.position {
                None => Err(ProtocolError::NotInitialized { request: kind.into() }),
                Some(_) => match self.circ.can_roll_back().and_then(|()| self.circ.restore(&snapshot)) {
                    Ok(()) => {
                        self.position = Some((snapshot.step, snapshot.t_ns));
                        Ok(Reply::Restored { step: snapshot.step, t_ns: snapshot.t_ns })
                    }
                    Err(LpnError::Protocol(e @ ProtocolError::NoRollback { .. })) => Err(e),
                    Err(e) => Err(ProtocolError::BadSnapshot(e.to_string())),
                },
            },
            Request::Shutdown { .. } => return (Reply::Bye {}, Control::Shutdown),
        };
        match result {
            Ok(r) => (r, Control::Continue),
            Err(e) => (Reply::Error(e.to_reply()), Control::Continue),
        }
    }

    fn pressures_reply(&self, step: u64, t_ns: i64, p: &[f64]) -> Result<Reply, ProtocolError> {
        if let Some(i) = p.iter().position(|v| !v.is_finite()) {
            return Err(ProtocolError::ModelFailed(format!(
                "the model returned pressure {} at port `{}` (step {step}, t = {t_ns} ns)",
                p[i],
                self.ports.get(i).map_or("?", |q| q.name.as_str())
            )));
        }
        let observables: BTreeMap<String, f64> = if self.send_observables {
            self.circ.observables().into_iter().filter(|(_, v)| v.is_finite()).collect()
        } else {
            BTreeMap::new()
        };
        Ok(Reply::Pressures { step, t_ns, pressures: PortValues::from_ports(&self.ports, p)?, observables })
    }

    fn initialize(&mut self, t0_ns: i64) -> Result<Reply, ProtocolError> {
        let p = self.circ.initialize(t0_ns).map_err(model_failed)?;
        let reply = self.pressures_reply(0, t0_ns, &p)?;
        self.position = Some((0, t0_ns));
        Ok(reply)
    }

    fn step(&mut self, step: u64, t_ns: i64, dt_ns: i64, flows: &PortValues) -> Result<Reply, ProtocolError> {
        let (n, t_n) = self.position.ok_or(ProtocolError::NotInitialized { request: "step".into() })?;
        if step != n + 1 {
            return Err(ProtocolError::WrongStep { expected: n + 1, got: step });
        }
        if t_ns != t_n {
            return Err(ProtocolError::WrongTime { step: n + 1, expected_t_ns: t_n, got_t_ns: t_ns });
        }
        if dt_ns <= 0 {
            return Err(ProtocolError::BadValue { field: "dt_ns".into(), value: dt_ns.to_string(), reason: "must be a positive number of nanoseconds".into() });
        }
        let t_end = t_ns.checked_add(dt_ns).ok_or_else(|| ProtocolError::BadValue {
            field: "dt_ns".into(),
            value: dt_ns.to_string(),
            reason: format!("t_ns + dt_ns overflows i64 (t_ns = {t_ns})"),
        })?;
        let q = flows.to_port_order(&self.ports, "flows")?;
        let p = self.circ.advance(t_ns, dt_ns, &q).map_err(model_failed)?;
        let reply = self.pressures_reply(step, t_end, &p)?;
        self.position = Some((step, t_end));
        Ok(reply)
    }
}

fn model_failed(e: LpnError) -> ProtocolError {
    match e {
        LpnError::Protocol(p) => p,
        other => ProtocolError::ModelFailed(other.to_string()),
    }
}
