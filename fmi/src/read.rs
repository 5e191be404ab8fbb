//! Reading a foreign FMU's `modelDescription.xml` (FMI 2.0), leniently: only what a node
//! needs is read (the co-simulation element, the default step, the unit definitions, the
//! variables with their types, units and start values), and whatever else a tool writes
//! there (annotations, vendor attributes, namespaces) is passed over.

use std::collections::BTreeMap;

/// A unit's exponents of the SI base units we use, with its factor and offset to them.
#[derive(Debug, Clone, PartialEq)]
pub struct BaseUnit {
    pub kg: i32,
    pub m: i32,
    pub s: i32,
    pub rad: i32,
    /// Other base units (A, K, mol, cd) that none of our fields has: any non-zero one makes
    /// the unit foreign to every field.
    pub other: bool,
    /// The unit has no `<BaseUnit>`: it is known by its name only.
    pub named_only: bool,
    pub factor: f64,
    pub offset: f64,
}

/// A variable's base type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Type {
    Real,
    Integer,
    Boolean,
    String,
    Enumeration,
}

impl Type {
    pub fn name(self) -> &'static str {
        match self {
            Type::Real => "Real",
            Type::Integer => "Integer",
            Type::Boolean => "Boolean",
            Type::String => "String",
            Type::Enumeration => "Enumeration",
        }
    }
}

/// One `<ScalarVariable>`.
#[derive(Debug, Clone, PartialEq)]
pub struct ScalarVariable {
    pub name: String,
    pub value_reference: u32,
    /// `parameter`, `calculatedParameter`, `input`, `output`, `local`, `independent`.
    pub causality: String,
    pub variability: String,
    pub kind: Type,
    /// Its unit's name (its own or its declared type's), if any.
    pub unit: Option<String>,
    pub start: Option<String>,
}

/// The `<CoSimulation>` element.
#[derive(Debug, Clone, PartialEq)]
pub struct CoSimulation {
    pub model_identifier: String,
    pub can_handle_variable_step: bool,
    pub can_get_and_set_state: bool,
}

/// What a node reads from a foreign FMU's description.
#[derive(Debug, Clone, PartialEq)]
pub struct Description {
    pub fmi_version: String,
    pub guid: String,
    pub model_name: String,
    pub co_simulation: Option<CoSimulation>,
    pub model_exchange: bool,
    /// `<DefaultExperiment stepSize>`, s.
    pub step_size: Option<f64>,
    pub units: BTreeMap<String, BaseUnit>,
    pub variables: Vec<ScalarVariable>,
}

impl Description {
    pub fn variable(&self, name: &str) -> Option<&ScalarVariable> {
        self.variables.iter().find(|v| v.name == name)
    }
}

fn attr_bool(node: roxmltree::Node, name: &str) -> bool {
    matches!(node.attribute(name), Some("true") | Some("1"))
}

fn attr_int(node: roxmltree::Node, name: &str) -> i32 {
    node.attribute(name)
        .and_then(|v| v.parse().ok())
        .unwrap_or(0)
}

fn attr_f64(node: roxmltree::Node, name: &str, default: f64) -> f64 {
    node.attribute(name)
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn units(root: roxmltree::Node) -> BTreeMap<String, BaseUnit> {
    let mut out = BTreeMap::new();
    for u in root
        .children()
        .filter(|n| n.has_tag_name("UnitDefinitions"))
        .flat_map(|n| n.children())
        .filter(|n| n.has_tag_name("Unit"))
    {
        let Some(name) = u.attribute("name") else {
            continue;
        };
        let base = u.children().find(|n| n.has_tag_name("BaseUnit"));
        let unit = match base {
            Some(b) => BaseUnit {
                kg: attr_int(b, "kg"),
                m: attr_int(b, "m"),
                s: attr_int(b, "s"),
                rad: attr_int(b, "rad"),
                other: ["A", "K", "mol", "cd"].iter().any(|k| attr_int(b, k) != 0),
                named_only: false,
                factor: attr_f64(b, "factor", 1.0),
                offset: attr_f64(b, "offset", 0.0),
            },
            // A unit with no base unit is known by its name only.
            None => BaseUnit {
                kg: 0,
                m: 0,
                s: 0,
                rad: 0,
                other: false,
                named_only: true,
                factor: 1.0,
                offset: 0.0,
            },
        };
        out.insert(name.to_string(), unit);
    }
    out
}

/// The unit of each `<SimpleType>` by name, for variables that declare their type.
fn type_units(root: roxmltree::Node) -> BTreeMap<String, String> {
    root.children()
        .filter(|n| n.has_tag_name("TypeDefinitions"))
        .flat_map(|n| n.children())
        .filter(|n| n.has_tag_name("SimpleType"))
        .filter_map(|t| {
            let name = t.attribute("name")?;
            let unit = t
                .children()
                .find(|n| n.has_tag_name("Real"))?
                .attribute("unit")?;
            Some((name.to_string(), unit.to_string()))
        })
        .collect()
}

fn variables(root: roxmltree::Node) -> Result<Vec<ScalarVariable>, String> {
    let declared = type_units(root);
    let mut out = Vec::new();
    for v in root
        .children()
        .filter(|n| n.has_tag_name("ModelVariables"))
        .flat_map(|n| n.children())
        .filter(|n| n.has_tag_name("ScalarVariable"))
    {
        let name = v
            .attribute("name")
            .ok_or("a ScalarVariable without a name")?
            .to_string();
        let value_reference = v
            .attribute("valueReference")
            .and_then(|r| r.parse().ok())
            .ok_or_else(|| format!("{name}: no valueReference that is a number"))?;
        let Some((kind, t)) = v.children().find_map(|c| {
            let kind = match c.tag_name().name() {
                "Real" => Type::Real,
                "Integer" => Type::Integer,
                "Boolean" => Type::Boolean,
                "String" => Type::String,
                "Enumeration" => Type::Enumeration,
                _ => return None,
            };
            Some((kind, c))
        }) else {
            return Err(format!("{name}: no type element (Real, Integer, …)"));
        };
        let unit = t.attribute("unit").map(str::to_string).or_else(|| {
            t.attribute("declaredType")
                .and_then(|d| declared.get(d).cloned())
        });
        out.push(ScalarVariable {
            name,
            value_reference,
            causality: v.attribute("causality").unwrap_or("local").to_string(),
            variability: v
                .attribute("variability")
                .unwrap_or("continuous")
                .to_string(),
            kind,
            unit,
            start: t.attribute("start").map(str::to_string),
        });
    }
    Ok(out)
}

/// Read a `modelDescription.xml`. An FMI version other than 2.0 is read as far as it goes
/// (the caller refuses what it cannot run).
pub fn description(xml: &str) -> Result<Description, String> {
    let doc = roxmltree::Document::parse(xml).map_err(|e| format!("not XML: {e}"))?;
    let root = doc.root_element();
    if !root.has_tag_name("fmiModelDescription") {
        return Err(format!(
            "the root element is <{}>, not <fmiModelDescription>",
            root.tag_name().name()
        ));
    }
    let co_simulation = root
        .children()
        .find(|n| n.has_tag_name("CoSimulation"))
        .map(|c| CoSimulation {
            model_identifier: c.attribute("modelIdentifier").unwrap_or("").to_string(),
            can_handle_variable_step: attr_bool(c, "canHandleVariableCommunicationStepSize"),
            can_get_and_set_state: attr_bool(c, "canGetAndSetFMUstate"),
        });
    let step_size = root
        .children()
        .find(|n| n.has_tag_name("DefaultExperiment"))
        .and_then(|d| d.attribute("stepSize"))
        .and_then(|s| s.parse().ok());
    Ok(Description {
        fmi_version: root.attribute("fmiVersion").unwrap_or("").to_string(),
        guid: root.attribute("guid").unwrap_or("").to_string(),
        model_name: root.attribute("modelName").unwrap_or("").to_string(),
        model_exchange: root.children().any(|n| n.has_tag_name("ModelExchange")),
        co_simulation,
        step_size,
        units: units(root),
        variables: variables(root)?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn our_own_description_reads_back() {
        let text = crate::shipped("paper-line.toml");
        let i = match crate::Instance::new(crate::Role::Controller, &text, "paper-line.toml") {
            Ok(i) => i,
            Err(e) => panic!("{e}"),
        };
        let (xml, guid) = crate::description::model_description(&i, 800.0, b"");
        let d = match description(&xml) {
            Ok(d) => d,
            Err(e) => panic!("{e}"),
        };
        assert_eq!(
            (d.fmi_version.as_str(), d.guid.as_str()),
            ("2.0", guid.as_str())
        );
        assert_eq!(d.step_size, Some(0.05));
        assert!(!d.model_exchange);
        assert_eq!(
            d.co_simulation
                .as_ref()
                .map(|c| c.model_identifier.as_str()),
            Some("cosim_controller")
        );
        assert_eq!(d.variables.len(), i.variables().len());
        let rudder = d.variable("command.rudder");
        assert_eq!(rudder.map(|v| v.causality.as_str()), Some("output"));
        assert_eq!(rudder.and_then(|v| v.unit.as_deref()), Some("rad"));
        assert_eq!(d.units.get("rad/s2").map(|u| (u.s, u.rad)), Some((-2, 1)));
    }

    #[test]
    fn a_tool_s_extras_are_passed_over_and_declared_types_give_units() {
        let xml = r#"<?xml version="1.0"?>
<fmiModelDescription xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" fmiVersion="2.0"
    modelName="m" guid="{g}" author="someone">
  <ModelExchange modelIdentifier="m"/>
  <UnitDefinitions>
    <Unit name="deg"><BaseUnit rad="1" factor="0.017453292519943295"/></Unit>
    <Unit name="K"><BaseUnit K="1"/></Unit>
  </UnitDefinitions>
  <TypeDefinitions><SimpleType name="Angle"><Real unit="deg"/></SimpleType></TypeDefinitions>
  <VendorAnnotations><Tool name="x"><y/></Tool></VendorAnnotations>
  <ModelVariables>
    <ScalarVariable name="a" valueReference="3" causality="input" canHandleMultipleSetPerTimeInstant="false">
      <Real declaredType="Angle" start="1"/>
      <Annotations><Tool name="t"/></Annotations>
    </ScalarVariable>
    <ScalarVariable name="b" valueReference="4" causality="output"><Boolean/></ScalarVariable>
  </ModelVariables>
</fmiModelDescription>"#;
        let d = match description(xml) {
            Ok(d) => d,
            Err(e) => panic!("{e}"),
        };
        assert!(d.model_exchange && d.co_simulation.is_none());
        let a = d.variable("a");
        assert_eq!(a.and_then(|v| v.unit.as_deref()), Some("deg"));
        assert_eq!(a.map(|v| v.value_reference), Some(3));
        assert_eq!(d.variable("b").map(|v| v.kind), Some(Type::Boolean));
        assert!(d.units.get("K").is_some_and(|u| u.other && !u.named_only));
        assert_eq!(
            description("<a/>").err().as_deref(),
            Some("the root element is <a>, not <fmiModelDescription>")
        );
        assert!(description("not xml").is_err());
    }
}
