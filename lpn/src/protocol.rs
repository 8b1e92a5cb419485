//! Coupling message types shared by the 3D side, the circulation server and recordings.
//!
//! The wire format and its semantics are specified in `docs/protocol.md`; this module is the
//! one definition of the messages that both sides (and the MCAP recordings) use. Messages are
//! JSON objects tagged by `"type"`; every numeric time is an integer number of nanoseconds and
//! every step number an unsigned integer, so nothing is lost between a Rust and a Python peer.
//!
//! Port values (`flows`, `pressures`) are JSON objects keyed by port name, written in the
//! circulation's port order ([`PortValues`]). Pressures are dyn/cm², flows ml/s, with the sign
//! convention of [`crate::circulation`].
//!
//! Step numbering: `initialize` is step 0 (its reply carries the pressures at `t0_ns`); request
//! `step = k` (k ≥ 1) advances from `t_ns = t_{k-1}` by `dt_ns` and its reply carries step `k`
//! and the pressures at `t_k = t_{k-1} + dt_ns`. A snapshot's `step` is the number of steps
//! taken, so after restoring a snapshot the next request is `snapshot.step + 1`.

use crate::circulation::{PortInfo, Snapshot};
use serde::de::{MapAccess, Visitor};
use serde::ser::SerializeMap;
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use std::collections::BTreeMap;
use std::fmt;
use thiserror::Error;

/// Protocol identifier exchanged in the handshake. A peer speaking another version is refused.
pub const PROTOCOL_VERSION: &str = "cusp-cosim/1";

/// Default key-expression prefix; a run can choose another with `--prefix`.
pub const DEFAULT_PREFIX: &str = "cusp/circulation";

/// Key expressions under a prefix (see docs/protocol.md, "Key expressions").
pub mod keys {
    /// The circulation's queryable: every [`super::Request`] is a query on this key.
    pub fn rpc(prefix: &str) -> String {
        format!("{prefix}/rpc")
    }
    /// Liveliness token held by the circulation while it serves.
    pub fn alive_circulation(prefix: &str) -> String {
        format!("{prefix}/alive/circulation")
    }
    /// Liveliness token held by the solver side while it is coupled.
    pub fn alive_solver(prefix: &str) -> String {
        format!("{prefix}/alive/solver")
    }
    /// The circulation publishes its [`super::Reply::Announce`] here when it starts serving.
    pub fn announce(prefix: &str) -> String {
        format!("{prefix}/announce")
    }
    /// Copies of requests (solver → circulation), published by `cusp replay --republish`.
    pub fn tap_request(prefix: &str) -> String {
        format!("{prefix}/tap/request")
    }
    /// Copies of replies (circulation → solver), published by `cusp replay --republish`.
    pub fn tap_reply(prefix: &str) -> String {
        format!("{prefix}/tap/reply")
    }
}

/// Values per port, in port order, written as a JSON object `{"<port>": value, ...}`.
///
/// Deserialising keeps the order of the message and rejects a port named twice; checking the
/// names against a model's ports is [`PortValues::to_port_order`].
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PortValues(pub Vec<(String, f64)>);

impl PortValues {
    /// Pair `values` with the names of `ports` (same order). Lengths must agree.
    pub fn from_ports(ports: &[PortInfo], values: &[f64]) -> Result<PortValues, ProtocolError> {
        if ports.len() != values.len() {
            return Err(ProtocolError::PortCount { expected: ports.len(), got: values.len() });
        }
        Ok(PortValues(ports.iter().zip(values).map(|(p, v)| (p.name.clone(), *v)).collect()))
    }

    /// The values in the order of `ports`: every port must be present exactly once, no other
    /// name may appear, and every value must be finite. `what` names the field ("flows").
    pub fn to_port_order(&self, ports: &[PortInfo], what: &str) -> Result<Vec<f64>, ProtocolError> {
        let valid = || ports.iter().map(|p| p.name.as_str()).collect::<Vec<_>>().join(", ");
        // Fast path: same order as the ports (what every cusp peer sends).
        let mut out = vec![f64::NAN; ports.len()];
        let mut seen = vec![false; ports.len()];
        for (i, (name, v)) in self.0.iter().enumerate() {
            let idx = if ports.get(i).is_some_and(|p| &p.name == name) {
                i
            } else {
                match ports.iter().position(|p| &p.name == name) {
                    Some(j) => j,
                    None => return Err(ProtocolError::UnknownPort { name: name.clone(), valid: valid() }),
                }
            };
            if !v.is_finite() {
                return Err(ProtocolError::BadValue {
                    field: format!("{what}.{name}"),
                    value: v.to_string(),
                    reason: "must be a finite number".into(),
                });
            }
            seen[idx] = true;
            out[idx] = *v;
        }
        if let Some(missing) = seen.iter().position(|s| !s) {
            return Err(ProtocolError::MissingPort { name: ports[missing].name.clone(), valid: valid() });
        }
        Ok(out)
    }

    /// The value of one port, if present.
    pub fn get(&self, name: &str) -> Option<f64> {
        self.0.iter().find(|(n, _)| n == name).map(|(_, v)| *v)
    }

    pub fn len(&self) -> usize {
        self.0.len()
    }

    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }
}

impl Serialize for PortValues {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut m = s.serialize_map(Some(self.0.len()))?;
        for (k, v) in &self.0 {
            m.serialize_entry(k, v)?;
        }
        m.end()
    }
}

impl<'de> Deserialize<'de> for PortValues {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = PortValues;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("an object mapping port names to numbers, e.g. {\"aorta\": 93.3}")
            }
            fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<PortValues, A::Error> {
                let mut out: Vec<(String, f64)> = Vec::with_capacity(map.size_hint().unwrap_or(2));
                while let Some((k, v)) = map.next_entry::<String, f64>()? {
                    if out.iter().any(|(n, _)| *n == k) {
                        return Err(serde::de::Error::custom(format!("port `{k}` appears twice")));
                    }
                    out.push((k, v));
                }
                Ok(PortValues(out))
            }
        }
        d.deserialize_map(V)
    }
}

/// A message from the solver side to the circulation (the payload of a query on `<prefix>/rpc`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum Request {
    /// Handshake: ask for the circulation's model and ports. Harmless to repeat.
    Hello { protocol: String, client: String },
    /// Set the initial condition at `t0_ns`; the reply is `pressures` with `step: 0`.
    Initialize { t0_ns: i64 },
    /// Advance step `step` (≥ 1) from `t_ns` by `dt_ns` with the flows held over the step.
    Step { step: u64, t_ns: i64, dt_ns: i64, flows: PortValues },
    /// Take an exact copy of the state; the reply is `saved`.
    Save {},
    /// Roll back to a snapshot from an earlier `saved` reply; the reply is `restored`.
    Restore { snapshot: Snapshot },
    /// The solver side is done; the reply is `bye` and the circulation exits.
    Shutdown { reason: String },
}

impl Request {
    /// The `type` tag, for messages and logs.
    pub fn kind(&self) -> &'static str {
        match self {
            Request::Hello { .. } => "hello",
            Request::Initialize { .. } => "initialize",
            Request::Step { .. } => "step",
            Request::Save {} => "save",
            Request::Restore { .. } => "restore",
            Request::Shutdown { .. } => "shutdown",
        }
    }
}

/// A message from the circulation to the solver side (the payload of the reply to a query).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum Reply {
    /// Reply to `hello`: who the circulation is. `step`/`t_ns` are its current position
    /// (`step` 0 and `t_ns` null before `initialize`).
    Announce {
        protocol: String,
        model: String,
        ports: Vec<PortInfo>,
        step: u64,
        t_ns: Option<i64>,
        /// Whether `save`/`restore` work (absent: they do, as every peer must unless it says
        /// otherwise). The solver refuses implicit coupling and checkpoints when false.
        #[serde(default = "yes")]
        can_roll_back: bool,
    },
    /// Reply to `initialize` (step 0) and `step` (step k): pressures at `t_ns`.
    Pressures {
        step: u64,
        t_ns: i64,
        pressures: PortValues,
        /// Named internal quantities (CGS), e.g. `P_c`; may be empty.
        #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
        observables: BTreeMap<String, f64>,
    },
    /// Reply to `save`.
    Saved { snapshot: Snapshot },
    /// Reply to `restore`: the position after the rollback.
    Restored { step: u64, t_ns: i64 },
    /// Reply to `shutdown`.
    Bye {},
    /// The request was refused or failed; the state of the circulation is unchanged.
    Error(ErrorReply),
}

impl Reply {
    pub fn kind(&self) -> &'static str {
        match self {
            Reply::Announce { .. } => "announce",
            Reply::Pressures { .. } => "pressures",
            Reply::Saved { .. } => "saved",
            Reply::Restored { .. } => "restored",
            Reply::Bye {} => "bye",
            Reply::Error(_) => "error",
        }
    }
}

/// Machine-readable reason of an error reply.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ErrorCode {
    /// The payload is not JSON or not a message of this protocol.
    Malformed,
    /// The peer speaks another protocol version.
    ProtocolMismatch,
    /// A `step`, `save` or `restore` before `initialize`.
    NotInitialized,
    /// The step number is not the next one.
    WrongStep,
    /// The step's start time is not the circulation's current time.
    WrongTime,
    /// A port name the model does not have.
    UnknownPort,
    /// A port of the model is missing from `flows`.
    MissingPort,
    /// A value is not finite, or `dt_ns` is not positive.
    BadValue,
    /// A snapshot that does not fit this model.
    BadSnapshot,
    /// The model itself failed (e.g. Newton did not converge).
    ModelFailed,
    /// A reply that does not answer the request (wrong type, step or time).
    UnexpectedReply,
    /// The circulation cannot do what was asked (`save`/`restore` without state support).
    Unsupported,
}

fn yes() -> bool {
    true
}

/// Body of an error reply: a code, a sentence for the user, and the numbers behind it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ErrorReply {
    pub code: ErrorCode,
    pub message: String,
    /// The step number the circulation expected next (present for `wrong_step`/`wrong_time`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub expected_step: Option<u64>,
    /// The circulation's current time (present for `wrong_step`/`wrong_time`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub expected_t_ns: Option<i64>,
    /// The model's port names (present for `unknown_port`/`missing_port`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub valid_ports: Option<Vec<String>>,
}

/// Everything that can go wrong in an exchange, on either side.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ProtocolError {
    #[error("malformed {what}: {error} (message starts: {excerpt:?})")]
    Malformed { what: String, error: String, excerpt: String },
    #[error("protocol mismatch: we speak {ours}, the peer speaks {theirs}")]
    ProtocolMismatch { ours: String, theirs: String },
    #[error("`{request}` before `initialize`")]
    NotInitialized { request: String },
    #[error("wrong step number {got}: the circulation expects step {expected} next")]
    WrongStep { expected: u64, got: u64 },
    #[error("step {step} starts at t = {got_t_ns} ns but the circulation is at t = {expected_t_ns} ns")]
    WrongTime { step: u64, expected_t_ns: i64, got_t_ns: i64 },
    #[error("unknown port `{name}`; the model's ports are: {valid}")]
    UnknownPort { name: String, valid: String },
    #[error("port `{name}` is missing; the model's ports are: {valid}")]
    MissingPort { name: String, valid: String },
    #[error("expected {expected} port values, got {got}")]
    PortCount { expected: usize, got: usize },
    #[error("bad value {field} = {value}: {reason}")]
    BadValue { field: String, value: String, reason: String },
    #[error("bad snapshot: {0}")]
    BadSnapshot(String),
    /// `save`/`restore` asked of a circulation that cannot roll back.
    #[error("the circulation `{model}` cannot save and restore its state: {reason}")]
    NoRollback { model: String, reason: String },
    /// The circulation's process ended before it answered (its exit status and last words).
    #[error("the circulation process {what} before it answered: {detail}")]
    PeerExited { what: String, detail: String },
    #[error("the model failed: {0}")]
    ModelFailed(String),
    #[error("unexpected reply to `{request}`: {detail}")]
    UnexpectedReply { request: String, detail: String },
    /// An error reply received from the peer.
    #[error("the circulation refused `{request}` ({code:?}): {message}")]
    Remote { request: String, code: ErrorCode, message: String },
    /// No reply within the timeout.
    #[error("no reply to `{request}` (step {step}) within {waited_ms} ms: {hint}")]
    Timeout { request: String, step: u64, waited_ms: u64, hint: String },
    /// The other process went away (its liveliness token disappeared).
    #[error("the {who} went away (last completed step {step})")]
    PeerGone { who: String, step: u64 },
    /// The transport itself failed (session, network, serialisation).
    #[error("transport: {0}")]
    Transport(String),
}

impl ProtocolError {
    /// The wire code for an error reply about this failure.
    pub fn code(&self) -> ErrorCode {
        match self {
            ProtocolError::Malformed { .. } => ErrorCode::Malformed,
            ProtocolError::ProtocolMismatch { .. } => ErrorCode::ProtocolMismatch,
            ProtocolError::NotInitialized { .. } => ErrorCode::NotInitialized,
            ProtocolError::WrongStep { .. } => ErrorCode::WrongStep,
            ProtocolError::WrongTime { .. } => ErrorCode::WrongTime,
            ProtocolError::UnknownPort { .. } => ErrorCode::UnknownPort,
            ProtocolError::MissingPort { .. } => ErrorCode::MissingPort,
            ProtocolError::PortCount { .. } => ErrorCode::MissingPort,
            ProtocolError::BadValue { .. } => ErrorCode::BadValue,
            ProtocolError::BadSnapshot(_) => ErrorCode::BadSnapshot,
            ProtocolError::NoRollback { .. } => ErrorCode::Unsupported,
            ProtocolError::ModelFailed(_) => ErrorCode::ModelFailed,
            ProtocolError::Remote { code, .. } => *code,
            ProtocolError::UnexpectedReply { .. }
            | ProtocolError::Timeout { .. }
            | ProtocolError::PeerGone { .. }
            | ProtocolError::PeerExited { .. }
            | ProtocolError::Transport(_) => ErrorCode::UnexpectedReply,
        }
    }

    /// The error reply a circulation sends for this failure.
    pub fn to_reply(&self) -> ErrorReply {
        let mut r = ErrorReply {
            code: self.code(),
            message: self.to_string(),
            expected_step: None,
            expected_t_ns: None,
            valid_ports: None,
        };
        match self {
            ProtocolError::WrongStep { expected, .. } => r.expected_step = Some(*expected),
            ProtocolError::WrongTime { step, expected_t_ns, .. } => {
                r.expected_step = Some(*step);
                r.expected_t_ns = Some(*expected_t_ns);
            }
            ProtocolError::UnknownPort { valid, .. } | ProtocolError::MissingPort { valid, .. } => {
                r.valid_ports = Some(valid.split(", ").map(str::to_string).collect());
            }
            _ => {}
        }
        r
    }

    /// A `malformed` error for `bytes`, with the serde error and the start of the message.
    pub fn malformed(what: &str, bytes: &[u8], error: impl fmt::Display) -> ProtocolError {
        let text = String::from_utf8_lossy(bytes);
        let excerpt: String = text.chars().take(120).collect();
        ProtocolError::Malformed { what: what.to_string(), error: error.to_string(), excerpt }
    }
}

/// Encode a message as compact JSON.
pub fn encode<T: Serialize>(msg: &T) -> Vec<u8> {
    // Serialising these types cannot fail: every key is a string and every value finite or
    // a plain string/integer; a non-finite float would become `null` and is refused on decode.
    serde_json::to_vec(msg).unwrap_or_else(|e| format!("{{\"type\":\"error\",\"code\":\"malformed\",\"message\":\"encode failed: {e}\"}}").into_bytes())
}

/// Decode a request; a payload that is not one is a `malformed` error naming what is wrong.
pub fn decode_request(bytes: &[u8]) -> Result<Request, ProtocolError> {
    serde_json::from_slice(bytes).map_err(|e| ProtocolError::malformed("request", bytes, e))
}

/// Decode a reply; a payload that is not one is a `malformed` error naming what is wrong.
pub fn decode_reply(bytes: &[u8]) -> Result<Reply, ProtocolError> {
    serde_json::from_slice(bytes).map_err(|e| ProtocolError::malformed("reply", bytes, e))
}

/// JSON Schema (draft 2020-12) of [`Request`], stored with every MCAP channel of requests.
/// One branch per message type: its required fields, and no others (as the decoder).
pub const REQUEST_SCHEMA: &str = r##"{
  "$schema": "https://json-schema.org/draft/2020-12/schema",
  "title": "cusp.Request",
  "description": "Solver side to circulation (docs/protocol.md). Times in integer ns; flows in ml/s.",
  "type": "object",
  "oneOf": [
    {"title": "hello", "type": "object", "additionalProperties": false, "required": ["type", "protocol", "client"],
     "properties": {"type": {"const": "hello"}, "protocol": {"type": "string"}, "client": {"type": "string"}}},
    {"title": "initialize", "type": "object", "additionalProperties": false, "required": ["type", "t0_ns"],
     "properties": {"type": {"const": "initialize"}, "t0_ns": {"type": "integer"}}},
    {"title": "step", "type": "object", "additionalProperties": false, "required": ["type", "step", "t_ns", "dt_ns", "flows"],
     "properties": {"type": {"const": "step"}, "step": {"type": "integer", "minimum": 1}, "t_ns": {"type": "integer"},
                    "dt_ns": {"type": "integer", "minimum": 1}, "flows": {"$ref": "#/$defs/port_values"}}},
    {"title": "save", "type": "object", "additionalProperties": false, "required": ["type"],
     "properties": {"type": {"const": "save"}}},
    {"title": "restore", "type": "object", "additionalProperties": false, "required": ["type", "snapshot"],
     "properties": {"type": {"const": "restore"}, "snapshot": {"$ref": "#/$defs/snapshot"}}},
    {"title": "shutdown", "type": "object", "additionalProperties": false, "required": ["type", "reason"],
     "properties": {"type": {"const": "shutdown"}, "reason": {"type": "string"}}}
  ],
  "$defs": {
    "port_values": {"type": "object", "additionalProperties": {"type": "number"}},
    "snapshot": {
      "type": "object",
      "additionalProperties": false,
      "properties": {
        "model": {"type": "string"},
        "t_ns": {"type": "integer"},
        "step": {"type": "integer", "minimum": 0},
        "values": {"type": "array", "items": {"type": "number"}}
      },
      "required": ["model", "t_ns", "step", "values"]
    }
  }
}"##;

/// JSON Schema (draft 2020-12) of [`Reply`], stored with every MCAP channel of replies.
/// One branch per message type: its required fields, and no others (as the decoder).
pub const REPLY_SCHEMA: &str = r##"{
  "$schema": "https://json-schema.org/draft/2020-12/schema",
  "title": "cusp.Reply",
  "description": "Circulation to solver side (docs/protocol.md). Times in integer ns; pressures in dyn/cm^2.",
  "type": "object",
  "oneOf": [
    {"title": "announce", "type": "object", "additionalProperties": false, "required": ["type", "protocol", "model", "ports", "step", "t_ns"],
     "properties": {"type": {"const": "announce"}, "protocol": {"type": "string"}, "model": {"type": "string"},
                    "ports": {"type": "array", "items": {"$ref": "#/$defs/port"}}, "step": {"type": "integer", "minimum": 0},
                    "t_ns": {"type": ["integer", "null"]}, "can_roll_back": {"type": "boolean"}}},
    {"title": "pressures", "type": "object", "additionalProperties": false, "required": ["type", "step", "t_ns", "pressures"],
     "properties": {"type": {"const": "pressures"}, "step": {"type": "integer", "minimum": 0}, "t_ns": {"type": "integer"},
                    "pressures": {"$ref": "#/$defs/port_values"}, "observables": {"$ref": "#/$defs/port_values"}}},
    {"title": "saved", "type": "object", "additionalProperties": false, "required": ["type", "snapshot"],
     "properties": {"type": {"const": "saved"}, "snapshot": {"$ref": "#/$defs/snapshot"}}},
    {"title": "restored", "type": "object", "additionalProperties": false, "required": ["type", "step", "t_ns"],
     "properties": {"type": {"const": "restored"}, "step": {"type": "integer", "minimum": 0}, "t_ns": {"type": "integer"}}},
    {"title": "bye", "type": "object", "additionalProperties": false, "required": ["type"],
     "properties": {"type": {"const": "bye"}}},
    {"title": "error", "type": "object", "additionalProperties": false, "required": ["type", "code", "message"],
     "properties": {"type": {"const": "error"},
                    "code": {"enum": ["malformed", "protocol_mismatch", "not_initialized", "wrong_step", "wrong_time", "unknown_port",
                                      "missing_port", "bad_value", "bad_snapshot", "model_failed", "unexpected_reply", "unsupported"]},
                    "message": {"type": "string"}, "expected_step": {"type": "integer", "minimum": 0}, "expected_t_ns": {"type": "integer"},
                    "valid_ports": {"type": "array", "items": {"type": "string"}}}}
  ],
  "$defs": {
    "port": {"type": "object", "additionalProperties": false, "required": ["name", "kind"],
             "properties": {"name": {"type": "string"}, "kind": {"enum": ["inlet", "outlet"]}}},
    "port_values": {"type": "object", "additionalProperties": {"type": "number"}},
    "snapshot": {
      "type": "object",
      "additionalProperties": false,
      "properties": {
        "model": {"type": "string"},
        "t_ns": {"type": "integer"},
        "step": {"type": "integer", "minimum": 0},
        "values": {"type": "array", "items": {"type": "number"}}
      },
      "required": ["model", "t_ns", "step", "values"]
    }
  }
}"##;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::circulation::PortKind;

    fn ports() -> Vec<PortInfo> {
        vec![
            PortInfo { name: "lv".into(), kind: PortKind::Inlet },
            PortInfo { name: "aorta".into(), kind: PortKind::Outlet },
        ]
    }

    // Floats cross the wire bit-exactly (replay must reproduce pressures bitwise).
    #[test]
    fn step_request_round_trips_bitwise() {
        let values = [0.1 + 0.2, -1.0e-300, 93.33333333333333, f64::MIN_POSITIVE, 1.0 / 3.0];
        for v in values {
            let req = Request::Step {
                step: u64::MAX,
                t_ns: i64::MIN,
                dt_ns: 8_000,
                flows: PortValues(vec![("lv".into(), v), ("aorta".into(), -v)]),
            };
            let back = decode_request(&encode(&req)).unwrap();
            assert_eq!(back, req);
            if let Request::Step { flows, .. } = back {
                assert_eq!(flows.0[0].1.to_bits(), v.to_bits());
            }
        }
    }

    #[test]
    fn json_shape_is_the_documented_one() {
        let req = Request::Step { step: 3, t_ns: 16_000, dt_ns: 8_000, flows: PortValues(vec![("aorta".into(), 1.5)]) };
        assert_eq!(
            String::from_utf8(encode(&req)).unwrap(),
            r#"{"type":"step","step":3,"t_ns":16000,"dt_ns":8000,"flows":{"aorta":1.5}}"#
        );
        let rep = decode_reply(br#"{"type":"pressures","step":0,"t_ns":0,"pressures":{"aorta":1e5}}"#).unwrap();
        assert!(matches!(rep, Reply::Pressures { step: 0, .. }));
        let err = decode_reply(br#"{"type":"error","code":"wrong_step","message":"x","expected_step":4}"#).unwrap();
        assert!(matches!(err, Reply::Error(ErrorReply { code: ErrorCode::WrongStep, expected_step: Some(4), .. })));
    }

    #[test]
    fn malformed_messages_name_the_problem() {
        for (bytes, needle) in [
            (&b"not json"[..], "expected"),
            (br#"{"type":"warp"}"#, "unknown variant `warp`"),
            (br#"{"type":"step","step":1,"t_ns":0,"dt_ns":1}"#, "missing field `flows`"),
            (br#"{"type":"step","step":1,"t_ns":0,"dt_ns":1,"flows":{},"extra":1}"#, "unknown field `extra`"),
            (br#"{"type":"step","step":-1,"t_ns":0,"dt_ns":1,"flows":{}}"#, "invalid value"),
            (br#"{"type":"step","step":1,"t_ns":0.5,"dt_ns":1,"flows":{}}"#, "invalid type"),
            (br#"{"type":"step","step":1,"t_ns":0,"dt_ns":1,"flows":{"a":1,"a":2}}"#, "appears twice"),
            (br#"{"type":"step","step":1,"t_ns":0,"dt_ns":1,"flows":{"a":null}}"#, "invalid type: null"),
        ] {
            let e = decode_request(bytes).unwrap_err();
            assert_eq!(e.code(), ErrorCode::Malformed);
            assert!(e.to_string().contains(needle), "{e} should contain {needle:?}");
        }
    }

    #[test]
    fn port_values_are_checked_against_the_model() {
        let p = ports();
        let pv = PortValues(vec![("aorta".into(), 2.0), ("lv".into(), 1.0)]);
        assert_eq!(pv.to_port_order(&p, "flows").unwrap(), vec![1.0, 2.0]);
        let unknown = PortValues(vec![("lv".into(), 1.0), ("aorat".into(), 2.0)]);
        let e = unknown.to_port_order(&p, "flows").unwrap_err();
        assert_eq!(e.code(), ErrorCode::UnknownPort);
        assert!(e.to_string().contains("`aorat`") && e.to_string().contains("lv, aorta"), "{e}");
        assert_eq!(e.to_reply().valid_ports, Some(vec!["lv".to_string(), "aorta".to_string()]));
        let missing = PortValues(vec![("lv".into(), 1.0)]);
        assert_eq!(missing.to_port_order(&p, "flows").unwrap_err().code(), ErrorCode::MissingPort);
        let nan = PortValues(vec![("lv".into(), f64::NAN), ("aorta".into(), 1.0)]);
        assert_eq!(nan.to_port_order(&p, "flows").unwrap_err().code(), ErrorCode::BadValue);
    }

    #[test]
    fn schemas_are_json() {
        for s in [REQUEST_SCHEMA, REPLY_SCHEMA] {
            let v: serde_json::Value = serde_json::from_str(s).unwrap();
            assert_eq!(v["type"], "object");
        }
    }
}
