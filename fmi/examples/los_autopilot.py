"""A third-party controller for the paper's line: a heading autopilot with integral LOS
steering, written as a Python class and packed as an FMI 2.0 co-simulation FMU by pythonfmu:

    pythonfmu build -f fmi/examples/los_autopilot.py --dest DIR     # -> DIR/LosAutopilot.fmu

It knows the vessel only through its gains, and the current not at all: integral LOS
(Børhaug, Pavlov and Pettersen 2008) takes the current's sideways push out by its integral
state. Inputs are the measurement's fields under our names, so that a master (or our FMU node)
connects them by name; outputs are the command's T and δ.

    ψ_d = ψ_f − atan((e + σ y_int) / Δ),   ẏ_int = Δ e / ((e + σ y_int)² + Δ²)
    δ = K_p wrap(ψ_d − ψ) − K_d r,          T = d11 u_d + m11 k_u (u_d − u_r)   (saturated)
"""

import math

from pythonfmu import DefaultExperiment, Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Real


def wrap(a):
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class LosAutopilot(Fmi2Slave):
    author = "moe2014-cosim"
    description = "Heading autopilot with integral LOS steering for a straight line"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=800.0, step_size=0.05)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        # Inputs (SI units, radians), outputs, and the parameters: the path (the paper line)
        # and the gains; y_int is the integral LOS state.
        defaults = dict(
            x=0.0, y=0.0, psi=0.0, u_r=0.0, r=0.0,
            thrust=0.0, rudder=0.0,
            psi_f=math.radians(40.0), origin_x=0.0, origin_y=0.0, delta=50.0, sigma=4.0,
            u_d=5.0, k_p=0.5, k_d=0.0, k_u=0.1, m11=19.0, d11=4.0,
            thrust_max=60.0, rudder_max=math.radians(35.0),
            y_int=0.0,
        )
        for attr, value in defaults.items():
            setattr(self, attr, value)
        inputs = [("measurement." + a, a) for a in ["x", "y", "psi", "u_r", "r"]]
        outputs = [("command.thrust", "thrust"), ("command.rudder", "rudder")]
        parameters = [
            "psi_f", "origin_x", "origin_y", "delta", "sigma", "u_d", "k_p", "k_d", "k_u",
            "m11", "d11", "thrust_max", "rudder_max",
        ]
        C, V = Fmi2Causality, Fmi2Variability
        # Outputs are held from the last step: a start value, no initial computation.
        for name, attr, causality, variability, initial in (
            [(n, a, C.input, V.continuous, None) for n, a in inputs]
            + [(n, a, C.output, V.discrete, Fmi2Initial.exact) for n, a in outputs]
            + [(a, a, C.parameter, V.tunable, None) for a in parameters]
        ):
            self._real(name, attr, causality, variability, initial)

    def _real(self, name, attr, causality, variability, initial=None):
        self.register_variable(
            Real(
                name,
                causality=causality,
                variability=variability,
                initial=initial,
                getter=lambda: getattr(self, attr),
                setter=lambda v: setattr(self, attr, v),
            )
        )

    def do_step(self, current_time, step_size):
        s, c = math.sin(self.psi_f), math.cos(self.psi_f)
        e = -s * (self.x - self.origin_x) + c * (self.y - self.origin_y)
        lookahead = e + self.sigma * self.y_int
        psi_d = self.psi_f - math.atan(lookahead / self.delta)
        self.y_int += step_size * self.delta * e / (lookahead**2 + self.delta**2)
        rudder = self.k_p * wrap(psi_d - self.psi) - self.k_d * self.r
        self.rudder = max(-self.rudder_max, min(self.rudder_max, rudder))
        thrust = self.d11 * self.u_d + self.m11 * self.k_u * (self.u_d - self.u_r)
        self.thrust = max(-self.thrust_max, min(self.thrust_max, thrust))
        return True
