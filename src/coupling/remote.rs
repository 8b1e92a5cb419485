//! The solver side of the protocol: a [`Circulation`] whose calls are request/reply
//! exchanges with a circulation somewhere else.
//!
//! [`Remote`] speaks docs/protocol.md over any [`Exchange`] (a thing that sends one request
//! payload and returns the reply payload): Zenoh queries in `coupling::bus`, or
//! [`Loopback`], which hands the bytes to an in-process [`Server`] so that the whole
//! protocol — encoding, lockstep checks, error replies — is exercised without a network.
//! Every reply is checked against its request (type, step, time, port names) before its
//! pressures are used.

use super::serve::{Control, Server};
use lpn::protocol::{self, ProtocolError, Reply, Request, PROTOCOL_VERSION};
use lpn::{Circulation, LpnError, PortInfo, Snapshot};
use std::cell::RefCell;

/// One request/reply round trip carrying protocol payloads.
pub trait Exchange: Send {
    /// Send `request` (a JSON request) and return the reply payload. `kind` and `step` are
    /// only for error messages.
    fn call(&mut self, request: &[u8], kind: &str, step: u64) -> Result<Vec<u8>, ProtocolError>;
    /// Where the other side is, for messages (e.g. `zenoh cusp/circulation @ tcp/127.0.0.1:7447`).
    fn describe(&self) -> String;
}

/// An in-process circulation behind the protocol: requests are encoded, decoded by a
/// [`Server`], answered and decoded again, exactly as over the wire.
pub struct Loopback {
    pub server: Server,
}

impl Loopback {
    pub fn new(circ: Box<dyn Circulation>) -> Loopback {
        Loopback { server: Server::new(circ) }
    }
}

impl Exchange for Loopback {
    fn call(&mut self, request: &[u8], _kind: &str, _step: u64) -> Result<Vec<u8>, ProtocolError> {
        let (reply, _control): (Reply, Control) = self.server.handle_bytes(request);
        Ok(protocol::encode(&reply))
    }
    fn describe(&self) -> String {
        format!("loopback ({})", self.server.circulation().name())
    }
}

struct State<E> {
    ex: E,
    /// An error from `save` (which cannot fail in the trait), reported by the next call.
    poisoned: Option<ProtocolError>,
}

/// A circulation reached through the protocol. Implements [`Circulation`], so the solver
/// side cannot tell it from an in-process model.
pub struct Remote<E: Exchange> {
    state: RefCell<State<E>>,
    model: String,
    ports: Vec<PortInfo>,
    /// `(steps taken, t_ns)` as confirmed by the circulation; `None` before `initialize`.
    position: Option<(u64, i64)>,
    observables: Vec<(String, f64)>,
    /// From the `announce`: whether the circulation can `save`/`restore`.
    can_roll_back: bool,
}

impl<E: Exchange> Remote<E> {
    /// Send one `hello` and build the circulation from the `announce` reply.
    pub fn hello(mut ex: E, client: &str) -> Result<Remote<E>, ProtocolError> {
        let req = Request::Hello { protocol: PROTOCOL_VERSION.into(), client: client.into() };
        let bytes = ex.call(&protocol::encode(&req), "hello", 0)?;
        let reply = protocol::decode_reply(&bytes)?;
        Remote::from_announce(ex, reply)
    }

    /// Build from an `announce` reply already received (the Zenoh handshake loop does this).
    pub fn from_announce(ex: E, reply: Reply) -> Result<Remote<E>, ProtocolError> {
        match reply {
            Reply::Announce { protocol, model, ports, can_roll_back, .. } => {
                if protocol != PROTOCOL_VERSION {
                    return Err(ProtocolError::ProtocolMismatch { ours: PROTOCOL_VERSION.into(), theirs: protocol });
                }
                Ok(Remote { state: RefCell::new(State { ex, poisoned: None }), model, ports, position: None, observables: Vec::new(), can_roll_back })
            }
            Reply::Error(e) => Err(ProtocolError::Remote { request: "hello".into(), code: e.code, message: e.message }),
            other => Err(ProtocolError::UnexpectedReply { request: "hello".into(), detail: format!("got `{}` instead of `announce`", other.kind()) }),
        }
    }

    /// The transport, e.g. to send `shutdown` at the end.
    pub fn describe(&self) -> String {
        self.state.borrow().ex.describe()
    }

    /// Send `shutdown` and wait for `bye`.
    pub fn shutdown(&mut self, reason: &str) -> Result<(), ProtocolError> {
        match self.call(&Request::Shutdown { reason: reason.into() }, 0)? {
            Reply::Bye {} => Ok(()),
            other => Err(unexpected("shutdown", format!("got `{}` instead of `bye`", other.kind()))),
        }
    }

    /// Consume and return the transport.
    pub fn into_exchange(self) -> E {
        self.state.into_inner().ex
    }

    fn call(&self, req: &Request, step: u64) -> Result<Reply, ProtocolError> {
        let mut st = self.state.borrow_mut();
        if let Some(e) = st.poisoned.take() {
            return Err(e);
        }
        let kind = req.kind();
        let bytes = st.ex.call(&protocol::encode(req), kind, step)?;
        match protocol::decode_reply(&bytes)? {
            Reply::Error(e) => Err(ProtocolError::Remote { request: kind.into(), code: e.code, message: e.message }),
            r => Ok(r),
        }
    }

    fn pressures(&mut self, reply: Reply, kind: &str, want_step: u64, want_t: i64) -> Result<Vec<f64>, ProtocolError> {
        match reply {
            Reply::Pressures { step, t_ns, pressures, observables } => {
                if step != want_step || t_ns != want_t {
                    return Err(unexpected(kind, format!("reply is for step {step} at t = {t_ns} ns, expected step {want_step} at t = {want_t} ns")));
                }
                let p = pressures.to_port_order(&self.ports, "pressures")?;
                self.observables = observables.into_iter().collect();
                Ok(p)
            }
            other => Err(unexpected(kind, format!("got `{}` instead of `pressures`", other.kind()))),
        }
    }
}

fn unexpected(request: &str, detail: String) -> ProtocolError {
    ProtocolError::UnexpectedReply { request: request.into(), detail }
}

impl<E: Exchange> Circulation for Remote<E> {
    fn name(&self) -> &str {
        &self.model
    }

    fn ports(&self) -> &[PortInfo] {
        &self.ports
    }

    fn initialize(&mut self, t0_ns: i64) -> Result<Vec<f64>, LpnError> {
        let reply = self.call(&Request::Initialize { t0_ns }, 0)?;
        let p = self.pressures(reply, "initialize", 0, t0_ns)?;
        self.position = Some((0, t0_ns));
        Ok(p)
    }

    fn advance(&mut self, t_ns: i64, dt_ns: i64, flows: &[f64]) -> Result<Vec<f64>, LpnError> {
        let (n, t_n) = self.position.ok_or(ProtocolError::NotInitialized { request: "step".into() })?;
        if t_ns != t_n {
            return Err(ProtocolError::WrongTime { step: n + 1, expected_t_ns: t_n, got_t_ns: t_ns }.into());
        }
        let t_end = t_ns.checked_add(dt_ns).ok_or_else(|| ProtocolError::BadValue {
            field: "dt_ns".into(),
            value: dt_ns.to_string(),
            reason: "t_ns + dt_ns overflows".into(),
        })?;
        if let Some(i) = flows.iter().position(|q| !q.is_finite()) {
            let name = self.ports.get(i).map_or("?", |p| p.name.as_str());
            return Err(ProtocolError::BadValue { field: format!("flows.{name}"), value: flows[i].to_string(), reason: format!("must be a finite number (step {})", n + 1) }.into());
        }
        let flows = lpn::protocol::PortValues::from_ports(&self.ports, flows)?;
        let reply = self.call(&Request::Step { step: n + 1, t_ns, dt_ns, flows }, n + 1)?;
        let p = self.pressures(reply, "step", n + 1, t_end)?;
        self.position = Some((n + 1, t_end));
        Ok(p)
    }

    fn save(&self) -> Snapshot {
        let (step, t_ns) = self.position.unwrap_or((0, 0));
        let failed = |e: ProtocolError| {
            self.state.borrow_mut().poisoned = Some(e);
            Snapshot { model: String::new(), t_ns, step, values: Vec::new() }
        };
        match self.call(&Request::Save {}, step) {
            Ok(Reply::Saved { snapshot }) => snapshot,
            Ok(other) => failed(unexpected("save", format!("got `{}` instead of `saved`", other.kind()))),
            Err(e) => failed(e),
        }
    }

    fn restore(&mut self, snapshot: &Snapshot) -> Result<(), LpnError> {
        match self.call(&Request::Restore { snapshot: snapshot.clone() }, snapshot.step)? {
            Reply::Restored { step, t_ns } if step == snapshot.step && t_ns == snapshot.t_ns => {
                self.position = Some((step, t_ns));
                Ok(())
            }
            other => Err(unexpected("restore", format!("got `{}` (expected `restored` at step {})", other.kind(), snapshot.step)).into()),
        }
    }

    fn can_roll_back(&self) -> Result<(), LpnError> {
        if self.can_roll_back {
            Ok(())
        } else {
            Err(ProtocolError::NoRollback { model: self.model.clone(), reason: format!("it announced `can_roll_back: false` ({})", self.describe()) }.into())
        }
    }

    fn observables(&self) -> Vec<(String, f64)> {
        self.observables.clone()
    }
}
