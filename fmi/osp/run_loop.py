"""Run the paper's loop of our three FMUs in OSP libcosim (through libcosimpy) and write its
trace in the CSV format of `cosim run --trace`.

    python fmi/osp/run_loop.py OSP_DIR DURATION_S TRACE.csv

OSP_DIR holds OspSystemStructure.xml and plant.fmu, observer.fmu, controller.fmu
(docs/fmi.md). libcosim's fixed-step algorithm steps every FMU from the same communication
point and then passes outputs to inputs, so the row of t_k holds the outputs at t_k: the
plant's measurement, the observer's estimate, and the controller's command and guidance
computed from the inputs of t_(k-1) (one step late against the lockstep loop)."""

import sys

from libcosimpy.CosimExecution import CosimExecution
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
from libcosimpy.CosimObserver import CosimObserver

COLUMNS = [
    ("plant", "measurement.x"),
    ("plant", "measurement.y"),
    ("plant", "measurement.psi"),
    ("plant", "measurement.u_r"),
    ("plant", "measurement.v_r"),
    ("plant", "measurement.r"),
    ("observer", "estimate.x_hat"),
    ("observer", "estimate.y_hat"),
    ("observer", "estimate.vx_hat"),
    ("observer", "estimate.vy_hat"),
    ("controller", "guidance.s"),
    ("controller", "guidance.x_bf"),
    ("controller", "guidance.y_bf"),
    ("controller", "guidance.psi_d"),
    ("controller", "command.thrust"),
    ("controller", "command.rudder"),
]
HEADER = "t,x,y,psi,u_r,v_r,r,x_hat,y_hat,vx_hat,vy_hat,s,x_bf,y_bf,psi_d,thrust,rudder"


def main():
    if len(sys.argv) != 4:
        sys.exit("usage: python fmi/osp/run_loop.py OSP_DIR DURATION_S TRACE.csv")
    osp_dir, duration, out = sys.argv[1], float(sys.argv[2]), sys.argv[3]
    log_output_level(CosimLogLevel.WARNING)
    execution = CosimExecution.from_osp_config_file(osp_dir)
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    index = {}
    refs = {}
    for info in execution.slave_infos():
        name = info.name.decode()
        index[name] = info.index
        for v in execution.slave_variables(info.index):
            refs[(name, v.name.decode())] = v.reference
    missing = [c for c in COLUMNS if c not in refs]
    if missing:
        sys.exit(f"run_loop.py: the FMUs have no variables {missing}")
    h = 0.05
    steps = round(duration / h)
    rows = []

    def sample(k):
        values = []
        for slave, var in COLUMNS:
            values += observer.last_real_values(index[slave], [refs[(slave, var)]])
        rows.append(",".join(repr(float(x)) for x in [k * h] + values))

    execution.step(1)
    sample(1)
    for k in range(2, steps + 1):
        if not execution.step(1):
            sys.exit(f"run_loop.py: libcosim failed at step {k}")
        sample(k)
    with open(out, "w") as f:
        f.write(HEADER + "\n" + "\n".join(rows) + "\n")
    print(f"run_loop.py: {len(rows)} steps of {h} s in libcosim")


if __name__ == "__main__":
    main()
