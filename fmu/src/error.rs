//! The fmu crate's one error type. Every variant says what was wrong and what would be valid;
//! at the C ABI each becomes an `fmi2Error` / `fmi3Error` status plus one logger message.

use thiserror::Error;

#[derive(Debug, Error)]
pub enum FmuError {
    /// The model itself failed (bad parameter, Newton failure, bad snapshot, ...).
    #[error(transparent)]
    Lpn(#[from] lpn::LpnError),
    /// A function was called in a state of the FMI state machine where it is not allowed.
    #[error("{function} is not allowed in state {state}; it is allowed in: {allowed}")]
    IllegalCall { function: &'static str, state: &'static str, allowed: &'static str },
    /// A value reference that the model description does not define (or of the wrong type).
    #[error("unknown value reference {vr} for type {ty}; valid {ty} value references are {valid}")]
    UnknownValueReference { vr: u32, ty: &'static str, valid: String },
    /// A variable that cannot be set now (or ever) through the setter.
    #[error("variable `{name}` (value reference {vr}) cannot be set {when}: {reason}")]
    NotSettable { name: String, vr: u32, when: &'static str, reason: &'static str },
    /// A NaN or infinite value was passed for a variable.
    #[error("variable `{name}` (value reference {vr}): value {value} is not finite; a finite {unit} value is required")]
    NonFinite { name: String, vr: u32, value: f64, unit: String },
    /// An argument of an FMI function is out of range (null pointer, size mismatch, negative step).
    #[error("argument `{arg}`: {reason}")]
    BadArgument { arg: &'static str, reason: String },
    /// The resources folder or the model file in it is missing or unreadable.
    #[error("resources: {0}")]
    Resource(String),
    /// The GUID / instantiation token passed by the importer is not the one of these resources.
    #[error("instantiation token {got} does not match the token {expected} computed from the resources; the modelDescription.xml and resources/ come from different exports")]
    Token { expected: String, got: String },
    /// The requested FMI interface type is not provided.
    #[error("{0}")]
    Unsupported(String),
    /// Writing an FMU package failed.
    #[error("package: {0}")]
    Package(String),
    #[error("I/O error on {path}: {source}")]
    Io { path: String, #[source] source: std::io::Error },
}

impl FmuError {
    pub fn io(path: impl AsRef<std::path::Path>, source: std::io::Error) -> Self {
        FmuError::Io { path: path.as_ref().display().to_string(), source }
    }
}

pub type Result<T> = std::result::Result<T, FmuError>;
