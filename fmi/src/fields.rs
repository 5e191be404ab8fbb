//! The fields of our messages as FMU variables: `<message>.<field>` (`measurement.psi`,
//! `command.rudder`), each real field with its SI unit. One declaration per message below; its
//! struct literal names every field, so a field added to a message in `protocol` does not
//! compile here until it has a unit.

use protocol::{Command, Estimate, Guidance, Measurement, Truth};

/// A message whose fields are FMU variables.
pub trait Fields: Default + Copy {
    /// The variables' prefix: the message's name in lower case (`measurement`).
    const NAME: &'static str;
    /// Its real fields with their units (FMI unit names, see [`crate::units`]; "" for none),
    /// in declaration order.
    const REALS: &'static [(&'static str, &'static str)];
    /// Its boolean fields, in declaration order.
    const BOOLS: &'static [&'static str];
    /// The real fields' values, in the order of [`Fields::REALS`].
    fn reals(&self) -> Vec<f64>;
    /// The boolean fields' values, in the order of [`Fields::BOOLS`].
    fn bools(&self) -> Vec<bool>;
    /// The message from its fields' values (missing ones are 0 or false).
    fn from_values(reals: &[f64], bools: &[bool]) -> Self;
}

macro_rules! fields {
    ($ty:ident, $name:literal, [$($r:ident : $u:literal),* $(,)?], [$($b:ident),* $(,)?]) => {
        impl Fields for $ty {
            const NAME: &'static str = $name;
            const REALS: &'static [(&'static str, &'static str)] = &[$((stringify!($r), $u)),*];
            const BOOLS: &'static [&'static str] = &[$(stringify!($b)),*];
            fn reals(&self) -> Vec<f64> {
                vec![$(self.$r),*]
            }
            fn bools(&self) -> Vec<bool> {
                vec![$(self.$b),*]
            }
            #[allow(unused_mut, unused_variables)]
            fn from_values(reals: &[f64], bools: &[bool]) -> Self {
                let mut r = reals.iter().copied();
                let mut b = bools.iter().copied();
                $ty {
                    $($r: r.next().unwrap_or(0.0),)*
                    $($b: b.next().unwrap_or(false),)*
                }
            }
        }
    };
}

fields!(
    Measurement,
    "measurement",
    [x: "m", y: "m", psi: "rad", u_r: "m/s", v_r: "m/s", r: "rad/s"],
    []
);
fields!(
    Truth,
    "truth",
    [
        x: "m",
        y: "m",
        psi: "rad",
        u_r: "m/s",
        v_r: "m/s",
        r: "rad/s",
        current_x: "m/s",
        current_y: "m/s",
        thrust: "N",
        rudder: "rad",
        disturbance_x: "N",
        disturbance_y: "N",
        disturbance_n: "N.m",
    ],
    [thrust_saturated, rudder_saturated, command_held]
);
fields!(
    Estimate,
    "estimate",
    [
        x_hat: "m",
        y_hat: "m",
        vx_hat: "m/s",
        vy_hat: "m/s",
        vx_hat_dot: "m/s2",
        vy_hat_dot: "m/s2",
    ],
    [saturated]
);
fields!(
    Command,
    "command",
    [thrust: "N", rudder: "rad", tau_u: "m/s2", tau_r: "rad/s2"],
    [thrust_saturated, rudder_saturated]
);
// g is a length under moe2014 and ILOS (σ y_int) but an angle under ALOS (β̂): no unit.
fields!(
    Guidance,
    "guidance",
    [
        s: "m",
        s_dot: "m/s",
        x_bf: "m",
        y_bf: "m",
        psi_f: "rad",
        psi_d: "rad",
        psi_d_dot: "rad/s",
        psi_d_ddot: "rad/s2",
        g: "",
        kappa: "1/m",
    ],
    []
);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_message_goes_through_its_values_unchanged() {
        let c = Command {
            thrust: 1.5,
            rudder: -0.25,
            tau_u: 0.125,
            tau_r: -2.0,
            thrust_saturated: true,
            rudder_saturated: false,
        };
        assert_eq!(c.reals(), vec![1.5, -0.25, 0.125, -2.0]);
        assert_eq!(c.bools(), vec![true, false]);
        assert_eq!(Command::from_values(&c.reals(), &c.bools()), c);
        let t = Truth {
            disturbance_n: 7.0,
            command_held: true,
            ..Truth::default()
        };
        assert_eq!(Truth::from_values(&t.reals(), &t.bools()), t);
        assert_eq!(Truth::REALS.len(), t.reals().len());
        assert_eq!(Truth::BOOLS.len(), 3);
        // A field left out is 0 (or false).
        assert_eq!(Measurement::from_values(&[1.0], &[]).y, 0.0);
    }
}
