"""A nonlinear fixed-wing aircraft written with :class:`~sqp_tan.world.symbolic.SymbolicDynamics`.

The state is ``(x1, x2, x3, V, psi, gamma)``: position (m; ``x3`` the height the
altimeter reads from), airspeed ``V`` (m/s), heading ``psi`` (rad, from the ``x1``
axis towards ``x2``) and flight-path angle ``gamma`` (rad, positive climbing). The
point-mass kinematics, in still air::

    x1' = V cos(gamma) cos(psi)     V'     = u1
    x2' = V cos(gamma) sin(psi)     psi'   = u2 / (V cos(gamma))
    x3' = V sin(gamma)              gamma' = u3 / V

The three controls are the along-track acceleration ``u1``, and the turn rate and
the climb rate commanded as the lateral and normal accelerations ``u2``, ``u3``
(m/s^2; ``u2 = g tan(bank)`` in a coordinated turn). They share the SCP's box
``|u_i| <= u_max`` and its effort weight with the double integrator, so a scenario's
costs mean the same thing for both vehicles; the box bounds the turn rate at
``u_max / (V cos gamma)`` (3.4 deg/s at 50 m/s and ``u_max = 3``) and the
flight-path rate at ``u_max / V``. The step integrates the kinematics over ``dt``
with ``substeps`` steps of the classical Runge-Kutta scheme, symbolically, so its
derivatives are exact. The model is singular at ``V = 0`` and ``cos(gamma) = 0``
(flight with airspeed and below vertical is assumed).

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

import numpy as np

from .._validation import positive, positive_int
from .symbolic import SymbolicDynamics, casadi_module

__all__ = ["FixedWing", "fixed_wing_rhs", "fixed_wing_noise_cov", "fixed_wing_prior",
           "fixed_wing_from_world", "STATE_NAMES", "STATE_UNITS"]

#: names and units of the fixed-wing state components
STATE_NAMES = ("x1", "x2", "x3", "V", "psi", "gamma")
STATE_UNITS = ("m", "m", "m", "m/s", "rad", "rad")


def fixed_wing_rhs(x, u):
    """``dx/dt`` of the point-mass aircraft (CasADi expressions; see the module)."""
    ca = casadi_module()
    V, psi, gam = x[3], x[4], x[5]
    cg = ca.cos(gam)
    return ca.vertcat(V * cg * ca.cos(psi), V * cg * ca.sin(psi), V * ca.sin(gam),
                      u[0], u[1] / (V * cg), u[2] / V)


def fixed_wing_noise_cov(dt: float, sigma_a: float, speed: float = 50.0) -> np.ndarray:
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


def fixed_wing_prior(position_std=(300.0, 300.0, 20.0), speed_std: float = 2.0,
                     heading_std: float = 0.05, path_angle_std: float = 0.02) -> np.ndarray:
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
    substeps : int
        Runge-Kutta steps per ``dt`` (default 2).
    backend : {"auto", "compiled", "casadi"}
        See :class:`~sqp_tan.world.symbolic.SymbolicDynamics`.
    """

    state_names = STATE_NAMES
    state_units = STATE_UNITS
    #: centre and spread of the random points of :func:`~sqp_tan.check_dynamics`
    #: (away from the singular ``V = 0``, ``cos(gamma) = 0``)
    typical_state = ((0.0, 0.0, 1500.0, 50.0, 0.0, 0.0), (1000.0, 1000.0, 300.0, 5.0, 1.0,
                                                          0.2))

    def __init__(self, dt: float, Q, substeps: int = 2, backend: str = "auto") -> None:
        self.substeps = positive_int("substeps", substeps)
        super().__init__(fixed_wing_rhs, 6, 3, dt, Q, time="continuous", integrator="rk4",
                         substeps=self.substeps, backend=backend, name="fixed-wing")

    def from_position_velocity(self, state) -> np.ndarray:
        """The aircraft state flying the velocity of a ``(position, velocity)`` 6-state:
        airspeed its norm, heading and flight-path angle its direction."""
        s = np.asarray(state, dtype=float)
        v = s[3:6]
        speed = float(np.linalg.norm(v))
        psi = float(np.arctan2(v[1], v[0]))
        gam = float(np.arcsin(v[2] / speed)) if speed > 0 else 0.0
        return np.array([s[0], s[1], s[2], speed, psi, gam])

    def lateral_control(self, state, direction) -> np.ndarray:
        """The control that accelerates the aircraft at ``state`` sideways along the
        horizontal unit ``direction``: the turn command ``u2`` of its projection on
        the left normal of the heading."""
        psi = float(np.asarray(state, dtype=float)[4])
        left = np.array([-np.sin(psi), np.cos(psi)])
        return np.array([0.0, float(left @ np.asarray(direction, dtype=float)), 0.0])


_MODELS: dict = {}
_LOCK = threading.Lock()


def fixed_wing_from_world(world) -> FixedWing:
    """The aircraft of a :class:`~sqp_tan.world.model.WorldModel` (the ``"fixed-wing"``
    factory of the dynamics registry).

    Its time step is ``world.dt``. Its process noise is ``world.Q`` when the scenario
    gives ``Q``; when ``Q`` is the one derived from ``sigma_a`` (written for the double
    integrator, singular), it is :func:`fixed_wing_noise_cov` of ``sigma_a`` at the
    airspeed ``|m0[3]|``. Models are built once per ``(dt, Q)`` in a process.
    """
    Q = np.asarray(world.Q, dtype=float)
    if np.array_equal(Q, world.derived_Q()):
        Q = fixed_wing_noise_cov(world.dt, world.sigma_a, max(abs(float(world.m0[3])), 1.0))
    key = (float(world.dt), Q.tobytes())
    with _LOCK:
        model = _MODELS.get(key)
    if model is None:
        model = FixedWing(world.dt, Q)
        with _LOCK:
            _MODELS[key] = model
    return model
