//! The FMI 2.0 co-simulation C entry points of our FMUs (`fmi2Instantiate`, `fmi2DoStep`,
//! …), each a thin shell over [`cosim_fmu::Instance`]. One shared library serves the three
//! roles: `fmi2Instantiate` reads which one from the FMU's `resources/cosim-fmu.toml`.
//!
//! Owns: the C types of FMI 2.0, the conversion of the master's pointers into Rust values,
//! and the report of errors through the master's logger.
//! Must not: compute anything (the `cosim-fmu` crate does).
//!
//! # Safety
//!
//! This is the one crate of the workspace that allows `unsafe`: FMI's interface is C. Every
//! entry point expects what FMI 2.0 says the master passes (a component that
//! `fmi2Instantiate` returned and `fmi2FreeInstance` has not freed, arrays of the given
//! lengths, NUL-terminated strings), and each unsafe block says why it is sound under that
//! contract. A panic never crosses into C: it is caught and returned as `fmi2Fatal`.
#![allow(unsafe_code)]
#![allow(clippy::missing_safety_doc)] // the contract is FMI 2.0's, stated once above

use cosim_fmu::package::{read_manifest, MANIFEST, SCENARIO};
use cosim_fmu::{FmuError, Instance, Scalar};
use std::ffi::{c_char, c_int, c_uint, c_void, CStr, CString};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::PathBuf;

/// fmi2Status.
pub const OK: c_int = 0;
pub const WARNING: c_int = 1;
pub const DISCARD: c_int = 2;
pub const ERROR: c_int = 3;
pub const FATAL: c_int = 4;

/// fmi2Type: only co-simulation.
const CO_SIMULATION: c_int = 1;

/// fmi2Component and fmi2FMUstate.
pub type Component = *mut c_void;

/// fmi2CallbackLogger: (environment, instance name, status, category, format, …).
pub type Logger =
    unsafe extern "C" fn(*mut c_void, *const c_char, c_int, *const c_char, *const c_char, ...);

/// fmi2CallbackFunctions.
#[repr(C)]
pub struct CallbackFunctions {
    pub logger: Option<Logger>,
    pub allocate_memory: Option<unsafe extern "C" fn(usize, usize) -> *mut c_void>,
    pub free_memory: Option<unsafe extern "C" fn(*mut c_void)>,
    pub step_finished: Option<unsafe extern "C" fn(*mut c_void, c_int)>,
    pub component_environment: *mut c_void,
}

/// What a component points to.
struct Slave {
    instance: Instance,
    name: CString,
    logger: Option<Logger>,
    environment: *mut c_void,
    /// The strings fmi2GetString returned last: valid until the next call, as FMI asks.
    strings: Vec<CString>,
}

/// Send a message to the master's logger (if it gave one).
fn log(
    logger: Option<Logger>,
    environment: *mut c_void,
    name: &CStr,
    status: c_int,
    message: &str,
) {
    let Some(logger) = logger else {
        return;
    };
    let category = match status {
        OK => c"logAll",
        WARNING => c"logStatusWarning",
        ERROR => c"logStatusError",
        _ => c"logStatusFatal",
    };
    let Ok(message) = CString::new(message.replace('\0', " ")) else {
        return;
    };
    // SAFETY: the logger and its environment are the master's, from fmi2Instantiate; every
    // string is NUL-terminated and lives over the call; the message is the argument of a
    // "%s" format, so a '%' in it is not read as one.
    unsafe {
        logger(
            environment,
            name.as_ptr(),
            status,
            category.as_ptr(),
            c"%s".as_ptr(),
            message.as_ptr(),
        )
    };
}

/// Run `f` on the slave behind `c`: an error is logged and returned as fmi2Error, a panic as
/// fmi2Fatal.
unsafe fn with(
    c: Component,
    call: &str,
    f: impl FnOnce(&mut Slave) -> Result<(), FmuError>,
) -> c_int {
    if c.is_null() {
        return ERROR;
    }
    // SAFETY: a non-null component is a Box<Slave> that fmi2Instantiate leaked and
    // fmi2FreeInstance has not taken back; FMI 2.0 calls one instance from one thread at a
    // time, so this is the only reference.
    let slave = unsafe { &mut *(c as *mut Slave) };
    let result = catch_unwind(AssertUnwindSafe(|| f(slave)));
    let (status, message) = match result {
        Ok(Ok(())) => return OK,
        Ok(Err(e)) => (ERROR, format!("{call}: {e}")),
        Err(_) => (
            FATAL,
            format!("{call}: internal error (a panic); please report it"),
        ),
    };
    log(
        slave.logger,
        slave.environment,
        &slave.name,
        status,
        &message,
    );
    status
}

/// The master's array of `n` elements at `p`.
unsafe fn array<'a, T>(p: *const T, n: usize, what: &'static str) -> Result<&'a [T], FmuError> {
    if n == 0 {
        return Ok(&[]);
    }
    if p.is_null() {
        return Err(FmuError::NullArray(what));
    }
    // SAFETY: FMI 2.0: p points to n elements that the master owns over the call.
    Ok(unsafe { std::slice::from_raw_parts(p, n) })
}

/// The master's writable array of `n` elements at `p`.
unsafe fn array_mut<'a, T>(
    p: *mut T,
    n: usize,
    what: &'static str,
) -> Result<&'a mut [T], FmuError> {
    if n == 0 {
        return Ok(&mut []);
    }
    if p.is_null() {
        return Err(FmuError::NullArray(what));
    }
    // SAFETY: FMI 2.0: p points to n writable elements that the master owns over the call
    // and does not read while it lasts.
    Ok(unsafe { std::slice::from_raw_parts_mut(p, n) })
}

/// A C string of the master, if not null.
unsafe fn text<'a>(p: *const c_char) -> Option<&'a str> {
    if p.is_null() {
        return None;
    }
    // SAFETY: FMI 2.0 strings are NUL-terminated and live over the call.
    unsafe { CStr::from_ptr(p) }.to_str().ok()
}

/// The folder of an FMU's resources from `fmuResourceLocation`: a `file:` URI
/// (`file:///a/b`, `file://localhost/a/b`, `file:/a/b`), percent-encoded.
pub fn resource_dir(uri: &str) -> Option<PathBuf> {
    let rest = uri.strip_prefix("file:")?;
    let path = if let Some(r) = rest.strip_prefix("//") {
        // An authority: empty or localhost.
        let slash = r.find('/')?;
        let host = &r[..slash];
        if !(host.is_empty() || host.eq_ignore_ascii_case("localhost")) {
            return None;
        }
        &r[slash..]
    } else {
        rest
    };
    let bytes = path.as_bytes();
    let mut out = Vec::with_capacity(bytes.len());
    let mut i = 0;
    while i < bytes.len() {
        if bytes[i] == b'%' && i + 3 <= bytes.len() {
            let hex = std::str::from_utf8(&bytes[i + 1..i + 3]).ok()?;
            out.push(u8::from_str_radix(hex, 16).ok()?);
            i += 3;
        } else {
            out.push(bytes[i]);
            i += 1;
        }
    }
    Some(PathBuf::from(String::from_utf8(out).ok()?))
}

/// The instance that an FMU's resources describe, checked against the GUID the master read.
fn instance_from(uri: &str, guid: &str) -> Result<Instance, String> {
    let dir = resource_dir(uri)
        .ok_or_else(|| format!("fmuResourceLocation {uri:?} is not a file: URI of this machine"))?;
    let read = |name: &str| {
        std::fs::read_to_string(dir.join(name))
            .map_err(|e| format!("cannot read {}: {e}", dir.join(name).display()))
    };
    let (role, want, origin) = read_manifest(&read(MANIFEST)?).map_err(|e| e.to_string())?;
    if want != guid {
        return Err(format!(
            "the GUID {guid} is not this FMU's ({want}): the modelDescription.xml read by the master is of another FMU"
        ));
    }
    Instance::new(role, &read(SCENARIO)?, &origin).map_err(|e| e.to_string())
}

#[no_mangle]
pub extern "C" fn fmi2GetTypesPlatform() -> *const c_char {
    c"default".as_ptr()
}

#[no_mangle]
pub extern "C" fn fmi2GetVersion() -> *const c_char {
    c"2.0".as_ptr()
}

#[no_mangle]
pub unsafe extern "C" fn fmi2Instantiate(
    instance_name: *const c_char,
    fmu_type: c_int,
    guid: *const c_char,
    resource_location: *const c_char,
    functions: *const CallbackFunctions,
    _visible: c_int,
    _logging_on: c_int,
) -> Component {
    // SAFETY: FMI 2.0: a non-null `functions` points to the master's callbacks, alive for
    // as long as the instance.
    let (logger, environment) = match unsafe { functions.as_ref() } {
        Some(f) => (f.logger, f.component_environment),
        None => (None, std::ptr::null_mut()),
    };
    // SAFETY: FMI 2.0 strings, see `text`.
    let name = unsafe { text(instance_name) }.unwrap_or("cosim");
    let name = CString::new(name).unwrap_or_default();
    let built = catch_unwind(|| {
        if fmu_type != CO_SIMULATION {
            return Err(
                "this FMU is for co-simulation only (fmi2CoSimulation), not model exchange"
                    .to_string(),
            );
        }
        // SAFETY: as above.
        let guid = unsafe { text(guid) }.unwrap_or("");
        // SAFETY: as above.
        let uri = unsafe { text(resource_location) }
            .ok_or("fmi2Instantiate: no fmuResourceLocation: the FMU needs its resources folder")?;
        instance_from(uri, guid)
    });
    match built {
        Ok(Ok(instance)) => Box::into_raw(Box::new(Slave {
            instance,
            name,
            logger,
            environment,
            strings: Vec::new(),
        })) as Component,
        Ok(Err(message)) => {
            log(
                logger,
                environment,
                &name,
                ERROR,
                &format!("fmi2Instantiate: {message}"),
            );
            std::ptr::null_mut()
        }
        Err(_) => {
            log(
                logger,
                environment,
                &name,
                FATAL,
                "fmi2Instantiate: internal error (a panic); please report it",
            );
            std::ptr::null_mut()
        }
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2FreeInstance(c: Component) {
    if !c.is_null() {
        // SAFETY: the Box<Slave> that fmi2Instantiate leaked; FMI 2.0 frees it once.
        drop(unsafe { Box::from_raw(c as *mut Slave) });
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetDebugLogging(
    c: Component,
    _logging_on: c_int,
    _n_categories: usize,
    _categories: *const *const c_char,
) -> c_int {
    // Errors are always logged; there is nothing more to say.
    unsafe { with(c, "fmi2SetDebugLogging", |_| Ok(())) }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetupExperiment(
    c: Component,
    _tolerance_defined: c_int,
    _tolerance: f64,
    start_time: f64,
    _stop_time_defined: c_int,
    _stop_time: f64,
) -> c_int {
    unsafe { with(c, "fmi2SetupExperiment", |s| s.instance.setup(start_time)) }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2EnterInitializationMode(c: Component) -> c_int {
    unsafe {
        with(c, "fmi2EnterInitializationMode", |s| {
            s.instance.enter_initialization()
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2ExitInitializationMode(c: Component) -> c_int {
    unsafe {
        with(c, "fmi2ExitInitializationMode", |s| {
            s.instance.exit_initialization()
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2Terminate(c: Component) -> c_int {
    unsafe { with(c, "fmi2Terminate", |s| s.instance.terminate()) }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2Reset(c: Component) -> c_int {
    unsafe {
        with(c, "fmi2Reset", |s| {
            s.instance.reset();
            Ok(())
        })
    }
}

/// fmi2Get<Type>: each variable of the master's array read into its value array.
unsafe fn get_values<T>(
    c: Component,
    call: &str,
    vr: *const c_uint,
    nvr: usize,
    value: *mut T,
    get: impl Fn(&mut Instance, u32) -> Result<T, FmuError>,
) -> c_int {
    unsafe {
        with(c, call, |s| {
            let (vr, value) = (array(vr, nvr, "vr")?, array_mut(value, nvr, "value")?);
            for (r, v) in vr.iter().zip(value) {
                *v = get(&mut s.instance, *r)?;
            }
            Ok(())
        })
    }
}

/// fmi2Set<Type>: each value of the master's array set into its variable.
unsafe fn set_values<T: Copy>(
    c: Component,
    call: &str,
    vr: *const c_uint,
    nvr: usize,
    value: *const T,
    to: impl Fn(T) -> Result<Scalar, FmuError>,
) -> c_int {
    unsafe {
        with(c, call, |s| {
            for (r, v) in array(vr, nvr, "vr")?
                .iter()
                .zip(array(value, nvr, "value")?)
            {
                s.instance.set(*r, to(*v)?)?;
            }
            Ok(())
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetReal(
    c: Component,
    vr: *const c_uint,
    nvr: usize,
    value: *mut f64,
) -> c_int {
    unsafe { get_values(c, "fmi2GetReal", vr, nvr, value, Instance::get_real) }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetInteger(
    c: Component,
    vr: *const c_uint,
    nvr: usize,
    value: *mut c_int,
) -> c_int {
    unsafe { get_values(c, "fmi2GetInteger", vr, nvr, value, Instance::get_integer) }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetBoolean(
    c: Component,
    vr: *const c_uint,
    nvr: usize,
    value: *mut c_int,
) -> c_int {
    unsafe {
        get_values(c, "fmi2GetBoolean", vr, nvr, value, |i, r| {
            i.get_boolean(r).map(c_int::from)
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetString(
    c: Component,
    vr: *const c_uint,
    nvr: usize,
    value: *mut *const c_char,
) -> c_int {
    unsafe {
        with(c, "fmi2GetString", |s| {
            let (vr, value) = (array(vr, nvr, "vr")?, array_mut(value, nvr, "value")?);
            s.strings.clear();
            for r in vr {
                let t = s.instance.get_string(*r)?;
                s.strings
                    .push(CString::new(t.replace('\0', " ")).unwrap_or_default());
            }
            for (v, t) in value.iter_mut().zip(&s.strings) {
                *v = t.as_ptr();
            }
            Ok(())
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetReal(
    c: Component,
    vr: *const c_uint,
    nvr: usize,
    value: *const f64,
) -> c_int {
    unsafe { set_values(c, "fmi2SetReal", vr, nvr, value, |v| Ok(Scalar::Real(v))) }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetInteger(
    c: Component,
    vr: *const c_uint,
    nvr: usize,
    value: *const c_int,
) -> c_int {
    unsafe {
        set_values(c, "fmi2SetInteger", vr, nvr, value, |v| {
            Ok(Scalar::Integer(v))
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetBoolean(
    c: Component,
    vr: *const c_uint,
    nvr: usize,
    value: *const c_int,
) -> c_int {
    unsafe {
        set_values(c, "fmi2SetBoolean", vr, nvr, value, |v| {
            Ok(Scalar::Boolean(v != 0))
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetString(
    c: Component,
    vr: *const c_uint,
    nvr: usize,
    value: *const *const c_char,
) -> c_int {
    unsafe {
        set_values(c, "fmi2SetString", vr, nvr, value, |p| {
            // SAFETY: each string of the master's array is NUL-terminated (FMI 2.0).
            let t = text(p).ok_or(FmuError::NullArray("string"))?;
            Ok(Scalar::String(t.to_string()))
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2DoStep(
    c: Component,
    current_communication_point: f64,
    communication_step_size: f64,
    _no_set_fmu_state_prior: c_int,
) -> c_int {
    unsafe {
        with(c, "fmi2DoStep", |s| {
            s.instance
                .do_step(current_communication_point, communication_step_size)
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetFMUstate(c: Component, state: *mut Component) -> c_int {
    unsafe {
        with(c, "fmi2GetFMUstate", |s| {
            if state.is_null() {
                return Err(FmuError::NullArray("FMUstate"));
            }
            // SAFETY: `state` is the master's pointer to its FMUstate slot (FMI 2.0); a
            // non-null slot holds a state this library made and has not freed, which FMI
            // says to update in place (the master may keep that pointer).
            match (*state as *mut Instance).as_mut() {
                Some(saved) => *saved = s.instance.clone(),
                None => *state = Box::into_raw(Box::new(s.instance.clone())) as Component,
            }
            Ok(())
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetFMUstate(c: Component, state: Component) -> c_int {
    unsafe {
        with(c, "fmi2SetFMUstate", |s| {
            // SAFETY: a state from fmi2GetFMUstate of this library, not freed yet (FMI 2.0).
            match (state as *const Instance).as_ref() {
                Some(saved) => {
                    s.instance = saved.clone();
                    Ok(())
                }
                None => Err(FmuError::NullArray("FMUstate")),
            }
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2FreeFMUstate(c: Component, state: *mut Component) -> c_int {
    unsafe {
        with(c, "fmi2FreeFMUstate", |_| {
            // SAFETY: as in fmi2GetFMUstate: the slot holds a state of this library or null.
            if !state.is_null() && !(*state).is_null() {
                drop(Box::from_raw(*state as *mut Instance));
                *state = std::ptr::null_mut();
            }
            Ok(())
        })
    }
}

/// The calls for capabilities this FMU declares it does not have (canSerializeFMUstate,
/// providesDirectionalDerivative, maxOutputDerivativeOrder = 0, canRunAsynchronuously):
/// refused with the reason.
unsafe fn unsupported(c: Component, call: &'static str, why: &'static str) -> c_int {
    unsafe { with(c, call, |_| Err(FmuError::Unsupported(why))) }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SerializedFMUstateSize(
    c: Component,
    _state: Component,
    _size: *mut usize,
) -> c_int {
    unsafe {
        unsupported(
            c,
            "fmi2SerializedFMUstateSize",
            "canSerializeFMUstate is false",
        )
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SerializeFMUstate(
    c: Component,
    _state: Component,
    _bytes: *mut c_char,
    _size: usize,
) -> c_int {
    unsafe { unsupported(c, "fmi2SerializeFMUstate", "canSerializeFMUstate is false") }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2DeSerializeFMUstate(
    c: Component,
    _bytes: *const c_char,
    _size: usize,
    _state: *mut Component,
) -> c_int {
    unsafe {
        unsupported(
            c,
            "fmi2DeSerializeFMUstate",
            "canSerializeFMUstate is false",
        )
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetDirectionalDerivative(
    c: Component,
    _unknown: *const c_uint,
    _n_unknown: usize,
    _known: *const c_uint,
    _n_known: usize,
    _dv_known: *const f64,
    _dv_unknown: *mut f64,
) -> c_int {
    unsafe {
        unsupported(
            c,
            "fmi2GetDirectionalDerivative",
            "providesDirectionalDerivative is false",
        )
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetRealInputDerivatives(
    c: Component,
    _vr: *const c_uint,
    _nvr: usize,
    _order: *const c_int,
    _value: *const f64,
) -> c_int {
    unsafe {
        unsupported(
            c,
            "fmi2SetRealInputDerivatives",
            "canInterpolateInputs is false",
        )
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetRealOutputDerivatives(
    c: Component,
    _vr: *const c_uint,
    _nvr: usize,
    _order: *const c_int,
    _value: *mut f64,
) -> c_int {
    unsafe {
        unsupported(
            c,
            "fmi2GetRealOutputDerivatives",
            "maxOutputDerivativeOrder is 0",
        )
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2CancelStep(c: Component) -> c_int {
    unsafe {
        unsupported(
            c,
            "fmi2CancelStep",
            "canRunAsynchronuously is false: a step never pends",
        )
    }
}

/// fmi2GetStatus and its typed kin answer for a pending step, and no step pends here: FMI
/// 2.0 has them return fmi2Discard then.
#[no_mangle]
pub unsafe extern "C" fn fmi2GetStatus(_c: Component, _kind: c_int, _value: *mut c_int) -> c_int {
    DISCARD
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetRealStatus(_c: Component, _kind: c_int, _value: *mut f64) -> c_int {
    DISCARD
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetIntegerStatus(
    _c: Component,
    _kind: c_int,
    _value: *mut c_int,
) -> c_int {
    DISCARD
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetBooleanStatus(
    _c: Component,
    _kind: c_int,
    _value: *mut c_int,
) -> c_int {
    DISCARD
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetStringStatus(
    _c: Component,
    _kind: c_int,
    _value: *mut *const c_char,
) -> c_int {
    DISCARD
}

#[cfg(test)]
mod tests {
    use super::*;
    use cosim_fmu::Role;

    #[test]
    fn resource_locations_of_the_usual_masters_are_read() {
        for (uri, path) in [
            ("file:///tmp/a%20b/resources", "/tmp/a b/resources"),
            ("file://localhost/tmp/x/resources/", "/tmp/x/resources/"),
            ("file:/tmp/x/resources", "/tmp/x/resources"),
        ] {
            assert_eq!(resource_dir(uri), Some(PathBuf::from(path)), "{uri}");
        }
        assert_eq!(resource_dir("http://host/x"), None);
        assert_eq!(resource_dir("file://otherhost/x"), None);
    }

    /// The entry points, called as a master calls them, give the instance's numbers; bad
    /// calls give fmi2Error and no crash.
    #[test]
    fn a_master_s_calls_step_the_controller_and_refuse_bad_ones() {
        let dir = std::env::temp_dir().join(format!("cosim-fmu-export-{}", std::process::id()));
        let res = dir.join("resources");
        let _ = std::fs::create_dir_all(&res);
        let scenarios = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenarios");
        let text = match scenario::Source::read(&scenarios.join("paper-line.toml")) {
            Ok(s) => s.toml,
            Err(e) => panic!("{e}"),
        };
        let exported =
            match cosim_fmu::package::package(Role::Controller, &text, "paper-line.toml", b"") {
                Ok(e) => e,
                Err(e) => panic!("{e}"),
            };
        let manifest = format!(
            "role = \"controller\"\nguid = \"{}\"\norigin = \"paper-line.toml\"\n",
            exported.guid
        );
        assert!(std::fs::write(res.join(MANIFEST), manifest).is_ok());
        assert!(std::fs::write(res.join(SCENARIO), &text).is_ok());
        let uri = CString::new(format!("file://{}", res.display())).unwrap_or_default();
        let guid = CString::new(exported.guid.clone()).unwrap_or_default();
        // SAFETY (test): every pointer is a live CString or null; the component is freed once.
        unsafe {
            let wrong = CString::new("{00000000-0000-0000-0000-000000000000}").unwrap_or_default();
            let make = |guid: &CString, kind: c_int| {
                fmi2Instantiate(
                    c"c".as_ptr(),
                    kind,
                    guid.as_ptr(),
                    uri.as_ptr(),
                    std::ptr::null(),
                    0,
                    0,
                )
            };
            assert!(
                make(&wrong, CO_SIMULATION).is_null(),
                "a wrong GUID is refused"
            );
            assert!(make(&guid, 0).is_null(), "model exchange is refused");
            let c = make(&guid, CO_SIMULATION);
            assert!(!c.is_null());
            let mut reference = match Instance::new(Role::Controller, &text, "paper-line.toml") {
                Ok(i) => i,
                Err(e) => panic!("{e}"),
            };
            let names: Vec<String> = reference
                .variables()
                .iter()
                .map(|v| v.name.clone())
                .collect();
            let vr = |n: &str| {
                names
                    .iter()
                    .position(|x| x == n)
                    .map_or(u32::MAX, |p| p as u32)
            };
            assert_eq!(fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0), OK);
            assert_eq!(fmi2EnterInitializationMode(c), OK);
            assert_eq!(fmi2ExitInitializationMode(c), OK);
            let _ = reference.setup(0.0);
            let _ = reference.enter_initialization();
            let _ = reference.exit_initialization();
            let inputs = [
                vr("measurement.x"),
                vr("measurement.y"),
                vr("measurement.u_r"),
            ];
            let rudder = [vr("command.rudder"), vr("guidance.y_bf")];
            for k in 0..50 {
                let t = k as f64 * 0.05;
                let values = [10.0 + t, 20.0 - t, 1.0 + 0.1 * t];
                assert_eq!(fmi2SetReal(c, inputs.as_ptr(), 3, values.as_ptr()), OK);
                for (r, v) in inputs.iter().zip(values) {
                    let _ = reference.set(*r, Scalar::Real(v));
                }
                assert_eq!(fmi2DoStep(c, t, 0.05, 1), OK);
                let _ = reference.do_step(t, 0.05);
                let mut out = [0.0; 2];
                assert_eq!(fmi2GetReal(c, rudder.as_ptr(), 2, out.as_mut_ptr()), OK);
                for (r, o) in rudder.iter().zip(out) {
                    assert_eq!(
                        reference.get_real(*r).ok().map(f64::to_bits),
                        Some(o.to_bits())
                    );
                }
            }
            // Errors: a step of another size, an unknown reference, a wrong type, null arrays.
            assert_eq!(fmi2DoStep(c, 2.5, 0.1, 1), ERROR);
            let mut x = 0.0;
            let bad = [u32::MAX];
            assert_eq!(fmi2GetReal(c, bad.as_ptr(), 1, &mut x), ERROR);
            let mut b: c_int = 0;
            assert_eq!(fmi2GetBoolean(c, rudder.as_ptr(), 1, &mut b), ERROR);
            assert_eq!(fmi2GetReal(c, std::ptr::null(), 1, &mut x), ERROR);
            assert_eq!(
                fmi2GetReal(c, std::ptr::null(), 0, std::ptr::null_mut()),
                OK
            );
            // The state is saved and restored: the same step from it gives the same outputs;
            // a second save updates the first in place (the master may keep the pointer).
            let mut state: Component = std::ptr::null_mut();
            assert_eq!(fmi2GetFMUstate(c, &mut state), OK);
            let first = state;
            assert_eq!(fmi2GetFMUstate(c, &mut state), OK);
            assert_eq!(state, first);
            let (mut once, mut twice) = ([0.0; 2], [0.0; 2]);
            assert_eq!(fmi2DoStep(c, 2.5, 0.05, 1), OK);
            assert_eq!(fmi2GetReal(c, rudder.as_ptr(), 2, once.as_mut_ptr()), OK);
            assert_eq!(fmi2SetFMUstate(c, state), OK);
            assert_eq!(fmi2DoStep(c, 2.5, 0.05, 1), OK, "back at t = 2.5 s");
            assert_eq!(fmi2GetReal(c, rudder.as_ptr(), 2, twice.as_mut_ptr()), OK);
            assert_eq!(once.map(f64::to_bits), twice.map(f64::to_bits));
            assert_eq!(fmi2FreeFMUstate(c, &mut state), OK);
            assert!(state.is_null());
            assert_eq!(
                fmi2SerializeFMUstate(c, std::ptr::null_mut(), std::ptr::null_mut(), 0),
                ERROR
            );
            assert_eq!(fmi2Terminate(c), OK);
            fmi2FreeInstance(c);
            assert_eq!(fmi2DoStep(std::ptr::null_mut(), 0.0, 0.05, 1), ERROR);
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}
