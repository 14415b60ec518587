"""Instances of P_CF^l for the comparison: small and from a recorded flight."""

from __future__ import annotations

import os
import warnings
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from .._typing import PathLike
from ..errors import ParameterError

if TYPE_CHECKING:
    from ..campaign.scenario import Scenario
    from ..planning.policies import Plan, PlanRequest
    from ..planning.problem import ParticleOCP


# ----------------------------------------------------------------------------- instances
def small_instance(beta: float = 1e-3, seed: int = 0, *, n: int = 5, ns: int = 10,
                   n_particles: int = 1000, terrain: str = "default") -> ParticleOCP:
    """A small instance (``T = 5``, ``Ns = 10``) over the hills of the default map.

    The drone starts at ``(2500, 2500)`` flying east at 50 m/s towards
    ``(5000, 2500)`` (the rough region of :class:`~sqp_tan.terrain.DefaultTerrain`);
    a particle filter of ``n_particles`` is initialised from the prior and updated
    on ``Z_0``; the instance is ``P_CF^0`` with its ``ns`` most likely particles.
    ``terrain`` names another map or a terrain file (e.g. ``"jacksboro"``, a
    gridded DEM), whose extent must contain that flight.
    """
    from ..campaign.scenario import Scenario

    sc = Scenario.default(T=n, Ns=ns, N=n_particles, beta=beta, seed=seed, terrain=terrain,
                          start=(2500.0, 2500.0), target_xy=(2500.0 + 50.0 * 10.0 * n,
                                                             2500.0))
    ocp = _filter_instances(sc, [0], seed)[0]
    ocp.name = f"small-b{beta:g}" + ("" if terrain == "default" else f"-{terrain}")  # type: ignore[attr-defined]
    return ocp


def _filter_instances(sc: Scenario, steps: Sequence[int], seed: int) -> list[ParticleOCP]:
    """Instances from a particle filter flown along straight guidance (no closed loop)."""
    from ..estimation.filter import FilterOptions, ParticleFilter
    from ..planning.problem import ParticleOCP
    from ..world.measurement import Altimeter

    rng = np.random.default_rng(seed)
    dyn = sc.dynamics_model()
    meas = Altimeter(sc.terrain_model(), sc.R)
    x = sc.m0 + np.linalg.cholesky(sc.P0) @ rng.standard_normal(6)
    pf = ParticleFilter(dyn, meas, sc.N, rng,
                        FilterOptions(resampling=sc.resampling, ess_threshold=sc.ess_threshold,
                                      regularize=sc.regularize))
    pf.initialize(sc.m0, sc.P0)
    Lq = np.linalg.cholesky(dyn.Q + 1e-12 * np.eye(6))   # the model's (fixed-wing: its own)
    pf.update(float(meas.predict(x)) + np.sqrt(sc.R) * rng.standard_normal())
    out = []
    for l in range(max(steps) + 1):
        n = sc.horizon_length(l)
        ps, ws = pf.most_likely(sc.Ns)
        noise = dyn.sample_noise(rng, (n, sc.Ns))
        ocp = ParticleOCP(sc, ps, ws / ws.sum(), noise, pf.cov())
        if l in steps:
            ocp.step = l  # type: ignore[attr-defined]
            out.append(ocp)
        u = ocp.straight_guidance()[0]
        x = dyn.step(x, u, Lq @ rng.standard_normal(6))
        pf.predict(u)
        pf.update(float(meas.predict(x)) + np.sqrt(sc.R) * rng.standard_normal())
    return out


def make_instances(beta: float, seed: int = 0, steps: Sequence[int] = (0, 5, 10, 15), *,
                   small: bool = True, scenario: Scenario | None = None,
                   policy: str = "fisher") -> list[ParticleOCP]:
    """Instances of ``P_CF^l`` from a recorded closed-loop flight, plus a small one.

    Parameters
    ----------
    beta : float
        Fisher weight of the instances (and of the flight's policy).
    seed : int
        Seed of the flight (:func:`sqp_tan.closed_loop.run_closed_loop` ``rng``).
    steps : sequence of int
        Receding steps ``l`` whose problems are kept (``0 <= l < T``).
    small : bool
        Append :func:`small_instance` (``T = 5``, ``Ns = 10``).
    scenario : Scenario, optional
        Default :meth:`Scenario.paper` (T=20, dt=10, N=10^4, Ns=100) with ``beta``.
    policy : {"fisher", "straight"}
        Policy flown to record the instances (``"straight"`` plans with ``beta = 0``;
        the recorded instances still carry ``beta``).

    Returns
    -------
    list of ParticleOCP
        Each has extra attributes ``name`` and ``step``.
    """
    from ..campaign.scenario import Scenario
    from ..loop.closed_loop import run_closed_loop
    from ..planning.policies import SCPPlanner
    from ..planning.problem import ParticleOCP

    sc = scenario if scenario is not None else Scenario.paper(beta=beta, seed=seed)
    if scenario is not None:
        sc = sc.replace(beta=beta)
    steps = sorted({int(s) for s in steps})
    if steps and (steps[0] < 0 or steps[-1] >= sc.T):
        raise ParameterError(f"steps must be in [0, T-1] = [0, {sc.T - 1}]; got {steps}")
    if policy not in ("fisher", "straight"):
        raise ParameterError(f"policy must be 'fisher' or 'straight'; got {policy!r}")
    recorded = {}

    class _Recorder(SCPPlanner):
        def __call__(self, request: PlanRequest) -> Plan:
            if request.step in steps:
                recorded[request.step] = request
            return super().__call__(request)

    planner = _Recorder(sc, beta=0.0 if policy == "straight" else None, name=policy)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        run_closed_loop(sc, planner, rng=seed)
    out = []
    for l in steps:
        req = recorded[l]
        ocp = ParticleOCP(sc, req.particles, req.weights, req.noise, req.P)
        ocp.name = f"paper-b{beta:g}-l{l}"  # type: ignore[attr-defined]
        ocp.step = l  # type: ignore[attr-defined]
        out.append(ocp)
    if small:
        out.append(small_instance(beta, seed))
    return out


def save_instances(path: PathLike, instances: Sequence[ParticleOCP]) -> str:
    """Write instances to one ``.npz`` (arrays plus each scenario as TOML text)."""
    arrays = {"count": np.array(len(instances))}
    for i, ocp in enumerate(instances):
        arrays[f"{i}_particles"] = ocp.particles
        arrays[f"{i}_weights"] = ocp.weights
        arrays[f"{i}_noise"] = ocp.noise
        arrays[f"{i}_P_l"] = ocp.P_l
        arrays[f"{i}_beta"] = np.array(ocp.beta)
        arrays[f"{i}_name"] = np.array(getattr(ocp, "name", f"instance{i}"))
        arrays[f"{i}_step"] = np.array(getattr(ocp, "step", -1))
        arrays[f"{i}_scenario"] = np.array(ocp.scenario.to_toml())
    path = os.fspath(path)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    from .._io import atomic_write

    atomic_write(path, lambda fh: np.savez_compressed(fh, **arrays), binary=True, suffix=".npz")  # type: ignore[arg-type]
    return path


def load_instances(path: PathLike) -> list[ParticleOCP]:
    """Read instances written by :func:`save_instances`."""
    from ..campaign.scenario import Scenario
    from ..campaign.toml_file import tomllib
    from ..errors import ParameterError
    from ..planning.problem import ParticleOCP

    path = os.fspath(path)
    if not os.path.isfile(path):
        raise ParameterError(f"instances file {path!r} not found (or not a file); write one "
                             "with sqp-tan compare --save-instances FILE")
    out = []
    i: int | str = "count"
    try:
        with np.load(path, allow_pickle=False) as f:
            count = f["count"]
            if count.shape != () or count.dtype.kind not in "iu" or int(count) < 1:
                raise ValueError(f"count must be an integer >= 1; got {count!r}")
            for i in range(int(count)):
                sc = Scenario(**tomllib.loads(str(f[f"{i}_scenario"])))
                ocp = ParticleOCP(sc, f[f"{i}_particles"], f[f"{i}_weights"],
                                  f[f"{i}_noise"], f[f"{i}_P_l"], beta=float(f[f"{i}_beta"]))
                ocp.name = str(f[f"{i}_name"])  # type: ignore[attr-defined]
                ocp.step = int(f[f"{i}_step"])  # type: ignore[attr-defined]
                out.append(ocp)
    except Exception as exc:  # noqa: BLE001 - zip, numpy, TOML, key and shape errors alike
        where = "" if i == "count" else f" (instance {i})"
        raise ParameterError(
            f"{path!r} is not an instances file written by sqp-tan compare "
            f"--save-instances{where}: {type(exc).__name__}: {' '.join(str(exc).split())[:200]}"
        ) from None
    return out
