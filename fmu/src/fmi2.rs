//! The FMI 2.0 C ABI (Co-Simulation and Model Exchange). Each function translates its C
//! arguments and runs the shared [`Instance`] logic inside [`guard`]: no panic crosses the ABI.
#![allow(non_snake_case, clippy::missing_safety_doc)]

use crate::error::FmuError;
use crate::instance::{c_str, guard, FmuState, Fmi2Logger, Instance, Kind, Logger, Status};
use crate::xml::FmiVersion;
use std::ffi::{c_char, c_int, c_uint, c_void};

pub type Fmi2Component = *mut c_void;
pub type Fmi2Status = c_int;
pub type Fmi2Boolean = c_int;
pub type Fmi2ValueReference = c_uint;

#[repr(C)]
pub struct Fmi2CallbackFunctions {
    pub logger: Option<Fmi2Logger>,
    pub allocate_memory: Option<unsafe extern "C" fn(usize, usize) -> *mut c_void>,
    pub free_memory: Option<unsafe extern "C" fn(*mut c_void)>,
    pub step_finished: Option<unsafe extern "C" fn(*mut c_void, c_int)>,
    pub component_environment: *mut c_void,
}

#[repr(C)]
pub struct Fmi2EventInfo {
    pub new_discrete_states_needed: Fmi2Boolean,
    pub terminate_simulation: Fmi2Boolean,
    pub nominals_of_continuous_states_changed: Fmi2Boolean,
    pub values_of_continuous_states_changed: Fmi2Boolean,
    pub next_event_time_defined: Fmi2Boolean,
    pub next_event_time: f64,
}

/// Slice from a C array; an error for a null pointer with a non-zero length.
unsafe fn slice<'a, T>(p: *const T, n: usize, arg: &'static str) -> Result<&'a [T], FmuError> {
    if n == 0 {
        Ok(&[])
    } else if p.is_null() {
        Err(FmuError::BadArgument { arg, reason: format!("null pointer for {n} elements") })
    } else {
        Ok(unsafe { std::slice::from_raw_parts(p, n) })
    }
}

unsafe fn slice_mut<'a, T>(p: *mut T, n: usize, arg: &'static str) -> Result<&'a mut [T], FmuError> {
    if n == 0 {
        Ok(&mut [])
    } else if p.is_null() {
        Err(FmuError::BadArgument { arg, reason: format!("null pointer for {n} elements") })
    } else {
        Ok(unsafe { std::slice::from_raw_parts_mut(p, n) })
    }
}

static TYPES_PLATFORM: &[u8] = b"default\0";
static VERSION: &[u8] = b"2.0\0";

#[no_mangle]
pub extern "C" fn fmi2GetTypesPlatform() -> *const c_char {
    TYPES_PLATFORM.as_ptr() as *const c_char
}

#[no_mangle]
pub extern "C" fn fmi2GetVersion() -> *const c_char {
    VERSION.as_ptr() as *const c_char
}

#[no_mangle]
pub unsafe extern "C" fn fmi2Instantiate(
    instance_name: *const c_char,
    fmu_type: c_int,
    guid: *const c_char,
    resource_location: *const c_char,
    functions: *const Fmi2CallbackFunctions,
    _visible: Fmi2Boolean,
    logging_on: Fmi2Boolean,
) -> Fmi2Component {
    let r = std::panic::catch_unwind(|| {
        let name = unsafe { c_str(instance_name) }.map(|s| s.into_owned()).unwrap_or_default();
        let logger = match unsafe { functions.as_ref() } {
            Some(f) => match f.logger {
                Some(cb) => Logger::Fmi2 {
                    cb,
                    env: f.component_environment,
                    name: std::ffi::CString::new(name.replace('\0', " ")).unwrap_or_default(),
                },
                None => Logger::None,
            },
            None => Logger::None,
        };
        let fail = |msg: String| {
            logger.log(Status::Error, "logStatusError", &format!("fmi2Instantiate: {msg}"));
            std::ptr::null_mut()
        };
        let kind = match fmu_type {
            0 => Kind::ModelExchange,
            1 => Kind::CoSimulation,
            other => return fail(format!("fmuType {other} is not fmi2ModelExchange (0) or fmi2CoSimulation (1)")),
        };
        let Some(guid) = (unsafe { c_str(guid) }) else { return fail("fmuGUID is a null pointer".into()) };
        let Some(loc) = (unsafe { c_str(resource_location) }) else {
            return fail("fmuResourceLocation is a null pointer; expected the file: URI of the resources folder".into());
        };
        match Instance::new(&name, FmiVersion::V2, kind, &loc, &guid, logger.clone(), logging_on != 0) {
            Ok(inst) => Box::into_raw(Box::new(inst)) as Fmi2Component,
            Err(e) => fail(e.to_string()),
        }
    });
    r.unwrap_or(std::ptr::null_mut())
}

#[no_mangle]
pub unsafe extern "C" fn fmi2FreeInstance(c: Fmi2Component) {
    if !c.is_null() {
        // SAFETY: `c` came from Box::into_raw in fmi2Instantiate; the importer frees it once.
        let _ = std::panic::catch_unwind(|| drop(unsafe { Box::from_raw(c as *mut Instance) }));
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetDebugLogging(c: Fmi2Component, on: Fmi2Boolean, _n: usize, _cats: *const *const c_char) -> Fmi2Status {
    guard(c, "fmi2SetDebugLogging", |i| {
        i.logging_on = on != 0;
        Ok(Status::Ok)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetupExperiment(
    c: Fmi2Component,
    _tolerance_defined: Fmi2Boolean,
    _tolerance: f64,
    start_time: f64,
    _stop_time_defined: Fmi2Boolean,
    _stop_time: f64,
) -> Fmi2Status {
    guard(c, "fmi2SetupExperiment", |i| i.setup_experiment(start_time))
}

#[no_mangle]
pub unsafe extern "C" fn fmi2EnterInitializationMode(c: Fmi2Component) -> Fmi2Status {
    guard(c, "fmi2EnterInitializationMode", |i| i.enter_initialization(None))
}

#[no_mangle]
pub unsafe extern "C" fn fmi2ExitInitializationMode(c: Fmi2Component) -> Fmi2Status {
    guard(c, "fmi2ExitInitializationMode", |i| i.exit_initialization())
}

#[no_mangle]
pub unsafe extern "C" fn fmi2Terminate(c: Fmi2Component) -> Fmi2Status {
    guard(c, "fmi2Terminate", |i| i.terminate())
}

#[no_mangle]
pub unsafe extern "C" fn fmi2Reset(c: Fmi2Component) -> Fmi2Status {
    guard(c, "fmi2Reset", |i| i.reset())
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetReal(c: Fmi2Component, vr: *const Fmi2ValueReference, nvr: usize, value: *mut f64) -> Fmi2Status {
    guard(c, "fmi2GetReal", |i| {
        let vrs = unsafe { slice(vr, nvr, "vr") }?;
        let out = unsafe { slice_mut(value, nvr, "value") }?;
        i.get_real(vrs, out)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetReal(c: Fmi2Component, vr: *const Fmi2ValueReference, nvr: usize, value: *const f64) -> Fmi2Status {
    guard(c, "fmi2SetReal", |i| {
        let vrs = unsafe { slice(vr, nvr, "vr") }?;
        let vals = unsafe { slice(value, nvr, "value") }?;
        i.set_real(vrs, vals)
    })
}

fn no_such(ty: &'static str, n: usize, vr: *const Fmi2ValueReference) -> Result<Status, FmuError> {
    if n == 0 {
        return Ok(Status::Ok);
    }
    // SAFETY: the caller passes n value references.
    let first = if vr.is_null() { 0 } else { unsafe { *vr } };
    Err(FmuError::UnknownValueReference { vr: first, ty, valid: "none (this FMU has only Real variables)".into() })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetInteger(c: Fmi2Component, vr: *const Fmi2ValueReference, nvr: usize, _v: *mut c_int) -> Fmi2Status {
    guard(c, "fmi2GetInteger", |_| no_such("Integer", nvr, vr))
}
#[no_mangle]
pub unsafe extern "C" fn fmi2SetInteger(c: Fmi2Component, vr: *const Fmi2ValueReference, nvr: usize, _v: *const c_int) -> Fmi2Status {
    guard(c, "fmi2SetInteger", |_| no_such("Integer", nvr, vr))
}
#[no_mangle]
pub unsafe extern "C" fn fmi2GetBoolean(c: Fmi2Component, vr: *const Fmi2ValueReference, nvr: usize, _v: *mut c_int) -> Fmi2Status {
    guard(c, "fmi2GetBoolean", |_| no_such("Boolean", nvr, vr))
}
#[no_mangle]
pub unsafe extern "C" fn fmi2SetBoolean(c: Fmi2Component, vr: *const Fmi2ValueReference, nvr: usize, _v: *const c_int) -> Fmi2Status {
    guard(c, "fmi2SetBoolean", |_| no_such("Boolean", nvr, vr))
}
#[no_mangle]
pub unsafe extern "C" fn fmi2GetString(c: Fmi2Component, vr: *const Fmi2ValueReference, nvr: usize, _v: *mut *const c_char) -> Fmi2Status {
    guard(c, "fmi2GetString", |_| no_such("String", nvr, vr))
}
#[no_mangle]
pub unsafe extern "C" fn fmi2SetString(c: Fmi2Component, vr: *const Fmi2ValueReference, nvr: usize, _v: *const *const c_char) -> Fmi2Status {
    guard(c, "fmi2SetString", |_| no_such("String", nvr, vr))
}

// ---- FMU state ---------------------------------------------------------------------------

#[no_mangle]
pub unsafe extern "C" fn fmi2GetFMUstate(c: Fmi2Component, state: *mut *mut c_void) -> Fmi2Status {
    guard(c, "fmi2GetFMUstate", |i| {
        if state.is_null() {
            return Err(FmuError::BadArgument { arg: "FMUstate", reason: "null pointer".into() });
        }
        let s = i.get_state()?;
        // SAFETY: `state` is a valid out-pointer; a non-null *state is one we allocated.
        unsafe {
            if (*state).is_null() {
                *state = Box::into_raw(Box::new(s)) as *mut c_void;
            } else {
                *((*state) as *mut FmuState) = s;
            }
        }
        Ok(Status::Ok)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetFMUstate(c: Fmi2Component, state: *mut c_void) -> Fmi2Status {
    guard(c, "fmi2SetFMUstate", |i| {
        // SAFETY: a non-null state pointer is one we allocated in get/deserialize.
        let s = unsafe { (state as *const FmuState).as_ref() }.ok_or(FmuError::BadArgument { arg: "FMUstate", reason: "null pointer".into() })?;
        i.set_state(s)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2FreeFMUstate(c: Fmi2Component, state: *mut *mut c_void) -> Fmi2Status {
    guard(c, "fmi2FreeFMUstate", |_| {
        if !state.is_null() {
            // SAFETY: *state is null or one we allocated.
            unsafe {
                if !(*state).is_null() {
                    drop(Box::from_raw((*state) as *mut FmuState));
                    *state = std::ptr::null_mut();
                }
            }
        }
        Ok(Status::Ok)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SerializedFMUstateSize(c: Fmi2Component, state: *mut c_void, size: *mut usize) -> Fmi2Status {
    guard(c, "fmi2SerializedFMUstateSize", |_| {
        let s = unsafe { (state as *const FmuState).as_ref() }.ok_or(FmuError::BadArgument { arg: "FMUstate", reason: "null pointer".into() })?;
        if size.is_null() {
            return Err(FmuError::BadArgument { arg: "size", reason: "null pointer".into() });
        }
        unsafe { *size = s.to_bytes().len() };
        Ok(Status::Ok)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SerializeFMUstate(c: Fmi2Component, state: *mut c_void, bytes: *mut c_char, size: usize) -> Fmi2Status {
    guard(c, "fmi2SerializeFMUstate", |_| {
        let s = unsafe { (state as *const FmuState).as_ref() }.ok_or(FmuError::BadArgument { arg: "FMUstate", reason: "null pointer".into() })?;
        let b = s.to_bytes();
        if size < b.len() {
            return Err(FmuError::BadArgument { arg: "size", reason: format!("{size} bytes; the state needs {}", b.len()) });
        }
        let out = unsafe { slice_mut(bytes as *mut u8, b.len(), "serializedState") }?;
        out.copy_from_slice(&b);
        Ok(Status::Ok)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2DeSerializeFMUstate(c: Fmi2Component, bytes: *const c_char, size: usize, state: *mut *mut c_void) -> Fmi2Status {
    guard(c, "fmi2DeSerializeFMUstate", |_| {
        let b = unsafe { slice(bytes as *const u8, size, "serializedState") }?;
        if state.is_null() {
            return Err(FmuError::BadArgument { arg: "FMUstate", reason: "null pointer".into() });
        }
        let s = FmuState::from_bytes(b)?;
        unsafe {
            if (*state).is_null() {
                *state = Box::into_raw(Box::new(s)) as *mut c_void;
            } else {
                *((*state) as *mut FmuState) = s;
            }
        }
        Ok(Status::Ok)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetDirectionalDerivative(
    c: Fmi2Component,
    _unknown: *const Fmi2ValueReference,
    _nu: usize,
    _known: *const Fmi2ValueReference,
    _nk: usize,
    _dv_known: *const f64,
    _dv_unknown: *mut f64,
) -> Fmi2Status {
    guard(c, "fmi2GetDirectionalDerivative", |_| {
        Err(FmuError::Unsupported("directional derivatives are not provided (providesDirectionalDerivative=false)".into()))
    })
}

// ---- model exchange ------------------------------------------------------------------------

#[no_mangle]
pub unsafe extern "C" fn fmi2EnterEventMode(c: Fmi2Component) -> Fmi2Status {
    guard(c, "fmi2EnterEventMode", |i| i.enter_event_mode())
}

#[no_mangle]
pub unsafe extern "C" fn fmi2NewDiscreteStates(c: Fmi2Component, info: *mut Fmi2EventInfo) -> Fmi2Status {
    guard(c, "fmi2NewDiscreteStates", |i| {
        let out = unsafe { info.as_mut() }.ok_or(FmuError::BadArgument { arg: "eventInfo", reason: "null pointer".into() })?;
        let e = i.new_discrete_states()?;
        out.new_discrete_states_needed = e.new_discrete_states_needed as c_int;
        out.terminate_simulation = e.terminate_simulation as c_int;
        out.nominals_of_continuous_states_changed = e.nominals_changed as c_int;
        out.values_of_continuous_states_changed = e.values_changed as c_int;
        out.next_event_time_defined = e.next_event_time.is_some() as c_int;
        out.next_event_time = e.next_event_time.unwrap_or(0.0);
        Ok(Status::Ok)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2EnterContinuousTimeMode(c: Fmi2Component) -> Fmi2Status {
    guard(c, "fmi2EnterContinuousTimeMode", |i| i.enter_continuous_time_mode())
}

#[no_mangle]
pub unsafe extern "C" fn fmi2CompletedIntegratorStep(
    c: Fmi2Component,
    _no_set_prior: Fmi2Boolean,
    enter_event_mode: *mut Fmi2Boolean,
    terminate: *mut Fmi2Boolean,
) -> Fmi2Status {
    guard(c, "fmi2CompletedIntegratorStep", |i| {
        i.completed_integrator_step()?;
        unsafe {
            if let Some(e) = enter_event_mode.as_mut() {
                *e = 0;
            }
            if let Some(t) = terminate.as_mut() {
                *t = 0;
            }
        }
        Ok(Status::Ok)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetTime(c: Fmi2Component, time: f64) -> Fmi2Status {
    guard(c, "fmi2SetTime", |i| i.set_time(time))
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetContinuousStates(c: Fmi2Component, x: *const f64, nx: usize) -> Fmi2Status {
    guard(c, "fmi2SetContinuousStates", |i| {
        let x = unsafe { slice(x, nx, "x") }?;
        i.set_continuous_states(x)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetDerivatives(c: Fmi2Component, dx: *mut f64, nx: usize) -> Fmi2Status {
    guard(c, "fmi2GetDerivatives", |i| {
        let out = unsafe { slice_mut(dx, nx, "derivatives") }?;
        i.get_derivatives(out)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetEventIndicators(c: Fmi2Component, _z: *mut f64, ni: usize) -> Fmi2Status {
    guard(c, "fmi2GetEventIndicators", |_| {
        if ni == 0 {
            Ok(Status::Ok)
        } else {
            Err(FmuError::BadArgument { arg: "ni", reason: format!("{ni}; this FMU has 0 event indicators") })
        }
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetContinuousStates(c: Fmi2Component, x: *mut f64, nx: usize) -> Fmi2Status {
    guard(c, "fmi2GetContinuousStates", |i| {
        let out = unsafe { slice_mut(x, nx, "x") }?;
        i.get_continuous_states(out)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetNominalsOfContinuousStates(c: Fmi2Component, x: *mut f64, nx: usize) -> Fmi2Status {
    guard(c, "fmi2GetNominalsOfContinuousStates", |i| {
        let out = unsafe { slice_mut(x, nx, "x_nominal") }?;
        i.get_nominals(out)
    })
}

// ---- co-simulation -------------------------------------------------------------------------

#[no_mangle]
pub unsafe extern "C" fn fmi2SetRealInputDerivatives(
    c: Fmi2Component,
    _vr: *const Fmi2ValueReference,
    _nvr: usize,
    _order: *const c_int,
    _value: *const f64,
) -> Fmi2Status {
    guard(c, "fmi2SetRealInputDerivatives", |_| {
        Err(FmuError::Unsupported("input derivatives are not used (canInterpolateInputs=false)".into()))
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetRealOutputDerivatives(
    c: Fmi2Component,
    _vr: *const Fmi2ValueReference,
    _nvr: usize,
    _order: *const c_int,
    _value: *mut f64,
) -> Fmi2Status {
    guard(c, "fmi2GetRealOutputDerivatives", |_| {
        Err(FmuError::Unsupported("output derivatives are not provided (maxOutputDerivativeOrder=0)".into()))
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2DoStep(c: Fmi2Component, t: f64, h: f64, _no_set_prior: Fmi2Boolean) -> Fmi2Status {
    guard(c, "fmi2DoStep", |i| i.do_step(t, h))
}

#[no_mangle]
pub unsafe extern "C" fn fmi2CancelStep(c: Fmi2Component) -> Fmi2Status {
    guard(c, "fmi2CancelStep", |_| Err(FmuError::Unsupported("doStep is synchronous; there is no step to cancel".into())))
}

fn status_query(kind: c_int) -> Result<Status, FmuError> {
    Err(FmuError::Unsupported(format!("status kind {kind}: doStep is synchronous and never returns fmi2Pending")))
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetStatus(c: Fmi2Component, kind: c_int, _v: *mut c_int) -> Fmi2Status {
    guard(c, "fmi2GetStatus", |_| status_query(kind))
}
#[no_mangle]
pub unsafe extern "C" fn fmi2GetRealStatus(c: Fmi2Component, kind: c_int, value: *mut f64) -> Fmi2Status {
    guard(c, "fmi2GetRealStatus", |i| {
        // fmi2LastSuccessfulTime = 2
        if kind == 2 {
            if let Some(v) = unsafe { value.as_mut() } {
                let mut t = [0.0];
                i.get_real(&[0], &mut t)?;
                *v = t[0];
                return Ok(Status::Ok);
            }
        }
        status_query(kind)
    })
}
#[no_mangle]
pub unsafe extern "C" fn fmi2GetIntegerStatus(c: Fmi2Component, kind: c_int, _v: *mut c_int) -> Fmi2Status {
    guard(c, "fmi2GetIntegerStatus", |_| status_query(kind))
}
#[no_mangle]
pub unsafe extern "C" fn fmi2GetBooleanStatus(c: Fmi2Component, kind: c_int, _v: *mut c_int) -> Fmi2Status {
    guard(c, "fmi2GetBooleanStatus", |_| status_query(kind))
}
#[no_mangle]
pub unsafe extern "C" fn fmi2GetStringStatus(c: Fmi2Component, kind: c_int, _v: *mut *const c_char) -> Fmi2Status {
    guard(c, "fmi2GetStringStatus", |_| status_query(kind))
}
