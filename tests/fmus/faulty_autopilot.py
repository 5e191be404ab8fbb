"""A test FMU: the LOS autopilot of fmi/examples/los_autopilot.py that fails once, at its
first step at or after `fail_at` s, if its instance started before then (a process started
again after the failure does not fail again):

- fail_how = 1: do_step raises, so the FMU returns fmi2Error with the exception in its log;
- fail_how = 2: the process aborts (SIGABRT), as a crash in an FMU's C code would end it.

    pythonfmu build -f tests/fmus/faulty_autopilot.py fmi/examples/los_autopilot.py --dest DIR
"""

import os

from los_autopilot import LosAutopilot
from pythonfmu import Fmi2Causality, Fmi2Variability


class FaultyAutopilot(LosAutopilot):
    description = "The LOS autopilot, failing once on purpose (a test FMU)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.fail_at = 1e9
        self.fail_how = 1.0
        self.started_at = None
        for attr in ["fail_at", "fail_how"]:
            self._real(attr, attr, Fmi2Causality.parameter, Fmi2Variability.tunable)

    def do_step(self, current_time, step_size):
        if self.started_at is None:
            self.started_at = current_time
        if self.started_at < self.fail_at <= current_time + 1e-9:
            if self.fail_how == 2.0:
                os.abort()
            raise RuntimeError(f"injected failure at t = {current_time:.2f} s")
        return super().do_step(current_time, step_size)
