"""Find the unconverged SCP solves of a campaign and re-solve each without the cap.

Run:  python benchmarks/replay_unconverged.py OUT_DIR [--policy fisher] [--max-iter 300]

Reads the run files of a finished campaign (``OUT_DIR/runs/*.npz``), lists every
receding step whose SCP status is not ``converged``, replays that run with the
scenario stored in the summary up to that step (the run's own seed, so the very
same problem is rebuilt) and solves it again from the same start with the
iteration cap raised. Prints, per solve, the capped and the uncapped result and
the relative gap of the capped cost (numbers in docs/performance.md).
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import warnings

import sqp_tan.planning.scp as scp
from sqp_tan.campaign.runner import run_seed
from sqp_tan.campaign.scenario import Scenario
from sqp_tan.campaign.summary import load_runs
from sqp_tan.loop.closed_loop import run_closed_loop


class _Done(Exception):
    """Raised by the wrapped solver once the step of interest is solved."""


def unconverged(out: str, policy: str) -> list[tuple[int, int, str]]:
    """``(run, step, status)`` of every solve of ``policy`` that did not converge."""
    runs = load_runs(sorted(glob.glob(os.path.join(out, "runs", "*.npz")))).get(policy, [])
    return [(r.run_index, k, str(s)) for r in runs for k, s in enumerate(r.scp_status)
            if str(s) != "converged"]


def replay(sc, policy: str, run: int, step: int, max_iter: int) -> None:
    """Replay run ``run`` up to ``step``, solve that step capped and uncapped, print both."""
    solve = scp.solve_scp
    calls = []

    def wrapped(ocp, u0=None, **kw):
        res = solve(ocp, u0, **kw)
        calls.append(None)
        if len(calls) - 1 == step:
            full = solve(ocp, u0, **dict(kw, max_iter=max_iter))
            print(f"run {run} step {step}: {res.status} after {res.nit} iterations "
                  f"(start {res.start}, cost {res.cost:.6f}); uncapped: {full.status} "
                  f"after {full.nit} (cost {full.cost:.6f}); gap of the capped answer "
                  f"{(res.cost - full.cost) / abs(full.cost):.1e}", flush=True)
            raise _Done
        return res

    scp.solve_scp = wrapped
    try:
        run_closed_loop(sc, policy, rng=run_seed(sc, run), run_index=run)
    except _Done:
        pass
    finally:
        scp.solve_scp = solve


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out")
    ap.add_argument("--policy", default="fisher")
    ap.add_argument("--max-iter", type=int, default=300)
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    with open(os.path.join(args.out, "summary.json")) as f:
        fields = json.load(f)["scenario"]
    known = set(Scenario.__dataclass_fields__)
    sc = Scenario(**{k: v for k, v in fields.items() if k in known})
    todo = unconverged(args.out, args.policy)
    print(f"{len(todo)} unconverged solves of policy {args.policy!r} in {args.out}")
    for run, step, _ in todo:
        replay(sc, args.policy, run, step, args.max_iter)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
