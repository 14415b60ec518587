"""Scenarios: every parameter of a closed-loop study in one frozen object.

A :class:`Scenario` holds the model (time step, horizon, noise, prior, terrain),
the costs (``alpha``, ``beta``, ``gamma``, Fisher weights) and the algorithm
settings (particles, solver, Fisher model, horizon mode). It is validated on
construction, and read from / written to TOML with the key names listed in
docs/contracts.md (SI units).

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

from ._names import RAW_SOLVERS
from ._validation import (
    MAX_POSITION,
    MAX_SPEED,
    MAX_STD,
    as_array,
    covariance,
    in_range,
    number,
    positive,
    positive_int,
    short,
)
from .dynamics import DYNAMICS, acceleration_noise_cov, dynamics_names
from .errors import ParameterError, UnknownNameError
from .problem import FISHER_COSTS

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = ["Scenario", "load_scenario", "FISHER_COSTS", "HORIZONS"]

# FISHER_COSTS: the registry of Fisher-cost variants (sqp_tan.problem), so a cost
# added with register_fisher_cost can be chosen by name; the SCP models of the Fisher
# term have their registry in sqp_tan.fisher_models.
#: horizon modes: "shrinking" (the paper's closed-loop class, CL) or an int m
#: (the paper's m-measurement-feedback class, m-MF)
HORIZONS = ("shrinking",)

_DT = 10.0
_M0 = (0.0, 0.0, 1500.0, 50.0, 0.0, 0.0)
_TARGET = (10000.0, 0.0, 1500.0, 50.0, 0.0, 0.0)
_P0_STD = (300.0, 300.0, 20.0, 2.0, 2.0, 0.5)
#: fastest plausible flight speed (m/s): the speed of sound at sea level
MAX_CRUISE = 343.0

#: physically plausible ranges ``(low, high, unit)`` of the scalar fields; a value
#: outside is refused (it would overflow, or make every step of the filter or the
#: planner fail) with a message that names the field and the range
LIMITS: dict[str, tuple[float, float, str]] = {
    "dt": (1e-3, 1e5, "s"),
    "R": (1e-8, 1e10, "m^2"),
    "alpha": (1e-12, 1e12, "s^4/m^2"),
    "beta": (0.0, 1e12, ""),
    "gamma": (1e-12, 1e12, "1/m^2"),
    "u_max": (1e-6, 1e4, "m/s^2"),
    "sigma_a": (0.0, 1e4, "m/s^2"),
    "drag": (0.0, 1e3, "1/m"),
}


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
    start_lonlat, target_lonlat : (float, float) or None
        The same given as (longitude, latitude) in degrees, for a geo-referenced
        terrain file (a raster with a CRS): converted into the terrain's local
        frame (:mod:`sqp_tan.geo`) and stored in ``start``/``target_xy`` too (a
        metric value given as well must agree).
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
        Which future measurements the controller anticipates. ``"shrinking"``
        (the paper's closed-loop class CL): the Fisher terms of every step up to
        ``T``. An int ``m`` (the paper's m-measurement-feedback class m-MF): the
        Fisher terms of the next ``m`` steps ``l+1..l+m`` only; the controls and
        the terminal cost still run to ``T``.
    receding_window : int or None
        ``None`` (default): plan to ``T``. An int ``w``: plan only ``min(w, T-l)``
        controls with the terminal cost at ``l + w`` (a fixed receding window,
        *not* one of the paper's classes: the drone is asked to reach the target
        at ``l + w``).
    planning_set : str
        How the planner's ``Ns`` particles are taken from the filter
        (:mod:`sqp_tan.planning_set`): ``"auto"`` (default: the estimator's own
        rule, :func:`~sqp_tan.estimators.planning_set_rule`: ``"most_likely"``
        for ``"pf"``, ``"systematic"`` for ``"mpf"``), ``"most_likely"`` (the
        paper's rule, ties broken at random) or ``"systematic"`` (a systematic
        draw from the weights).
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
    converged_n : int or None
        A campaign option, not part of a run: ``None`` (default) or the
        particles ``N`` of the converged-filter yardstick, the scenario's
        estimator re-run with ``N`` particles on every run's recorded controls
        and readings (:func:`~sqp_tan.experiments.converged_summary`; e.g.
        10^5). Not in the run hash.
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
    start_lonlat: Any = None
    target_lonlat: Any = None
    fisher_weights: Any = (1.0, 1.0, 0.0, 0.0, 0.0, 0.0)
    fisher_cost: str = "trace"
    fisher_model: str = "hessian"
    solver: str = "osqp-raw"
    horizon: Any = "shrinking"
    receding_window: Any = None
    planning_set: str = "auto"
    dynamics: str = "double-integrator"
    drag: float = 1e-4
    resampling: str = "systematic"
    ess_threshold: float = 0.5
    regularize: bool = True
    scp_max_iter: int = 30
    seeded_starts: bool = True
    estimator: str = "pf"
    converged_n: Any = None

    def __post_init__(self) -> None:
        s = object.__setattr__
        s(self, "dt", _limited("dt", self.dt))
        s(self, "T", positive_int("T", self.T))
        s(self, "N", positive_int("N", self.N))
        s(self, "Ns", positive_int("Ns", self.Ns))
        if self.Ns > self.N:
            raise ParameterError(f"Ns must be <= N; got Ns={self.Ns}, N={self.N}")
        for name in ("alpha", "gamma", "beta", "R", "u_max", "drag"):
            s(self, name, _limited(name, getattr(self, name)))
        s(self, "seed", positive_int("seed", self.seed, minimum=0))
        s(self, "runs", positive_int("runs", self.runs))
        m0 = _state("m0", self.m0)
        target = _state("target", self.target)
        _lonlat_geometry(self)
        for name in ("start", "target_xy"):
            v = getattr(self, name)
            if v is not None:
                v = tuple(float(c) for c in _position(name, v))
                s(self, name, v)
        if self.start is not None:
            m0[:2] = self.start
        if self.target_xy is not None:
            target[:2] = self.target_xy
        s(self, "m0", _frozen(m0))
        s(self, "target", _frozen(target))
        s(self, "P0", _frozen(_cov("P0", self.P0, allow_singular=False)))
        s(self, "sigma_a", _limited("sigma_a", self.sigma_a))
        if self.Q is None:
            s(self, "Q", acceleration_noise_cov(self.dt, self.sigma_a, "discrete"))
        s(self, "Q", _frozen(_cov("Q", self.Q)))
        w = as_array("fisher_weights", self.fisher_weights, (6,))
        if np.any(w < 0) or not np.any(w > 0):
            raise ParameterError(
                f"fisher_weights must be >= 0 with at least one > 0; got {w.tolist()}")
        s(self, "fisher_weights", _frozen(w))
        _choice("fisher_cost", self.fisher_cost, sorted(FISHER_COSTS))
        from .fisher_models import fisher_model_names

        _choice("fisher_model", self.fisher_model, fisher_model_names())
        _choice("dynamics", self.dynamics, dynamics_names())
        if not isinstance(self.solver, str) or not self.solver:
            raise ParameterError(f"solver must be a solver name; got {short(self.solver)}")
        s(self, "solver", self.solver.lower())
        _check_solver(self.solver, self.fisher_model)
        if not (isinstance(self.horizon, str) and self.horizon == "shrinking"):
            h = self.horizon
            if isinstance(h, str) and h.isascii() and h.isdecimal():
                h = int(h)
            s(self, "horizon", positive_int("horizon ('shrinking' or the m of m-MF)", h))
        if self.receding_window is not None:
            s(self, "receding_window", positive_int("receding_window", self.receding_window))
        from .planning_set import get_planning_set

        if self.planning_set != "auto":  # "auto": the estimator's rule, checked at registration
            try:
                get_planning_set(self.planning_set)
            except UnknownNameError as exc:
                raise UnknownNameError(
                    f"{exc} (or 'auto': the estimator's own rule)") from None
        if not isinstance(self.terrain, (str, os.PathLike)):
            raise ParameterError(
                f"terrain must be a name or a file path; got {type(self.terrain).__name__}")
        s(self, "terrain", os.fspath(self.terrain))
        if not isinstance(self.resampling, str):
            raise ParameterError(f"resampling must be a scheme name; got {short(self.resampling)}")
        from .resampling import get_resampler

        get_resampler(self.resampling)  # UnknownNameError listing the valid schemes
        try:
            ess = number("ess_threshold", self.ess_threshold)
        except ParameterError:  # a bool, a string, ...: reported with the range below
            ess = float("nan")
        if not (0.0 < ess <= 1.0):
            raise ParameterError(
                f"ess_threshold must be in (0, 1]; got {short(self.ess_threshold)}")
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
        if self.converged_n is not None:
            s(self, "converged_n", positive_int("converged_n", self.converged_n))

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
        """The :class:`~sqp_tan.terrain.Terrain` of this scenario (loaded once, cached).

        A raster file read with rasterio is read only over the window the flight
        can reach once start and target are placed (:func:`sqp_tan.geo.terrain_window`).
        """
        from .geo import terrain_window
        from .terrain_io import load_terrain

        window = terrain_window(self)
        if window is None:
            return _cached_terrain(self.terrain, load_terrain)
        return _cached_terrain((self.terrain, window),
                               lambda key: load_terrain(key[0], window=key[1]))

    def horizon_length(self, l: int) -> int:
        """Number of controls planned at receding step ``l``: ``T - l``, or
        ``min(receding_window, T - l)``."""
        left = self.T - l
        if self.receding_window is None:
            return left
        return min(int(self.receding_window), left)

    def fisher_steps(self, l: int) -> int | None:
        """Number of leading steps whose Fisher term counts at step ``l``: ``None``
        (all) for ``horizon = "shrinking"``, ``min(m, horizon_length(l))`` for m-MF."""
        if self.horizon == "shrinking":
            return None
        return min(int(self.horizon), self.horizon_length(l))

    # ------------------------------------------------------------------ I/O
    def to_dict(self) -> dict[str, Any]:
        """Plain-Python dict of every field (lists for arrays), as in ``summary.json``.

        ``start_lonlat``/``target_lonlat`` appear only when set (so the scenario
        hash of a metric scenario is what it was before they existed).
        """
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if v is None and f.name in _OPTIONAL_KEYS:
                continue
            if isinstance(v, np.ndarray):
                v = v.tolist()
            elif isinstance(v, tuple):
                v = list(v)
            out[f.name] = v
        return out

    def to_toml(self, path=None) -> str:
        """TOML text of this scenario; written to ``path`` when given.

        The file holds the parameters a user sets, so that editing one means what
        it says: ``Q`` is written only when it is not the one derived from
        ``sigma_a`` (so editing ``sigma_a`` changes the process noise). ``start``
        and ``target_xy``, when set, override ``m0[0:2]`` and ``target[0:2]``
        in the file as in the scenario. A terrain file is
        written relative to ``path``'s folder (absolute without ``path``), as
        :func:`load_scenario` reads it. Loading the file gives back an equal
        scenario.

        Parameters
        ----------
        path : path-like, optional
            Write the text there.

        Returns
        -------
        str
            The TOML text.
        """
        lines = ["# sqp_tan scenario (SI units)"]
        skip = set()
        if np.array_equal(self.Q, acceleration_noise_cov(self.dt, self.sigma_a, "discrete")):
            skip.add("Q")
        for key, v in self.to_dict().items():
            if v is None or key in skip:
                continue
            if key == "terrain":
                v = _terrain_for_toml(v, path)
            lines.append(f"{key} = {_toml_value(v)}")
        text = "\n".join(lines) + "\n"
        if path is not None:
            Path(path).write_text(text)
        return text

    def check_on_map(self, terrain=None) -> Scenario:
        """Refuse a start or a target off a gridded map; return ``self``.

        Parameters
        ----------
        terrain : Terrain, optional
            Default :meth:`terrain_model`. A terrain without an ``extent``
            (an analytic map, defined everywhere) accepts any position.

        Returns
        -------
        Scenario

        Raises
        ------
        ParameterError
            Naming the point, its coordinates and the map's extent.
        """
        ter = self.terrain_model() if terrain is None else terrain
        ext = getattr(ter, "extent", None)
        if ext is not None:
            x0, x1, y0, y1 = ext
            for name, p in (("start", self.m0[:2]), ("target", self.target[:2])):
                if not (x0 <= p[0] <= x1 and y0 <= p[1] <= y1):
                    raise ParameterError(
                        f"{name} ({p[0]:g}, {p[1]:g}) is off the map {self.terrain!r}, which "
                        f"covers x {x0:g}..{x1:g} m and y {y0:g}..{y1:g} m")
        return self

    def implausible_speed(self) -> str | None:
        """Why the flight asks for an implausible speed, or ``None``.

        The straight line from the start to the target in ``T dt`` (the speed the
        placed geometry flies) and the initial speed must not exceed
        :data:`MAX_CRUISE`, the speed of sound: faster than a drone flies, and the
        sign of a start, target, ``T`` or ``dt`` that is not what was meant.

        Returns
        -------
        str or None
        """
        return implausible_speed(self.m0, self.target, self.T, self.dt)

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


def implausible_speed(m0, target, T: int, dt: float) -> str | None:
    """:meth:`Scenario.implausible_speed` from the plain values (e.g. of a run file).

    Parameters
    ----------
    m0, target : array (6,)
    T : int
    dt : float

    Returns
    -------
    str or None
    """
    m0, target = np.asarray(m0, dtype=float), np.asarray(target, dtype=float)
    span = T * dt
    line = float(np.linalg.norm(target[:3] - m0[:3])) / span
    v0 = float(np.linalg.norm(m0[3:]))
    if max(line, v0) <= MAX_CRUISE:
        return None
    what = (f"the straight line from start to target needs {line:.4g} m/s over T dt = "
            f"{span:g} s" if line >= v0 else f"the initial speed is {v0:.4g} m/s")
    return (f"{what}, beyond a plausible flight speed ({MAX_CRUISE:g} m/s); check the "
            "start, the target, T and dt")


_TERRAIN_CACHE: dict[Any, Any] = {}
#: fields left out of :meth:`Scenario.to_dict` while unset
_OPTIONAL_KEYS = ("start_lonlat", "target_lonlat", "converged_n")


def _lonlat_geometry(sc) -> None:
    """Convert ``start_lonlat``/``target_lonlat`` into ``start``/``target_xy`` (metres)."""
    for name, xy_name in (("start_lonlat", "start"), ("target_lonlat", "target_xy")):
        ll = getattr(sc, name)
        if ll is None:
            continue
        ll = tuple(float(c) for c in as_array(name, ll, (2,)))
        object.__setattr__(sc, name, ll)
        if not isinstance(sc.terrain, (str, os.PathLike)):
            raise ParameterError(f"{name} needs a terrain file; got {sc.terrain!r}")
        from .geo import lonlat_to_terrain

        xy = lonlat_to_terrain(os.fspath(sc.terrain), ll, name=name)
        given = getattr(sc, xy_name)
        if given is not None:
            g = as_array(xy_name, given, (2,))
            if not np.allclose(g, xy, rtol=0.0, atol=1e-3):
                raise ParameterError(
                    f"{xy_name} = {tuple(g.tolist())} m and {name} = {ll} (= {xy} m in the "
                    f"terrain's local frame) disagree; give one of them")
        object.__setattr__(sc, xy_name, xy)


def _cached_terrain(key, loader):
    """``loader(key)``, cached; a file is loaded again once it has changed on disk
    (its size or modification time), so an edited map is never served stale. ``key``
    is a path or name, or a ``(path, window)`` pair."""
    path = key[0] if isinstance(key, tuple) else key
    try:
        st = os.stat(path)
        stamp = (key, st.st_size, st.st_mtime_ns, st.st_ino)
    except (OSError, ValueError):
        stamp = (key,)
    if stamp not in _TERRAIN_CACHE:
        for k in [k for k in _TERRAIN_CACHE if k[0] == key]:
            del _TERRAIN_CACHE[k]
        _TERRAIN_CACHE[stamp] = loader(key)
    return _TERRAIN_CACHE[stamp]


def _choice(name: str, value, allowed) -> None:
    if not isinstance(value, str) or value not in allowed:
        raise UnknownNameError(
            f"{name} must be one of {', '.join(allowed)}; got {short(value)}")


def _limited(name: str, value) -> float:
    lo, hi, unit = LIMITS[name]
    if lo == 0.0:
        v = positive(name, value, allow_zero=True)
    else:
        v = positive(name, value)
    return in_range(name, v, lo, hi, unit)


def _position(name: str, value) -> np.ndarray:
    xy = as_array(name, value, (2,))
    if np.any(np.abs(xy) > MAX_POSITION):
        raise ParameterError(f"{name} must be within {MAX_POSITION:g} m of the origin in x "
                             f"and y; got {short(xy.tolist())}")
    return xy


def _state(name: str, value) -> np.ndarray:
    x = as_array(name, value, (6,))
    if np.any(np.abs(x[:3]) > MAX_POSITION) or np.any(np.abs(x[3:]) > MAX_SPEED):
        raise ParameterError(
            f"{name} must have |position| <= {MAX_POSITION:g} m and |velocity| <= "
            f"{MAX_SPEED:g} m/s; got {short(x.tolist())}")
    return x


def _cov(name: str, value, *, allow_singular: bool = True) -> np.ndarray:
    P = as_array(name, value, (6, 6))
    if np.abs(P).max() > MAX_STD ** 2:
        raise ParameterError(f"{name} must have entries <= {MAX_STD ** 2:g} (a standard "
                             f"deviation of {MAX_STD:g}); its largest is "
                             f"{np.abs(P).max():.3g}")
    return covariance(name, P, 6, allow_singular=allow_singular)


#: solvers that solve QPs only (no second-order cones)
_QP_ONLY = ("osqp", "osqp-raw")


#: solvers installed with the package (core dependencies) -> the module CVXPY imports
_BUNDLED_SOLVERS = {"osqp": "osqp", "clarabel": "clarabel"}


def _bundled_solver_present(solver: str) -> bool:
    """Whether ``solver`` is a core-dependency solver whose module is installed.

    Checked without importing CVXPY (which takes seconds), so that building a
    scenario, and ``sqp-tan --help``, stay fast.
    """
    import importlib.util

    module = _BUNDLED_SOLVERS.get(solver)
    return module is not None and importlib.util.find_spec(module) is not None


def _check_solver(solver: str, fisher_model: str) -> None:
    """Refuse, at construction, a solver the SCP would refuse at every step.

    Without this check a typo in ``solver`` (or ``inv-pos`` with OSQP) would make
    every planner call raise inside a campaign, and every run would silently fly
    on fallbacks.
    """
    if solver not in RAW_SOLVERS and not _bundled_solver_present(solver):
        import cvxpy as cp

        installed = [n.lower() for n in cp.installed_solvers()]
        if solver not in installed:
            raise UnknownNameError(
                f"solver {short(solver)} is not installed; installed CVXPY solvers: "
                f"{', '.join(installed)} (or {', '.join(RAW_SOLVERS)})")
    if fisher_model == "inv-pos" and solver in _QP_ONLY:
        raise ParameterError(
            f"fisher_model 'inv-pos' is an SOCP and solver {solver!r} solves QPs only: "
            "use solver='clarabel' or another fisher_model")


def _bool(name: str, value) -> bool:
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    raise ParameterError(f"{name} must be true or false; got {short(value)}")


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
_FILE_GEOMETRY_KEYS = ("m0", "target", "start", "target_xy", "start_lonlat", "target_lonlat")


def _terrain_for_toml(terrain: str, path) -> str:
    """``terrain`` as a TOML at ``path`` should name it (see :func:`load_scenario`)."""
    from . import terrain_io  # noqa: F401 - registers the file-based named maps
    from .terrain import terrain_names

    if terrain in terrain_names():
        return terrain
    full = os.path.abspath(os.path.expanduser(terrain))
    if path is None:
        return full
    return os.path.relpath(full, os.path.dirname(os.path.abspath(os.fspath(path))))


def _resolve_relative_paths(data: dict, folder: Path) -> None:
    """Make a relative terrain file in a TOML relative to the TOML's folder (in place).

    A registered map name (``"default"``, ``"jacksboro"``, ...) is left as it is.
    """
    from . import terrain_io  # noqa: F401 - registers the file-based named maps
    from .terrain import terrain_names

    ter = data.get("terrain")
    if isinstance(ter, str) and ter not in terrain_names():
        tp = Path(ter).expanduser()
        if not tp.is_absolute():
            data["terrain"] = str(folder / tp)


def load_scenario(path=None, **overrides) -> Scenario:
    """Read a TOML scenario; keyword arguments override its values.

    Parameters
    ----------
    path : str or path-like, optional
        TOML file with the keys of :class:`Scenario` (docs/contracts.md). ``None``
        starts from :meth:`Scenario.default`.
    **overrides
        Field values that win over the file (``None`` values are ignored, so a
        command line can pass its unset options through).

    Notes
    -----
    A relative terrain file named in the TOML (``terrain = "maps/hills.npz"``)
    is found relative to the TOML file's folder, not to the current directory,
    so a scenario and its map can be moved together. A ``terrain`` override is
    used as given (relative to the current directory).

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
        _resolve_relative_paths(data, p.parent)
    data.update({k: v for k, v in overrides.items() if v is not None})
    unknown = sorted(set(data) - _FIELDS)
    if unknown:
        names = ", ".join(short(k, 40) if not isinstance(k, str) or len(k) > 40 else k
                          for k in unknown[:10])
        more = f" (and {len(unknown) - 10} more)" if len(unknown) > 10 else ""
        raise ParameterError(
            f"unknown scenario key(s) {names}{more}; "
            f"valid keys: {', '.join(sorted(_FIELDS))}")
    sc = Scenario(**data)
    from .terrain import terrain_names

    # a terrain file or a named gridded map (it has an extent): place start and target
    if sc.terrain not in terrain_names() or sc.terrain_model().extent is not None:
        given = {k for k in _FILE_GEOMETRY_KEYS if k in data}
        if not ({"m0", "start", "start_lonlat"} & given
                and {"target", "target_xy", "target_lonlat"} & given):
            placed = sc.placed_on(sc.terrain_model())
            # keep whatever was given explicitly
            keep = {}
            if {"m0", "start", "start_lonlat"} & given:
                keep.update(m0=sc.m0, start=sc.start)
            if {"target", "target_xy", "target_lonlat"} & given:
                keep.update(target=sc.target, target_xy=sc.target_xy)
            sc = placed.replace(**keep) if keep else placed
        sc.check_on_map()
    return sc
