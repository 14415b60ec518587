"""Running the comparison and reporting it (tables, CSV, plot)."""

from __future__ import annotations

import csv
import io
import json
import logging
import os
import platform
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from .._io import atomic_save, atomic_write
from .._progress import advance, progress_bar
from ..errors import ParameterError
from .casadi_model import CasadiUnavailable, _casadi
from .methods import _get_method, default_methods

if TYPE_CHECKING:
    from .._typing import PathLike
    from ..planning.problem import ParticleOCP

logger = logging.getLogger(__name__)


# ----------------------------------------------------------------------------- running
def _instance_name(ocp: ParticleOCP, i: int) -> str:
    return str(getattr(ocp, "name", f"instance{i}"))


def _order(methods: Sequence[str]) -> list[str]:
    """Methods in an order where every method comes after the ones it needs."""
    out: list[str] = []

    def add(name: str) -> None:
        if name in out:
            return
        for dep in _get_method(name).needs:
            add(dep)
        out.append(name)

    for m in methods:
        add(m)
    return out


def _casadi_available() -> bool:
    try:
        _casadi()
    except CasadiUnavailable:
        return False
    return True


def run_comparison(instances: Sequence[ParticleOCP], methods: Sequence[str] | None = None,
                   repeats: int = 3, out_dir: PathLike | None = None,
                   progress: bool | None = None, slow_s: float = 10.0) -> list[dict[str, Any]]:
    """Run every method on every instance; one row dict per (instance, method).

    Parameters
    ----------
    instances : list of ParticleOCP
    methods : list of str, optional
        Names from :data:`METHODS` (default :func:`default_methods`). A method another
        one needs (``ipopt-condensed-exact@scp`` needs ``scp-osqp-hessian``) is added.
    repeats : int
        Timed calls per method and instance after one untimed warm-up call; the row
        reports their median (``time_s``), min and max, and the warm-up's time
        (``first_call_s``, which includes CVXPY's compilation of a new shape).
    out_dir : path, optional
        Write the outputs there (:func:`write_outputs`).
    progress : bool or None
        Show a progress bar (tqdm, stderr) over the (instance, method) pairs;
        ``None``: only when stderr is a terminal. Each row is also logged (logger
        ``sqp_tan.compare.runner``, level INFO; ``sqp-tan -v compare`` shows it).
    slow_s : float
        A method whose warm-up call took longer than this is not repeated: that call
        is its only timing (``repeats = 1`` in the row).

    Returns
    -------
    list of dict
        Keys: ``instance, step, n, Ns, beta, method, family, cost, best_cost, ratio,
        rel_gap, time_s, time_min_s, time_max_s, repeats, first_call_s, build_s, nit,
        success, message, cost_spread``; a skipped method has ``cost = nan`` and the reason in
        ``message``.
    """
    if repeats < 1:
        raise ParameterError(f"repeats must be >= 1; got {repeats!r}")
    if methods is not None and (isinstance(methods, str) or not list(methods)):
        raise ParameterError(f"methods must be a non-empty list of method names; got "
                             f"{methods!r}")
    if not len(instances):
        raise ParameterError("instances is empty: nothing to compare")
    names = _order(list(methods) if methods is not None else default_methods())
    have_casadi = _casadi_available()
    if not have_casadi and any(_get_method(m).optional == "casadi" for m in names):
        logger.warning("compare: CasADi is not installed; skipping the IPOPT methods "
                       "(pip install .[compare])")
    rows: list[dict] = []
    bar = progress_bar(len(instances) * len(names), progress, desc="compare", unit="solve")
    try:
        _compare_all(instances, names, repeats, slow_s, have_casadi, rows, bar)
    finally:
        if bar is not None:
            bar.close()
    if out_dir is not None:
        write_outputs(rows, out_dir)
    return rows


def _compare_all(instances: Sequence[ParticleOCP], names: list[str], repeats: int,
                 slow_s: float, have_casadi: bool, rows: list[dict[str, Any]],
                 bar: Any) -> None:
    """The loop of :func:`run_comparison`: fills ``rows``."""
    for i, ocp in enumerate(instances):
        iname = _instance_name(ocp, i)
        context: dict[str, Any] = {"u0": ocp.straight_guidance(), "answers": {}}
        inst_rows = []
        for name in names:
            meth = _get_method(name)
            row = dict(instance=iname, step=int(getattr(ocp, "step", -1)), n=ocp.n,
                       Ns=int(ocp.particles.shape[0]), beta=float(ocp.beta), method=name,
                       family=meth.family)
            skip = None
            if meth.optional == "casadi" and not have_casadi:
                skip = "skipped: casadi not installed"
            elif any(d not in context["answers"] for d in meth.needs):
                skip = "skipped: needs " + ", ".join(meth.needs)
            if skip is None:
                try:
                    first = meth.run(ocp, context)
                    # a method slower than slow_s per call is timed once (its time is
                    # then far from the fast ones' and one sample decides nothing)
                    if first.time_s > slow_s:
                        reps, results = 1, [first]
                    else:
                        reps = repeats
                        results = [meth.run(ocp, context) for _ in range(reps)]
                except CasadiUnavailable as exc:
                    skip = f"skipped: {exc}"
            if skip is not None:
                row.update(cost=np.nan, time_s=np.nan, time_min_s=np.nan, time_max_s=np.nan,
                           first_call_s=np.nan, build_s=np.nan, nit=-1, success=False,
                           repeats=0,
                           message=skip, cost_spread=np.nan)
                inst_rows.append(row)
                logger.info("%18s %-30s %s", iname, name, skip)
                advance(bar)
                continue
            times = np.array([r.time_s for r in results])
            costs = np.array([r.cost for r in results])
            res = results[0]
            context["answers"][name] = res.u
            row.update(cost=float(res.cost), time_s=float(np.median(times)),
                       time_min_s=float(times.min()), time_max_s=float(times.max()),
                       first_call_s=float(first.time_s),
                       build_s=float(first.build_s), nit=int(res.nit),
                       success=bool(res.success), message=res.message, repeats=reps,
                       cost_spread=float(np.ptp(costs)) / max(abs(float(res.cost)), 1e-300))
            inst_rows.append(row)
            logger.info("%18s %-30s cost %.10g  %8.1f ms  nit %4d  %s %s", iname, name,
                        res.cost, row["time_s"] * 1e3, res.nit,
                        "ok" if res.success else "FAIL", res.message)
            advance(bar)
        finite = [r["cost"] for r in inst_rows if np.isfinite(r["cost"])]
        best = min(finite) if finite else np.nan
        for r in inst_rows:
            r["best_cost"] = best
            r["ratio"] = r["cost"] / best if np.isfinite(r["cost"]) else np.nan
            r["rel_gap"] = ((r["cost"] - best) / abs(best) if np.isfinite(r["cost"])
                            else np.nan)
        rows.extend(inst_rows)


# ----------------------------------------------------------------------------- reporting
_COLUMNS = ("instance", "step", "n", "Ns", "beta", "method", "family", "cost", "best_cost",
            "ratio", "rel_gap", "time_s", "time_min_s", "time_max_s", "repeats", "first_call_s",
            "build_s", "nit", "success", "message", "cost_spread")


def summarize_goals(rows: list[dict], tol: float = 1e-4, speedup: float = 10.0) -> list[dict]:
    """Per instance: does an SCP reach ``tol`` relative of the best cost in
    ``<= 1/speedup`` of IPOPT's time?

    IPOPT's time is that of the fastest IPOPT method started from straight guidance
    that itself reached ``tol`` (else the fastest one that succeeded). Reported:
    the default SCP (``scp-osqp-hessian``), the fastest SCP within ``tol``, and
    whether the goal holds.
    """
    out = []
    for inst in dict.fromkeys(r["instance"] for r in rows):
        rs = [r for r in rows if r["instance"] == inst and np.isfinite(r["cost"])]
        ip = [r for r in rs if r["family"] == "ipopt" and "@" not in r["method"]]
        ip_ok = [r for r in ip if r["rel_gap"] <= tol] or [r for r in ip if r["success"]]
        ipopt = min(ip_ok, key=lambda r: r["time_s"]) if ip_ok else None
        scps = [r for r in rs if r["family"] == "scp"]
        good = [r for r in scps if r["rel_gap"] <= tol]
        fastest = min(good, key=lambda r: r["time_s"]) if good else None
        dflt = next((r for r in scps if r["method"] == "scp-osqp-hessian"), None)
        t_ip = ipopt["time_s"] if ipopt else np.nan

        def pack(r: dict[str, Any] | None, t_ip: float = t_ip) -> tuple[Any, float, float, float]:
            if r is None:
                return None, np.nan, np.nan, np.nan
            return r["method"], r["rel_gap"], r["time_s"], t_ip / r["time_s"]

        fm, fg, ft, fs = pack(fastest)
        dm, dg, dt, ds = pack(dflt)
        out.append(dict(instance=inst, ipopt_method=ipopt["method"] if ipopt else None,
                        ipopt_time_s=t_ip, ipopt_rel_gap=ipopt["rel_gap"] if ipopt else np.nan,
                        default_scp_rel_gap=dg, default_scp_time_s=dt, default_speedup=ds,
                        default_goal=bool(dg <= tol and ds >= speedup) if dflt else False,
                        fastest_scp=fm, fastest_scp_rel_gap=fg, fastest_scp_time_s=ft,
                        fastest_speedup=fs,
                        goal=bool(fastest is not None and fs >= speedup)))
    return out


def _fmt(v: object, spec: str) -> str:
    if isinstance(v, (float, np.floating)):
        return "—" if not np.isfinite(v) else format(v, spec)
    return str(v)


def markdown_table(rows: list[dict]) -> str:
    """Markdown: one table per instance, then the goal summary."""
    buf = io.StringIO()
    for inst in dict.fromkeys(r["instance"] for r in rows):
        rs = [r for r in rows if r["instance"] == inst]
        r0 = rs[0]
        buf.write(f"### {inst} (n={r0['n']}, Ns={r0['Ns']}, beta={r0['beta']:g}, "
                  f"best cost {_fmt(r0['best_cost'], '.10g')})\n\n")
        buf.write("| method | cost | ratio to best | rel. gap | time (ms, median) | "
                  "first call (ms) | build (s) | iters | success | status |\n")
        buf.write("|---|---|---|---|---|---|---|---|---|---|\n")
        for r in rs:
            buf.write(
                f"| {r['method']} | {_fmt(r['cost'], '.8g')} | {_fmt(r['ratio'], '.7f')} | "
                f"{_fmt(r['rel_gap'], '.1e')} | {_fmt(r['time_s'] * 1e3, '.1f')} | "
                f"{_fmt(r['first_call_s'] * 1e3, '.1f')} | "
                f"{_fmt(r['build_s'], '.2f') if r['build_s'] else '—'} | "
                f"{r['nit'] if r['nit'] >= 0 else '—'} | "
                f"{'yes' if r['success'] else 'no'} | {r['message']} |\n")
        buf.write("\n")
    goals = summarize_goals(rows)
    buf.write("### Goal: an SCP within 1e-4 relative of the best cost in <= 1/10 of "
              "IPOPT's time\n\n")
    buf.write("| instance | IPOPT (fastest within 1e-4) | IPOPT ms | scp-osqp-hessian gap | "
              "ms | speed-up | fastest SCP within 1e-4 | ms | speed-up | goal met |\n")
    buf.write("|---|---|---|---|---|---|---|---|---|---|\n")
    for g in goals:
        buf.write(
            f"| {g['instance']} | {g['ipopt_method']} | {_fmt(g['ipopt_time_s'] * 1e3, '.1f')}"
            f" | {_fmt(g['default_scp_rel_gap'], '.1e')} | "
            f"{_fmt(g['default_scp_time_s'] * 1e3, '.1f')} | {_fmt(g['default_speedup'], '.1f')}"
            f" | {g['fastest_scp']} | {_fmt(g['fastest_scp_time_s'] * 1e3, '.1f')} | "
            f"{_fmt(g['fastest_speedup'], '.1f')} | {'yes' if g['goal'] else 'no'} |\n")
    return buf.getvalue()


def pivot_markdown(rows: list[dict]) -> str:
    """Markdown: methods down, instances across; cells ``rel. gap / median ms``.

    A cell is marked ``*`` when the method did not report success.
    """
    insts = list(dict.fromkeys(r["instance"] for r in rows))
    methods = list(dict.fromkeys(r["method"] for r in rows))
    cell = {(r["instance"], r["method"]): r for r in rows}
    buf = io.StringIO()
    buf.write("| method | " + " | ".join(insts) + " |\n")
    buf.write("|---" * (len(insts) + 1) + "|\n")
    for m in methods:
        out = []
        for i in insts:
            r = cell.get((i, m))
            if r is None or not np.isfinite(r["cost"]):
                out.append("—")
                continue
            gap = "0" if r["rel_gap"] <= 0 else f"{r['rel_gap']:.0e}"
            out.append(f"{gap} / {r['time_s'] * 1e3:.0f}{'' if r['success'] else '*'}")
        buf.write(f"| {m} | " + " | ".join(out) + " |\n")
    return buf.getvalue()


def plot_cost_vs_time(rows: list[dict[str, Any]], path: PathLike) -> str:
    """Relative gap to the best cost against median wall time, one panel per instance."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    insts = list(dict.fromkeys(r["instance"] for r in rows))
    ncol = min(3, len(insts))
    nrow = int(np.ceil(len(insts) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(5.2 * ncol, 4.0 * nrow), squeeze=False)
    markers = {"scp": "o", "ipopt": "s", "scipy": "^"}
    methods = list(dict.fromkeys(r["method"] for r in rows))
    cmap = plt.get_cmap("tab20")
    colors = {m: cmap(i % 20) for i, m in enumerate(methods)}
    floor = 1e-12
    for ax, inst in zip(axes.ravel(), insts, strict=False):
        for r in rows:
            if r["instance"] != inst or not np.isfinite(r["cost"]):
                continue
            ax.scatter(r["time_s"], max(r["rel_gap"], floor), marker=markers[r["family"]],
                       color=colors[r["method"]], edgecolor="k" if r["success"] else "r",
                       s=45, label=r["method"])
        ax.axhline(1e-4, color="0.5", ls=":", lw=1)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_title(inst, fontsize=9)
        ax.set_xlabel("median wall time (s)")
        ax.set_ylabel(f"(cost - best) / best  (floored at {floor:g})")
    for ax in axes.ravel()[len(insts):]:
        ax.axis("off")
    handles, labels = axes.ravel()[0].get_legend_handles_labels()
    uniq = dict(zip(labels, handles, strict=True))
    fig.legend(uniq.values(), uniq.keys(), loc="lower center", ncol=4, fontsize=7,
               frameon=False, bbox_to_anchor=(0.5, 0.0))
    fig.tight_layout(rect=(0, 0.04 + 0.018 * int(np.ceil(len(uniq) / 4)), 1, 1))
    try:
        atomic_save(path, lambda tmp: fig.savefig(tmp, format="png", dpi=110))
    finally:
        plt.close(fig)
    return os.fspath(path)


def write_outputs(rows: list[dict[str, Any]], out_dir: PathLike,
                  stem: str = "compare") -> dict[str, str]:
    """Write ``<stem>.csv``, ``<stem>.md``, ``<stem>_goals.json`` and ``<stem>.png``."""
    os.makedirs(out_dir, exist_ok=True)
    paths = {}
    buf = io.StringIO(newline="")
    wr = csv.DictWriter(buf, fieldnames=_COLUMNS, extrasaction="ignore")
    wr.writeheader()
    for r in rows:
        wr.writerow({k: (f"{v:.17g}" if isinstance(v, float) else v) for k, v in r.items()})
    md = ("## Summary: relative gap to the best cost / median wall time (ms)\n\n"
          + pivot_markdown(rows) + "\n" + markdown_table(rows))
    goals = json.dumps(summarize_goals(rows), indent=1, default=float)
    for key, name, text in (("csv", f"{stem}.csv", buf.getvalue()), ("md", f"{stem}.md", md),
                            ("goals", f"{stem}_goals.json", goals)):
        p = os.path.join(out_dir, name)
        # each file whole or not at all (a temporary file, then a rename)
        atomic_write(p, lambda fh, t=text: fh.write(t.encode()), binary=True,  # type: ignore[misc]
                     suffix=os.path.splitext(name)[1])
        paths[key] = p
    paths["png"] = plot_cost_vs_time(rows, os.path.join(out_dir, f"{stem}.png"))
    return paths


def read_rows(path: PathLike) -> list[dict[str, Any]]:
    """Rows of a CSV written by :func:`write_outputs` (numbers parsed back)."""
    ints = ("step", "n", "Ns", "nit", "repeats")
    out = []
    with open(path, newline="") as fh:
        for r in csv.DictReader(fh):
            row: dict[str, Any] = {}
            for k, v in r.items():
                if k in ints:
                    row[k] = int(v)
                elif k == "success":
                    row[k] = v == "True"
                elif k in ("instance", "method", "family", "message"):
                    row[k] = v
                else:
                    row[k] = float(v) if v not in ("", "nan") else np.nan
            out.append(row)
    return out


def machine_info() -> str:
    """One line about the machine and the library versions."""
    import cvxpy

    try:
        import casadi

        cas = casadi.__version__  # type: ignore[attr-defined]
    except ImportError:
        cas = "not installed"
    import scipy

    return (f"{platform.machine()} {platform.processor() or ''} {os.cpu_count()} cores, "
            f"Python {platform.python_version()}, numpy {np.__version__}, scipy "
            f"{scipy.__version__}, cvxpy {cvxpy.__version__}, casadi {cas}").replace("  ", " ")
