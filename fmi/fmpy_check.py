"""Check FMUs with FMPy: validate each one's modelDescription.xml and run it alone for a few
seconds as FMPy's co-simulation master does (inputs at their start values).

    python fmi/fmpy_check.py [--seconds S] F.fmu ...

Prints one line per FMU: `<file>: <n> problems, <rows> rows to <t> s, <first output> = <v>`
and the problems under it. Exits 1 if any FMU has a problem or fails to run."""

import sys

import fmpy
from fmpy.validation import validate_fmu


def main():
    args = sys.argv[1:]
    seconds = 10.0
    if len(args) >= 2 and args[0] == "--seconds":
        seconds = float(args[1])
        args = args[2:]
    if not args:
        sys.exit("usage: python fmi/fmpy_check.py [--seconds S] F.fmu ...")
    bad = 0
    for fmu in args:
        problems = validate_fmu(fmu)
        try:
            md = fmpy.read_model_description(fmu)
            default = md.defaultExperiment
            h = float(default.stepSize) if default and default.stepSize else 0.05
            result = fmpy.simulate_fmu(
                fmu, stop_time=seconds, step_size=h, output_interval=h
            )
            first = result.dtype.names[1]
            ran = f"{len(result)} rows to {result['time'][-1]:g} s, {first} = {float(result[first][-1])!r}"
        except Exception as e:  # FMPy raises plain Exceptions for FMU errors
            ran = f"FAILED to run: {e}"
            bad += 1
        print(f"{fmu}: {len(problems)} problems, {ran}")
        for p in problems:
            print(f"    {p}")
        bad += len(problems)
    sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main()
