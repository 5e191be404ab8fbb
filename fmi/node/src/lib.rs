//! A foreign FMU in a node role: the FMU behind the node loop's seam, so that the loop of our
//! own node (its step protocol, faults, rejoin and end of run) runs it.
//!
//! Owns: the adapter from a role's model trait to [`cosim_fmu_import::Fmu`].
//! Must not: load an FMU in any process but its own (`fmu-node`): an FMU's C code may crash.

use controller_node::ControllerModel;
use cosim_fmu::mapping::{message_from, Field};
use cosim_fmu::Scalar;
use cosim_fmu_import::{Fmu, ImportError};
use observer_node::{ObserverModel, ObserverStart};
use plant_node::PlantModel;
use protocol::{Command, Estimate, Guidance, Measurement, ShipState, Truth};

/// Why an FMU node's model failed.
#[derive(Debug, thiserror::Error)]
pub enum FmuNodeError {
    #[error(transparent)]
    Import(#[from] ImportError),
    #[error("the FMU observer was started twice: a node starts its observer once")]
    StartedTwice,
    #[error("an FMU plant cannot go on from a checkpoint (FMI 2.0 gives no state to restore across processes): run it without plant restarts")]
    NoRestore,
}

/// The values of every mapped output, read after a step.
fn read_outputs(
    fmu: &mut Fmu,
    outputs: &[(u32, Field)],
) -> Result<Vec<(Field, Scalar)>, ImportError> {
    outputs
        .iter()
        .map(|(vr, f)| {
            Ok((
                *f,
                match f.unit {
                    Some(_) => Scalar::Real(fmu.get_real(*vr)?),
                    None => Scalar::Boolean(fmu.get_boolean(*vr)?),
                },
            ))
        })
        .collect()
}

/// An FMU as the controller. Its time starts at the first step it computes (a restarted
/// node's rejoin step) and advances h with each step it computes, as the FMU's own clock.
pub struct FmuController {
    fmu: Fmu,
    inputs: Vec<(u32, Field)>,
    outputs: Vec<(u32, Field)>,
    h: f64,
    /// (start time, steps done) once initialised.
    clock: Option<(f64, u64)>,
    /// The FMU's `cosim.reacquire` (Boolean) and `cosim.coast_steps` (Integer) inputs, where
    /// it has them (our exported controller does): the node's re-acquire and coast reach it
    /// as these inputs of the next step.
    reacquire_vr: Option<u32>,
    coast_vr: Option<u32>,
    /// Asked for, for the next step.
    reacquire: bool,
    coast: u64,
}

/// The value reference of the FMU's input `name` of FMI type `kind`, if it has one.
fn control_input(fmu: &Fmu, name: &str, kind: &str) -> Option<u32> {
    fmu.description()
        .variable(name)
        .filter(|v| v.causality == "input" && v.kind.name() == kind)
        .map(|v| v.value_reference)
}

impl FmuController {
    pub fn new(fmu: Fmu, h: f64) -> FmuController {
        let c = fmu.checked().clone();
        FmuController {
            reacquire_vr: control_input(&fmu, cosim_fmu::instance::REACQUIRE, "Boolean"),
            coast_vr: control_input(&fmu, cosim_fmu::instance::COAST_STEPS, "Integer"),
            fmu,
            inputs: c.inputs,
            outputs: c.outputs,
            h,
            clock: None,
            reacquire: false,
            coast: 0,
        }
    }

    /// Set the control inputs for this step (and back to false and 0 for the next).
    fn control(&mut self) -> Result<(), ImportError> {
        if let Some(vr) = self.reacquire_vr {
            self.fmu.set(vr, &Scalar::Boolean(self.reacquire))?;
        }
        if let Some(vr) = self.coast_vr {
            let n = i32::try_from(self.coast).unwrap_or(i32::MAX);
            self.fmu.set(vr, &Scalar::Integer(n))?;
        }
        self.reacquire = false;
        self.coast = 0;
        Ok(())
    }
}

impl ControllerModel for FmuController {
    type Error = FmuNodeError;

    fn step(
        &mut self,
        k: u64,
        m: &Measurement,
        e: &Estimate,
    ) -> Result<(Guidance, Command), FmuNodeError> {
        let (start, done) = match self.clock {
            Some(c) => c,
            None => {
                let start = k as f64 * self.h;
                self.fmu.initialize(start)?;
                (start, 0)
            }
        };
        for (vr, f) in &self.inputs {
            let v = match f.message {
                "measurement" => f.value_in(m),
                _ => f.value_in(e),
            };
            self.fmu.set(*vr, &v)?;
        }
        self.control()?;
        self.fmu.do_step(start + done as f64 * self.h, self.h)?;
        self.clock = Some((start, done + 1));
        let values = read_outputs(&mut self.fmu, &self.outputs)?;
        Ok((message_from(&values), message_from(&values)))
    }

    /// Re-acquire s at the next step, through `cosim.reacquire`; an FMU without it goes on
    /// from its own state.
    fn reacquire(&mut self, _k: u64, _m: &Measurement) -> Result<(), FmuNodeError> {
        self.reacquire = true;
        Ok(())
    }

    /// Coast over skipped steps, through `cosim.coast_steps`; an FMU without it does not
    /// (its clock advances only with the steps it computes).
    fn coast(&mut self, steps: u64) -> Result<(), FmuNodeError> {
        self.coast = self.coast.saturating_add(steps);
        Ok(())
    }

    fn s(&self) -> Option<f64> {
        None
    }
}

/// An FMU as the plant, from t = 0. Its outputs are read after initialisation and after each
/// step; the truth says whether the command was held (the node's knowledge, not the FMU's).
pub struct FmuPlant {
    fmu: Fmu,
    inputs: Vec<(u32, Field)>,
    outputs: Vec<(u32, Field)>,
    h: f64,
    steps: u64,
    measurement: Measurement,
    truth: Truth,
}

impl FmuPlant {
    pub fn new(mut fmu: Fmu, h: f64) -> Result<FmuPlant, ImportError> {
        let c = fmu.checked().clone();
        fmu.initialize(0.0)?;
        let values = read_outputs(&mut fmu, &c.outputs)?;
        Ok(FmuPlant {
            fmu,
            inputs: c.inputs,
            outputs: c.outputs,
            h,
            steps: 0,
            measurement: message_from(&values),
            truth: message_from(&values),
        })
    }
}

impl PlantModel for FmuPlant {
    type Error = FmuNodeError;

    fn measurement(&self) -> Measurement {
        self.measurement
    }

    fn truth(&self) -> Truth {
        self.truth
    }

    fn advance(&mut self, command: &Command, held: bool) -> Result<(), FmuNodeError> {
        for (vr, f) in &self.inputs {
            self.fmu.set(*vr, &f.value_in(command))?;
        }
        self.fmu.do_step(self.steps as f64 * self.h, self.h)?;
        self.steps += 1;
        let values = read_outputs(&mut self.fmu, &self.outputs)?;
        self.measurement = message_from(&values);
        self.truth = Truth {
            command_held: held,
            ..message_from(&values)
        };
        Ok(())
    }

    /// What the FMU says of the ship (its truth), for the checkpoint's record; the
    /// Gauss–Markov state is not known (NaN).
    fn snapshot(&self) -> ShipState {
        let t = &self.truth;
        ShipState {
            eta_nu: [t.x, t.y, t.psi, t.u_r, t.v_r, t.r],
            current: [t.current_x, t.current_y],
            markov: [f64::NAN; 2],
            tau_env: [t.disturbance_x, t.disturbance_y, t.disturbance_n],
            applied: [t.thrust, t.rudder],
            thrust_saturated: t.thrust_saturated,
            rudder_saturated: t.rudder_saturated,
            command_held: t.command_held,
        }
    }

    fn restore(&mut self, _step: u64, _s: &ShipState) -> Result<(), FmuNodeError> {
        Err(FmuNodeError::NoRestore)
    }
}

/// An FMU as the observer, started at the first measurement the node takes (a restarted
/// node's rejoin step): initialised there, given that measurement, and its outputs read as
/// the estimate of that step.
pub struct FmuObserverStart {
    fmu: Option<Fmu>,
    h: f64,
}

impl FmuObserverStart {
    pub fn new(fmu: Fmu, h: f64) -> FmuObserverStart {
        FmuObserverStart { fmu: Some(fmu), h }
    }
}

/// A started FMU observer.
pub struct FmuObserver {
    fmu: Fmu,
    inputs: Vec<(u32, Field)>,
    outputs: Vec<(u32, Field)>,
    h: f64,
    start: f64,
    steps: u64,
    estimate: Estimate,
}

impl FmuObserver {
    fn give(&mut self, m: &Measurement) -> Result<(), ImportError> {
        for (vr, f) in &self.inputs {
            self.fmu.set(*vr, &f.value_in(m))?;
        }
        Ok(())
    }

    fn step(&mut self) -> Result<(), ImportError> {
        self.fmu
            .do_step(self.start + self.steps as f64 * self.h, self.h)?;
        self.steps += 1;
        self.estimate = message_from(&read_outputs(&mut self.fmu, &self.outputs)?);
        Ok(())
    }
}

impl ObserverStart for FmuObserverStart {
    type Model = FmuObserver;

    fn start(&mut self, k: u64, first: &Measurement) -> Result<FmuObserver, FmuNodeError> {
        let mut fmu = self.fmu.take().ok_or(FmuNodeError::StartedTwice)?;
        let c = fmu.checked().clone();
        let start = k as f64 * self.h;
        fmu.initialize(start)?;
        let mut o = FmuObserver {
            fmu,
            inputs: c.inputs,
            outputs: c.outputs,
            h: self.h,
            start,
            steps: 0,
            estimate: Estimate::default(),
        };
        o.give(first)?;
        o.estimate = message_from(&read_outputs(&mut o.fmu, &o.outputs)?);
        Ok(o)
    }
}

impl ObserverModel for FmuObserver {
    type Error = FmuNodeError;

    fn estimate(&self) -> Estimate {
        self.estimate
    }

    /// The FMU does not say what it used of the measurement: a full step.
    fn update(&mut self, m: &Measurement) -> Result<observer::Update, FmuNodeError> {
        self.give(m)?;
        self.step()?;
        Ok(observer::Update::Full)
    }

    /// A step with the measurement inputs not available (NaN): our observer FMU then
    /// predicts, as the library does.
    fn predict(&mut self) -> Result<(), FmuNodeError> {
        let none = Measurement {
            x: f64::NAN,
            y: f64::NAN,
            psi: f64::NAN,
            u_r: f64::NAN,
            v_r: f64::NAN,
            r: f64::NAN,
        };
        self.give(&none)?;
        self.step()?;
        Ok(())
    }
}
