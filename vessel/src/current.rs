//! The time-varying currents of `[current] kind` that are functions of time alone.

use protocol::CurrentVariation;

/// The current at time `t` (s) for a deterministic variation around the initial current
/// `base` = (V_x, V_y) at t = 0, m/s; `None` for the Gauss–Markov process (a state the plant
/// advances).
pub fn current_at(variation: &CurrentVariation, base: (f64, f64), t: f64) -> Option<(f64, f64)> {
    let (x0, y0) = base;
    Some(match *variation {
        CurrentVariation::Constant => base,
        CurrentVariation::Step { at, v_x, v_y } => {
            if t >= at {
                (v_x, v_y)
            } else {
                base
            }
        }
        CurrentVariation::Linear { rate_x, rate_y } => (x0 + rate_x * t, y0 + rate_y * t),
        CurrentVariation::Tidal {
            amplitude,
            period,
            direction,
        } => {
            let a = amplitude * (2.0 * std::f64::consts::PI * t / period).sin();
            (x0 + a * direction.cos(), y0 + a * direction.sin())
        }
        CurrentVariation::GaussMarkov { .. } => return None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_kind_at_its_characteristic_times() {
        let base = (-1.0, 1.2);
        let step = CurrentVariation::Step {
            at: 10.0,
            v_x: 0.5,
            v_y: -1.0,
        };
        assert_eq!(current_at(&step, base, 9.99), Some(base));
        assert_eq!(current_at(&step, base, 10.0), Some((0.5, -1.0)));
        let tide = CurrentVariation::Tidal {
            amplitude: 0.5,
            period: 600.0,
            direction: std::f64::consts::FRAC_PI_2,
        };
        let (x, y) = current_at(&tide, base, 150.0).unwrap();
        assert!(
            (x + 1.0).abs() < 1e-12 && (y - 1.7).abs() < 1e-12,
            "{x} {y}"
        );
        let ramp = CurrentVariation::Linear {
            rate_x: 0.001,
            rate_y: 0.0,
        };
        assert_eq!(current_at(&ramp, base, 100.0), Some((-0.9, 1.2)));
    }
}
