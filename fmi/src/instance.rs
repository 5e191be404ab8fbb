//! An FMU instance: one of our node libraries behind FMI 2.0 co-simulation semantics.
//!
//! # Variables
//!
//! Value references are indices into [`Instance::variables`], in this order: the parameters
//! (the scenario keys of the role, [`Role::sections`]), the inputs, the outputs. Inputs and
//! outputs are message fields named `<message>.<field>` ([`crate::fields`]), so that a master
//! connects our three FMUs by name: `measurement.psi` is an output of the plant and an input
//! of the observer and the controller.
//!
//! # What a step computes
//!
//! At a communication point t_k the outputs are those of step k:
//! - the plant's are its measurement and truth at t_k; `fmi2DoStep` applies the input command
//!   over [t_k, t_k + h] (zero-order hold) and integrates to t_k+1;
//! - the observer's are the estimate ê_k; `fmi2DoStep` updates it with the input measurement
//!   m_k to ê_k+1 (before its first step it is started from the measurement input, as the
//!   observer node starts from the first measurement);
//! - the controller's are the command and guidance computed by the last `fmi2DoStep`, from the
//!   inputs of that step's communication point (zero before the first step).
//!
//! So a master that sets the inputs of t_k, steps, and then reads the controller's outputs
//! gets exactly the lockstep loop (the FMU node of this project does that). A fixed-step
//! master that steps every FMU from the previous communication point in parallel applies the
//! controller's command one step late: `docs/fmi.md` measures what that does.

use crate::fields::Fields;
use crate::units;
use crate::FmuError;
use controller::Controller;
use observer::Observer;
use plant::Plant;
use protocol::{Command, Estimate, Guidance, Measurement, ObserverConfig, Truth};
use scenario::keys::{set_key, Value};
use scenario::Scenario;

/// The node an FMU stands for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    Plant,
    Observer,
    Controller,
}

impl Role {
    pub const ALL: [Role; 3] = [Role::Plant, Role::Observer, Role::Controller];

    pub fn name(self) -> &'static str {
        match self {
            Role::Plant => "plant",
            Role::Observer => "observer",
            Role::Controller => "controller",
        }
    }

    pub fn parse(s: &str) -> Option<Role> {
        Role::ALL.into_iter().find(|r| r.name() == s)
    }

    /// The FMU's model identifier: the name of its shared library.
    pub fn model_identifier(self) -> String {
        format!("cosim_{}", self.name())
    }

    /// The scenario keys (or tables of keys) that are this role's parameters: what its
    /// node's configuration is built from (`Scenario::plant`, `observer`, `controller`).
    pub fn sections(self) -> &'static [&'static str] {
        match self {
            Role::Plant => &[
                "time.h",
                "time.plant_substep",
                "vessel",
                "current",
                "initial.x",
                "initial.y",
                "initial.psi_deg",
                "initial.u_r",
                "initial.v_r",
                "initial.r",
                "sensors",
                "disturbance",
            ],
            Role::Observer => &["time.h", "observer", "guidance.v_max"],
            Role::Controller => &[
                "time.h",
                "path",
                "guidance",
                "controller",
                "model_error",
                "initial.s",
            ],
        }
    }
}

/// What a variable is to the master.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Causality {
    Parameter,
    Input,
    Output,
}

impl Causality {
    pub fn name(self) -> &'static str {
        match self {
            Causality::Parameter => "parameter",
            Causality::Input => "input",
            Causality::Output => "output",
        }
    }
}

/// A variable's value, of one of FMI's base types.
#[derive(Debug, Clone, PartialEq)]
pub enum Scalar {
    Real(f64),
    Integer(i32),
    Boolean(bool),
    String(String),
}

impl Scalar {
    /// FMI's name of the type (`Real`, `Integer`, `Boolean`, `String`).
    pub fn type_name(&self) -> &'static str {
        match self {
            Scalar::Real(_) => "Real",
            Scalar::Integer(_) => "Integer",
            Scalar::Boolean(_) => "Boolean",
            Scalar::String(_) => "String",
        }
    }

    fn to_value(&self) -> Value {
        match self {
            Scalar::Real(x) => Value::Float(*x),
            Scalar::Integer(i) => Value::Int(i64::from(*i)),
            Scalar::Boolean(b) => Value::Bool(*b),
            Scalar::String(s) => Value::Str(s.clone()),
        }
    }
}

/// The controller's Boolean input that re-acquires s before a step (`Controller::reacquire`):
/// what a node does for a restarted controller. Names `cosim.*` are ours, never a field.
pub const REACQUIRE: &str = "cosim.reacquire";
/// The controller's Integer input: steps to coast over before a step (`Controller::coast`).
pub const COAST_STEPS: &str = "cosim.coast_steps";

/// One FMU variable. Its value reference is its index in [`Instance::variables`].
#[derive(Debug, Clone, PartialEq)]
pub struct Variable {
    pub name: String,
    pub causality: Causality,
    /// The start value (of an output: its value at the start, for the description's type).
    pub start: Scalar,
    /// An FMI unit name of [`units::UNITS`], or "" for none.
    pub unit: &'static str,
    pub description: String,
}

/// Where a message's fields are among the variables: `reals` real fields from `first` on,
/// then `bools` boolean ones.
#[derive(Debug, Clone, Copy)]
struct Port {
    first: usize,
    reals: usize,
    bools: usize,
}

/// The node library of the role, with what it needs between steps.
#[derive(Debug, Clone)]
enum Model {
    Plant(Box<Plant>),
    Observer {
        config: ObserverConfig,
        observer: Option<Box<Observer>>,
    },
    Controller(Box<Controller>),
}

/// Where the instance is in FMI 2.0's state machine for co-simulation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    Instantiated,
    Initialization,
    Stepping,
    Terminated,
}

/// An FMU instance of one role, built from a scenario's text.
#[derive(Debug, Clone)]
pub struct Instance {
    role: Role,
    text: String,
    origin: String,
    variables: Vec<Variable>,
    values: Vec<Scalar>,
    /// The inputs' and outputs' messages, in the order of [`Instance::ports`].
    inputs: Vec<Port>,
    outputs: Vec<Port>,
    model: Option<Model>,
    h: f64,
    start_time: f64,
    steps: u64,
    mode: Mode,
}

/// A message among a role's inputs or outputs: its name, how many of its real fields are
/// used (from the first), and whether its boolean fields are.
type PortSpec = (&'static str, usize, bool);

/// The messages of a role's inputs and outputs ([`crate::mapping::messages`]), each with all
/// its fields but the plant's command: the plant reads only T and δ of it.
fn ports(role: Role) -> (Vec<PortSpec>, Vec<PortSpec>) {
    let spec = |name: &&'static str| -> PortSpec {
        if role == Role::Plant && *name == Command::NAME {
            return (name, 2, false);
        }
        (name, fields_of(name).0.len(), true)
    };
    let (reads, writes) = crate::mapping::messages(role);
    (
        reads.iter().map(spec).collect(),
        writes.iter().map(spec).collect(),
    )
}

/// The fields of message `name`: (real fields with units, boolean fields).
type FieldList = (
    &'static [(&'static str, &'static str)],
    &'static [&'static str],
);

fn fields_of(name: &str) -> FieldList {
    match name {
        "measurement" => (Measurement::REALS, Measurement::BOOLS),
        "truth" => (Truth::REALS, Truth::BOOLS),
        "estimate" => (Estimate::REALS, Estimate::BOOLS),
        "command" => (Command::REALS, Command::BOOLS),
        _ => (Guidance::REALS, Guidance::BOOLS),
    }
}

/// The scalar leaves of a scenario table under `prefix`, depth first (arrays are not
/// parameters: `path.points` is set in the scenario).
fn leaves(table: &toml::Table, prefix: &str, out: &mut Vec<(String, Scalar)>) {
    for (k, v) in table {
        let key = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        let scalar = match v {
            toml::Value::Table(t) => {
                leaves(t, &key, out);
                continue;
            }
            toml::Value::Float(x) => Scalar::Real(*x),
            // A seed is a whole number; any other number written without a point is a real.
            toml::Value::Integer(i) if k.ends_with("seed") => match i32::try_from(*i) {
                Ok(i) => Scalar::Integer(i),
                Err(_) => continue,
            },
            toml::Value::Integer(i) => Scalar::Real(*i as f64),
            toml::Value::Boolean(b) => Scalar::Boolean(*b),
            toml::Value::String(s) => Scalar::String(s.clone()),
            _ => continue,
        };
        out.push((key, scalar));
    }
}

/// The role's parameters: every scalar key of the scenario under the role's sections, with
/// its value as the start value.
fn parameters(role: Role, text: &str, origin: &str) -> Result<Vec<Variable>, FmuError> {
    let table: toml::Table = text.parse().map_err(|e: toml::de::Error| FmuError::Text {
        origin: origin.to_string(),
        message: e.message().to_string(),
    })?;
    let mut all = Vec::new();
    leaves(&table, "", &mut all);
    let within = |key: &str| {
        role.sections().iter().any(|s| {
            key == *s || (key.starts_with(s) && key.as_bytes().get(s.len()) == Some(&b'.'))
        })
    };
    Ok(all
        .into_iter()
        .filter(|(k, _)| within(k))
        .map(|(name, start)| Variable {
            unit: if matches!(start, Scalar::Real(_)) {
                units::of_key(&name)
            } else {
                ""
            },
            description: format!("scenario key {name}"),
            causality: Causality::Parameter,
            name,
            start,
        })
        .collect())
}

impl Instance {
    /// An instance of `role` from a scenario's text (with its `extends` chain resolved);
    /// `origin` names it in errors.
    pub fn new(role: Role, text: &str, origin: &str) -> Result<Instance, FmuError> {
        let scenario = Scenario::from_toml(text, origin)?;
        let mut variables = parameters(role, text, origin)?;
        let i = scenario.initial;
        let m0 = Measurement {
            x: i.x,
            y: i.y,
            psi: i.psi,
            u_r: i.u_r,
            v_r: i.v_r,
            r: i.r,
        };
        let e0 = Observer::start(&scenario.observer(), &m0).estimate();
        let start = |name: &str| -> (Vec<f64>, Vec<bool>) {
            match name {
                "measurement" => (m0.reals(), m0.bools()),
                "estimate" => (e0.reals(), e0.bools()),
                "truth" => (Truth::default().reals(), Truth::default().bools()),
                "command" => (Command::default().reals(), Command::default().bools()),
                _ => (Guidance::default().reals(), Guidance::default().bools()),
            }
        };
        let (ins, outs) = ports(role);
        let mut add = |list: &[PortSpec], causality: Causality| {
            let mut out = Vec::new();
            for &(name, reals, bools) in list {
                let (real_fields, bool_fields) = fields_of(name);
                let (r0, b0) = start(name);
                let first = variables.len();
                for (j, (field, unit)) in real_fields.iter().take(reals).enumerate() {
                    variables.push(Variable {
                        name: format!("{name}.{field}"),
                        causality,
                        start: Scalar::Real(r0[j]),
                        unit,
                        description: format!("{name} field {field}"),
                    });
                }
                let nb = if bools { bool_fields.len() } else { 0 };
                for (j, field) in bool_fields.iter().take(nb).enumerate() {
                    variables.push(Variable {
                        name: format!("{name}.{field}"),
                        causality,
                        start: Scalar::Boolean(b0[j]),
                        unit: "",
                        description: format!("{name} field {field}"),
                    });
                }
                out.push(Port {
                    first,
                    reals,
                    bools: nb,
                });
            }
            out
        };
        let inputs = add(&ins, Causality::Input);
        let outputs = add(&outs, Causality::Output);
        if role == Role::Controller {
            // After every field, so that the fields' value references are the same with and
            // without them; a master that leaves them alone leaves them false and 0.
            variables.push(Variable {
                name: REACQUIRE.into(),
                causality: Causality::Input,
                start: Scalar::Boolean(false),
                unit: "",
                description: "true for one step: re-acquire s from this step's measured position before the step (a restarted controller rejoining)".into(),
            });
            variables.push(Variable {
                name: COAST_STEPS.into(),
                causality: Causality::Input,
                start: Scalar::Integer(0),
                unit: "",
                description: "steps the controller did not compute before this one (skipped to catch up): its path variable s coasts over them first".into(),
            });
        }
        let values = variables.iter().map(|v| v.start.clone()).collect();
        Ok(Instance {
            role,
            text: text.to_string(),
            origin: origin.to_string(),
            variables,
            values,
            inputs,
            outputs,
            model: None,
            h: scenario.h,
            start_time: 0.0,
            steps: 0,
            mode: Mode::Instantiated,
        })
    }

    pub fn role(&self) -> Role {
        self.role
    }

    /// Every variable; a variable's value reference is its index here.
    pub fn variables(&self) -> &[Variable] {
        &self.variables
    }

    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// The communication step h the instance steps at, s (the parameter `time.h`).
    pub fn h(&self) -> f64 {
        self.h
    }

    /// The scenario with the parameters' values: the base text with every parameter that
    /// differs from its start written into it.
    pub fn scenario_text(&self) -> Result<String, FmuError> {
        let mut doc: toml_edit::DocumentMut =
            self.text
                .parse()
                .map_err(|e: toml_edit::TomlError| FmuError::Text {
                    origin: self.origin.clone(),
                    message: e.message().to_string(),
                })?;
        for (v, value) in self.variables.iter().zip(&self.values) {
            if v.causality == Causality::Parameter && *value != v.start {
                set_key(&mut doc, &v.name, &value.to_value()).map_err(|message| {
                    FmuError::Parameter {
                        name: v.name.clone(),
                        message,
                    }
                })?;
            }
        }
        Ok(doc.to_string())
    }

    /// The role's library, built from the scenario with the parameters (once after they
    /// last changed).
    fn model(&mut self) -> Result<&mut Model, FmuError> {
        if self.model.is_none() {
            let s = Scenario::from_toml(&self.scenario_text()?, &self.origin)?;
            self.h = s.h;
            let model = match self.role {
                Role::Plant => Model::Plant(Box::new(Plant::new(&s.plant()))),
                Role::Observer => Model::Observer {
                    config: s.observer(),
                    observer: None,
                },
                Role::Controller => Model::Controller(Box::new(Controller::new(&s.controller())?)),
            };
            self.model = Some(model);
            self.refresh_outputs();
        }
        self.model
            .as_mut()
            .ok_or_else(|| FmuError::Internal("the model was just built".into()))
    }

    /// The value of the variable called `name`.
    fn named(&self, name: &str) -> Option<&Scalar> {
        let i = self.variables.iter().position(|v| v.name == name)?;
        self.values.get(i)
    }

    fn read<M: Fields>(&self, port: Port) -> M {
        let reals: Vec<f64> = (port.first..port.first + port.reals)
            .map(|i| match self.values[i] {
                Scalar::Real(x) => x,
                _ => 0.0,
            })
            .collect();
        let b0 = port.first + port.reals;
        let bools: Vec<bool> = (b0..b0 + port.bools)
            .map(|i| matches!(self.values[i], Scalar::Boolean(true)))
            .collect();
        M::from_values(&reals, &bools)
    }

    fn write<M: Fields>(&mut self, port: Port, m: &M) {
        for (j, x) in m.reals().into_iter().take(port.reals).enumerate() {
            self.values[port.first + j] = Scalar::Real(x);
        }
        let b0 = port.first + port.reals;
        for (j, b) in m.bools().into_iter().take(port.bools).enumerate() {
            self.values[b0 + j] = Scalar::Boolean(b);
        }
    }

    /// The outputs from the model's state (an observer not started yet: from the inputs).
    fn refresh_outputs(&mut self) {
        let Some(model) = self.model.take() else {
            return;
        };
        match &model {
            Model::Plant(p) => {
                self.write(self.outputs[0], &p.measurement());
                self.write(self.outputs[1], &p.truth());
            }
            Model::Observer { config, observer } => {
                let e = match observer {
                    Some(o) => o.estimate(),
                    None => Observer::start(config, &self.read(self.inputs[0])).estimate(),
                };
                self.write(self.outputs[0], &e);
            }
            Model::Controller(_) => {}
        }
        self.model = Some(model);
    }

    fn variable(&self, vr: u32) -> Result<(usize, &Variable), FmuError> {
        let i = vr as usize;
        self.variables
            .get(i)
            .map(|v| (i, v))
            .ok_or(FmuError::NoVariable {
                vr,
                count: self.variables.len(),
            })
    }

    /// The value of a variable. An output is computed from the parameters first if the
    /// model is not built yet.
    pub fn get(&mut self, vr: u32) -> Result<&Scalar, FmuError> {
        let (i, v) = self.variable(vr)?;
        if v.causality == Causality::Output {
            self.model()?;
            if self.steps == 0 {
                self.refresh_outputs();
            }
        }
        Ok(&self.values[i])
    }

    fn type_error(&self, vr: u32, asked: &'static str) -> FmuError {
        let v = &self.variables[vr as usize];
        FmuError::Type {
            name: v.name.clone(),
            is: v.start.type_name(),
            asked,
            call: "Get",
        }
    }

    pub fn get_real(&mut self, vr: u32) -> Result<f64, FmuError> {
        match self.get(vr)? {
            Scalar::Real(x) => Ok(*x),
            _ => Err(self.type_error(vr, "Real")),
        }
    }

    pub fn get_integer(&mut self, vr: u32) -> Result<i32, FmuError> {
        match self.get(vr)? {
            Scalar::Integer(i) => Ok(*i),
            _ => Err(self.type_error(vr, "Integer")),
        }
    }

    pub fn get_boolean(&mut self, vr: u32) -> Result<bool, FmuError> {
        match self.get(vr)? {
            Scalar::Boolean(b) => Ok(*b),
            _ => Err(self.type_error(vr, "Boolean")),
        }
    }

    pub fn get_string(&mut self, vr: u32) -> Result<String, FmuError> {
        match self.get(vr)? {
            Scalar::String(s) => Ok(s.clone()),
            _ => Err(self.type_error(vr, "String")),
        }
    }

    /// Set a parameter (before `fmi2ExitInitializationMode`) or an input.
    pub fn set(&mut self, vr: u32, value: Scalar) -> Result<(), FmuError> {
        let mode = self.mode;
        let (i, v) = self.variable(vr)?;
        if v.start.type_name() != value.type_name() {
            return Err(FmuError::Type {
                name: v.name.clone(),
                is: v.start.type_name(),
                asked: value.type_name(),
                call: "Set",
            });
        }
        match v.causality {
            Causality::Output => {
                return Err(FmuError::NotSettable {
                    name: v.name.clone(),
                    why: "it is an output",
                })
            }
            Causality::Parameter if !matches!(mode, Mode::Instantiated | Mode::Initialization) => {
                return Err(FmuError::NotSettable {
                    name: v.name.clone(),
                    why: "a parameter is fixed after fmi2ExitInitializationMode (fmi2Reset to change it)",
                })
            }
            Causality::Parameter => {
                if self.values[i] != value {
                    self.model = None;
                }
            }
            Causality::Input => {}
        }
        self.values[i] = value;
        Ok(())
    }

    /// `fmi2SetupExperiment`: where time starts.
    pub fn setup(&mut self, start_time: f64) -> Result<(), FmuError> {
        self.expect("fmi2SetupExperiment", &[Mode::Instantiated])?;
        self.start_time = start_time;
        Ok(())
    }

    pub fn enter_initialization(&mut self) -> Result<(), FmuError> {
        self.expect("fmi2EnterInitializationMode", &[Mode::Instantiated])?;
        self.mode = Mode::Initialization;
        Ok(())
    }

    /// `fmi2ExitInitializationMode`: the model is built from the parameters (a scenario they
    /// make invalid is refused here, with the scenario's error).
    pub fn exit_initialization(&mut self) -> Result<(), FmuError> {
        self.expect("fmi2ExitInitializationMode", &[Mode::Initialization])?;
        self.model()?;
        self.mode = Mode::Stepping;
        Ok(())
    }

    /// `fmi2DoStep` from `t` over `dt`, which must be h.
    pub fn do_step(&mut self, t: f64, dt: f64) -> Result<(), FmuError> {
        self.expect("fmi2DoStep", &[Mode::Stepping])?;
        let h = self.h;
        if (dt - h).abs() > 1e-9 * h {
            return Err(FmuError::Step { dt, h });
        }
        let now = self.start_time + self.steps as f64 * h;
        if (t - now).abs() > 1e-6 * h {
            return Err(FmuError::Time { t, now });
        }
        let (first, second) = (self.inputs[0], self.inputs.get(1).copied());
        match self.role {
            Role::Plant => {
                let command: Command = self.read(first);
                if let Model::Plant(p) = self.model()? {
                    p.advance(&command, false);
                }
            }
            Role::Observer => {
                let m: Measurement = self.read(first);
                if let Model::Observer { config, observer } = self.model()? {
                    let config = *config;
                    observer
                        .get_or_insert_with(|| Box::new(Observer::start(&config, &m)))
                        .update(&m);
                }
            }
            Role::Controller => {
                let m: Measurement = self.read(first);
                let e: Estimate = second.map(|p| self.read(p)).unwrap_or_default();
                let reacquire = self.named(REACQUIRE) == Some(&Scalar::Boolean(true));
                let coast = match self.named(COAST_STEPS) {
                    Some(Scalar::Integer(n)) => u64::try_from(*n).unwrap_or(0),
                    _ => 0,
                };
                let mut out = None;
                if let Model::Controller(c) = self.model()? {
                    if coast > 0 {
                        c.coast(coast);
                    }
                    if reacquire {
                        c.reacquire(&m);
                    }
                    out = Some(c.step(&m, &e));
                }
                if let Some((g, cmd)) = out {
                    let (c_port, g_port) = (self.outputs[0], self.outputs[1]);
                    self.write(c_port, &cmd);
                    self.write(g_port, &g);
                }
            }
        }
        self.steps += 1;
        self.refresh_outputs();
        Ok(())
    }

    pub fn terminate(&mut self) -> Result<(), FmuError> {
        self.expect("fmi2Terminate", &[Mode::Stepping, Mode::Initialization])?;
        self.mode = Mode::Terminated;
        Ok(())
    }

    /// `fmi2Reset`: back to just instantiated, every variable at its start value.
    pub fn reset(&mut self) {
        self.values = self.variables.iter().map(|v| v.start.clone()).collect();
        self.model = None;
        self.steps = 0;
        self.start_time = 0.0;
        self.mode = Mode::Instantiated;
        if let Ok(s) = Scenario::from_toml(&self.text, &self.origin) {
            self.h = s.h;
        }
    }

    fn expect(&self, call: &'static str, modes: &[Mode]) -> Result<(), FmuError> {
        if modes.contains(&self.mode) {
            Ok(())
        } else {
            Err(FmuError::Mode {
                call,
                mode: self.mode,
            })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn text(name: &str) -> String {
        crate::shipped(name)
    }

    fn instance(role: Role, name: &str) -> Instance {
        match Instance::new(role, &text(name), name) {
            Ok(i) => i,
            Err(e) => panic!("{e}"),
        }
    }

    fn vr(i: &Instance, name: &str) -> u32 {
        match i.variables().iter().position(|v| v.name == name) {
            Some(p) => p as u32,
            None => panic!("no variable {name}"),
        }
    }

    fn real(i: &mut Instance, name: &str) -> f64 {
        let r = vr(i, name);
        match i.get(r) {
            Ok(Scalar::Real(x)) => *x,
            other => panic!("{name}: {other:?}"),
        }
    }

    fn start(i: &mut Instance) {
        for r in [
            i.setup(0.0),
            i.enter_initialization(),
            i.exit_initialization(),
        ] {
            if let Err(e) = r {
                panic!("{e}");
            }
        }
    }

    /// Copy every output of `from` that `to` has as an input of the same name (a master
    /// connecting by name).
    fn connect(from: &mut Instance, to: &mut Instance) {
        let names: Vec<(u32, String)> = to
            .variables()
            .iter()
            .enumerate()
            .filter(|(_, v)| v.causality == Causality::Input)
            .map(|(i, v)| (i as u32, v.name.clone()))
            .collect();
        for (input, name) in names {
            let Some(output) = from.variables().iter().position(|v| v.name == name) else {
                continue;
            };
            let output = output as u32;
            let value = match from.get(output) {
                Ok(v) => v.clone(),
                Err(e) => panic!("{e}"),
            };
            if let Err(e) = to.set(input, value) {
                panic!("{e}");
            }
        }
    }

    /// The three instances, wired in the order of the step protocol (set the inputs of t_k,
    /// step, read), give exactly the in-process loop's numbers: the same calls of the same
    /// libraries.
    #[test]
    fn three_instances_in_lockstep_order_are_the_in_process_loop() {
        for name in ["paper-line.toml", "paper-circle.toml"] {
            let s = match Scenario::from_toml(&text(name), name) {
                Ok(s) => s,
                Err(e) => panic!("{e}"),
            };
            let mut plant = Plant::new(&s.plant());
            let mut observer = Observer::start(&s.observer(), &plant.measurement());
            let mut controller = match Controller::new(&s.controller()) {
                Ok(c) => c,
                Err(e) => panic!("{e}"),
            };
            let (mut p, mut o, mut c) = (
                instance(Role::Plant, name),
                instance(Role::Observer, name),
                instance(Role::Controller, name),
            );
            for i in [&mut p, &mut o, &mut c] {
                start(i);
            }
            let h = s.h;
            for k in 0..2000u64 {
                let t = k as f64 * h;
                let m = plant.measurement();
                let e = observer.estimate();
                observer.update(&m);
                let (g, cmd) = controller.step(&m, &e);
                plant.advance(&cmd, false);

                connect(&mut p, &mut o);
                connect(&mut p, &mut c);
                connect(&mut o, &mut c);
                assert_eq!(
                    real(&mut o, "estimate.vx_hat").to_bits(),
                    e.vx_hat.to_bits()
                );
                for i in [&mut o, &mut c] {
                    if let Err(err) = i.do_step(t, h) {
                        panic!("{err}");
                    }
                }
                assert_eq!(
                    real(&mut c, "command.rudder").to_bits(),
                    cmd.rudder.to_bits()
                );
                assert_eq!(real(&mut c, "guidance.y_bf").to_bits(), g.y_bf.to_bits());
                connect(&mut c, &mut p);
                if let Err(err) = p.do_step(t, h) {
                    panic!("{err}");
                }
                let next = plant.measurement();
                assert_eq!(
                    real(&mut p, "measurement.psi").to_bits(),
                    next.psi.to_bits()
                );
                assert_eq!(real(&mut p, "truth.x").to_bits(), plant.truth().x.to_bits());
            }
        }
    }

    #[test]
    fn the_variables_are_the_roles_keys_and_message_fields() {
        let c = instance(Role::Controller, "paper-circle.toml");
        let names: Vec<&str> = c.variables().iter().map(|v| v.name.as_str()).collect();
        for want in [
            "time.h",
            "path.radius",
            "guidance.delta",
            "controller.k_psi",
            "initial.s",
            "measurement.psi",
            "estimate.saturated",
            "command.rudder",
            "guidance.psi_d",
        ] {
            assert!(names.contains(&want), "{want} missing from {names:?}");
        }
        // The controller may not know the true current, nor the plant's keys.
        for not in ["current.v_x", "vessel.preset", "initial.x", "truth.x"] {
            assert!(!names.contains(&not), "{not}");
        }
        let delta = &c.variables()[vr(&c, "guidance.delta") as usize];
        assert_eq!(delta.unit, "m");
        assert_eq!(delta.start, Scalar::Real(50.0));
        let p = instance(Role::Plant, "paper-circle.toml");
        let inputs: Vec<&str> = p
            .variables()
            .iter()
            .filter(|v| v.causality == Causality::Input)
            .map(|v| v.name.as_str())
            .collect();
        assert_eq!(inputs, ["command.thrust", "command.rudder"]);
    }

    #[test]
    fn a_parameter_is_written_into_the_scenario_and_bad_calls_are_refused_with_the_reason() {
        let mut c = instance(Role::Controller, "paper-line.toml");
        let delta = vr(&c, "guidance.delta");
        assert!(c.set(delta, Scalar::Real(80.0)).is_ok());
        let text = match c.scenario_text() {
            Ok(t) => t,
            Err(e) => panic!("{e}"),
        };
        assert!(text.contains("delta = 80.0"), "{text}");
        // A value of the wrong type, an output, an unknown reference.
        let e = c
            .set(delta, Scalar::Boolean(true))
            .err()
            .map(|e| e.to_string());
        assert_eq!(
            e.as_deref(),
            Some("guidance.delta is a Real, not a Boolean: use fmi2SetReal")
        );
        let rudder = vr(&c, "command.rudder");
        let e = c
            .set(rudder, Scalar::Real(0.1))
            .err()
            .map(|e| e.to_string());
        assert_eq!(
            e.as_deref(),
            Some("command.rudder cannot be set: it is an output")
        );
        assert!(c.get(100_000).is_err());
        // A parameter that makes the scenario invalid is refused at initialisation, with
        // the scenario's own words.
        assert!(c.set(delta, Scalar::Real(-1.0)).is_ok());
        start_err(&mut c, "delta");
        // A step other than h.
        let mut o = instance(Role::Observer, "paper-line.toml");
        start(&mut o);
        let e = o.do_step(0.0, 0.1).err().map(|e| e.to_string());
        assert_eq!(
            e.as_deref(),
            Some("a communication step of 0.1 s, but the FMU steps at h = 0.05 s: set the parameter time.h to the master's step")
        );
        assert!(o.do_step(0.0, 0.05).is_ok());
        let e = o.do_step(0.0, 0.05).err().map(|e| e.to_string());
        assert_eq!(
            e.as_deref(),
            Some("fmi2DoStep from t = 0 s, but the FMU is at t = 0.05 s: step from the last communication point")
        );
    }

    fn start_err(i: &mut Instance, key: &str) {
        let _ = i.setup(0.0);
        let _ = i.enter_initialization();
        match i.exit_initialization() {
            Ok(()) => panic!("initialisation should refuse the scenario"),
            Err(e) => assert!(e.to_string().contains(key), "{e}"),
        }
    }
}
