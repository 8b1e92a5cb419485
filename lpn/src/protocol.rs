//! Coupling message types shared by the 3D side, the circulation server and recordings.
//! The wire format and semantics are specified in docs/protocol.md (owned by the
//! co-simulation work); the serde types live here so both sides use one definition.
