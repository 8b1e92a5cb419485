//! The cusp package's error type: one variant per module, each keeping that module's typed
//! error (whose variants carry the numbers a user needs) as its source, and the categories of
//! the layers above the modules (scene files, coupling, usage) in words.

use thiserror::Error;

#[derive(Debug, Error)]
pub enum Error {
    #[error(transparent)]
    Lpn(#[from] lpn::LpnError),
    #[error(transparent)] Fmu(#[from] cusp_fmu::FmuError),
    #[error("fluid: {0}")]
    Fluid(#[from] crate::fluid::FluidError),
    #[error("immersed boundary: {0}")]
    Ib(#[from] crate::ib::IbError),
    #[error("valve: {0}")]
    Valve(#[from] crate::valve::ValveError),
    #[error("vessel: {0}")]
    Vessel(#[from] crate::vessel::VesselError),
    #[error("scene {file}: {message}")]
    Scene { file: String, message: String },
    /// The co-simulation protocol: a peer's error reply, a time-out, a lost transport.
    #[error("coupling: {0}")]
    Protocol(#[from] lpn::protocol::ProtocolError),
    #[error("coupling: {0}")]
    Coupling(String),
    #[error("output: {0}")]
    Output(String),
    #[error("metrics: {0}")]
    Metrics(#[from] crate::metrics::MetricsError),
    #[error("{0}")]
    Usage(String),
    /// Ctrl-C: the run stopped cleanly; the message says how far it got and what it kept.
    #[error("interrupted: {0}")]
    Interrupted(String),
    /// An error with what the run knew beside it (what the time-step policy did, where the
    /// state it left was written): `note` follows the error's own text.
    #[error("{source}{note}")]
    Noted { source: Box<Error>, note: String },
    #[error("I/O error on {path}: {source}")]
    Io { path: String, #[source] source: std::io::Error },
}

impl Error {
    /// `self` with `note` appended to its text (give the separator, e.g. "; ").
    pub fn noted(self, note: impl Into<String>) -> Error {
        Error::Noted { source: Box::new(self), note: note.into() }
    }

    /// The error under any notes.
    pub fn root(&self) -> &Error {
        match self {
            Error::Noted { source, .. } => source.root(),
            e => e,
        }
    }

    pub fn io(path: impl AsRef<std::path::Path>, source: std::io::Error) -> Self {
        Error::Io { path: path.as_ref().display().to_string(), source }
    }
}

pub type Result<T> = std::result::Result<T, Error>;
