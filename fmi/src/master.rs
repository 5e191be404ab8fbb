//! A fixed-step co-simulation master over our instances, as OSP libcosim's `fixedStep`
//! algorithm and FMPy's co-simulation step them: at each communication point every FMU steps
//! from the same time, then every input takes the output of the same name. It shows what a
//! foreign master computes with our FMUs, and checks that libcosim computes it (the FMI
//! tests compare libcosim's trace with this one).

use crate::instance::{Causality, Instance, Scalar};
use crate::FmuError;

/// Connections by name: (from instance, output vr, to instance, input vr) for every input of
/// every instance that some other instance has as an output.
pub fn connections(instances: &[Instance]) -> Vec<(usize, u32, usize, u32)> {
    let mut out = Vec::new();
    for (to, target) in instances.iter().enumerate() {
        for (input, v) in target.variables().iter().enumerate() {
            if v.causality != Causality::Input {
                continue;
            }
            for (from, source) in instances.iter().enumerate() {
                if let Some(output) = source
                    .variables()
                    .iter()
                    .position(|w| w.causality == Causality::Output && w.name == v.name)
                {
                    out.push((from, output as u32, to, input as u32));
                }
            }
        }
    }
    out
}

/// Pass every connected output to its input.
pub fn transfer(
    instances: &mut [Instance],
    links: &[(usize, u32, usize, u32)],
) -> Result<(), FmuError> {
    let values: Vec<Scalar> = links
        .iter()
        .map(|&(from, output, _, _)| instances[from].get(output).cloned())
        .collect::<Result<_, _>>()?;
    for (&(_, _, to, input), value) in links.iter().zip(values) {
        instances[to].set(input, value)?;
    }
    Ok(())
}

/// Initialise every instance at t = 0, pass the initial outputs, then call `each` after
/// every one of `steps` communication steps of h (with the step's index, from 1).
pub fn run_fixed_step(
    instances: &mut [Instance],
    steps: u64,
    mut each: impl FnMut(u64, &mut [Instance]) -> Result<(), FmuError>,
) -> Result<(), FmuError> {
    let links = connections(instances);
    for i in instances.iter_mut() {
        i.setup(0.0)?;
        i.enter_initialization()?;
    }
    transfer(instances, &links)?;
    for i in instances.iter_mut() {
        i.exit_initialization()?;
    }
    transfer(instances, &links)?;
    for k in 0..steps {
        for i in instances.iter_mut() {
            let h = i.h();
            i.do_step(k as f64 * h, h)?;
        }
        transfer(instances, &links)?;
        each(k + 1, instances)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::instance::Role;
    use controller::Controller;
    use observer::Observer;
    use plant::Plant;
    use protocol::Command;
    use scenario::Scenario;

    /// A fixed-step master applies the controller's command one step late: its loop is the
    /// library loop with the command of step k applied over [t_k+1, t_k+2], bit for bit.
    #[test]
    fn a_fixed_step_master_applies_the_command_one_step_late() {
        let text = crate::shipped("paper-circle.toml");
        let s = match Scenario::from_toml(&text, "paper-circle.toml") {
            Ok(s) => s,
            Err(e) => panic!("{e}"),
        };
        let mut instances: Vec<Instance> = Role::ALL
            .iter()
            .map(|r| Instance::new(*r, &text, "paper-circle.toml"))
            .collect::<Result<_, _>>()
            .unwrap_or_else(|e| panic!("{e}"));
        let mut plant = Plant::new(&s.plant());
        let mut observer = Observer::start(&s.observer(), &plant.measurement());
        let mut controller = Controller::new(&s.controller()).unwrap_or_else(|e| panic!("{e}"));
        let mut late = Command::default();
        let x = instances[0]
            .variables()
            .iter()
            .position(|v| v.name == "measurement.x")
            .map_or(0, |p| p as u32);
        let y_bf = instances[2]
            .variables()
            .iter()
            .position(|v| v.name == "guidance.y_bf")
            .map_or(0, |p| p as u32);
        let result = run_fixed_step(&mut instances, 4000, |_, is| {
            let m = plant.measurement();
            let e = observer.estimate();
            observer.update(&m);
            let (g, c) = controller.step(&m, &e);
            plant.advance(&late, false);
            late = c;
            assert_eq!(
                is[0].get_real(x)?.to_bits(),
                plant.measurement().x.to_bits()
            );
            assert_eq!(is[2].get_real(y_bf)?.to_bits(), g.y_bf.to_bits());
            Ok(())
        });
        assert!(result.is_ok(), "{result:?}");
    }
}
