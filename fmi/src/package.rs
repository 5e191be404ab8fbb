//! The `.fmu` archive: `modelDescription.xml`, the shared library under
//! `binaries/<platform>/<model identifier>`, and in `resources/` the scenario and a manifest
//! (role and GUID) that the library reads at `fmi2Instantiate`.

use crate::description::model_description;
use crate::instance::{Instance, Role};
use crate::FmuError;
use std::io::Write;

/// The manifest in `resources/`: which role the library plays and the GUID it must be given.
pub const MANIFEST: &str = "cosim-fmu.toml";
/// The scenario in `resources/`, with its `extends` chain resolved.
pub const SCENARIO: &str = "scenario.toml";

/// FMI 2.0's name of this machine's platform folder, and the shared library's suffix.
pub fn platform() -> Option<(&'static str, &'static str)> {
    if cfg!(all(target_os = "linux", target_arch = "x86_64")) {
        Some(("linux64", ".so"))
    } else if cfg!(all(target_os = "windows", target_arch = "x86_64")) {
        Some(("win64", ".dll"))
    } else if cfg!(all(target_os = "macos", target_arch = "x86_64")) {
        Some(("darwin64", ".dylib"))
    } else {
        None
    }
}

/// An exported FMU.
pub struct Exported {
    /// The archive's bytes.
    pub bytes: Vec<u8>,
    pub guid: String,
    /// Its variables: (parameters, inputs, outputs).
    pub counts: (usize, usize, usize),
}

/// The manifest's text.
fn manifest(role: Role, guid: &str, origin: &str) -> String {
    format!(
        "role = {}\nguid = {}\norigin = {}\n",
        toml::Value::String(role.name().into()),
        toml::Value::String(guid.into()),
        toml::Value::String(origin.into())
    )
}

/// What a manifest says: (role, GUID, origin of the scenario).
pub fn read_manifest(text: &str) -> Result<(Role, String, String), FmuError> {
    let bad = |m: String| FmuError::Archive(format!("resources/{MANIFEST}: {m}"));
    let t: toml::Table = text
        .parse()
        .map_err(|e: toml::de::Error| bad(e.message().into()))?;
    let get = |k: &str| {
        t.get(k)
            .and_then(|v| v.as_str())
            .map(str::to_string)
            .ok_or_else(|| bad(format!("no {k}")))
    };
    let role = get("role")?;
    let role = Role::parse(&role).ok_or_else(|| bad(format!("role {role:?} is not ours")))?;
    Ok((role, get("guid")?, get("origin")?))
}

/// Pack an FMU of `role` from a scenario's text (with `extends` resolved) and the shared
/// library built from `cosim-fmu-export`.
pub fn package(
    role: Role,
    scenario_text: &str,
    origin: &str,
    library: &[u8],
) -> Result<Exported, FmuError> {
    let instance = Instance::new(role, scenario_text, origin)?;
    let scenario = scenario::Scenario::from_toml(scenario_text, origin)?;
    let salt = [library, scenario_text.as_bytes()].concat();
    let (description, guid) = model_description(&instance, scenario.duration, &salt);
    let Some((platform, suffix)) = platform() else {
        return Err(FmuError::Archive(
            "FMI 2.0 names no platform folder for this machine (linux64, win64 and darwin64 are x86-64)".into(),
        ));
    };
    let count = |c| {
        instance
            .variables()
            .iter()
            .filter(|v| v.causality == c)
            .count()
    };
    use crate::instance::Causality::{Input, Output, Parameter};
    let counts = (count(Parameter), count(Input), count(Output));
    let manifest = manifest(role, &guid, origin);
    let files: [(String, &[u8]); 4] = [
        ("modelDescription.xml".into(), description.as_bytes()),
        (
            format!("binaries/{platform}/{}{suffix}", role.model_identifier()),
            library,
        ),
        (format!("resources/{MANIFEST}"), manifest.as_bytes()),
        (format!("resources/{SCENARIO}"), scenario_text.as_bytes()),
    ];
    let archive = |e: &dyn std::fmt::Display| FmuError::Archive(e.to_string());
    let mut zip = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    let options = zip::write::SimpleFileOptions::default()
        .compression_method(zip::CompressionMethod::Deflated)
        .unix_permissions(0o755);
    for (name, bytes) in files {
        zip.start_file(name, options).map_err(|e| archive(&e))?;
        zip.write_all(bytes).map_err(|e| archive(&e))?;
    }
    let bytes = zip.finish().map_err(|e| archive(&e))?.into_inner();
    Ok(Exported {
        bytes,
        guid,
        counts,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_archive_holds_the_description_the_library_and_the_resources() {
        let text = crate::shipped("paper-circle.toml");
        let e = match package(Role::Plant, &text, "paper-circle.toml", b"not a library") {
            Ok(e) => e,
            Err(e) => panic!("{e}"),
        };
        let mut z = match zip::ZipArchive::new(std::io::Cursor::new(e.bytes.clone())) {
            Ok(z) => z,
            Err(e) => panic!("{e}"),
        };
        let names: Vec<String> = z.file_names().map(str::to_string).collect();
        assert_eq!(names.len(), 4, "{names:?}");
        assert!(names.contains(&"binaries/linux64/cosim_plant.so".to_string()));
        let mut m = String::new();
        match z.by_name("resources/cosim-fmu.toml") {
            Ok(mut f) => {
                let _ = std::io::Read::read_to_string(&mut f, &mut m);
            }
            Err(e) => panic!("{e}"),
        }
        match read_manifest(&m) {
            Ok((role, guid, origin)) => {
                assert_eq!(role, Role::Plant);
                assert_eq!(guid, e.guid);
                assert_eq!(origin, "paper-circle.toml");
            }
            Err(e) => panic!("{e}"),
        }
        // 2 inputs (T, δ); 6 measurement and 16 truth fields out.
        assert_eq!((e.counts.1, e.counts.2), (2, 22));
        // The same export gives the same bytes.
        let again = package(Role::Plant, &text, "paper-circle.toml", b"not a library");
        assert_eq!(again.map(|a| a.bytes).ok(), Some(e.bytes));
    }
}
