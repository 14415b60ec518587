"""Start-up time of ``sqp-tan --help`` and ``import sqp_tan``, against ``python -c pass``.

Run from the repository root::

    python benchmarks/bench_startup.py [--repeats 10]

Each command is a fresh interpreter (``sys.executable``), run ``--repeats``
times, interleaved so that every command sees the same machine load; the
median wall time is reported, and its ratio to ``python -c pass`` measured in
the same run. The goal is ``sqp-tan --help`` under 0.5 s: it must not import
CVXPY, CasADi, Matplotlib or Dask (the script also lists which of those each
command imported).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), os.pardir))
HEAVY = ("cvxpy", "casadi", "matplotlib", "dask")

COMMANDS = {
    "python -c pass": ["-c", "pass"],
    "import sqp_tan": ["-c", "import sqp_tan"],
    "sqp-tan --help": ["-m", "sqp_tan", "--help"],
    "sqp-tan run --help": ["-m", "sqp_tan", "run", "--help"],
}


def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = ROOT + os.pathsep + env.get("PYTHONPATH", "")
    return env


def heavy_imports(args: list[str]) -> list[str]:
    """The heavy packages that the command imports (run once more, instrumented)."""
    probe = ("import runpy, sys\nsys.argv = {argv!r}\n"
             "try:\n    {run}\nexcept SystemExit:\n    pass\n"
             "print('HEAVY:' + ','.join(m for m in {heavy!r} if m in sys.modules))")
    if args[0] == "-c":
        run = args[1]
        argv = ["-c"]
    else:
        run = f"runpy.run_module({args[1]!r}, run_name='__main__')"
        argv = [args[1], *args[2:]]
    code = probe.format(argv=argv, run=run, heavy=HEAVY)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=_env(), check=True).stdout.splitlines()
    line = next(ln for ln in reversed(out) if ln.startswith("HEAVY:"))
    return [m for m in line[len("HEAVY:"):].split(",") if m]


def main(argv=None) -> int:
    """Time the commands and print a markdown table; returns 1 if the goal is missed."""
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--repeats", type=int, default=10)
    p.add_argument("--goal", type=float, default=0.5,
                   help="goal for sqp-tan --help, seconds [0.5]")
    args = p.parse_args(argv)
    env = _env()
    times: dict[str, list[float]] = {k: [] for k in COMMANDS}
    for _ in range(args.repeats):
        for name, cmd in COMMANDS.items():
            t0 = time.perf_counter()
            subprocess.run([sys.executable, *cmd], stdout=subprocess.DEVNULL,
                           stderr=subprocess.DEVNULL, env=env, check=True)
            times[name].append(time.perf_counter() - t0)
    base = statistics.median(times["python -c pass"])
    print(f"Python {sys.version.split()[0]}, {args.repeats} repeats, median wall time\n")
    print("| command | median s | ratio to `python -c pass` | heavy imports |")
    print("|---|---:|---:|---|")
    for name, cmd in COMMANDS.items():
        med = statistics.median(times[name])
        heavy = ", ".join(heavy_imports(cmd)) if name != "python -c pass" else ""
        print(f"| `{name}` | {med:.3f} | {med / base:.1f} | {heavy or 'none'} |")
    helpt = statistics.median(times["sqp-tan --help"])
    ok = helpt < args.goal
    print(f"\nsqp-tan --help: {helpt:.3f} s (goal < {args.goal} s): {'met' if ok else 'MISSED'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
