"""A nonlinear fixed-wing aircraft written with :class:`~sqp_tan.world.symbolic.SymbolicDynamics`.

The state is ``(x1, x2, x3, V, psi, gamma)``: position (m; ``x3`` the height the
altimeter reads from), airspeed ``V`` (m/s), heading ``psi`` (rad, from the ``x1``
axis towards ``x2``) and flight-path angle ``gamma`` (rad, positive climbing). The
point-mass kinematics in still air, with the autopilot of a small aircraft holding
the trim airspeed ``V0`` and level flight unless commanded otherwise::

    x1' = V cos(gamma) cos(psi)     V'     = u1 - (V - V0) / tau_V
    x2' = V cos(gamma) sin(psi)     psi'   = u2 / (V cos(gamma))
    x3' = V sin(gamma)              gamma' = u3 / V - gamma / tau_gamma

The three controls are the acceleration ``u1`` commanded on top of the airspeed hold,
and the turn and the climb commanded as the lateral and normal accelerations ``u2``,
``u3`` (m/s^2; ``u2 = g tan(bank)`` in a coordinated turn). They share the SCP's box
``|u_i| <= u_max`` and its effort weight with the double integrator, so a scenario's
costs mean the same thing for both vehicles. Within the box the state stays in a
flight envelope: the airspeed within ``V0 +- u_max tau_V`` (20 to 80 m/s for
``V0 = 50``, ``u_max = 3`` and the default ``tau_V = 10`` s), the flight-path angle
within about ``+-u_max tau_gamma / V`` (17 degrees at 50 m/s, ``tau_gamma = 5`` s),
and the turn rate is at most ``u_max / (V cos gamma)`` (3.4 deg/s at 50 m/s). Without
the two holds a planner that trades speed against arrival time can fly the
aircraft to a stop or into loops (an earlier version did). The step integrates the
kinematics over ``dt`` with ``substeps`` steps of the classical Runge-Kutta scheme,
symbolically, so its derivatives are exact. The model is singular at ``V = 0`` and
``cos(gamma) = 0``, outside the envelope.

Registered as ``Scenario(dynamics="fixed-wing")``; see :func:`fixed_wing_from_world`
for its process noise and :func:`fixed_wing_prior` for a prior that fits its state.

>>> import numpy as np
>>> dyn = FixedWing(dt=10.0, Q=fixed_wing_noise_cov(10.0, 0.03))
>>> x = np.array([0.0, 0.0, 1500.0, 50.0, 0.0, 0.0])
>>> dyn.step(x, np.zeros(3))        # straight and level: 500 m along x1
array([ 500.,    0., 1500.,   50.,    0.,    0.])
"""

from __future__ import annotations

import threading
import warnings
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .._typing import FloatArray
from .._validation import positive, positive_int
from ..errors import SqpTanWarning
from .state_layout import StateLayout
from .symbolic import SymbolicDynamics, casadi_module

__all__ = ["FixedWing", "fixed_wing_rhs", "fixed_wing_noise_cov", "fixed_wing_prior",
           "fixed_wing_from_world", "STATE_NAMES", "STATE_UNITS"]

#: names and units of the fixed-wing state components
STATE_NAMES = ("x1", "x2", "x3", "V", "psi", "gamma")
STATE_UNITS = ("m", "m", "m", "m/s", "rad", "rad")


def fixed_wing_rhs(x: Any, u: Any, speed: float = 50.0, speed_time: float = 10.0,
                   path_time: float = 5.0) -> Any:
    """``dx/dt`` of the point-mass aircraft (CasADi expressions; see the module): trim
    airspeed ``speed`` (m/s), time constants ``speed_time`` and ``path_time`` (s) of the
    airspeed and level-flight holds."""
    ca = casadi_module()
    V, psi, gam = x[3], x[4], x[5]
    cg = ca.cos(gam)
    return ca.vertcat(V * cg * ca.cos(psi), V * cg * ca.sin(psi), V * ca.sin(gam),
                      u[0] - (V - speed) / speed_time, u[1] / (V * cg),
                      u[2] / V - gam / path_time)


def fixed_wing_noise_cov(dt: float, sigma_a: float, speed: float = 50.0) -> FloatArray:
    """A positive-definite process noise for the aircraft (6 x 6, diagonal).

    Independent disturbances of the size that an acceleration noise of standard
    deviation ``sigma_a`` (m/s^2) produces over one step at airspeed ``speed``:
    ``sigma_a dt^2 / 2`` on each position, ``sigma_a dt`` on the airspeed and
    ``sigma_a dt / speed`` on the two angles. Being invertible, it lets the PCRB use
    the general recursion of nonlinear dynamics (:mod:`sqp_tan.estimation.pcrb`).
    """
    dt = positive("dt", dt)
    s = positive("sigma_a", sigma_a, allow_zero=True)
    speed = positive("speed", speed)
    std = np.array([0.5 * s * dt**2] * 3 + [s * dt] + [s * dt / speed] * 2)
    return np.diag(np.maximum(std, 1e-9) ** 2)


def fixed_wing_prior(position_std: ArrayLike = (300.0, 300.0, 20.0), speed_std: float = 2.0,
                     heading_std: float = 0.05, path_angle_std: float = 0.02) -> FloatArray:
    """A prior covariance ``P0`` for the aircraft's state (6 x 6, diagonal).

    The world's default ``P0`` is written for position and velocity (its standard
    deviations 2, 2, 0.5 would mean 2 rad of heading here); this one keeps the
    positions' and the speed's and gives the angles a few degrees.
    """
    std = np.array([*np.broadcast_to(np.asarray(position_std, float), (3,)), speed_std,
                    heading_std, path_angle_std], dtype=float)
    return np.diag(std**2)


class FixedWing(SymbolicDynamics):
    """The point-mass fixed-wing aircraft of the module docstring.

    Parameters
    ----------
    dt : float
        Time step (s).
    Q : array_like (6, 6)
        Process-noise covariance (e.g. :func:`fixed_wing_noise_cov`).
    speed : float
        Trim airspeed ``V0`` held by the autopilot (m/s).
    speed_time, path_time : float
        Time constants ``tau_V`` and ``tau_gamma`` of the airspeed and level-flight
        holds (s).
    substeps : int
        Runge-Kutta steps per ``dt`` (default 2).
    backend : {"auto", "compiled", "casadi"}
        See :class:`~sqp_tan.world.symbolic.SymbolicDynamics`.
    """

    state_names = STATE_NAMES
    state_units = STATE_UNITS
    #: the run files', ``open_campaign``'s and the figures' names and units of the state
    layout = StateLayout(STATE_NAMES, STATE_UNITS,
                         long_names=("east position", "north position", "height", "airspeed",
                                     "heading (from east, counterclockwise)",
                                     "flight-path angle"))
    #: centre and spread of the random points of :func:`~sqp_tan.check_dynamics`
    #: (away from the singular ``V = 0``, ``cos(gamma) = 0``)
    typical_state = ((0.0, 0.0, 1500.0, 50.0, 0.0, 0.0), (1000.0, 1000.0, 300.0, 5.0, 1.0,
                                                          0.2))

    def __init__(self, dt: float, Q: ArrayLike, speed: float = 50.0, speed_time: float = 10.0,
                 path_time: float = 5.0, substeps: int = 2, backend: str = "auto") -> None:
        self.speed = positive("speed", speed)
        self.speed_time = positive("speed_time", speed_time)
        self.path_time = positive("path_time", path_time)
        self.substeps = positive_int("substeps", substeps)

        def rhs(x: Any, u: Any) -> Any:
            return fixed_wing_rhs(x, u, self.speed, self.speed_time, self.path_time)

        super().__init__(rhs, 6, 3, dt, Q, time="continuous", integrator="rk4",
                         substeps=self.substeps, backend=backend, name="fixed-wing")

    def from_position_velocity(self, state: ArrayLike) -> FloatArray:
        """The aircraft state flying the velocity of a ``(position, velocity)`` 6-state:
        airspeed its norm, heading and flight-path angle its direction."""
        s = np.asarray(state, dtype=float)
        v = s[3:6]
        speed = float(np.linalg.norm(v))
        psi = float(np.arctan2(v[1], v[0]))
        gam = float(np.arcsin(v[2] / speed)) if speed > 0 else 0.0
        return np.array([s[0], s[1], s[2], speed, psi, gam])

    def lateral_control(self, state: ArrayLike, direction: ArrayLike) -> FloatArray:
        """The control that accelerates the aircraft at ``state`` sideways along the
        horizontal unit ``direction``: the turn command ``u2`` of its projection on
        the left normal of the heading."""
        psi = float(np.asarray(state, dtype=float)[4])
        left = np.array([-np.sin(psi), np.cos(psi)])
        return np.array([0.0, float(left @ np.asarray(direction, dtype=float)), 0.0])


#: a prior heading spread beyond this (rad, about 30 degrees) draws a warning
_MAX_HEADING_STD = 0.5
_MODELS: dict[tuple[float, float, bytes], FixedWing] = {}
_LOCK = threading.Lock()


# ``world`` is a WorldModel, typed Any as in the dynamics registry's factories: the model
# module imports the registry, which imports this one (importing it back is a cycle)
def fixed_wing_from_world(world: Any) -> FixedWing:
    """The aircraft of a :class:`~sqp_tan.world.model.WorldModel` (the ``"fixed-wing"``
    factory of the dynamics registry).

    Its time step is ``world.dt`` and its trim airspeed the prior mean's ``|m0[3]|``.
    Its process noise is ``world.Q`` when the scenario gives ``Q``; when ``Q`` is the
    one derived from ``sigma_a`` (written for the double integrator, singular), it is
    :func:`fixed_wing_noise_cov` of ``sigma_a`` at that airspeed. Models are built once
    per ``(dt, speed, Q)`` in a process. A prior ``P0`` whose heading standard deviation
    exceeds 0.5 rad (the world's default, written for velocities, gives 2 rad) draws a
    :class:`~sqp_tan.errors.SqpTanWarning`.
    """
    heading_std = float(np.sqrt(np.asarray(world.P0, dtype=float)[4, 4]))
    if heading_std > _MAX_HEADING_STD:
        warnings.warn(f"the prior P0 gives the fixed-wing heading a standard deviation of "
                      f"{heading_std:.3g} rad: P0 is written for position and velocity; "
                      "give P0=fixed_wing_prior() (sqp_tan.world.fixed_wing)", SqpTanWarning,
                      stacklevel=3)
    speed = max(abs(float(world.m0[3])), 1.0)
    Q = np.asarray(world.Q, dtype=float)
    if np.array_equal(Q, world.derived_Q()):
        Q = fixed_wing_noise_cov(world.dt, world.sigma_a, speed)
    key = (float(world.dt), speed, Q.tobytes())
    with _LOCK:
        model = _MODELS.get(key)
    if model is None:
        model = FixedWing(world.dt, Q, speed=speed)
        with _LOCK:
            _MODELS[key] = model
    return model
