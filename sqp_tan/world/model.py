"""The world of a scenario: the flight model, the map and the geometry (a frozen part).

A :class:`WorldModel` holds what the drone, its altimeter and the map are: the time
step, the dynamics model and its process noise, the altimeter variance, the prior
of the initial state, the terrain and the start (and target) placement. It is the
``world`` part of a :class:`~sqp_tan.scenario.Scenario` (``sc.world``) and what a
dynamics factory (:func:`~sqp_tan.dynamics.register_dynamics`) receives.

>>> w = WorldModel(dt=5.0, sigma_a=0.0)
>>> w.dynamics_model().dt, float(abs(w.Q).max())
(5.0, 0.0)
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from .._validation import (
    as_array,
    fields_equal,
    frozen_array,
    limited,
    one_of,
    position_xy,
    state_cov,
    state_vector,
)
from ..errors import ParameterError, ShapeError
from .dynamics import DYNAMICS, acceleration_noise_cov, dynamics_names
from .state_layout import StateLayout, state_layout

if TYPE_CHECKING:
    from .dynamics import Dynamics

__all__ = ["WorldModel", "WORLD_LIMITS", "MAX_CRUISE", "implausible_speed"]

#: fastest plausible flight speed (m/s): the speed of sound at sea level
MAX_CRUISE = 343.0

_M0 = (0.0, 0.0, 1500.0, 50.0, 0.0, 0.0)
_P0_STD = (300.0, 300.0, 20.0, 2.0, 2.0, 0.5)

#: physically plausible ranges ``(low, high, unit)`` of the scalar fields of a
#: :class:`WorldModel`; a value outside is refused with a message naming the range
WORLD_LIMITS: dict[str, tuple[float, float, str]] = {
    "dt": (1e-3, 1e5, "s"),
    "R": (1e-8, 1e10, "m^2"),
    "sigma_a": (0.0, 1e4, "m/s^2"),
    "drag": (0.0, 1e3, "1/m"),
}


@dataclass(frozen=True, eq=False)
class WorldModel:
    """The flight model, the map and the start placement (frozen, validated once).

    Parameters
    ----------
    dt : float
        Time step (s).
    R : float
        Altimeter noise variance (m^2).
    m0 : array (6,) or (n_x,)
        Prior mean of the initial state; the true initial state is drawn from N(m0, P0).
        One entry per state component of the dynamics model's
        :class:`~sqp_tan.world.state_layout.StateLayout` (6 for the built-in 6-state
        models, 7 for ``"biased-altimeter"``); a wrong size is refused naming it.
    P0 : array (6, 6) or (n_x, n_x)
        Prior covariance (positive definite).
    Q : array (6, 6), (n_x, n_x) or None
        Process-noise covariance (positive semi-definite, may be singular); ``None``
        derives it from ``sigma_a``: ``acceleration_noise_cov(dt, sigma_a, "discrete")``.
        A model with more states may extend a 6 x 6 ``Q`` (``"biased-altimeter"``
        appends its bias walk); the model's own ``Q`` must be ``(n_x, n_x)``.
    sigma_a : float
        Acceleration-noise standard deviation (m/s^2) used when ``Q`` is not given.
    terrain : str
        ``"default"``, a registered map name (``"jacksboro"``, ``"flat"``) or a file path.
    start, target_xy : (float, float) or None
        Horizontal start and target positions (m): ``start`` overrides ``m0[0:2]`` (the
        layout's horizontal components)
        (applied here), ``target_xy`` the target's (applied by the scenario to the
        target of its :class:`~sqp_tan.problem.Costs`).
    start_lonlat, target_lonlat : (float, float) or None
        The same given as (longitude, latitude) in degrees, for a geo-referenced
        terrain file (a raster with a CRS): converted into the terrain's local
        frame (:mod:`sqp_tan.geo`) and stored in ``start``/``target_xy`` too (a
        metric value given as well must agree).
    dynamics : str
        A registered dynamics model (:func:`~sqp_tan.dynamics.register_dynamics`):
        ``"double-integrator"`` (the paper) or ``"drag"`` (quadratic drag, nonlinear),
        or a user's own.
    drag : float
        Drag coefficient for ``dynamics="drag"`` (1/m).
    """

    dt: float = 10.0
    R: float = 100.0
    m0: Any = _M0
    P0: Any = field(default_factory=lambda: np.diag(np.square(_P0_STD)))
    Q: Any = None
    sigma_a: float = 0.03
    terrain: str = "default"
    start: Any = None
    target_xy: Any = None
    start_lonlat: Any = None
    target_lonlat: Any = None
    dynamics: str = "double-integrator"
    drag: float = 1e-4

    def __post_init__(self) -> None:
        s = object.__setattr__
        for name in ("dt", "R", "drag"):
            s(self, name, limited(name, getattr(self, name), WORLD_LIMITS))
        if np.shape(self.m0) == (6,):
            state_vector("m0", self.m0)       # a 6-state checked first, as it always was
        one_of("dynamics", self.dynamics, dynamics_names())
        self._lonlat_geometry()
        for name in ("start", "target_xy"):
            if getattr(self, name) is not None:
                s(self, name, position_xy(name, getattr(self, name)))
        s(self, "sigma_a", limited("sigma_a", self.sigma_a, WORLD_LIMITS))
        layout, m0, P0 = self._state_arrays()
        if self.start is not None:
            m0[list(layout.horizontal)] = self.start
        s(self, "m0", frozen_array(m0))
        s(self, "P0", frozen_array(P0))
        if not isinstance(self.terrain, (str, os.PathLike)):
            raise ParameterError(
                f"terrain must be a name or a file path; got {type(self.terrain).__name__}")
        s(self, "terrain", os.fspath(self.terrain))

    def _state_arrays(self) -> tuple[StateLayout, np.ndarray, np.ndarray]:
        """Validate ``Q``, then ``m0`` and ``P0`` against the state size of the dynamics
        model (its :class:`~sqp_tan.world.state_layout.StateLayout`); returns
        ``(layout, m0, P0)``."""
        s = object.__setattr__
        if self.Q is None:
            s(self, "Q", acceleration_noise_cov(self.dt, self.sigma_a, "discrete"))
        q = np.shape(self.Q)
        s(self, "Q", frozen_array(state_cov(
            "Q", self.Q, n=q[0] if len(q) == 2 and q[0] == q[1] else 6)))
        model = self.dynamics_model()
        layout = state_layout(model)
        n = layout.n_x
        if layout.is_default():      # the 6-state arrays checked as they always were
            m0 = state_vector("m0", self.m0)
            P0 = state_cov("P0", self.P0, allow_singular=False)
        else:
            where = f" (dynamics {self.dynamics!r}: state {', '.join(layout.names)})"
            for name, shape in (("m0", f"({n})"), ("P0", f"({n}, {n})")):
                got = np.shape(getattr(self, name))
                if str(got).replace(",)", ")") != shape:
                    raise ShapeError(f"{name} must have shape {shape}; got shape {got}{where}")
            m0 = state_vector("m0", self.m0, layout.units)
            P0 = state_cov("P0", self.P0, allow_singular=False, n=n)
        if np.shape(model.Q) != (n, n):
            raise ParameterError(
                f"Q {np.shape(self.Q)} gives dynamics {self.dynamics!r} a process noise of "
                f"shape {np.shape(model.Q)}; it needs ({n}, {n}) (state "
                f"{', '.join(layout.names)})")
        return layout, m0, P0

    def _lonlat_geometry(self) -> None:
        """Convert ``start_lonlat``/``target_lonlat`` into ``start``/``target_xy`` (metres)."""
        for name, xy_name in (("start_lonlat", "start"), ("target_lonlat", "target_xy")):
            ll = getattr(self, name)
            if ll is None:
                continue
            ll = tuple(float(c) for c in as_array(name, ll, (2,)))
            object.__setattr__(self, name, ll)
            if not isinstance(self.terrain, (str, os.PathLike)):
                raise ParameterError(f"{name} needs a terrain file; got {self.terrain!r}")
            from .raster import lonlat_to_terrain

            xy = lonlat_to_terrain(os.fspath(self.terrain), ll, name=name)
            given = getattr(self, xy_name)
            if given is not None:
                g = as_array(xy_name, given, (2,))
                if not np.allclose(g, xy, rtol=0.0, atol=1e-3):
                    raise ParameterError(
                        f"{xy_name} = {tuple(g.tolist())} m and {name} = {ll} (= {xy} m in "
                        "the terrain's local frame) disagree; give one of them")
            object.__setattr__(self, xy_name, xy)

    def __eq__(self, other: object) -> bool:
        return fields_equal(self, other)

    __hash__ = None  # type: ignore[assignment]  # holds arrays

    def dynamics_model(self) -> Dynamics:
        """The :class:`~sqp_tan.dynamics.Dynamics` built by the factory registered under
        ``self.dynamics`` (:func:`~sqp_tan.dynamics.register_dynamics`), which gets
        this world."""
        return DYNAMICS.get(self.dynamics)(self)

    def derived_Q(self) -> np.ndarray:
        """The process noise ``Q`` derived from ``sigma_a`` (what ``Q=None`` gives)."""
        return acceleration_noise_cov(self.dt, self.sigma_a, "discrete")


def implausible_speed(m0: ArrayLike, target: ArrayLike, T: int, dt: float,
                      layout: StateLayout | None = None) -> str | None:
    """:meth:`Scenario.implausible_speed <sqp_tan.campaign.scenario.Scenario.implausible_speed>`
    from the plain values (e.g. of a run file).

    Parameters
    ----------
    m0, target : array (n_x,)
    T : int
    dt : float
    layout : StateLayout or None
        Which components are the position (and, by their unit ``m/s``, the velocity);
        ``None``: the 6-state position and velocity.

    Returns
    -------
    str or None
    """
    m0, target = np.asarray(m0, dtype=float), np.asarray(target, dtype=float)
    span = T * dt
    pos: slice | list[int]
    vel: slice | list[int]
    if layout is None or layout.is_default():
        pos, vel = slice(0, 3), slice(3, None)
    else:
        pos = list(layout.position)
        vel = [i for i, u in enumerate(layout.units) if u == "m/s"]
    line = float(np.linalg.norm(target[pos] - m0[pos])) / span
    v0 = float(np.linalg.norm(m0[vel]))
    if max(line, v0) <= MAX_CRUISE:
        return None
    what = (f"the straight line from start to target needs {line:.4g} m/s over T dt = "
            f"{span:g} s" if line >= v0 else f"the initial speed is {v0:.4g} m/s")
    return (f"{what}, beyond a plausible flight speed ({MAX_CRUISE:g} m/s); check the "
            "start, the target, T and dt")
