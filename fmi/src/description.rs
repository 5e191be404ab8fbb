//! `modelDescription.xml` of an FMI 2.0 co-simulation FMU, from an instance's variables.

use crate::instance::{Causality, Instance, Role, Scalar};
use crate::units::UNITS;
use sha2::{Digest, Sha256};
use std::fmt::Write;

/// XML text with &, <, > and " escaped.
fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// A real in the shortest form that reads back to the same number (FMI's xs:double).
fn real(x: f64) -> String {
    if x.is_nan() {
        "NaN".into()
    } else if x.is_infinite() {
        if x > 0.0 { "INF" } else { "-INF" }.into()
    } else {
        format!("{x:?}")
    }
}

/// The GUID of an FMU: a hash of its description without the GUID and of `salt` (what else
/// the archive holds: the library and the scenario), written as {8-4-4-4-12} hex digits, so
/// that the same export gives the same GUID and any other gives another.
fn guid(body: &str, salt: &[u8]) -> String {
    let mut hasher = Sha256::new();
    hasher.update(body.as_bytes());
    hasher.update(salt);
    let d = hasher.finalize();
    let h: String = d.iter().take(16).map(|b| format!("{b:02x}")).collect();
    format!(
        "{{{}-{}-{}-{}-{}}}",
        &h[0..8],
        &h[8..12],
        &h[12..16],
        &h[16..20],
        &h[20..32]
    )
}

/// The description of an FMU of `instance`'s role and variables, stepping at its h for
/// `duration` s by default; and its GUID (of the description and `salt`).
pub fn model_description(instance: &Instance, duration: f64, salt: &[u8]) -> (String, String) {
    let body = variables_and_structure(instance, duration);
    let id = guid(&body, salt);
    let role = instance.role();
    let what = match role {
        Role::Plant => "the true ship of Moe et al. (ACC 2014): the 3-DOF model under a zero-order-hold command, with the true current and the sensors",
        Role::Observer => "the ocean-current observer (6) of Moe et al. (ACC 2014)",
        Role::Controller => "the Serret-Frenet guidance and update law (8)-(12) with the surge and yaw controllers (13)-(14) of Moe et al. (ACC 2014)",
    };
    let mut x = String::new();
    let _ = writeln!(x, r#"<?xml version="1.0" encoding="UTF-8"?>"#);
    let _ = writeln!(
        x,
        r#"<fmiModelDescription fmiVersion="2.0" modelName="{id_name}" guid="{id}" description="{desc}" generationTool="cosim {ver}" variableNamingConvention="structured" numberOfEventIndicators="0">"#,
        id_name = role.model_identifier(),
        desc = esc(what),
        ver = env!("CARGO_PKG_VERSION"),
    );
    let _ = writeln!(
        x,
        r#"  <CoSimulation modelIdentifier="{}" needsExecutionTool="false" canHandleVariableCommunicationStepSize="false" canInterpolateInputs="false" maxOutputDerivativeOrder="0" canRunAsynchronuously="false" canBeInstantiatedOnlyOncePerProcess="false" canNotUseMemoryManagementFunctions="true" canGetAndSetFMUstate="true" canSerializeFMUstate="false" providesDirectionalDerivative="false"/>"#,
        role.model_identifier()
    );
    x.push_str(&body);
    x.push_str("</fmiModelDescription>\n");
    (x, id)
}

fn variables_and_structure(instance: &Instance, duration: f64) -> String {
    let vars = instance.variables();
    let mut x = String::new();
    let used: Vec<&str> = UNITS
        .iter()
        .map(|u| u.name)
        .filter(|u| vars.iter().any(|v| v.unit == *u))
        .collect();
    if !used.is_empty() {
        x.push_str("  <UnitDefinitions>\n");
        for u in UNITS.iter().filter(|u| used.contains(&u.name)) {
            let mut base = String::new();
            for (name, e) in [("kg", u.kg), ("m", u.m), ("s", u.s), ("rad", u.rad)] {
                if e != 0 {
                    let _ = write!(base, r#" {name}="{e}""#);
                }
            }
            if u.factor != 1.0 {
                let _ = write!(base, r#" factor="{}""#, real(u.factor));
            }
            let _ = writeln!(
                x,
                r#"    <Unit name="{}"><BaseUnit{base}/></Unit>"#,
                esc(u.name)
            );
        }
        x.push_str("  </UnitDefinitions>\n");
    }
    let _ = writeln!(
        x,
        r#"  <DefaultExperiment startTime="0.0" stopTime="{}" stepSize="{}"/>"#,
        real(duration),
        real(instance.h())
    );
    x.push_str("  <ModelVariables>\n");
    for (vr, v) in vars.iter().enumerate() {
        let discrete = !matches!(v.start, Scalar::Real(_))
            || (v.causality == Causality::Output && instance.role() != Role::Plant);
        let (variability, initial) = match v.causality {
            Causality::Parameter => ("fixed", r#" initial="exact""#),
            Causality::Input if discrete => ("discrete", ""),
            Causality::Input => ("continuous", ""),
            Causality::Output if discrete => ("discrete", r#" initial="calculated""#),
            Causality::Output => ("continuous", r#" initial="calculated""#),
        };
        let _ = writeln!(
            x,
            r#"    <ScalarVariable name="{}" valueReference="{vr}" description="{}" causality="{}" variability="{variability}"{initial}>"#,
            esc(&v.name),
            esc(&v.description),
            v.causality.name()
        );
        let start = |s: String| {
            if v.causality == Causality::Output {
                String::new()
            } else {
                format!(r#" start="{}""#, esc(&s))
            }
        };
        let unit = if v.unit.is_empty() {
            String::new()
        } else {
            format!(r#" unit="{}""#, esc(v.unit))
        };
        let element = match &v.start {
            Scalar::Real(r) => format!("<Real{unit}{}/>", start(real(*r))),
            Scalar::Integer(i) => format!("<Integer{}/>", start(i.to_string())),
            Scalar::Boolean(b) => format!("<Boolean{}/>", start(b.to_string())),
            Scalar::String(s) => format!("<String{}/>", start(s.clone())),
        };
        let _ = writeln!(x, "      {element}\n    </ScalarVariable>");
    }
    x.push_str("  </ModelVariables>\n  <ModelStructure>\n    <Outputs>\n");
    // Indices are 1-based. The plant's and the controller's outputs depend on no input of
    // the same communication point: each is computed by the last fmi2DoStep (see
    // `instance`). The observer's do until its first step (it starts from its measurement
    // input), so theirs name no dependencies: on every input.
    let outputs: Vec<usize> = vars
        .iter()
        .enumerate()
        .filter(|(_, v)| v.causality == Causality::Output)
        .map(|(i, _)| i + 1)
        .collect();
    let none = if instance.role() == Role::Observer {
        ""
    } else {
        r#" dependencies="""#
    };
    for i in &outputs {
        let _ = writeln!(x, r#"      <Unknown index="{i}"{none}/>"#);
    }
    x.push_str("    </Outputs>\n    <InitialUnknowns>\n");
    for i in &outputs {
        let _ = writeln!(x, r#"      <Unknown index="{i}"/>"#);
    }
    x.push_str("    </InitialUnknowns>\n  </ModelStructure>\n");
    x
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_description_lists_every_variable_once_with_its_unit_and_a_stable_guid() {
        let text = crate::shipped("paper-line.toml");
        let i = match Instance::new(Role::Controller, &text, "paper-line.toml") {
            Ok(i) => i,
            Err(e) => panic!("{e}"),
        };
        let (x, id) = model_description(&i, 800.0, b"library");
        let (again, id2) = model_description(&i, 800.0, b"library");
        assert_eq!((x.as_str(), id.as_str()), (again.as_str(), id2.as_str()));
        // Another library (or scenario) in the archive is another FMU.
        assert_ne!(model_description(&i, 800.0, b"other").1, id);
        assert_eq!(id.len(), 38);
        assert_eq!(x.matches("<ScalarVariable ").count(), i.variables().len());
        assert!(x.contains(r#"name="command.rudder" valueReference="#));
        assert!(x.contains(r#"<Unit name="rad/s2"><BaseUnit s="-2" rad="1"/></Unit>"#));
        assert!(
            x.contains(r#"<DefaultExperiment startTime="0.0" stopTime="800.0" stepSize="0.05"/>"#)
        );
        assert!(x.contains(r#"modelIdentifier="cosim_controller""#));
        let outputs = i
            .variables()
            .iter()
            .filter(|v| v.causality == Causality::Output)
            .count();
        assert_eq!(x.matches(r#"dependencies="""#).count(), outputs);
        assert_eq!(real(0.05), "0.05");
        assert_eq!(real(f64::NAN), "NaN");
        assert_eq!(esc(r#"a<b & "c""#), "a&lt;b &amp; &quot;c&quot;");
    }
}
