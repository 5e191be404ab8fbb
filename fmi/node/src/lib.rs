//! A foreign FMU in a node role: the FMU behind the node loop's seam, so that the loop of our
//! own node (its step protocol, faults, rejoin and end of run) runs it.
//!
//! Owns: the adapter from a role's model trait to [`cosim_fmu_import::Fmu`].
//! Must not: load an FMU in any process but its own (`fmu-node`): an FMU's C code may crash.

use controller_node::ControllerModel;
use cosim_fmu::mapping::{message_from, Field};
use cosim_fmu::Scalar;
use cosim_fmu_import::{Fmu, ImportError};
use protocol::{Command, Estimate, Guidance, Measurement};

/// An FMU as the controller. Its time starts at the first step it computes (a restarted
/// node's rejoin step) and advances h with each step it computes, as the FMU's own clock.
pub struct FmuController {
    fmu: Fmu,
    inputs: Vec<(u32, Field)>,
    outputs: Vec<(u32, Field)>,
    h: f64,
    /// (start time, steps done) once initialised.
    clock: Option<(f64, u64)>,
}

impl FmuController {
    pub fn new(fmu: Fmu, h: f64) -> FmuController {
        let c = fmu.checked().clone();
        FmuController {
            fmu,
            inputs: c.inputs,
            outputs: c.outputs,
            h,
            clock: None,
        }
    }
}

impl ControllerModel for FmuController {
    type Error = ImportError;

    fn step(
        &mut self,
        k: u64,
        m: &Measurement,
        e: &Estimate,
    ) -> Result<(Guidance, Command), ImportError> {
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
        self.fmu.do_step(start + done as f64 * self.h, self.h)?;
        self.clock = Some((start, done + 1));
        let mut values = Vec::with_capacity(self.outputs.len());
        for (vr, f) in &self.outputs {
            let v = match f.unit {
                Some(_) => Scalar::Real(self.fmu.get_real(*vr)?),
                None => Scalar::Boolean(self.fmu.get_boolean(*vr)?),
            };
            values.push((*f, v));
        }
        Ok((message_from(&values), message_from(&values)))
    }

    /// An FMU cannot be told to re-acquire s: it goes on from its own state.
    fn reacquire(&mut self, _k: u64, _m: &Measurement) -> Result<(), ImportError> {
        Ok(())
    }

    /// Nor to coast: its clock advances only with the steps it computes.
    fn coast(&mut self, _steps: u64) -> Result<(), ImportError> {
        Ok(())
    }

    fn s(&self) -> Option<f64> {
        None
    }
}
