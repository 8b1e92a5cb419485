//! The FMI 3.0 C ABI: Co-Simulation and Model Exchange (Scheduled Execution is refused with
//! a logged error). Same shared [`Instance`] as FMI 2; only the C signatures differ.
#![allow(non_snake_case, clippy::missing_safety_doc)]

use crate::error::FmuError;
use crate::instance::{c_str, guard, FmuState, Fmi3Logger, Instance, Kind, Logger, Status};
use crate::xml::FmiVersion;
use std::ffi::{c_char, c_int, c_void};

pub type Fmi3Instance = *mut c_void;
pub type Fmi3Status = c_int;
pub type Vr = u32;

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

fn null(arg: &'static str) -> FmuError {
    FmuError::BadArgument { arg, reason: "null pointer".into() }
}

static VERSION: &[u8] = b"3.0\0";

#[no_mangle]
pub extern "C" fn fmi3GetVersion() -> *const c_char {
    VERSION.as_ptr() as *const c_char
}

#[allow(clippy::too_many_arguments)]
unsafe fn instantiate(
    function: &str,
    kind: Kind,
    name: *const c_char,
    token: *const c_char,
    resource_path: *const c_char,
    logging_on: bool,
    env: *mut c_void,
    log: Option<Fmi3Logger>,
) -> Fmi3Instance {
    let r = std::panic::catch_unwind(|| {
        let logger = match log {
            Some(cb) => Logger::Fmi3 { cb, env },
            None => Logger::None,
        };
        let fail = |msg: String| {
            logger.log(Status::Error, "logStatusError", &format!("{function}: {msg}"));
            std::ptr::null_mut()
        };
        let name = unsafe { c_str(name) }.map(|s| s.into_owned()).unwrap_or_default();
        let Some(token) = (unsafe { c_str(token) }) else { return fail("instantiationToken is a null pointer".into()) };
        let Some(path) = (unsafe { c_str(resource_path) }) else {
            return fail("resourcePath is a null pointer; expected the path of the FMU's resources folder".into());
        };
        match Instance::new(&name, FmiVersion::V3, kind, &path, &token, logger.clone(), logging_on) {
            Ok(inst) => Box::into_raw(Box::new(inst)) as Fmi3Instance,
            Err(e) => fail(e.to_string()),
        }
    });
    r.unwrap_or(std::ptr::null_mut())
}

#[no_mangle]
pub unsafe extern "C" fn fmi3InstantiateModelExchange(
    name: *const c_char,
    token: *const c_char,
    resource_path: *const c_char,
    _visible: bool,
    logging_on: bool,
    env: *mut c_void,
    log: Option<Fmi3Logger>,
) -> Fmi3Instance {
    unsafe { instantiate("fmi3InstantiateModelExchange", Kind::ModelExchange, name, token, resource_path, logging_on, env, log) }
}

#[no_mangle]
pub unsafe extern "C" fn fmi3InstantiateCoSimulation(
    name: *const c_char,
    token: *const c_char,
    resource_path: *const c_char,
    _visible: bool,
    logging_on: bool,
    _event_mode_used: bool,
    _early_return_allowed: bool,
    _required_intermediate: *const Vr,
    _n_required_intermediate: usize,
    env: *mut c_void,
    log: Option<Fmi3Logger>,
    _intermediate_update: *mut c_void,
) -> Fmi3Instance {
    unsafe { instantiate("fmi3InstantiateCoSimulation", Kind::CoSimulation, name, token, resource_path, logging_on, env, log) }
}

#[no_mangle]
pub unsafe extern "C" fn fmi3InstantiateScheduledExecution(
    _name: *const c_char,
    _token: *const c_char,
    _resource_path: *const c_char,
    _visible: bool,
    _logging_on: bool,
    env: *mut c_void,
    log: Option<Fmi3Logger>,
    _clock_update: *mut c_void,
    _lock: *mut c_void,
    _unlock: *mut c_void,
) -> Fmi3Instance {
    let _ = std::panic::catch_unwind(|| {
        if let Some(cb) = log {
            Logger::Fmi3 { cb, env }.log(
                Status::Error,
                "logStatusError",
                "fmi3InstantiateScheduledExecution: this FMU provides Co-Simulation and Model Exchange only",
            );
        }
    });
    std::ptr::null_mut()
}

#[no_mangle]
pub unsafe extern "C" fn fmi3FreeInstance(inst: Fmi3Instance) {
    if !inst.is_null() {
        // SAFETY: from Box::into_raw in instantiate, freed once by the importer.
        let _ = std::panic::catch_unwind(|| drop(unsafe { Box::from_raw(inst as *mut Instance) }));
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi3SetDebugLogging(inst: Fmi3Instance, on: bool, _n: usize, _cats: *const *const c_char) -> Fmi3Status {
    guard(inst, "fmi3SetDebugLogging", |i| {
        i.logging_on = on;
        Ok(Status::Ok)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3EnterInitializationMode(
    inst: Fmi3Instance,
    _tolerance_defined: bool,
    _tolerance: f64,
    start_time: f64,
    _stop_time_defined: bool,
    _stop_time: f64,
) -> Fmi3Status {
    guard(inst, "fmi3EnterInitializationMode", |i| i.enter_initialization(Some(start_time)))
}

#[no_mangle]
pub unsafe extern "C" fn fmi3ExitInitializationMode(inst: Fmi3Instance) -> Fmi3Status {
    guard(inst, "fmi3ExitInitializationMode", |i| i.exit_initialization())
}

#[no_mangle]
pub unsafe extern "C" fn fmi3EnterEventMode(inst: Fmi3Instance) -> Fmi3Status {
    guard(inst, "fmi3EnterEventMode", |i| i.enter_event_mode())
}

#[no_mangle]
pub unsafe extern "C" fn fmi3Terminate(inst: Fmi3Instance) -> Fmi3Status {
    guard(inst, "fmi3Terminate", |i| i.terminate())
}

#[no_mangle]
pub unsafe extern "C" fn fmi3Reset(inst: Fmi3Instance) -> Fmi3Status {
    guard(inst, "fmi3Reset", |i| i.reset())
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetFloat64(inst: Fmi3Instance, vr: *const Vr, nvr: usize, values: *mut f64, n_values: usize) -> Fmi3Status {
    guard(inst, "fmi3GetFloat64", |i| {
        let vrs = unsafe { slice(vr, nvr, "valueReferences") }?;
        let out = unsafe { slice_mut(values, n_values, "values") }?;
        i.get_real(vrs, out)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3SetFloat64(inst: Fmi3Instance, vr: *const Vr, nvr: usize, values: *const f64, n_values: usize) -> Fmi3Status {
    guard(inst, "fmi3SetFloat64", |i| {
        let vrs = unsafe { slice(vr, nvr, "valueReferences") }?;
        let vals = unsafe { slice(values, n_values, "values") }?;
        i.set_real(vrs, vals)
    })
}

fn no_such(ty: &'static str, n: usize, vr: *const Vr) -> Result<Status, FmuError> {
    if n == 0 {
        return Ok(Status::Ok);
    }
    let first = if vr.is_null() { 0 } else { unsafe { *vr } };
    Err(FmuError::UnknownValueReference { vr: first, ty, valid: "none (this FMU has only Float64 variables)".into() })
}

macro_rules! no_variables_of_type {
    ($($get:ident $set:ident $ty:literal;)*) => {$(
        #[no_mangle]
        pub unsafe extern "C" fn $get(inst: Fmi3Instance, vr: *const Vr, nvr: usize, _v: *mut c_void, _n: usize) -> Fmi3Status {
            guard(inst, stringify!($get), |_| no_such($ty, nvr, vr))
        }
        #[no_mangle]
        pub unsafe extern "C" fn $set(inst: Fmi3Instance, vr: *const Vr, nvr: usize, _v: *const c_void, _n: usize) -> Fmi3Status {
            guard(inst, stringify!($set), |_| no_such($ty, nvr, vr))
        }
    )*};
}

no_variables_of_type! {
    fmi3GetFloat32 fmi3SetFloat32 "Float32";
    fmi3GetInt8 fmi3SetInt8 "Int8";
    fmi3GetUInt8 fmi3SetUInt8 "UInt8";
    fmi3GetInt16 fmi3SetInt16 "Int16";
    fmi3GetUInt16 fmi3SetUInt16 "UInt16";
    fmi3GetInt32 fmi3SetInt32 "Int32";
    fmi3GetUInt32 fmi3SetUInt32 "UInt32";
    fmi3GetInt64 fmi3SetInt64 "Int64";
    fmi3GetUInt64 fmi3SetUInt64 "UInt64";
    fmi3GetBoolean fmi3SetBoolean "Boolean";
    fmi3GetString fmi3SetString "String";
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetBinary(inst: Fmi3Instance, vr: *const Vr, nvr: usize, _sizes: *mut usize, _v: *mut c_void, _n: usize) -> Fmi3Status {
    guard(inst, "fmi3GetBinary", |_| no_such("Binary", nvr, vr))
}
#[no_mangle]
pub unsafe extern "C" fn fmi3SetBinary(inst: Fmi3Instance, vr: *const Vr, nvr: usize, _sizes: *const usize, _v: *const c_void, _n: usize) -> Fmi3Status {
    guard(inst, "fmi3SetBinary", |_| no_such("Binary", nvr, vr))
}
#[no_mangle]
pub unsafe extern "C" fn fmi3GetClock(inst: Fmi3Instance, vr: *const Vr, nvr: usize, _v: *mut bool) -> Fmi3Status {
    guard(inst, "fmi3GetClock", |_| no_such("Clock", nvr, vr))
}
#[no_mangle]
pub unsafe extern "C" fn fmi3SetClock(inst: Fmi3Instance, vr: *const Vr, nvr: usize, _v: *const bool) -> Fmi3Status {
    guard(inst, "fmi3SetClock", |_| no_such("Clock", nvr, vr))
}

fn unsupported(what: &str) -> Result<Status, FmuError> {
    Err(FmuError::Unsupported(format!("{what} is not provided by this FMU")))
}

macro_rules! unsupported_fn {
    ($($name:ident ( $($arg:ident : $t:ty),* ) $what:literal;)*) => {$(
        #[no_mangle]
        pub unsafe extern "C" fn $name(inst: Fmi3Instance, $($arg: $t),*) -> Fmi3Status {
            $(let _ = $arg;)*
            guard(inst, stringify!($name), |_| unsupported($what))
        }
    )*};
}

unsupported_fn! {
    fmi3GetNumberOfVariableDependencies(_vr: Vr, _n: *mut usize) "variable dependency information";
    fmi3GetVariableDependencies(_d: Vr, _e: *mut usize, _i: *mut Vr, _ei: *mut usize, _k: *mut c_int, _n: usize) "variable dependency information";
    fmi3GetDirectionalDerivative(_u: *const Vr, _nu: usize, _k: *const Vr, _nk: usize, _s: *const f64, _ns: usize, _r: *mut f64, _nr: usize) "fmi3GetDirectionalDerivative";
    fmi3GetAdjointDerivative(_u: *const Vr, _nu: usize, _k: *const Vr, _nk: usize, _s: *const f64, _ns: usize, _r: *mut f64, _nr: usize) "fmi3GetAdjointDerivative";
    fmi3EnterConfigurationMode() "Configuration mode (no structural parameters)";
    fmi3ExitConfigurationMode() "Configuration mode (no structural parameters)";
    fmi3GetIntervalDecimal(_vr: *const Vr, _n: usize, _i: *mut f64, _q: *mut c_int) "clocks";
    fmi3GetIntervalFraction(_vr: *const Vr, _n: usize, _c: *mut u64, _r: *mut u64, _q: *mut c_int) "clocks";
    fmi3GetShiftDecimal(_vr: *const Vr, _n: usize, _s: *mut f64) "clocks";
    fmi3GetShiftFraction(_vr: *const Vr, _n: usize, _c: *mut u64, _r: *mut u64) "clocks";
    fmi3SetIntervalDecimal(_vr: *const Vr, _n: usize, _i: *const f64) "clocks";
    fmi3SetIntervalFraction(_vr: *const Vr, _n: usize, _c: *const u64, _r: *const u64) "clocks";
    fmi3SetShiftDecimal(_vr: *const Vr, _n: usize, _s: *const f64) "clocks";
    fmi3SetShiftFraction(_vr: *const Vr, _n: usize, _c: *const u64, _r: *const u64) "clocks";
    fmi3EvaluateDiscreteStates() "discrete states (this FMU has none)";
    fmi3GetOutputDerivatives(_vr: *const Vr, _n: usize, _o: *const c_int, _v: *mut f64, _nv: usize) "output derivatives (maxOutputDerivativeOrder=0)";
    fmi3ActivateModelPartition(_c: Vr, _t: f64) "Scheduled Execution";
}

// ---- FMU state ---------------------------------------------------------------------------

#[no_mangle]
pub unsafe extern "C" fn fmi3GetFMUState(inst: Fmi3Instance, state: *mut *mut c_void) -> Fmi3Status {
    guard(inst, "fmi3GetFMUState", |i| {
        if state.is_null() {
            return Err(null("FMUState"));
        }
        let s = i.get_state()?;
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
pub unsafe extern "C" fn fmi3SetFMUState(inst: Fmi3Instance, state: *mut c_void) -> Fmi3Status {
    guard(inst, "fmi3SetFMUState", |i| {
        let s = unsafe { (state as *const FmuState).as_ref() }.ok_or(null("FMUState"))?;
        i.set_state(s)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3FreeFMUState(inst: Fmi3Instance, state: *mut *mut c_void) -> Fmi3Status {
    guard(inst, "fmi3FreeFMUState", |_| {
        if !state.is_null() {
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
pub unsafe extern "C" fn fmi3SerializedFMUStateSize(inst: Fmi3Instance, state: *mut c_void, size: *mut usize) -> Fmi3Status {
    guard(inst, "fmi3SerializedFMUStateSize", |_| {
        let s = unsafe { (state as *const FmuState).as_ref() }.ok_or(null("FMUState"))?;
        let size = unsafe { size.as_mut() }.ok_or(null("size"))?;
        *size = s.to_bytes().len();
        Ok(Status::Ok)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3SerializeFMUState(inst: Fmi3Instance, state: *mut c_void, bytes: *mut u8, size: usize) -> Fmi3Status {
    guard(inst, "fmi3SerializeFMUState", |_| {
        let s = unsafe { (state as *const FmuState).as_ref() }.ok_or(null("FMUState"))?;
        let b = s.to_bytes();
        if size < b.len() {
            return Err(FmuError::BadArgument { arg: "size", reason: format!("{size} bytes; the state needs {}", b.len()) });
        }
        unsafe { slice_mut(bytes, b.len(), "serializedState") }?.copy_from_slice(&b);
        Ok(Status::Ok)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3DeserializeFMUState(inst: Fmi3Instance, bytes: *const u8, size: usize, state: *mut *mut c_void) -> Fmi3Status {
    guard(inst, "fmi3DeserializeFMUState", |_| {
        let b = unsafe { slice(bytes, size, "serializedState") }?;
        if state.is_null() {
            return Err(null("FMUState"));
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

// ---- events (model exchange; co-simulation has no event mode) ------------------------------

#[no_mangle]
pub unsafe extern "C" fn fmi3UpdateDiscreteStates(
    inst: Fmi3Instance,
    discrete_states_need_update: *mut bool,
    terminate_simulation: *mut bool,
    nominals_changed: *mut bool,
    values_changed: *mut bool,
    next_event_time_defined: *mut bool,
    next_event_time: *mut f64,
) -> Fmi3Status {
    guard(inst, "fmi3UpdateDiscreteStates", |i| {
        let e = i.new_discrete_states()?;
        unsafe {
            for (p, v) in [
                (discrete_states_need_update, e.new_discrete_states_needed),
                (terminate_simulation, e.terminate_simulation),
                (nominals_changed, e.nominals_changed),
                (values_changed, e.values_changed),
                (next_event_time_defined, e.next_event_time.is_some()),
            ] {
                if let Some(p) = p.as_mut() {
                    *p = v;
                }
            }
            if let Some(p) = next_event_time.as_mut() {
                *p = e.next_event_time.unwrap_or(0.0);
            }
        }
        Ok(Status::Ok)
    })
}

// ---- model exchange ------------------------------------------------------------------------

#[no_mangle]
pub unsafe extern "C" fn fmi3EnterContinuousTimeMode(inst: Fmi3Instance) -> Fmi3Status {
    guard(inst, "fmi3EnterContinuousTimeMode", |i| i.enter_continuous_time_mode())
}

#[no_mangle]
pub unsafe extern "C" fn fmi3CompletedIntegratorStep(inst: Fmi3Instance, _no_set_prior: bool, enter_event_mode: *mut bool, terminate: *mut bool) -> Fmi3Status {
    guard(inst, "fmi3CompletedIntegratorStep", |i| {
        i.completed_integrator_step()?;
        unsafe {
            if let Some(e) = enter_event_mode.as_mut() {
                *e = false;
            }
            if let Some(t) = terminate.as_mut() {
                *t = false;
            }
        }
        Ok(Status::Ok)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3SetTime(inst: Fmi3Instance, time: f64) -> Fmi3Status {
    guard(inst, "fmi3SetTime", |i| i.set_time(time))
}

#[no_mangle]
pub unsafe extern "C" fn fmi3SetContinuousStates(inst: Fmi3Instance, x: *const f64, nx: usize) -> Fmi3Status {
    guard(inst, "fmi3SetContinuousStates", |i| {
        let x = unsafe { slice(x, nx, "continuousStates") }?;
        i.set_continuous_states(x)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetContinuousStateDerivatives(inst: Fmi3Instance, dx: *mut f64, nx: usize) -> Fmi3Status {
    guard(inst, "fmi3GetContinuousStateDerivatives", |i| {
        let out = unsafe { slice_mut(dx, nx, "derivatives") }?;
        i.get_derivatives(out)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetEventIndicators(inst: Fmi3Instance, _z: *mut f64, n: usize) -> Fmi3Status {
    guard(inst, "fmi3GetEventIndicators", |_| {
        if n == 0 {
            Ok(Status::Ok)
        } else {
            Err(FmuError::BadArgument { arg: "nEventIndicators", reason: format!("{n}; this FMU has 0 event indicators") })
        }
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetContinuousStates(inst: Fmi3Instance, x: *mut f64, nx: usize) -> Fmi3Status {
    guard(inst, "fmi3GetContinuousStates", |i| {
        let out = unsafe { slice_mut(x, nx, "continuousStates") }?;
        i.get_continuous_states(out)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetNominalsOfContinuousStates(inst: Fmi3Instance, x: *mut f64, nx: usize) -> Fmi3Status {
    guard(inst, "fmi3GetNominalsOfContinuousStates", |i| {
        let out = unsafe { slice_mut(x, nx, "nominals") }?;
        i.get_nominals(out)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetNumberOfEventIndicators(inst: Fmi3Instance, n: *mut usize) -> Fmi3Status {
    guard(inst, "fmi3GetNumberOfEventIndicators", |_| {
        *unsafe { n.as_mut() }.ok_or(null("nEventIndicators"))? = 0;
        Ok(Status::Ok)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetNumberOfContinuousStates(inst: Fmi3Instance, n: *mut usize) -> Fmi3Status {
    guard(inst, "fmi3GetNumberOfContinuousStates", |i| {
        *unsafe { n.as_mut() }.ok_or(null("nContinuousStates"))? = i.n_states();
        Ok(Status::Ok)
    })
}

// ---- co-simulation -------------------------------------------------------------------------

#[no_mangle]
pub unsafe extern "C" fn fmi3EnterStepMode(inst: Fmi3Instance) -> Fmi3Status {
    guard(inst, "fmi3EnterStepMode", |i| {
        // Without event mode the instance is in step mode right after initialisation.
        if i.kind == Kind::CoSimulation && i.mode == crate::instance::Mode::StepComplete {
            Ok(Status::Ok)
        } else {
            Err(FmuError::IllegalCall { function: "fmi3EnterStepMode", state: i.mode.as_str(), allowed: "StepMode of a co-simulation instance (hasEventMode=false)" })
        }
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3DoStep(
    inst: Fmi3Instance,
    t: f64,
    h: f64,
    _no_set_prior: bool,
    event_handling_needed: *mut bool,
    terminate_simulation: *mut bool,
    early_return: *mut bool,
    last_successful_time: *mut f64,
) -> Fmi3Status {
    guard(inst, "fmi3DoStep", |i| {
        let s = i.do_step(t, h)?;
        unsafe {
            for p in [event_handling_needed, terminate_simulation, early_return] {
                if let Some(p) = p.as_mut() {
                    *p = false;
                }
            }
            if let Some(p) = last_successful_time.as_mut() {
                let mut tt = [0.0];
                i.get_real(&[0], &mut tt)?;
                *p = tt[0];
            }
        }
        Ok(s)
    })
}
