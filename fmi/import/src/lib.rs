//! A foreign FMI 2.0 co-simulation FMU, loaded and stepped: the `.fmu` unpacked into a folder
//! of its own, its description read and checked against a role's mapping
//! ([`cosim_fmu::mapping`]), its shared library loaded, and each FMI call made with the
//! FMU's own log messages kept for the error that a failed call gives.
//!
//! Owns: the FMI 2.0 C types and calls of an importer.
//! Must not: know the step protocol or the bus (the FMU node does), or compute anything.
//!
//! # Safety
//!
//! With `cosim-fmu-export` this is one of the two crates of the workspace that allow
//! `unsafe`: calling into a C library is unsafe by nature. The contract we rely on is FMI
//! 2.0's: the functions have the signatures of `fmi2Functions.h`, the component they return
//! stays valid until `fmi2FreeInstance`, and the FMU calls our logger only during our calls.
//! An FMU that breaks it can crash its process, which is why an FMU runs in a process of its
//! own (a node), never in the launcher.
#![allow(unsafe_code)]

use cosim_fmu::mapping::{check, Checked, Mapping};
use cosim_fmu::read::{description, Description};
use cosim_fmu::{Role, Scalar};
use std::ffi::{c_char, c_int, c_uint, c_void, CStr, CString};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// What went wrong with an FMU, and what to do.
#[derive(Debug, thiserror::Error)]
pub enum ImportError {
    #[error("cannot read the FMU {path}: {reason}")]
    Read { path: String, reason: String },
    #[error("{path} is not an FMU: {reason}")]
    NotFmu { path: String, reason: String },
    #[error("{path}: {}", .problems.join("; "))]
    Mapping { path: String, problems: Vec<String> },
    #[error("{path}: cannot load its library {library}: {reason}")]
    Load {
        path: String,
        library: String,
        reason: String,
    },
    #[error("{path}: {call} returned {status}{}", log_suffix(.log))]
    Call {
        path: String,
        call: &'static str,
        status: &'static str,
        log: Vec<String>,
    },
}

fn log_suffix(log: &[String]) -> String {
    if log.is_empty() {
        " (the FMU logged nothing)".into()
    } else {
        format!(": the FMU says: {}", log.join(" | "))
    }
}

fn status_name(s: c_int) -> &'static str {
    match s {
        0 => "fmi2OK",
        1 => "fmi2Warning",
        2 => "fmi2Discard",
        3 => "fmi2Error",
        4 => "fmi2Fatal",
        5 => "fmi2Pending",
        _ => "an unknown status",
    }
}

type Component = *mut c_void;
type Logger =
    unsafe extern "C" fn(*mut c_void, *const c_char, c_int, *const c_char, *const c_char, ...);

#[repr(C)]
struct CallbackFunctions {
    logger: Option<Logger>,
    allocate_memory: Option<unsafe extern "C" fn(usize, usize) -> *mut c_void>,
    free_memory: Option<unsafe extern "C" fn(*mut c_void)>,
    step_finished: Option<unsafe extern "C" fn(*mut c_void, c_int)>,
    component_environment: *mut c_void,
}

/// The environment of `src/logger.c`: where it hands each formatted message.
#[repr(C)]
struct LogEnv {
    sink: unsafe extern "C" fn(*mut c_void, c_int, *const c_char, *const c_char),
    data: *mut c_void,
}

extern "C" {
    fn cosim_fmi2_logger(
        env: *mut c_void,
        instance: *const c_char,
        status: c_int,
        category: *const c_char,
        format: *const c_char,
        ...
    );
}

extern "C" fn calloc_memory(n: usize, size: usize) -> *mut c_void {
    // SAFETY: calloc has no preconditions; FMI 2.0 masters pass it as allocateMemory.
    unsafe { libc_calloc(n, size) }
}

extern "C" fn free_memory(p: *mut c_void) {
    // SAFETY: p came from calloc_memory (FMI 2.0: the FMU frees only what it allocated).
    unsafe { libc_free(p) }
}

extern "C" {
    #[link_name = "calloc"]
    fn libc_calloc(n: usize, size: usize) -> *mut c_void;
    #[link_name = "free"]
    fn libc_free(p: *mut c_void);
}

/// Log messages kept for a failed call's error.
const LOG_KEPT: usize = 20;

/// Where the logger's messages go: kept until the next call's error takes them.
unsafe extern "C" fn sink(
    data: *mut c_void,
    status: c_int,
    category: *const c_char,
    message: *const c_char,
) {
    // SAFETY: `data` is the Box<Mutex<Vec<String>>> of the Fmu that made this environment,
    // alive for as long as its instance; the strings are NUL-terminated (src/logger.c).
    let (log, category, message) = unsafe {
        (
            &*(data as *const Mutex<Vec<String>>),
            CStr::from_ptr(category).to_string_lossy(),
            CStr::from_ptr(message).to_string_lossy(),
        )
    };
    if let Ok(mut l) = log.lock() {
        // The newest LOG_KEPT: an FMU that logs as it steps must not push out the words of
        // the call that failed.
        if l.len() >= LOG_KEPT {
            l.remove(0);
        }
        // One line: an error names it in one.
        let message = message.split_whitespace().collect::<Vec<_>>().join(" ");
        l.push(format!("[{} {category}] {message}", status_name(status)));
    }
}

type NoArg = unsafe extern "C" fn(Component) -> c_int;
type GetReal = unsafe extern "C" fn(Component, *const c_uint, usize, *mut f64) -> c_int;
type SetReal = unsafe extern "C" fn(Component, *const c_uint, usize, *const f64) -> c_int;
type GetInt = unsafe extern "C" fn(Component, *const c_uint, usize, *mut c_int) -> c_int;
type SetInt = unsafe extern "C" fn(Component, *const c_uint, usize, *const c_int) -> c_int;
type SetString =
    unsafe extern "C" fn(Component, *const c_uint, usize, *const *const c_char) -> c_int;

/// The FMI 2.0 functions a co-simulation node calls.
struct Api {
    instantiate: unsafe extern "C" fn(
        *const c_char,
        c_int,
        *const c_char,
        *const c_char,
        *const CallbackFunctions,
        c_int,
        c_int,
    ) -> Component,
    free_instance: unsafe extern "C" fn(Component),
    setup_experiment: unsafe extern "C" fn(Component, c_int, f64, f64, c_int, f64) -> c_int,
    enter_initialization: NoArg,
    exit_initialization: NoArg,
    terminate: NoArg,
    get_real: GetReal,
    set_real: SetReal,
    get_integer: GetInt,
    set_integer: SetInt,
    get_boolean: GetInt,
    set_boolean: SetInt,
    set_string: SetString,
    do_step: unsafe extern "C" fn(Component, f64, f64, c_int) -> c_int,
}

impl Api {
    fn load(lib: &libloading::Library) -> Result<Api, String> {
        macro_rules! sym {
            ($name:literal) => {
                // SAFETY: the symbol is FMI 2.0's function of that name, whose C signature is
                // the field's type (fmi2Functions.h).
                *unsafe { lib.get(concat!($name, "\0").as_bytes()) }
                    .map_err(|e| format!("no function {}: {e}", $name))?
            };
        }
        Ok(Api {
            instantiate: sym!("fmi2Instantiate"),
            free_instance: sym!("fmi2FreeInstance"),
            setup_experiment: sym!("fmi2SetupExperiment"),
            enter_initialization: sym!("fmi2EnterInitializationMode"),
            exit_initialization: sym!("fmi2ExitInitializationMode"),
            terminate: sym!("fmi2Terminate"),
            get_real: sym!("fmi2GetReal"),
            set_real: sym!("fmi2SetReal"),
            get_integer: sym!("fmi2GetInteger"),
            set_integer: sym!("fmi2SetInteger"),
            get_boolean: sym!("fmi2GetBoolean"),
            set_boolean: sym!("fmi2SetBoolean"),
            set_string: sym!("fmi2SetString"),
            do_step: sym!("fmi2DoStep"),
        })
    }
}

/// The platform folder and library suffix of this machine (FMI 2.0).
fn platform() -> (&'static str, &'static str) {
    cosim_fmu::package::platform().unwrap_or(("linux64", ".so"))
}

/// A `file:` URI of a folder, with what RFC 3986 does not allow in a path percent-encoded.
fn file_uri(dir: &Path) -> String {
    let mut out = String::from("file://");
    for b in dir.display().to_string().bytes() {
        if b.is_ascii_alphanumeric() || b"/-._~".contains(&b) {
            out.push(b as char);
        } else {
            out.push_str(&format!("%{b:02X}"));
        }
    }
    out
}

/// A folder of its own for an unpacked FMU, removed on drop.
struct Unpacked(PathBuf);

impl Drop for Unpacked {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// The libraries an FMU needs in the process before it loads, opened with their symbols
/// global: those in `COSIM_FMU_PRELOAD` (paths separated by `:`), and for an FMU made by
/// pythonfmu (its `resources/slavemodule.txt`) the Python library of `COSIM_PYTHON` (or
/// `python3`), whose symbols its binary uses without linking to it (a Python master such as
/// FMPy has them already).
fn preload(pythonfmu: bool) -> Result<Vec<libloading::os::unix::Library>, String> {
    let mut paths: Vec<PathBuf> = std::env::var("COSIM_FMU_PRELOAD")
        .map(|v| {
            v.split(':')
                .filter(|p| !p.is_empty())
                .map(PathBuf::from)
                .collect()
        })
        .unwrap_or_default();
    if pythonfmu {
        let python = std::env::var("COSIM_PYTHON").unwrap_or_else(|_| "python3".into());
        let out = std::process::Command::new(&python)
            .args([
                "-c",
                "import os, sysconfig as s; d = s.get_config_var('LIBDIR') or ''; n = [s.get_config_var(k) for k in ('INSTSONAME', 'LDLIBRARY')]; print(next((os.path.join(d, x) for x in n if x and os.path.exists(os.path.join(d, x))), n[0] or ''))",
            ])
            .output()
            .map_err(|e| format!("a pythonfmu FMU needs Python's library, but {python} does not run ({e}): set COSIM_PYTHON"))?;
        let lib = String::from_utf8_lossy(&out.stdout).trim().to_string();
        if !out.status.success() || lib.is_empty() {
            return Err(format!("a pythonfmu FMU needs Python's library, and {python} does not say where it is: set COSIM_FMU_PRELOAD to libpython3.*.so"));
        }
        paths.push(PathBuf::from(lib));
    }
    paths
        .iter()
        .map(|p| {
            let flags = libloading::os::unix::RTLD_NOW | libloading::os::unix::RTLD_GLOBAL;
            // SAFETY: a library the FMU needs (named by the user or its Python's); its
            // initialisers run as the FMU's would.
            unsafe { libloading::os::unix::Library::open(Some(p), flags) }
                .map_err(|e| format!("cannot preload {}: {e} (a Python built without --enable-shared has no libpython to load)", p.display()))
        })
        .collect()
}

/// An FMU read and checked against a role's mapping, not loaded: what the launcher does
/// before a run (an FMU's code never runs in the launcher's process).
#[derive(Debug, Clone)]
pub struct Inspected {
    pub description: Description,
    pub checked: Checked,
    /// Its shared library for this platform, inside the archive.
    pub library: String,
}

/// Read an FMU's description, check the mapping against it, and find its library.
pub fn inspect(
    path: &Path,
    role: Role,
    mapping: &Mapping,
    h: f64,
) -> Result<Inspected, ImportError> {
    read_checked(path, role, mapping, h).map(|(i, _)| i)
}

fn read_checked(
    path: &Path,
    role: Role,
    mapping: &Mapping,
    h: f64,
) -> Result<(Inspected, zip::ZipArchive<std::fs::File>), ImportError> {
    let shown = path.display().to_string();
    let file = std::fs::File::open(path).map_err(|e| ImportError::Read {
        path: shown.clone(),
        reason: e.to_string(),
    })?;
    let not_fmu = |reason: String| ImportError::NotFmu {
        path: shown.clone(),
        reason,
    };
    let mut zip =
        zip::ZipArchive::new(file).map_err(|e| not_fmu(format!("not a zip archive ({e})")))?;
    let xml = {
        let mut f = zip
            .by_name("modelDescription.xml")
            .map_err(|_| not_fmu("it has no modelDescription.xml".into()))?;
        let mut s = String::new();
        std::io::Read::read_to_string(&mut f, &mut s)
            .map_err(|e| not_fmu(format!("modelDescription.xml: {e}")))?;
        s
    };
    let d = description(&xml).map_err(|e| not_fmu(format!("modelDescription.xml: {e}")))?;
    let checked = check(&d, role, mapping, h).map_err(|problems| ImportError::Mapping {
        path: shown.clone(),
        problems,
    })?;
    let id = d
        .co_simulation
        .as_ref()
        .map(|c| c.model_identifier.clone())
        .unwrap_or_default();
    let (folder, suffix) = platform();
    let library = format!("binaries/{folder}/{id}{suffix}");
    if zip.by_name(&library).is_err() {
        return Err(ImportError::Load {
            path: shown,
            library,
            reason: format!(
                "the FMU has no binary for this platform ({folder}): export it for {folder}"
            ),
        });
    }
    Ok((
        Inspected {
            description: d,
            checked,
            library,
        },
        zip,
    ))
}

/// An FMU instance in a node role.
pub struct Fmu {
    path: String,
    api: Api,
    component: Component,
    checked: Checked,
    description: Description,
    initialized: bool,
    /// The worst status a call returned (FMI 2.0: after fmi2Error only fmi2FreeInstance may
    /// follow; after fmi2Fatal nothing).
    worst: std::cell::Cell<c_int>,
    // Dropped in this order after `component` is freed (see Drop): the callbacks and the log
    // the FMU may still use, the library, then the folder.
    _callbacks: Box<CallbackFunctions>,
    _env: Box<LogEnv>,
    log: Box<Mutex<Vec<String>>>,
    _library: libloading::Library,
    _preloaded: Vec<libloading::os::unix::Library>,
    _dir: Unpacked,
}

impl Fmu {
    /// Unpack, read, check against `mapping` for `role` at step `h`, load and instantiate.
    pub fn open(
        path: &Path,
        role: Role,
        mapping: &Mapping,
        h: f64,
        instance_name: &str,
    ) -> Result<Fmu, ImportError> {
        let shown = path.display().to_string();
        let (inspected, mut zip) = read_checked(path, role, mapping, h)?;
        let not_fmu = |reason: String| ImportError::NotFmu {
            path: shown.clone(),
            reason,
        };
        static COUNT: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
        let dir = Unpacked(std::env::temp_dir().join(format!(
            "cosim-fmu-{}-{}",
            std::process::id(),
            COUNT.fetch_add(1, std::sync::atomic::Ordering::SeqCst)
        )));
        zip.extract(&dir.0)
            .map_err(|e| not_fmu(format!("cannot unpack it: {e}")))?;
        let Inspected {
            description: d,
            checked,
            library: library_name,
        } = inspected;
        let library_path = dir.0.join(&library_name);
        let load = |reason: String| ImportError::Load {
            path: shown.clone(),
            library: library_name.clone(),
            reason,
        };
        let pythonfmu = dir.0.join("resources").join("slavemodule.txt").is_file();
        let preloaded = preload(pythonfmu).map_err(load)?;
        // SAFETY: loading runs the library's initialisers: an FMU's code, trusted as any FMU
        // is by its master, and run in this process (a node) only.
        let library =
            unsafe { libloading::Library::new(&library_path) }.map_err(|e| load(e.to_string()))?;
        let api = Api::load(&library).map_err(load)?;
        let log: Box<Mutex<Vec<String>>> = Box::new(Mutex::new(Vec::new()));
        let mut env = Box::new(LogEnv {
            sink,
            data: &*log as *const Mutex<Vec<String>> as *mut c_void,
        });
        let callbacks = Box::new(CallbackFunctions {
            logger: Some(cosim_fmi2_logger),
            allocate_memory: Some(calloc_memory),
            free_memory: Some(free_memory),
            step_finished: None,
            component_environment: &mut *env as *mut LogEnv as *mut c_void,
        });
        let text = |s: &str| CString::new(s).unwrap_or_default();
        let (name, guid, uri) = (
            text(instance_name),
            text(&d.guid),
            text(&file_uri(&dir.0.join("resources"))),
        );
        // SAFETY: the strings and callbacks live over the call (the callbacks for as long as
        // the instance: they are fields of the Fmu); 1 = fmi2CoSimulation.
        let component = unsafe {
            (api.instantiate)(
                name.as_ptr(),
                1,
                guid.as_ptr(),
                uri.as_ptr(),
                &*callbacks,
                0,
                // loggingOn: pythonfmu says why a call failed only with it on.
                1,
            )
        };
        if component.is_null() {
            let said = log
                .lock()
                .map(|mut l| std::mem::take(&mut *l))
                .unwrap_or_default();
            return Err(ImportError::Call {
                path: shown,
                call: "fmi2Instantiate",
                status: "no instance",
                log: said,
            });
        }
        Ok(Fmu {
            path: shown,
            api,
            component,
            checked,
            description: d,
            initialized: false,
            worst: std::cell::Cell::new(0),
            _callbacks: callbacks,
            _env: env,
            log,
            _library: library,
            _preloaded: preloaded,
            _dir: dir,
        })
    }

    /// The checked mapping: value references of the inputs and outputs, the substeps.
    pub fn checked(&self) -> &Checked {
        &self.checked
    }

    pub fn description(&self) -> &Description {
        &self.description
    }

    fn status(&self, call: &'static str, s: c_int) -> Result<(), ImportError> {
        let log = self
            .log
            .lock()
            .map(|mut l| std::mem::take(&mut *l))
            .unwrap_or_default();
        if s <= 1 {
            return Ok(());
        }
        self.worst.set(self.worst.get().max(s));
        Err(ImportError::Call {
            path: self.path.clone(),
            call,
            status: status_name(s),
            log,
        })
    }

    /// Set up at `start` s, set the mapped parameters, and initialise.
    pub fn initialize(&mut self, start: f64) -> Result<(), ImportError> {
        // SAFETY (every call below): the component is live (freed only in Drop) and the
        // arrays have the length passed.
        let s = unsafe { (self.api.setup_experiment)(self.component, 0, 0.0, start, 0, 0.0) };
        self.status("fmi2SetupExperiment", s)?;
        let s = unsafe { (self.api.enter_initialization)(self.component) };
        self.status("fmi2EnterInitializationMode", s)?;
        for (vr, value) in self.checked.parameters.clone() {
            self.set(vr, &value)?;
        }
        let s = unsafe { (self.api.exit_initialization)(self.component) };
        self.status("fmi2ExitInitializationMode", s)?;
        self.initialized = true;
        Ok(())
    }

    /// Set one variable.
    pub fn set(&mut self, vr: u32, value: &Scalar) -> Result<(), ImportError> {
        let c = self.component;
        // SAFETY: one value reference and one value, alive over the call.
        let s = unsafe {
            match value {
                Scalar::Real(x) => (self.api.set_real)(c, &vr, 1, x),
                Scalar::Integer(i) => (self.api.set_integer)(c, &vr, 1, i),
                Scalar::Boolean(b) => (self.api.set_boolean)(c, &vr, 1, &c_int::from(*b)),
                Scalar::String(t) => {
                    let t = CString::new(t.as_str()).unwrap_or_default();
                    (self.api.set_string)(c, &vr, 1, &t.as_ptr())
                }
            }
        };
        let call = match value {
            Scalar::Real(_) => "fmi2SetReal",
            Scalar::Integer(_) => "fmi2SetInteger",
            Scalar::Boolean(_) => "fmi2SetBoolean",
            Scalar::String(_) => "fmi2SetString",
        };
        self.status(call, s)
    }

    pub fn get_real(&mut self, vr: u32) -> Result<f64, ImportError> {
        let mut x = 0.0;
        // SAFETY: one value reference and one slot, alive over the call.
        let s = unsafe { (self.api.get_real)(self.component, &vr, 1, &mut x) };
        self.status("fmi2GetReal", s).map(|()| x)
    }

    pub fn get_boolean(&mut self, vr: u32) -> Result<bool, ImportError> {
        let mut b: c_int = 0;
        // SAFETY: as in get_real.
        let s = unsafe { (self.api.get_boolean)(self.component, &vr, 1, &mut b) };
        self.status("fmi2GetBoolean", s).map(|()| b != 0)
    }

    pub fn get_integer(&mut self, vr: u32) -> Result<i32, ImportError> {
        let mut i: c_int = 0;
        // SAFETY: as in get_real.
        let s = unsafe { (self.api.get_integer)(self.component, &vr, 1, &mut i) };
        self.status("fmi2GetInteger", s).map(|()| i)
    }

    /// One step of h from `t`: [`Checked::substeps`] FMU steps.
    pub fn do_step(&mut self, t: f64, h: f64) -> Result<(), ImportError> {
        let n = self.checked.substeps.max(1);
        let dt = h / f64::from(n);
        for i in 0..n {
            // SAFETY: the component is live.
            let s = unsafe { (self.api.do_step)(self.component, t + f64::from(i) * dt, dt, 1) };
            self.status("fmi2DoStep", s)?;
        }
        Ok(())
    }
}

impl Drop for Fmu {
    fn drop(&mut self) {
        let worst = self.worst.get();
        // SAFETY: the component is live until here and freed once; the library, callbacks
        // and log outlive it (they are dropped after this). After fmi2Error the only call FMI
        // 2.0 allows is fmi2FreeInstance; after fmi2Fatal none (the instance is leaked: its
        // process is about to end).
        unsafe {
            if worst >= 4 {
                return;
            }
            if self.initialized && worst < 3 {
                (self.api.terminate)(self.component);
            }
            (self.api.free_instance)(self.component);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uris_encode_what_a_path_may_not_hold() {
        assert_eq!(
            file_uri(Path::new("/tmp/a b/res%")),
            "file:///tmp/a%20b/res%25"
        );
    }

    #[test]
    fn bad_files_are_named_with_what_is_wrong() {
        let m = Mapping::default();
        let e = Fmu::open(
            Path::new("/nonexistent/x.fmu"),
            Role::Controller,
            &m,
            0.05,
            "c",
        )
        .err()
        .map(|e| e.to_string());
        assert!(
            e.as_deref()
                .is_some_and(|e| e.starts_with("cannot read the FMU /nonexistent/x.fmu: ")),
            "{e:?}"
        );
        let dir = std::env::temp_dir().join(format!("cosim-import-test-{}", std::process::id()));
        let _ = std::fs::create_dir_all(&dir);
        let not_zip = dir.join("text.fmu");
        let _ = std::fs::write(&not_zip, "hello");
        let e = Fmu::open(&not_zip, Role::Controller, &m, 0.05, "c")
            .err()
            .map(|e| e.to_string());
        assert!(
            e.as_deref()
                .is_some_and(|e| e.contains("is not an FMU: not a zip archive")),
            "{e:?}"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
