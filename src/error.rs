//! The cusp package's error type: one variant per module, each carrying that module's typed
//! error (whose variants carry the numbers a user needs).

use thiserror::Error;

#[derive(Debug, Error)]
pub enum Error {
    #[error(transparent)]
    Lpn(#[from] lpn::LpnError),
    #[error(transparent)] Fmu(#[from] cusp_fmu::FmuError),
    #[error("fluid: {0}")]
    Fluid(String),
    #[error("immersed boundary: {0}")]
    Ib(String),
    #[error("valve: {0}")]
    Valve(String),
    #[error("vessel: {0}")]
    Vessel(String),
    #[error("scene {file}: {message}")]
    Scene { file: String, message: String },
    #[error("coupling: {0}")]
    Coupling(String),
    #[error("output: {0}")]
    Output(String),
    #[error("metrics: {0}")]
    Metrics(String),
    #[error("{0}")]
    Usage(String),
    /// Ctrl-C: the run stopped cleanly; the message says how far it got and what it kept.
    #[error("interrupted: {0}")]
    Interrupted(String),
    #[error("I/O error on {path}: {source}")]
    Io { path: String, #[source] source: std::io::Error },
}

impl Error {
    pub fn io(path: impl AsRef<std::path::Path>, source: std::io::Error) -> Self {
        Error::Io { path: path.as_ref().display().to_string(), source }
    }
}

pub type Result<T> = std::result::Result<T, Error>;
