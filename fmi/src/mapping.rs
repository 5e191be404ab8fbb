//! A foreign FMU in a node role: how its variables map onto our messages' fields, checked
//! against its description before the run, with every problem named with its fix.
//!
//! A role reads and writes the messages of its node (plant: command in; measurement and truth
//! out. Observer: measurement in; estimate out. Controller: measurement and estimate in;
//! command and guidance out). An input maps a field of a message the role reads onto an FMU
//! input; an output maps an FMU output onto a field of a message the role writes. Some fields
//! must be mapped ([`required`]).

use crate::fields::Fields;
use crate::instance::{Role, Scalar};
use crate::read::{BaseUnit, Description, ScalarVariable, Type};
use crate::units::UNITS;
use protocol::{Command, Estimate, Guidance, Measurement, Truth};

/// `[nodes.<role>]`: the FMU's variables and our fields.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Mapping {
    /// (FMU input, field it reads: `measurement.psi`).
    pub inputs: Vec<(String, String)>,
    /// (FMU output, field it writes: `command.rudder`).
    pub outputs: Vec<(String, String)>,
    /// (FMU parameter, value), set before initialisation.
    pub parameters: Vec<(String, Scalar)>,
}

/// One of our fields: its message, and whether it is a real (with its unit) or a flag.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Field {
    pub message: &'static str,
    pub name: &'static str,
    /// Its place among the message's real fields, or its boolean fields.
    pub index: usize,
    /// The SI unit of a real field ("" for none); `None` for a flag.
    pub unit: Option<&'static str>,
}

impl Field {
    /// This field's value in `msg`, a message of this field's kind.
    pub fn value_in<M: Fields>(&self, msg: &M) -> Scalar {
        match self.unit {
            Some(_) => Scalar::Real(msg.reals().get(self.index).copied().unwrap_or(f64::NAN)),
            None => Scalar::Boolean(msg.bools().get(self.index).copied().unwrap_or(false)),
        }
    }
}

/// A message of kind `M` from the values read for its fields; a field not among them is not
/// given: NaN (false for a flag).
pub fn message_from<M: Fields>(values: &[(Field, Scalar)]) -> M {
    let mut reals = vec![f64::NAN; M::REALS.len()];
    let mut bools = vec![false; M::BOOLS.len()];
    for (f, v) in values.iter().filter(|(f, _)| f.message == M::NAME) {
        match (v, f.unit) {
            (Scalar::Real(x), Some(_)) => {
                if let Some(slot) = reals.get_mut(f.index) {
                    *slot = *x;
                }
            }
            (Scalar::Boolean(b), None) => {
                if let Some(slot) = bools.get_mut(f.index) {
                    *slot = *b;
                }
            }
            _ => {}
        }
    }
    M::from_values(&reals, &bools)
}

/// `VAR=FIELD`, as the command line and `[nodes.<role>.inputs]` write a mapping.
pub fn parse_pair(p: &str) -> Result<(String, String), String> {
    match p.split_once('=') {
        Some((v, f)) if !v.trim().is_empty() && !f.trim().is_empty() => {
            Ok((v.trim().to_string(), f.trim().to_string()))
        }
        _ => Err(format!("{p}: write VAR=FIELD, e.g. psi=measurement.psi")),
    }
}

fn fields_of<M: Fields>() -> impl Iterator<Item = Field> {
    let reals = M::REALS.iter().enumerate().map(|(i, (n, u))| Field {
        message: M::NAME,
        name: n,
        index: i,
        unit: Some(u),
    });
    let bools = M::BOOLS.iter().enumerate().map(|(i, n)| Field {
        message: M::NAME,
        name: n,
        index: i,
        unit: None,
    });
    reals.chain(bools)
}

/// Every field of every message an FMU may read or write.
pub fn all_fields() -> Vec<Field> {
    fields_of::<Measurement>()
        .chain(fields_of::<Truth>())
        .chain(fields_of::<Estimate>())
        .chain(fields_of::<Command>())
        .chain(fields_of::<Guidance>())
        .collect()
}

/// The messages a role reads and writes.
pub fn messages(role: Role) -> (&'static [&'static str], &'static [&'static str]) {
    match role {
        Role::Plant => (&["command"], &["measurement", "truth"]),
        Role::Observer => (&["measurement"], &["estimate"]),
        Role::Controller => (&["measurement", "estimate"], &["command", "guidance"]),
    }
}

/// The fields a role's FMU must write: what the nodes that read them cannot do without.
pub fn required(role: Role) -> &'static [&'static str] {
    match role {
        Role::Plant => &[
            "measurement.x",
            "measurement.y",
            "measurement.psi",
            "measurement.u_r",
            "measurement.v_r",
            "measurement.r",
        ],
        Role::Observer => &["estimate.vx_hat", "estimate.vy_hat"],
        Role::Controller => &["command.thrust", "command.rudder"],
    }
}

/// A mapping checked against a description: value references, and how many FMU steps make
/// one step of h.
#[derive(Debug, Clone, PartialEq)]
pub struct Checked {
    pub inputs: Vec<(u32, Field)>,
    pub outputs: Vec<(u32, Field)>,
    pub parameters: Vec<(u32, Scalar)>,
    pub substeps: u32,
}

fn same_unit(ours: &str, theirs: &BaseUnit) -> bool {
    let Some(u) = UNITS.iter().find(|u| u.name == ours) else {
        return false;
    };
    !theirs.other
        && (u.kg, u.m, u.s, u.rad) == (theirs.kg, theirs.m, theirs.s, theirs.rad)
        && (u.factor - theirs.factor).abs() <= 1e-12 * u.factor.abs()
        && theirs.offset == 0.0
}

/// The problems of one mapped variable `var` (an FMU variable of `causality`) for `field`.
fn check_variable(
    d: &Description,
    var: &str,
    causality: &str,
    field: &Field,
    problems: &mut Vec<String>,
) -> Option<u32> {
    let listed = |c: &str| -> String {
        let names: Vec<&str> = d
            .variables
            .iter()
            .filter(|v| v.causality == c)
            .map(|v| v.name.as_str())
            .collect();
        if names.is_empty() {
            format!("it has no {c}s")
        } else {
            format!("its {c}s: {}", names.join(", "))
        }
    };
    let Some(v) = d.variable(var) else {
        problems.push(format!(
            "no variable `{var}` in the FMU ({}): map one of those to {}.{}",
            listed(causality),
            field.message,
            field.name
        ));
        return None;
    };
    if v.causality != causality {
        problems.push(format!(
            "`{var}` is a variable of causality {}, but mapped as an {causality} ({}.{}): map an {causality} ({})",
            v.causality,
            field.message,
            field.name,
            listed(causality)
        ));
        return None;
    }
    let want = if field.unit.is_some() {
        Type::Real
    } else {
        Type::Boolean
    };
    if v.kind != want {
        problems.push(format!(
            "`{var}` is a {}, but {}.{} is a {}: map a {} variable",
            v.kind.name(),
            field.message,
            field.name,
            want.name(),
            want.name()
        ));
        return None;
    }
    if let (Some(ours), Some(theirs)) = (field.unit, v.unit.as_deref()) {
        if !ours.is_empty() {
            let matches = match d.units.get(theirs) {
                Some(base) if !base.named_only => same_unit(ours, base),
                // Known by name only: the names must agree.
                _ => theirs == ours,
            };
            if !matches {
                problems.push(format!(
                    "`{var}` is in {theirs}, but {}.{} is in {ours}: give the FMU variable in {ours}, or map another",
                    field.message, field.name
                ));
                return None;
            }
        }
    }
    Some(v.value_reference)
}

fn parse_field(name: &str) -> Option<Field> {
    let (message, f) = name.split_once('.')?;
    all_fields()
        .into_iter()
        .find(|x| x.message == message && x.name == f)
}

/// The variable of a parameter, checked: a parameter of the value's type.
fn check_parameter(
    d: &Description,
    name: &str,
    value: &Scalar,
    problems: &mut Vec<String>,
) -> Option<(u32, Scalar)> {
    let v: &ScalarVariable = match d.variable(name) {
        Some(v) => v,
        None => {
            problems.push(format!(
                "no parameter `{name}` in the FMU: remove it from [nodes.*.parameters] or correct its name"
            ));
            return None;
        }
    };
    if v.causality != "parameter" {
        problems.push(format!(
            "`{name}` has causality {}, not parameter: it cannot be set from the scenario",
            v.causality
        ));
        return None;
    }
    // A whole number written for a real parameter (`kp = 1`) is that real.
    let value = match (v.kind, value) {
        (Type::Real, Scalar::Integer(i)) => &Scalar::Real(f64::from(*i)),
        _ => value,
    };
    let fits = matches!(
        (v.kind, value),
        (Type::Real, Scalar::Real(_))
            | (Type::Integer | Type::Enumeration, Scalar::Integer(_))
            | (Type::Boolean, Scalar::Boolean(_))
            | (Type::String, Scalar::String(_))
    );
    if !fits {
        problems.push(format!(
            "parameter `{name}` is a {}, but the scenario gives a {}",
            v.kind.name(),
            value.type_name()
        ));
        return None;
    }
    Some((v.value_reference, value.clone()))
}

/// The mapping a scenario's `[nodes.<role>]` writes (tables left out: empty, i.e. by name).
pub fn from_scenario(node: &scenario::nodes::FmuNode) -> Result<Mapping, String> {
    let parameters = node
        .parameters
        .iter()
        .map(|(name, v)| {
            let value = match v {
                toml::Value::Float(f) => Scalar::Real(*f),
                toml::Value::Integer(i) => Scalar::Integer(i32::try_from(*i).map_err(|_| {
                    format!("parameter `{name}` = {i} does not fit an FMI Integer (32 bits)")
                })?),
                toml::Value::Boolean(b) => Scalar::Boolean(*b),
                toml::Value::String(t) => Scalar::String(t.clone()),
                _ => return Err(format!("parameter `{name}`: not a scalar")),
            };
            Ok((name.clone(), value))
        })
        .collect::<Result<_, String>>()?;
    Ok(Mapping {
        inputs: node.inputs.clone(),
        outputs: node.outputs.clone(),
        parameters,
    })
}

/// A `NAME=VALUE` of the command line as a parameter: `true`/`false` a Boolean, a whole
/// number an Integer, a number a Real, anything else a String.
pub fn parse_parameter(p: &str) -> Result<(String, Scalar), String> {
    let Some((name, v)) = p.split_once('=').filter(|(n, _)| !n.trim().is_empty()) else {
        return Err(format!("{p}: write NAME=VALUE, e.g. kp=0.8"));
    };
    let v = v.trim();
    let value = if let Ok(b) = v.parse::<bool>() {
        Scalar::Boolean(b)
    } else if let Ok(i) = v.parse::<i32>() {
        Scalar::Integer(i)
    } else if let Ok(f) = v.parse::<f64>() {
        Scalar::Real(f)
    } else {
        Scalar::String(v.to_string())
    };
    Ok((name.trim().to_string(), value))
}

/// How many FMU steps make one step of `h`: the FMU's default step where it divides h (the
/// step its authors chose), else one step of h. The default step is a suggestion, not a
/// limit (FMI 2.0); an FMU that cannot vary its step still steps at any constant size.
fn substeps(d: &Description, h: f64) -> u32 {
    match d.step_size {
        Some(s) if s > 0.0 && s.is_finite() => {
            let n = h / s;
            if n >= 1.0 && (n - n.round()).abs() <= 1e-9 * n {
                n.round() as u32
            } else {
                1
            }
        }
        _ => 1,
    }
}

/// The mapping by name: every FMU input named as a field the role reads, and every FMU
/// output named as a field it writes (`measurement.psi`, `command.rudder`: our own FMUs, and
/// any FMU whose variables carry our names). What `[nodes.<role>]` without `inputs` and
/// `outputs` tables means.
pub fn by_name(d: &Description, role: Role) -> Mapping {
    let (reads, writes) = messages(role);
    let pick = |causality: &str, msgs: &[&str]| -> Vec<(String, String)> {
        d.variables
            .iter()
            .filter(|v| v.causality == causality)
            .filter(|v| parse_field(&v.name).is_some_and(|f| msgs.contains(&f.message)))
            .map(|v| (v.name.clone(), v.name.clone()))
            .collect()
    };
    Mapping {
        inputs: pick("input", reads),
        outputs: pick("output", writes),
        parameters: Vec::new(),
    }
}

/// Check a role's mapping against an FMU's description: every problem, each with its fix.
/// A mapping with neither inputs nor outputs maps [`by_name`].
pub fn check(d: &Description, role: Role, m: &Mapping, h: f64) -> Result<Checked, Vec<String>> {
    let named;
    let m = if m.inputs.is_empty() && m.outputs.is_empty() {
        named = Mapping {
            parameters: m.parameters.clone(),
            ..by_name(d, role)
        };
        &named
    } else {
        m
    };
    let mut problems = Vec::new();
    if !d.fmi_version.starts_with("2.") {
        problems.push(format!(
            "the FMU is FMI {}; this version runs FMI 2.0 co-simulation FMUs: export one for FMI 2.0",
            d.fmi_version
        ));
        return Err(problems);
    }
    if d.co_simulation.is_none() {
        problems.push(
            "the FMU is for model exchange only: export it for co-simulation (FMI 2.0 CoSimulation)"
                .into(),
        );
        return Err(problems);
    }
    let (reads, writes) = messages(role);
    let mut side = |list: &[(String, String)], causality: &str, allowed: &[&str]| {
        let mut out = Vec::new();
        for (var, name) in list {
            let Some(field) = parse_field(name).filter(|f| allowed.contains(&f.message)) else {
                problems.push(format!(
                    "`{name}` (for `{var}`) is not a field the {} {} (fields are <message>.<field> of {})",
                    role.name(),
                    if causality == "input" { "reads" } else { "writes" },
                    allowed.join(", ")
                ));
                continue;
            };
            if let Some(vr) = check_variable(d, var, causality, &field, &mut problems) {
                out.push((vr, field));
            }
        }
        out
    };
    let inputs = side(&m.inputs, "input", reads);
    let outputs = side(&m.outputs, "output", writes);
    for need in required(role) {
        if !m.outputs.iter().any(|(_, f)| f == need) {
            problems.push(format!(
                "nothing writes {need}: the {} must give it, map an FMU output to it in [nodes.{}.outputs]",
                role.name(),
                role.name()
            ));
        }
    }
    let parameters = m
        .parameters
        .iter()
        .filter_map(|(name, value)| check_parameter(d, name, value, &mut problems))
        .collect();
    let substeps = substeps(d, h);
    if problems.is_empty() {
        Ok(Checked {
            inputs,
            outputs,
            parameters,
            substeps,
        })
    } else {
        Err(problems)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::read::description;

    fn ours(role: Role) -> Description {
        let text = crate::shipped("paper-line.toml");
        let i = match crate::Instance::new(role, &text, "paper-line.toml") {
            Ok(i) => i,
            Err(e) => panic!("{e}"),
        };
        match description(&crate::description::model_description(&i, 800.0, b"").0) {
            Ok(d) => d,
            Err(e) => panic!("{e}"),
        }
    }

    #[test]
    fn our_controller_fmu_maps_by_name_and_bad_mappings_name_their_fix() {
        let d = ours(Role::Controller);
        let m = Mapping {
            parameters: vec![("guidance.delta".into(), Scalar::Real(60.0))],
            ..Mapping::default()
        };
        let c = match check(&d, Role::Controller, &m, 0.05) {
            Ok(c) => c,
            Err(p) => panic!("{p:?}"),
        };
        assert_eq!((c.inputs.len(), c.outputs.len(), c.substeps), (13, 16, 1));
        let problems = |m: &Mapping| {
            check(&d, Role::Controller, m, 0.05)
                .err()
                .unwrap_or_default()
        };
        // A missing variable, a wrong causality, a field of the wrong message, a missing
        // required output, a parameter of the wrong type.
        let bad = Mapping {
            inputs: vec![
                ("measurement.heading".into(), "measurement.psi".into()),
                ("command.rudder".into(), "measurement.r".into()),
                ("measurement.x".into(), "truth.x".into()),
            ],
            outputs: vec![("command.thrust".into(), "command.thrust".into())],
            parameters: vec![("guidance.delta".into(), Scalar::Boolean(true))],
        };
        let p = problems(&bad);
        assert_eq!(p.len(), 5, "{p:#?}");
        assert!(
            p[0].starts_with("no variable `measurement.heading` in the FMU (its inputs: "),
            "{}",
            p[0]
        );
        assert!(p[1].starts_with("`command.rudder` is a variable of causality output, but mapped as an input (measurement.r)"), "{}", p[1]);
        assert!(
            p[2].starts_with("`truth.x` (for `measurement.x`) is not a field the controller reads"),
            "{}",
            p[2]
        );
        assert_eq!(p[3], "nothing writes command.rudder: the controller must give it, map an FMU output to it in [nodes.controller.outputs]");
        assert_eq!(
            p[4],
            "parameter `guidance.delta` is a Real, but the scenario gives a Boolean"
        );
    }

    #[test]
    fn units_model_exchange_versions_and_steps_are_checked() {
        let xml = |version: &str, kind: &str, unit: &str, step: &str| {
            format!(
                r#"<fmiModelDescription fmiVersion="{version}" guid="g" modelName="m">
  <{kind} modelIdentifier="m"/>
  <UnitDefinitions><Unit name="deg"><BaseUnit rad="1" factor="0.017453292519943295"/></Unit>
    <Unit name="radian"><BaseUnit rad="1"/></Unit></UnitDefinitions>
  <DefaultExperiment stepSize="{step}"/>
  <ModelVariables>
    <ScalarVariable name="psi" valueReference="0" causality="input"><Real start="0"/></ScalarVariable>
    <ScalarVariable name="T" valueReference="1" causality="output"><Real unit="N"/></ScalarVariable>
    <ScalarVariable name="d" valueReference="2" causality="output"><Real unit="{unit}"/></ScalarVariable>
  </ModelVariables>
</fmiModelDescription>"#
            )
        };
        let m = Mapping {
            inputs: vec![("psi".into(), "measurement.psi".into())],
            outputs: vec![
                ("T".into(), "command.thrust".into()),
                ("d".into(), "command.rudder".into()),
            ],
            parameters: vec![],
        };
        let run = |x: String, h: f64| {
            let d = match description(&x) {
                Ok(d) => d,
                Err(e) => panic!("{e}"),
            };
            check(&d, Role::Controller, &m, h)
        };
        // rad by another name is rad; deg is not; 0.01 s divides 0.05 s into 5 steps.
        let ok = run(xml("2.0", "CoSimulation", "radian", "0.01"), 0.05);
        assert_eq!(ok.map(|c| c.substeps), Ok(5));
        let deg = run(xml("2.0", "CoSimulation", "deg", "0.05"), 0.05);
        assert_eq!(
            deg.err(),
            Some(vec!["`d` is in deg, but command.rudder is in rad: give the FMU variable in rad, or map another".to_string()])
        );
        let me = run(xml("2.0", "ModelExchange", "rad", "0.05"), 0.05);
        assert_eq!(
            me.err(),
            Some(vec!["the FMU is for model exchange only: export it for co-simulation (FMI 2.0 CoSimulation)".to_string()])
        );
        let v3 = run(xml("3.0", "CoSimulation", "rad", "0.05"), 0.05);
        assert!(v3
            .err()
            .is_some_and(|p| p[0].starts_with("the FMU is FMI 3.0")));
        // A default step that does not divide h is a suggestion: one step of h.
        let step = run(xml("2.0", "CoSimulation", "rad", "0.03"), 0.05);
        assert_eq!(step.map(|c| c.substeps), Ok(1));
        // A unit known by its name only must be ours by name.
        let named = xml("2.0", "CoSimulation", "radian", "0.05").replace(
            r#"<Unit name="radian"><BaseUnit rad="1"/></Unit>"#,
            r#"<Unit name="radian"/>"#,
        );
        assert_eq!(
            run(named, 0.05).err(),
            Some(vec!["`d` is in radian, but command.rudder is in rad: give the FMU variable in rad, or map another".to_string()])
        );
    }
}
