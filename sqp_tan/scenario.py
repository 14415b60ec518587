"""Scenarios: every parameter of a closed-loop study in one frozen object.

A :class:`Scenario` holds the model (time step, horizon, noise, prior, terrain),
the costs (``alpha``, ``beta``, ``gamma``, Fisher weights) and the algorithm
settings (particles, solver, Fisher model, horizon mode). It is validated on
construction, and read from / written to TOML with the key names of
DESIGN.md section 4 (SI units).

>>> sc = Scenario.default()
>>> sc.T, sc.dt, sc.N
(20, 10.0, 2000)
>>> sc2 = sc.replace(beta=1e-3, N=500)
>>> sc2.beta, sc.beta == sc2.beta
(0.001, False)
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ._validation import as_array, covariance, positive, positive_int
from .dynamics import DYNAMICS, acceleration_noise_cov, dynamics_names
from .errors import ParameterError, UnknownNameError
from .problem import FISHER_COSTS
from .scp import FISHER_MODELS, RAW_SOLVERS

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = ["Scenario", "load_scenario", "FISHER_COSTS", "FISHER_MODELS", "HORIZONS"]

# FISHER_COSTS: the registry of Fisher-cost variants (sqp_tan.problem), so a cost
# added with register_fisher_cost can be chosen by name; FISHER_MODELS: the SCP
# models of the Fisher term (sqp_tan.scp).
#: horizon modes: shrinking to T, or a fixed window of m steps (the paper's m-MF)
HORIZONS = ("shrinking",)

_DT = 10.0
_M0 = (0.0, 0.0, 1500.0, 50.0, 0.0, 0.0)
_TARGET = (10000.0, 0.0, 1500.0, 50.0, 0.0, 0.0)
_P0_STD = (300.0, 300.0, 20.0, 2.0, 2.0, 0.5)


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=np.float64)
    a.flags.writeable = False
    return a


@dataclass(frozen=True, eq=False)
class Scenario:
    """All parameters of a study (frozen; use :meth:`replace` for variants).

    Parameters
    ----------
    dt : float
        Time step (s).
    T : int
        Number of control steps; states and measurements at k = 0..T.
    N : int
        Number of particles of the filter.
    Ns : int
        Number of most likely particles used inside the controller (``Ns <= N``).
    alpha : float
        Control-effort weight of ``alpha |u_k|^2`` (s^4/m^2).
    beta : float
        Weight of the Fisher cost ``beta / tr(diag(w) J_k)``; 0 gives the straight policy.
        With the default horizontal weights ``1 / tr(diag(w) J)`` is about half the
        horizontal position variance (m^2), so the default ``beta = gamma = 0.01``
        prices one m^2 of that bound at every step like one m^2 of squared terminal
        error.
    gamma : float
        Terminal weight of ``gamma |x_T - target|^2`` (1/m^2).
    seed : int
        Root seed of every random draw of a campaign.
    runs : int
        Number of Monte Carlo runs per policy.
    R : float
        Altimeter noise variance (m^2).
    m0 : array (6,)
        Prior mean of the initial state; the true initial state is drawn from N(m0, P0).
    P0 : array (6, 6)
        Prior covariance (positive definite).
    Q : array (6, 6) or None
        Process-noise covariance (positive semi-definite, may be singular); ``None``
        derives it from ``sigma_a``: ``acceleration_noise_cov(dt, sigma_a, "discrete")``.
    sigma_a : float
        Acceleration-noise standard deviation (m/s^2) used when ``Q`` is not given.
    target : array (6,)
        Target state (position and velocity) of the terminal cost.
    u_max : float
        Bound on each acceleration component (m/s^2).
    terrain : str
        ``"default"``, a registered map name (``"jacksboro"``, ``"flat"``) or a file path.
    start, target_xy : (float, float) or None
        Overrides of ``m0[0:2]`` and ``target[0:2]`` (already applied to ``m0``/``target``).
    fisher_weights : array (6,)
        Diagonal ``w`` of the Fisher cost; default horizontal position ``(1,1,0,0,0,0)``;
        all ones is the paper-literal ``tr(J)``.
    fisher_cost : str
        Fisher-cost variant: ``"trace"`` (beta/tr, the paper), ``"inv_trace"``, ``"logdet"``.
    fisher_model : str
        SCP model of the Fisher term: ``"linear"``, ``"gauss-newton"``, ``"hessian"``,
        ``"inv-pos"``.
    solver : str
        Convex solver: ``"osqp-raw"`` (default: OSQP called directly on the condensed
        QP, see :mod:`sqp_tan.qp_osqp`; the same QPs and iterates as ``"osqp"``),
        ``"osqp"`` or ``"clarabel"`` through CVXPY (or any installed CVXPY solver).
    horizon : str or int
        ``"shrinking"`` (plan to T at every step) or a window length ``m``.
    dynamics : str
        A registered dynamics model (:func:`~sqp_tan.dynamics.register_dynamics`):
        ``"double-integrator"`` (the paper) or ``"drag"`` (quadratic drag, nonlinear),
        or a user's own.
    drag : float
        Drag coefficient for ``dynamics="drag"`` (1/m).
    resampling : str
        Resampling scheme of the filter (``systematic``, ``stratified``, ``residual``,
        ``multinomial``).
    ess_threshold : float
        Resample when ESS < ess_threshold * N (1.0: every step).
    regularize : bool
        Gaussian jitter after resampling (regularised particle filter).
    scp_max_iter : int
        Iteration cap of each SCP solve.
    seeded_starts : bool
        Also start the first SCP solve from detours to either side of the straight line.
    estimator : str
        State estimator, a name of :func:`~sqp_tan.estimators.estimator_names`:
        ``"pf"`` (the regularised particle filter) or ``"mpf"`` (the marginalised
        particle filter, linear dynamics only).
    """

    dt: float = _DT
    T: int = 20
    N: int = 2000
    Ns: int = 50
    alpha: float = 10.0
    beta: float = 1e-2
    gamma: float = 1e-2
    seed: int = 0
    runs: int = 4
    R: float = 100.0
    m0: Any = _M0
    P0: Any = field(default_factory=lambda: np.diag(np.square(_P0_STD)))
    Q: Any = None
    sigma_a: float = 0.03
    target: Any = _TARGET
    u_max: float = 3.0
    terrain: str = "default"
    start: Any = None
    target_xy: Any = None
    fisher_weights: Any = (1.0, 1.0, 0.0, 0.0, 0.0, 0.0)
    fisher_cost: str = "trace"
    fisher_model: str = "hessian"
    solver: str = "osqp-raw"
    horizon: Any = "shrinking"
    dynamics: str = "double-integrator"
    drag: float = 1e-4
    resampling: str = "systematic"
    ess_threshold: float = 0.5
    regularize: bool = True
    scp_max_iter: int = 30
    seeded_starts: bool = True
    estimator: str = "pf"

    def __post_init__(self) -> None:
        s = object.__setattr__
        s(self, "dt", positive("dt", self.dt))
        s(self, "T", positive_int("T", self.T))
        s(self, "N", positive_int("N", self.N))
        s(self, "Ns", positive_int("Ns", self.Ns))
        if self.Ns > self.N:
            raise ParameterError(f"Ns must be <= N; got Ns={self.Ns}, N={self.N}")
        for name in ("alpha", "gamma"):
            s(self, name, positive(name, getattr(self, name)))
        s(self, "beta", positive("beta", self.beta, allow_zero=True))
        s(self, "seed", positive_int("seed", self.seed, minimum=0))
        s(self, "runs", positive_int("runs", self.runs))
        s(self, "R", positive("R", self.R))
        s(self, "u_max", positive("u_max", self.u_max))
        s(self, "drag", positive("drag", self.drag, allow_zero=True))
        m0 = as_array("m0", self.m0, (6,))
        target = as_array("target", self.target, (6,))
        for name in ("start", "target_xy"):
            v = getattr(self, name)
            if v is not None:
                v = tuple(float(c) for c in as_array(name, v, (2,)))
                s(self, name, v)
        if self.start is not None:
            m0[:2] = self.start
        if self.target_xy is not None:
            target[:2] = self.target_xy
        s(self, "m0", _frozen(m0))
        s(self, "target", _frozen(target))
        s(self, "P0", _frozen(covariance("P0", self.P0, 6, allow_singular=False)))
        s(self, "sigma_a", positive("sigma_a", self.sigma_a, allow_zero=True))
        if self.Q is None:
            s(self, "Q", acceleration_noise_cov(self.dt, self.sigma_a, "discrete"))
        s(self, "Q", _frozen(covariance("Q", self.Q, 6)))
        w = as_array("fisher_weights", self.fisher_weights, (6,))
        if np.any(w < 0) or not np.any(w > 0):
            raise ParameterError(
                f"fisher_weights must be >= 0 with at least one > 0; got {w.tolist()}")
        s(self, "fisher_weights", _frozen(w))
        _choice("fisher_cost", self.fisher_cost, sorted(FISHER_COSTS))
        _choice("fisher_model", self.fisher_model, FISHER_MODELS)
        _choice("dynamics", self.dynamics, dynamics_names())
        if not isinstance(self.solver, str) or not self.solver:
            raise ParameterError(f"solver must be a solver name; got {self.solver!r}")
        s(self, "solver", self.solver.lower())
        _check_solver(self.solver, self.fisher_model)
        if self.horizon != "shrinking":
            if isinstance(self.horizon, str) and self.horizon.isdigit():
                s(self, "horizon", int(self.horizon))
            s(self, "horizon", positive_int(
                "horizon ('shrinking' or a window length m)", self.horizon))
        if not isinstance(self.terrain, (str, os.PathLike)):
            raise ParameterError(
                f"terrain must be a name or a file path; got {type(self.terrain).__name__}")
        s(self, "terrain", os.fspath(self.terrain))
        if not isinstance(self.resampling, str):
            raise ParameterError(f"resampling must be a scheme name; got {self.resampling!r}")
        from .resampling import get_resampler

        get_resampler(self.resampling)  # UnknownNameError listing the valid schemes
        try:
            ess = float(self.ess_threshold)
        except (TypeError, ValueError):
            ess = float("nan")
        if not (0.0 < ess <= 1.0):
            raise ParameterError(f"ess_threshold must be in (0, 1]; got {self.ess_threshold!r}")
        s(self, "ess_threshold", ess)
        s(self, "regularize", _bool("regularize", self.regularize))
        s(self, "seeded_starts", _bool("seeded_starts", self.seeded_starts))
        s(self, "scp_max_iter", positive_int("scp_max_iter", self.scp_max_iter))
        from .estimators import get_estimator

        get_estimator(self.estimator)  # UnknownNameError listing the valid names
        if self.estimator == "mpf" and not bool(getattr(self.dynamics_model(), "is_linear",
                                                        False)):
            raise ParameterError(
                f"estimator 'mpf' needs linear dynamics; dynamics {self.dynamics!r} is not "
                "linear: use estimator 'pf'")

    # ------------------------------------------------------------------ presets
    @classmethod
    def default(cls, **overrides) -> Scenario:
        """The embedded default: analytic hilly map, a few quick runs (``sqp-tan run``)."""
        return cls(**overrides)

    @classmethod
    def paper(cls, **overrides) -> Scenario:
        """The paper's size: T=20, dt=10 s, N=10^4, N_s=100, 50 runs."""
        kw = dict(T=20, dt=10.0, N=10_000, Ns=100, runs=50)
        kw.update(overrides)
        return cls(**kw)

    def replace(self, **changes) -> Scenario:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    # ------------------------------------------------------------------ models
    def dynamics_model(self):
        """The :class:`~sqp_tan.dynamics.Dynamics` object of this scenario, built by
        the factory registered under ``self.dynamics``
        (:func:`~sqp_tan.dynamics.register_dynamics`)."""
        return DYNAMICS[self.dynamics](self)

    def terrain_model(self):
        """The :class:`~sqp_tan.terrain.Terrain` of this scenario (loaded once, cached)."""
        from .terrain_io import load_terrain

        return _cached_terrain(self.terrain, load_terrain)

    def horizon_length(self, l: int) -> int:
        """Number of controls planned at receding step ``l`` (shrinking or window m)."""
        left = self.T - l
        if self.horizon == "shrinking":
            return left
        return min(int(self.horizon), left)

    # ------------------------------------------------------------------ I/O
    def to_dict(self) -> dict[str, Any]:
        """Plain-Python dict of every field (lists for arrays), as in ``summary.json``."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, np.ndarray):
                v = v.tolist()
            elif isinstance(v, tuple):
                v = list(v)
            out[f.name] = v
        return out

    def to_toml(self, path=None) -> str:
        """TOML text of this scenario; written to ``path`` when given."""
        lines = ["# sqp_tan scenario (SI units)"]
        for key, v in self.to_dict().items():
            if v is None:
                continue
            lines.append(f"{key} = {_toml_value(v)}")
        text = "\n".join(lines) + "\n"
        if path is not None:
            Path(path).write_text(text)
        return text

    def placed_on(self, terrain) -> Scenario:
        """Start and target placed from a map's extent (unless given explicitly).

        Start 10% of the width in from the west edge, target 10% in from the east
        edge, both on the middle row; the initial velocity flies the straight line
        in ``T dt``; altitude 500 m above the highest point of the map.
        """
        ext = getattr(terrain, "extent", None)
        if ext is None:
            return self
        x0, x1, y0, y1 = ext
        w = x1 - x0
        ym = 0.5 * (y0 + y1)
        start = self.start if self.start is not None else (x0 + 0.1 * w, ym)
        tgt = self.target_xy if self.target_xy is not None else (x1 - 0.1 * w, ym)
        vel = (np.asarray(tgt) - np.asarray(start)) / (self.T * self.dt)
        zmax = float(np.max(terrain.z)) if hasattr(terrain, "z") else float(self.m0[2])
        m0 = np.array([start[0], start[1], zmax + 500.0, vel[0], vel[1], 0.0])
        target = np.array([tgt[0], tgt[1], zmax + 500.0, vel[0], vel[1], 0.0])
        return self.replace(m0=m0, target=target, start=tuple(start), target_xy=tuple(tgt))


_TERRAIN_CACHE: dict[str, Any] = {}


def _cached_terrain(key: str, loader):
    if key not in _TERRAIN_CACHE:
        _TERRAIN_CACHE[key] = loader(key)
    return _TERRAIN_CACHE[key]


def _choice(name: str, value, allowed) -> None:
    if value not in allowed:
        raise UnknownNameError(f"{name} must be one of {', '.join(allowed)}; got {value!r}")


#: solvers that solve QPs only (no second-order cones)
_QP_ONLY = ("osqp", "osqp-raw")


def _check_solver(solver: str, fisher_model: str) -> None:
    """Refuse, at construction, a solver the SCP would refuse at every step.

    Without this check a typo in ``solver`` (or ``inv-pos`` with OSQP) would make
    every planner call raise inside a campaign, and every run would silently fly
    on fallbacks.
    """
    if solver not in RAW_SOLVERS:
        import cvxpy as cp

        installed = [n.lower() for n in cp.installed_solvers()]
        if solver not in installed:
            raise UnknownNameError(
                f"solver {solver!r} is not installed; installed CVXPY solvers: "
                f"{', '.join(installed)} (or {', '.join(RAW_SOLVERS)})")
    if fisher_model == "inv-pos" and solver in _QP_ONLY:
        raise ParameterError(
            f"fisher_model 'inv-pos' is an SOCP and solver {solver!r} solves QPs only: "
            "use solver='clarabel' or another fisher_model")


def _bool(name: str, value) -> bool:
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    raise ParameterError(f"{name} must be true or false; got {value!r}")


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ParameterError(f"cannot write non-finite {v} to TOML")
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise ParameterError(f"cannot write {type(v).__name__} to TOML")


_FIELDS = {f.name for f in dataclasses.fields(Scenario)}
_FILE_GEOMETRY_KEYS = ("m0", "target", "start", "target_xy")


def load_scenario(path=None, **overrides) -> Scenario:
    """Read a TOML scenario; keyword arguments override its values.

    Parameters
    ----------
    path : str or path-like, optional
        TOML file with the keys of :class:`Scenario` (DESIGN.md section 4). ``None``
        starts from :meth:`Scenario.default`.
    **overrides
        Field values that win over the file (``None`` values are ignored, so a
        command line can pass its unset options through).

    Returns
    -------
    Scenario
        When the terrain is a file or a named gridded map (one with an extent,
        e.g. ``"jacksboro"``) and neither the file
        nor the overrides place the start and target (``m0``/``start``,
        ``target``/``target_xy``), they are placed from the map's extent
        (:meth:`Scenario.placed_on`).
    """
    data: dict[str, Any] = {}
    if path is not None:
        p = Path(path)
        if p.is_dir():
            raise ParameterError(f"scenario file {str(p)!r} is a directory, not a TOML file")
        if not p.is_file():
            raise ParameterError(f"scenario file {str(p)!r} does not exist")
        try:
            data = tomllib.loads(p.read_text(encoding="utf-8"))
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise ParameterError(f"scenario file {str(p)!r} is not valid TOML: {exc}") from exc
        except OSError as exc:
            raise ParameterError(f"scenario file {str(p)!r} cannot be read: {exc}") from exc
    data.update({k: v for k, v in overrides.items() if v is not None})
    unknown = sorted(set(data) - _FIELDS)
    if unknown:
        raise ParameterError(
            f"unknown scenario key(s) {', '.join(unknown)}; "
            f"valid keys: {', '.join(sorted(_FIELDS))}")
    sc = Scenario(**data)
    from .terrain import terrain_names

    # a terrain file or a named gridded map (it has an extent): place start and target
    if sc.terrain not in terrain_names() or sc.terrain_model().extent is not None:
        given = {k for k in _FILE_GEOMETRY_KEYS if k in data}
        if not ({"m0", "start"} & given and {"target", "target_xy"} & given):
            placed = sc.placed_on(sc.terrain_model())
            # keep whatever was given explicitly
            keep = {}
            if {"m0", "start"} & given:
                keep.update(m0=sc.m0, start=sc.start)
            if {"target", "target_xy"} & given:
                keep.update(target=sc.target, target_xy=sc.target_xy)
            sc = placed.replace(**keep) if keep else placed
    return sc
