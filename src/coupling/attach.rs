//! A circulation already running: a peer that speaks the co-simulation protocol
//! (docs/protocol.md), attached over Zenoh. Nothing is started; the peer is the user's.
//!
//! ```toml
//! [circulation]
//! peer = { connect = ["tcp/127.0.0.1:7447"], prefix = "cusp/circulation" }
//!
//! # or one port only, cusp's ventricle table on the other:
//! [circulation]
//! model = "../lpn/models/lv_table.toml"
//! [circulation.port.aorta]
//! peer = { connect = ["tcp/127.0.0.1:7447"] }
//! ```
//!
//! The same from the command line: `cusp run SCENE --connect tcp/127.0.0.1:7447 [--prefix P]
//! [--peer-port aorta]`. The solver sends `hello` until the peer answers (either side may start
//! first) or `connect_timeout` passes, and `shutdown` when the run ends, as the protocol says.

use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};

/// The protocol's default prefix (docs/protocol.md §2).
pub const DEFAULT_PREFIX: &str = "cusp/circulation";
/// Seconds the solver waits for the peer's first answer.
pub const DEFAULT_CONNECT_TIMEOUT_S: f64 = 30.0;
/// The longest wait a scene may ask for (an hour: a peer started by hand, later).
const MAX_CONNECT_TIMEOUT_S: f64 = 3600.0;

/// `peer = { … }`: where a running circulation is found.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Peer {
    /// Zenoh endpoints to connect to (the peer listens there); default tcp/127.0.0.1:7447 when
    /// neither `connect` nor `listen` is given.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub connect: Vec<String>,
    /// Zenoh endpoints to listen on (the peer connects here).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub listen: Vec<String>,
    /// The key-expression prefix the peer serves under.
    #[serde(default = "default_prefix")]
    pub prefix: String,
    /// Seconds to wait for the peer's first answer.
    #[serde(default = "default_timeout")]
    pub connect_timeout: f64,
}

fn default_prefix() -> String {
    DEFAULT_PREFIX.into()
}
fn default_timeout() -> f64 {
    DEFAULT_CONNECT_TIMEOUT_S
}

impl Default for Peer {
    fn default() -> Peer {
        Peer { connect: Vec::new(), listen: Vec::new(), prefix: default_prefix(), connect_timeout: default_timeout() }
    }
}

impl Peer {
    /// Check the endpoints, the prefix and the time-out; `key` names the table in errors (e.g.
    /// `circulation.port.aorta.peer`).
    pub fn check(&self, key: &str) -> std::result::Result<(), String> {
        for (k, list) in [("connect", &self.connect), ("listen", &self.listen)] {
            for e in list {
                check_endpoint(e).map_err(|why| format!("`{key}.{k}` holds \"{e}\": {why}"))?;
            }
        }
        check_prefix(&self.prefix).map_err(|why| format!("`{key}.prefix` = \"{}\": {why}", self.prefix))?;
        let t = self.connect_timeout;
        if !(t.is_finite() && t > 0.0 && t <= MAX_CONNECT_TIMEOUT_S) {
            return Err(format!("`{key}.connect_timeout` = {t}: give the seconds to wait for the peer's first answer, in (0, {MAX_CONNECT_TIMEOUT_S}]"));
        }
        Ok(())
    }

    /// One line for the log: where the peer is looked for.
    pub fn describe(&self) -> String {
        let mut parts = Vec::new();
        if !self.connect.is_empty() || self.listen.is_empty() {
            parts.push(format!("connect {}", if self.connect.is_empty() { "tcp/127.0.0.1:7447".to_string() } else { self.connect.join(", ") }));
        }
        if !self.listen.is_empty() {
            parts.push(format!("listen {}", self.listen.join(", ")));
        }
        format!("{}, prefix `{}`", parts.join(", "), self.prefix)
    }
}

/// `tcp/<host>:<port>`: the transport this build carries.
fn check_endpoint(e: &str) -> std::result::Result<(), String> {
    let Some(rest) = e.strip_prefix("tcp/") else {
        return Err("give a TCP endpoint, tcp/<host>:<port> (e.g. tcp/127.0.0.1:7447); this build carries Zenoh's TCP transport only".into());
    };
    let Some((host, port)) = rest.rsplit_once(':') else {
        return Err("no port: give tcp/<host>:<port>, e.g. tcp/127.0.0.1:7447".into());
    };
    if host.is_empty() {
        return Err("no host: give tcp/<host>:<port>, e.g. tcp/127.0.0.1:7447".into());
    }
    match port.parse::<u16>() {
        Ok(_) => Ok(()),
        Err(_) => Err(format!("port `{port}` is not a number in 0..=65535")),
    }
}

/// A Zenoh key-expression prefix: non-empty chunks separated by `/`, no wildcards or specials.
fn check_prefix(p: &str) -> std::result::Result<(), String> {
    if p.is_empty() || p.starts_with('/') || p.ends_with('/') || p.contains("//") {
        return Err("give `/`-separated non-empty parts with no leading or trailing `/`, e.g. cusp/circulation".into());
    }
    if let Some(c) = p.chars().find(|c| matches!(c, '*' | '$' | '#' | '?') || c.is_whitespace()) {
        return Err(format!("`{c}` is not allowed in a prefix (wildcards, `$`, `#`, `?` and spaces are Zenoh's); e.g. cusp/circulation"));
    }
    Ok(())
}

/// Attach to the peer: wait for its `announce` (up to `connect_timeout`). `what` names the
/// scene key in errors.
#[cfg(feature = "bus")]
pub fn attach(peer: &Peer, what: &str) -> Result<Box<dyn lpn::Circulation>> {
    use crate::coupling::bus::{connect, BusOptions};
    use std::time::Duration;
    let opts = BusOptions::client(&peer.prefix, peer.listen.clone(), peer.connect.clone());
    // A step of a slow peer (a large model, a debugger) may take long; the run waits as it does
    // for the circulation it starts itself.
    let remote = connect(&opts, "cusp run", Duration::from_secs_f64(peer.connect_timeout), Duration::from_secs(30))
        .map_err(|e| Error::Coupling(format!("{what}: the peer at {}: {e}", peer.describe())))?;
    eprintln!("circulation: {what}: peer `{}` attached over {}", lpn::Circulation::name(&remote), remote.describe());
    Ok(Box::new(Attached(remote)))
}

#[cfg(not(feature = "bus"))]
pub fn attach(_peer: &Peer, what: &str) -> Result<Box<dyn lpn::Circulation>> {
    Err(Error::Usage(format!("{what}: a running peer is attached over Zenoh, which needs the `bus` feature; rebuild with default features")))
}

/// The attached peer; told `shutdown` when the run lets go of it.
#[cfg(feature = "bus")]
struct Attached(crate::coupling::Remote<crate::coupling::bus::ZenohExchange>);

#[cfg(feature = "bus")]
impl lpn::Circulation for Attached {
    fn name(&self) -> &str {
        self.0.name()
    }
    fn ports(&self) -> &[lpn::PortInfo] {
        self.0.ports()
    }
    fn initialize(&mut self, t0_ns: i64) -> std::result::Result<Vec<f64>, lpn::LpnError> {
        self.0.initialize(t0_ns)
    }
    fn advance(&mut self, t_ns: i64, dt_ns: i64, flows: &[f64]) -> std::result::Result<Vec<f64>, lpn::LpnError> {
        self.0.advance(t_ns, dt_ns, flows)
    }
    fn save(&self) -> lpn::Snapshot {
        self.0.save()
    }
    fn restore(&mut self, snapshot: &lpn::Snapshot) -> std::result::Result<(), lpn::LpnError> {
        self.0.restore(snapshot)
    }
    fn can_roll_back(&self) -> std::result::Result<(), lpn::LpnError> {
        self.0.can_roll_back()
    }
    fn flush(&mut self) -> std::result::Result<(), lpn::LpnError> {
        self.0.flush()
    }
    fn observables(&self) -> Vec<(String, f64)> {
        self.0.observables()
    }
}

#[cfg(feature = "bus")]
impl Drop for Attached {
    fn drop(&mut self) {
        // A peer already gone has nothing to be told; it also sees this side's liveliness token
        // go when the session closes.
        let _ = self.0.shutdown("run finished");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoints_prefixes_and_timeouts_are_checked_with_what_would_be_valid() {
        let ok = Peer { connect: vec!["tcp/127.0.0.1:7447".into()], ..Peer::default() };
        assert_eq!(ok.check("circulation.peer"), Ok(()));
        for (peer, says) in [
            (Peer { connect: vec!["udp/127.0.0.1:7447".into()], ..Peer::default() }, "TCP endpoint"),
            (Peer { connect: vec!["tcp/127.0.0.1".into()], ..Peer::default() }, "no port"),
            (Peer { listen: vec!["tcp/:7447".into()], ..Peer::default() }, "no host"),
            (Peer { connect: vec!["tcp/127.0.0.1:99999".into()], ..Peer::default() }, "not a number"),
            (Peer { prefix: "cusp/*".into(), ..Peer::default() }, "not allowed"),
            (Peer { prefix: "/cusp".into(), ..Peer::default() }, "leading or trailing"),
            (Peer { prefix: String::new(), ..Peer::default() }, "non-empty"),
            (Peer { connect_timeout: 0.0, ..Peer::default() }, "connect_timeout"),
            (Peer { connect_timeout: f64::NAN, ..Peer::default() }, "connect_timeout"),
        ] {
            let e = peer.check("circulation.peer").unwrap_err();
            assert!(e.contains(says) && e.contains("circulation.peer"), "{peer:?}: {e}");
        }
        assert_eq!(Peer::default().describe(), "connect tcp/127.0.0.1:7447, prefix `cusp/circulation`");
    }
}
