"""Command line of the comparison (``sqp-tan compare``, ``benchmarks/compare_solvers.py``)."""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

from .._io import atomic_write, check_output_dir
from ..errors import ParameterError, SqpTanError


# ----------------------------------------------------------------------------- CLI
def _list(text: str, convert: Callable[[str], Any], what: str,
          ok: Callable[[Any], bool] = lambda v: True) -> list[Any]:
    """A non-empty comma-separated list (an empty one would compare nothing)."""
    try:
        values = [convert(t) for t in text.split(",") if t.strip()]
    except ValueError:
        values = None
    if not values or not all(ok(v) for v in values):
        raise argparse.ArgumentTypeError(f"expected comma-separated {what}; got {text!r}")
    return values


def _floats(text: str) -> list[float]:
    return _list(text, float, "finite numbers >= 0",
                 lambda v: v >= 0 and v not in (float("inf"),))


def _ints(text: str) -> list[int]:
    return _list(text, int, "integers >= 0", lambda v: v >= 0)


def _names(text: str) -> list[str]:
    return _list(text, str.strip, "method names (see --list-methods)")


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--beta", type=_floats, default=[1e-3, 1e-2],
                   help="comma-separated Fisher weights (default 1e-3,1e-2)")
    p.add_argument("--seed", type=int, default=0, help="seed of the recorded flight")
    p.add_argument("--steps", type=_ints, default=[0, 5, 10, 15],
                   help="receding steps l of the paper-size instances (default 0,5,10,15)")
    p.add_argument("--small-only", action="store_true",
                   help="only the small instance (T=5, Ns=10): a quick check")
    p.add_argument("--no-small", action="store_true", help="leave out the small instance")
    p.add_argument("--methods", type=_names,
                   default=None, help="comma-separated method names (default: all); "
                                      "see --list-methods")
    p.add_argument("--list-methods", action="store_true", help="print the methods and exit")
    p.add_argument("--repeats", type=int, default=3, help="timed repeats (median reported)")
    p.add_argument("--instances", default=None,
                   help="load instances from this .npz instead of flying")
    p.add_argument("--save-instances", default=None,
                   help="save the instances to this .npz (default <out>/instances.npz)")
    p.add_argument("--out", default="sqp_tan_compare",
                   help="output directory, relative to the current one [./sqp_tan_compare]")
    p.add_argument("--quiet", action="store_true", help="no progress lines")


def add_compare_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``compare`` on an ``argparse`` subparsers object (for ``sqp-tan``)."""
    p = subparsers.add_parser(
        "compare", help="compare SCP, IPOPT and scipy on instances of P_CF^l",
        description="Solver comparison on instances of P_CF^l (docs/solvers.md).")
    _add_arguments(p)
    p.set_defaults(func=compare_command)
    return p


def compare_command(args: argparse.Namespace) -> int:
    """Run the comparison described by parsed ``args``; returns an exit code."""
    # imported here, not at the top: ``sqp-tan --help`` must not import CVXPY
    from .instances import load_instances, make_instances, save_instances, small_instance
    from .methods import METHODS, _get_method
    from .runner import machine_info, markdown_table, run_comparison

    if args.list_methods:
        for name, m in METHODS.items():
            print(f"{name:<32s} {m.description}")
        return 0
    if args.repeats < 1:
        print("sqp-tan: error: --repeats must be >= 1", file=sys.stderr)
        return 2
    try:
        # the outputs are checked before any work: a bad --out fails at once
        check_output_dir(args.out, subdirs=())
        if args.save_instances is not None:
            if not str(args.save_instances).strip() or os.path.isdir(args.save_instances):
                raise ParameterError(f"--save-instances {args.save_instances!r} is not a file "
                                     "name; give a file such as instances.npz")
            check_output_dir(os.path.dirname(os.path.abspath(args.save_instances)),
                             subdirs=())
        if args.methods:
            for m in args.methods:
                _get_method(m)
        t0 = time.perf_counter()
        if args.instances:
            instances = load_instances(args.instances)
        else:
            instances = []
            for beta in args.beta:
                if args.small_only:
                    instances.append(small_instance(beta, args.seed))
                else:
                    instances.extend(make_instances(beta, args.seed, args.steps,
                                                    small=not args.no_small))
            save = args.save_instances or os.path.join(args.out, "instances.npz")
            save_instances(save, instances)
        t_inst = time.perf_counter() - t0
        rows = run_comparison(instances, methods=args.methods, repeats=args.repeats,
                              out_dir=args.out, progress=False if args.quiet else None)
    except SqpTanError as exc:  # ParameterError, UnknownNameError, OutputDirError
        print(f"sqp-tan: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    text = (machine_info() + "\n" + "command: "
            + " ".join(getattr(args, "argv", None) or sys.argv) + "\n"
            + f"instances: {t_inst:.1f} s\n")
    atomic_write(os.path.join(args.out, "machine.txt"), lambda fh: fh.write(text),
                 binary=False, suffix=".txt")
    print(markdown_table(rows))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``benchmarks/compare_solvers.py``."""
    p = argparse.ArgumentParser(prog="compare_solvers",
                                description="Solver comparison on instances of P_CF^l.")
    _add_arguments(p)
    args = p.parse_args(argv)
    args.argv = ["compare_solvers.py", *(sys.argv[1:] if argv is None else list(argv))]
    return compare_command(args)
