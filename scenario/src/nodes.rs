//! `[nodes.<role>]`: a node role taken by a foreign FMU instead of our built-in node.
//!
//! ```toml
//! [nodes.controller]
//! fmu = "models/autopilot.fmu"        # relative to the scenario file
//! [nodes.controller.inputs]           # FMU variable = message field
//! psi = "measurement.psi"
//! [nodes.controller.outputs]
//! thrust = "command.thrust"
//! rudder = "command.rudder"
//! [nodes.controller.parameters]       # FMU parameter = value, set before initialisation
//! kp = 0.8
//! ```
//!
//! Here only the form is checked: the FMU itself (its variables, causalities, units) is
//! checked against the mapping by the launcher before the run (`cosim_fmu::mapping`), since
//! this crate does not read FMUs. A table left out connects by name.

use crate::{bad, Bad};
use protocol::Node;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// The roles an FMU may take, by role.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Nodes {
    pub plant: Option<FmuNode>,
    pub observer: Option<FmuNode>,
    pub controller: Option<FmuNode>,
}

/// A role's FMU and how its variables map to our messages.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FmuNode {
    /// The FMU file as written (relative to the scenario file's folder).
    pub fmu: String,
    /// (FMU input, field it reads: `measurement.psi`); empty: by name.
    pub inputs: Vec<(String, String)>,
    /// (FMU output, field it writes: `command.rudder`); empty: by name.
    pub outputs: Vec<(String, String)>,
    /// (FMU parameter, scalar value), set before initialisation.
    pub parameters: Vec<(String, toml::Value)>,
}

impl Nodes {
    /// The FMU of `node`'s role, if an FMU takes it.
    pub fn get(&self, node: Node) -> Option<&FmuNode> {
        match node {
            Node::Plant => self.plant.as_ref(),
            Node::Observer => self.observer.as_ref(),
            Node::Controller => self.controller.as_ref(),
            _ => None,
        }
    }

    /// The roles taken by an FMU, in the order plant, observer, controller.
    pub fn iter(&self) -> impl Iterator<Item = (Node, &FmuNode)> {
        [Node::Plant, Node::Observer, Node::Controller]
            .into_iter()
            .filter_map(|n| self.get(n).map(|f| (n, f)))
    }

    pub fn is_empty(&self) -> bool {
        self.iter().next().is_none()
    }
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct NodesSection {
    plant: Option<FmuNodeSection>,
    observer: Option<FmuNodeSection>,
    controller: Option<FmuNodeSection>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct FmuNodeSection {
    fmu: String,
    #[serde(default)]
    inputs: BTreeMap<String, String>,
    #[serde(default)]
    outputs: BTreeMap<String, String>,
    #[serde(default)]
    parameters: BTreeMap<String, toml::Value>,
}

impl NodesSection {
    pub(crate) fn resolve(self) -> Result<Nodes, Bad> {
        Ok(Nodes {
            plant: self.plant.map(|s| s.resolve("plant")).transpose()?,
            observer: self.observer.map(|s| s.resolve("observer")).transpose()?,
            controller: self
                .controller
                .map(|s| s.resolve("controller"))
                .transpose()?,
        })
    }
}

impl FmuNodeSection {
    fn resolve(self, role: &str) -> Result<FmuNode, Bad> {
        let key = |k: &str| format!("nodes.{role}.{k}");
        if self.fmu.trim().is_empty() {
            return Err(bad(
                &key("fmu"),
                "must name the FMU file (relative to the scenario file)",
            ));
        }
        let mapping = |table: &str, m: BTreeMap<String, String>| -> Result<_, Bad> {
            m.into_iter()
                .map(|(var, field)| {
                    let k = key(&format!("{table}.{var}"));
                    if var.starts_with("cosim.") {
                        return Err(bad(
                            &k,
                            "`cosim.*` variables are driven by the node itself: remove the entry",
                        ));
                    }
                    match field.split_once('.') {
                        Some((m, f)) if !m.is_empty() && !f.is_empty() => Ok((var, field)),
                        _ => Err(bad(
                            &k,
                            format!("{field:?}: write a message field, e.g. \"measurement.psi\""),
                        )),
                    }
                })
                .collect::<Result<Vec<_>, Bad>>()
        };
        let parameters = self
            .parameters
            .into_iter()
            .map(|(name, v)| match v {
                toml::Value::Array(_) | toml::Value::Table(_) | toml::Value::Datetime(_) => {
                    Err(bad(
                        &key(&format!("parameters.{name}")),
                        "must be a number, a boolean or a string",
                    ))
                }
                v => Ok((name, v)),
            })
            .collect::<Result<Vec<_>, Bad>>()?;
        Ok(FmuNode {
            fmu: self.fmu,
            inputs: mapping("inputs", self.inputs)?,
            outputs: mapping("outputs", self.outputs)?,
            parameters,
        })
    }
}

#[cfg(test)]
mod tests {
    use crate::Scenario;
    use protocol::Node;

    fn with(nodes: &str) -> Result<Scenario, crate::ScenarioError> {
        Scenario::from_toml(&format!("{}\n{nodes}", crate::tests::CIRCLE), "t.toml")
    }

    #[test]
    fn a_controller_fmu_with_its_tables_is_read() {
        let s = with(
            r#"
[nodes.controller]
fmu = "models/autopilot.fmu"
[nodes.controller.inputs]
psi = "measurement.psi"
[nodes.controller.outputs]
thrust = "command.thrust"
rudder = "command.rudder"
[nodes.controller.parameters]
kp = 0.8
n = 3
on = true
"#,
        )
        .unwrap();
        let c = s.nodes.get(Node::Controller).unwrap();
        assert_eq!(c.fmu, "models/autopilot.fmu");
        assert_eq!(c.inputs, vec![("psi".into(), "measurement.psi".into())]);
        assert_eq!(c.outputs.len(), 2);
        assert_eq!(c.parameters.len(), 3);
        assert!(s.nodes.get(Node::Plant).is_none());
        assert_eq!(s.nodes.iter().count(), 1);
        assert!(with("").unwrap().nodes.is_empty());
    }

    #[test]
    fn a_bad_section_names_its_key_and_line() {
        let cases = [
            ("[nodes.recorder]\nfmu = \"r.fmu\"", "key `nodes.recorder`", "unknown field `recorder`"),
            (
                "[nodes.controller.inputs]\npsi = \"measurement.psi\"",
                "key `nodes.controller",
                "missing field `fmu`",
            ),
            ("[nodes.controller]\nfmu = \" \"", "key `nodes.controller.fmu`", "must name the FMU"),
            (
                "[nodes.controller]\nfmu = \"a.fmu\"\n[nodes.controller.inputs]\npsi = \"psi\"",
                "key `nodes.controller.inputs.psi`",
                "write a message field",
            ),
            (
                "[nodes.plant]\nfmu = \"a.fmu\"\n[nodes.plant.outputs]\n\"cosim.x\" = \"measurement.x\"",
                "nodes.plant.outputs.cosim.x",
                "driven by the node itself",
            ),
            (
                "[nodes.observer]\nfmu = \"a.fmu\"\n[nodes.observer.parameters]\ngains = [1, 2]",
                "key `nodes.observer.parameters.gains`",
                "a number, a boolean or a string",
            ),
        ];
        for (text, key, msg) in cases {
            let e = with(text).unwrap_err().to_string();
            assert!(e.contains(key) && e.contains(msg), "{text}: {e}");
            assert!(e.starts_with("t.toml:"), "{e}");
        }
    }
}
