"""Vehicle dynamics ``x[k+1] = f(x[k], u[k]) + xi[k]``, ``xi ~ N(0, Q)``.

Three models ship with the toolbox:

* :class:`DoubleIntegrator`: the paper's linear 3-D double integrator with step
  ``dt`` (state ``(x1, x2, x3, v1, v2, v3)``, control a 3-D acceleration);
* :class:`DragDoubleIntegrator`: the same with quadratic aerodynamic drag,
  ``v' = u - c |v| v``, a genuinely nonlinear model that exercises the
  linearisation of particle trajectories;
* :class:`BiasedDoubleIntegrator`: the double integrator and an altimeter bias, a
  7-state model (its :class:`StateLayout` says which component the altimeter adds).

Any object following the :class:`Dynamics` protocol can be used instead: it is
evaluated on stacks of particles, shape ``(..., nx)``, and provides the
Jacobians in ``x`` and ``u`` and the derivative of the state Jacobian (needed
by the Fisher-information derivatives, see :mod:`sqp_tan.fisher`).

>>> import numpy as np
>>> dyn = DoubleIntegrator(dt=10.0, Q=acceleration_noise_cov(10.0, 0.05))
>>> x = np.array([0.0, 0.0, 1000.0, 50.0, 0.0, 0.0])
>>> dyn.step(x, np.zeros(3))[:4]
array([ 500.,    0., 1000.,   50.])
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Literal, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike

from .._validation import as_array, covariance, positive
from ..errors import ParameterError, ShapeError
from ..registry import Registry
from .state_layout import (
    POSITION_VELOCITY_LAYOUT,
    StateLayout,
    check_state_control,
    state_layout,
    state_size,
)

__all__ = [
    "Dynamics",
    "StateLayout",
    "POSITION_VELOCITY_LAYOUT",
    "state_layout",
    "state_size",
    "control_size",
    "DoubleIntegrator",
    "DragDoubleIntegrator",
    "BiasedDoubleIntegrator",
    "BIASED_ALTIMETER_LAYOUT",
    "DEFAULT_BIAS_WALK",
    "acceleration_noise_cov",
    "double_integrator_matrices",
    "DYNAMICS",
    "register_dynamics",
    "dynamics_names",
]

NX = 6
NU = 3


def double_integrator_matrices(dt: float) -> tuple[np.ndarray, np.ndarray]:
    """``(F, B)`` of the 3-D double integrator with zero-order-hold acceleration."""
    dt = positive("dt", dt)
    eye = np.eye(3)
    F = np.block([[eye, dt * eye], [np.zeros((3, 3)), eye]])
    B = np.vstack([0.5 * dt**2 * eye, dt * eye])
    return F, B


def acceleration_noise_cov(dt: float, sigma_a: ArrayLike,
                           kind: Literal["discrete", "continuous"] = "discrete") -> np.ndarray:
    """Process-noise covariance ``Q`` (6 x 6) from acceleration noise.

    Parameters
    ----------
    dt : float
        Time step (s).
    sigma_a : float or array_like (3,)
        Acceleration noise standard deviation per axis (m/s^2).
    kind : {"discrete", "continuous"}
        ``"discrete"``: piecewise-constant acceleration noise over a step,
        ``Q = G diag(sigma_a^2) G^T`` with ``G = B`` (rank 3, singular);
        ``"continuous"``: white acceleration noise of spectral density
        ``sigma_a^2``, ``Q = [[dt^3/3, dt^2/2], [dt^2/2, dt]] (x) diag(sigma_a^2)``
        (positive definite).
    """
    dt = positive("dt", dt)
    s = np.broadcast_to(np.asarray(sigma_a, dtype=float), (3,))
    if np.any(~np.isfinite(s)) or np.any(s < 0):
        raise ParameterError(f"sigma_a must be finite and >= 0; got {sigma_a!r}")
    S = np.diag(s**2)
    if kind == "discrete":
        _, B = double_integrator_matrices(dt)
        return B @ S @ B.T
    if kind == "continuous":
        return np.block([[dt**3 / 3 * S, dt**2 / 2 * S], [dt**2 / 2 * S, dt * S]])
    raise ParameterError(f"kind must be 'discrete' or 'continuous'; got {kind!r}")


@runtime_checkable
class Dynamics(Protocol):
    """Protocol of a discrete-time model ``x' = f(x, u) + xi``, ``xi ~ N(0, Q)``.

    Every method takes stacks: ``x`` of shape ``(..., nx)`` and ``u`` of shape
    ``(nu,)`` or ``(..., nu)``, and broadcasts.

    A model declares its state with three more attributes: ``layout`` (a
    :class:`StateLayout`: the components' names and units, and which are the
    horizontal position and the height the altimeter reads), ``n_x`` and ``n_u`` (the
    state and control sizes; ``nx``/``nu`` are their older spellings). They are
    optional, not members of the protocol, so that a model written before layouts
    existed still passes ``isinstance(model, Dynamics)``: read them through
    :func:`state_layout`, :func:`state_size` and :func:`control_size`, which give such a
    model the 6-state :data:`POSITION_VELOCITY_LAYOUT`.
    """

    nx: int
    nu: int
    dt: float
    Q: np.ndarray
    is_linear: bool

    def step(self, x: ArrayLike, u: ArrayLike, noise: ArrayLike | None = None) -> np.ndarray:
        """``f(x, u) + noise``, shape ``(..., nx)``."""

    def jac_x(self, x: ArrayLike, u: ArrayLike) -> np.ndarray:
        """``df/dx``, shape ``(..., nx, nx)``."""

    def jac_u(self, x: ArrayLike, u: ArrayLike) -> np.ndarray:
        """``df/du``, shape ``(..., nx, nu)``."""

    def jac_x_dx(self, x: ArrayLike, u: ArrayLike) -> np.ndarray:
        """``d(df/dx)[a, b] / dx[c]``, shape ``(..., nx, nx, nx)``."""

    def jac_x_du(self, x: ArrayLike, u: ArrayLike) -> np.ndarray:
        """``d(df/dx)[a, b] / du[c]``, shape ``(..., nx, nx, nu)``."""

    def sample_noise(self, rng: np.random.Generator, size: int | tuple[int, ...]) -> np.ndarray:
        """Process noise ``xi ~ N(0, Q)`` of shape ``size + (nx,)`` from ``rng``."""


def control_size(model: object) -> int:
    """``n_u`` of a dynamics model (``n_u``, else ``nu``, else 3)."""
    return int(getattr(model, "n_u", getattr(model, "nu", NU)))


class _Base:
    layout = POSITION_VELOCITY_LAYOUT
    n_x = nx = NX
    n_u = nu = NU

    def __init__(self, dt: float, Q: ArrayLike) -> None:
        self.dt = positive("dt", dt)
        self.Q = covariance("Q", Q, NX)
        self.F, self.B = double_integrator_matrices(self.dt)

    def _check(self, x: ArrayLike, u: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        return check_state_control(x, u, self.n_x, self.n_u)

    def _add_noise(self, y: np.ndarray, noise: ArrayLike | None) -> np.ndarray:
        if noise is None:
            return y
        noise = np.asarray(noise, dtype=float)
        if noise.shape[-1:] != (self.n_x,):
            raise ShapeError(f"noise must have shape (..., {self.n_x}); got {noise.shape}")
        return y + noise

    def jac_u(self, x: ArrayLike, u: ArrayLike) -> np.ndarray:
        """``df/du = B`` (the control enters both models linearly), ``(..., nx, nu)``."""
        x, u = self._check(x, u)
        shape = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        return np.broadcast_to(self.B, shape + (self.n_x, self.n_u))

    def jac_x_du(self, x: ArrayLike, u: ArrayLike) -> np.ndarray:
        """``d(df/dx)/du = 0`` for both models, ``(..., nx, nx, nu)``."""
        x, u = self._check(x, u)
        shape = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        return np.zeros(shape + (self.n_x, self.n_x, self.n_u))

    def sample_noise(self, rng: np.random.Generator, size: int | tuple[int, ...]) -> np.ndarray:
        """Draw process noise ``xi ~ N(0, Q)`` of shape ``size + (nx,)`` (Q may be singular)."""
        size = (size,) if np.isscalar(size) else tuple(size)  # type: ignore[assignment,arg-type]
        w, V = np.linalg.eigh(self.Q)
        L = V * np.sqrt(np.clip(w, 0.0, None))
        return rng.standard_normal(size + (self.n_x,)) @ L.T  # type: ignore[operator]

    def __repr__(self) -> str:
        return f"{type(self).__name__}(dt={self.dt})"


class DoubleIntegrator(_Base):
    """Linear 3-D double integrator ``x' = F x + B u + xi`` (the paper's model).

    Parameters
    ----------
    dt : float
        Time step (s), > 0.
    Q : array_like (6, 6)
        Process-noise covariance, symmetric positive semi-definite (may be
        singular, e.g. :func:`acceleration_noise_cov` with ``kind="discrete"``).
    """

    is_linear = True

    def step(self, x: ArrayLike, u: ArrayLike, noise: ArrayLike | None = None) -> np.ndarray:
        x, u = self._check(x, u)
        return self._add_noise(x @ self.F.T + u @ self.B.T, noise)

    def jac_x(self, x: ArrayLike, u: ArrayLike) -> np.ndarray:
        x, u = self._check(x, u)
        shape = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        return np.broadcast_to(self.F, shape + (self.n_x, self.n_x))

    def jac_x_dx(self, x: ArrayLike, u: ArrayLike) -> np.ndarray:
        x, u = self._check(x, u)
        shape = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        return np.zeros(shape + (self.n_x, self.n_x, self.n_x))



class DragDoubleIntegrator(_Base):
    """Double integrator with quadratic drag (explicit Euler in velocity).

    ``p' = p + dt v + dt^2/2 (u - c |v| v)``, ``v' = v + dt (u - c |v| v)``,
    with ``|v|`` the Euclidean speed. For ``c = 0`` it is exactly
    :class:`DoubleIntegrator`. The model is smooth wherever ``v != 0``.

    Parameters
    ----------
    dt : float
        Time step (s).
    Q : array_like (6, 6)
        Process-noise covariance (PSD, may be singular).
    drag : float
        Drag coefficient ``c`` (1/m), >= 0; ``c |v|^2`` is a deceleration.
    """

    is_linear = False

    def __init__(self, dt: float, Q: ArrayLike, drag: float = 1e-4) -> None:
        super().__init__(dt, Q)
        self.drag = positive("drag", drag, allow_zero=True)

    def _accel(self, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        speed = np.linalg.norm(v, axis=-1, keepdims=True)
        return -self.drag * speed * v, speed

    def step(self, x: ArrayLike, u: ArrayLike, noise: ArrayLike | None = None) -> np.ndarray:
        x, u = self._check(x, u)
        a, _ = self._accel(x[..., 3:])
        acc = u + a
        dt = self.dt
        p = x[..., :3] + dt * x[..., 3:] + 0.5 * dt**2 * acc
        v = x[..., 3:] + dt * acc
        return self._add_noise(np.concatenate(np.broadcast_arrays(p, v), axis=-1), noise)

    def _dadv(self, v: np.ndarray) -> np.ndarray:
        """Jacobian of the drag deceleration ``-c |v| v`` in ``v`` (..., 3, 3)."""
        speed = np.linalg.norm(v, axis=-1)[..., None, None]
        speed = np.where(speed > 0, speed, 1.0)  # d(|v|v)/dv -> 0 at v = 0 as |v| -> 0
        outer = v[..., :, None] * v[..., None, :]
        return -self.drag * (speed * np.eye(3) + outer / speed)

    def jac_x(self, x: ArrayLike, u: ArrayLike) -> np.ndarray:
        x, u = self._check(x, u)
        shape = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        D = self._dadv(x[..., 3:])
        J = np.broadcast_to(self.F, shape + (NX, NX)).copy()
        J[..., :3, 3:] += 0.5 * self.dt**2 * D
        J[..., 3:, 3:] += self.dt * D
        return J

    def jac_x_dx(self, x: ArrayLike, u: ArrayLike) -> np.ndarray:
        x, u = self._check(x, u)
        shape = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        v = np.broadcast_to(x[..., 3:], shape + (3,))
        s = np.linalg.norm(v, axis=-1)[..., None, None, None]
        s = np.where(s > 0, s, 1.0)
        eye = np.eye(3)
        vi = v[..., :, None, None]
        vj = v[..., None, :, None]
        vm = v[..., None, None, :]
        # d/dv_m [ |v| d_ij + v_i v_j / |v| ]
        T = (vm * eye[:, :, None] + eye[:, None, :] * vj + vi * eye[None, :, :]) / s \
            - vi * vj * vm / s**3
        T = -self.drag * T
        out = np.zeros(shape + (NX, NX, NX))
        out[..., :3, 3:, 3:] = 0.5 * self.dt**2 * T
        out[..., 3:, 3:, 3:] = self.dt * T
        return out



#: the layout of :class:`BiasedDoubleIntegrator`: the 6 states and the bias ``b``
BIASED_ALTIMETER_LAYOUT = StateLayout(
    POSITION_VELOCITY_LAYOUT.names + ("b",), POSITION_VELOCITY_LAYOUT.units + ("m",),
    POSITION_VELOCITY_LAYOUT.labels + ("altimeter bias",), bias=6)

#: standard deviation (m per step) of the bias random walk of the registered model
DEFAULT_BIAS_WALK = 0.05

_NX7 = 7


class BiasedDoubleIntegrator(DoubleIntegrator):
    """The double integrator with an altimeter bias as a 7th state (linear).

    The state is ``(x1, x2, x3, v1, v2, v3, b)``: position and velocity move as in
    :class:`DoubleIntegrator`, and ``b`` (m) is an additive bias of the altimeter, which
    reads ``x3 - h_map(x1, x2) + b + eta`` (:data:`BIASED_ALTIMETER_LAYOUT`). The bias
    is a random walk, ``b' = b + xi_b`` with ``xi_b ~ N(0, bias_walk^2)``
    (``bias_walk = 0``: a constant bias, known only through its prior variance
    ``P0[6, 6]``). The filter and the controller estimate it with the position: a
    terrain that varies tells a bias, which shifts every reading alike, from a height
    error. Registered as ``dynamics = "biased-altimeter"`` (with
    :data:`DEFAULT_BIAS_WALK`); the scenario then needs ``m0`` (7,), ``P0`` (7, 7),
    ``target`` (7,) and ``fisher_weights`` (7,), and ``Q`` either (7, 7) or the 6 x 6 of
    the position and velocity (``sigma_a`` by default), to which the walk is appended.

    >>> dyn = BiasedDoubleIntegrator(10.0, acceleration_noise_cov(10.0, 0.03), bias_walk=0.5)
    >>> dyn.n_x, dyn.layout.names[-1], dyn.layout.bias, float(dyn.Q[6, 6])
    (7, 'b', 6, 0.25)
    >>> dyn.step(np.array([0.0, 0, 1000, 50, 0, 0, 3.0]), np.zeros(3)).tolist()
    [500.0, 0.0, 1000.0, 50.0, 0.0, 0.0, 3.0]

    Parameters
    ----------
    dt : float
        Time step (s).
    Q : array_like (6, 6) or (7, 7)
        Process noise: of position and velocity (the bias walk is then appended), or of
        the whole state.
    bias_walk : float
        Standard deviation (m) of the bias's step ``xi_b``, >= 0; used when ``Q`` is
        6 x 6.
    """

    layout = BIASED_ALTIMETER_LAYOUT
    n_x = nx = _NX7
    n_u = nu = NU
    is_linear = True

    def __init__(self, dt: float, Q: ArrayLike, bias_walk: float = DEFAULT_BIAS_WALK) -> None:
        Q = np.asarray(Q, dtype=float)
        self.bias_walk = positive("bias_walk", bias_walk, allow_zero=True)
        if Q.shape == (6, 6):
            Q7 = np.zeros((_NX7, _NX7))
            Q7[:6, :6] = Q
            Q7[6, 6] = self.bias_walk ** 2
            Q = Q7
        super().__init__(dt, np.eye(6))
        self.Q = covariance("Q", Q, _NX7)
        F6, B6 = self.F, self.B
        self.F = np.eye(_NX7)
        self.F[:6, :6] = F6
        self.B = np.zeros((_NX7, NU))
        self.B[:6] = B6

    def __repr__(self) -> str:
        return f"{type(self).__name__}(dt={self.dt}, bias_walk={self.bias_walk})"


#: dynamics registry: name -> factory(world) -> Dynamics (``Scenario.dynamics``; the
#: factory gets the scenario's :class:`~sqp_tan.world.WorldModel`)
DYNAMICS = Registry("dynamics")


def register_dynamics(name: str) -> Callable[[Callable[[Any], Dynamics]],
                                              Callable[[Any], Dynamics]]:
    """Decorator registering ``factory(world) -> Dynamics`` under ``name``.

    The name can then be given as ``Scenario(dynamics=name)`` (or the TOML key
    ``dynamics``), and the closed loop, campaigns and the controller fly the
    model. The factory gets the scenario's world part
    (:class:`~sqp_tan.world.WorldModel`, ``sc.world``) and reads what it needs from it
    (``dt``, ``Q``, ``drag``, ...). For campaigns run in worker processes, register the model in
    an importable module (not in ``__main__``) so that the workers know it.

    >>> @register_dynamics("slow-integrator")
    ... def _slow(world):
    ...     return DoubleIntegrator(world.dt, 0.5 * world.Q)
    >>> "slow-integrator" in dynamics_names()
    True
    >>> del DYNAMICS["slow-integrator"]
    """
    return DYNAMICS.register(name)


def dynamics_names() -> list[str]:
    """Names accepted by ``Scenario(dynamics=...)``."""
    return DYNAMICS.names()


register_dynamics("double-integrator")(lambda world: DoubleIntegrator(world.dt, world.Q))
register_dynamics("drag")(
    lambda world: DragDoubleIntegrator(world.dt, world.Q, drag=world.drag))
register_dynamics("biased-altimeter")(
    lambda world: BiasedDoubleIntegrator(world.dt, world.Q, DEFAULT_BIAS_WALK))


@register_dynamics("fixed-wing")
def _fixed_wing(world: Any) -> Any:
    """The nonlinear aircraft of :mod:`sqp_tan.world.fixed_wing` (CasADi, imported here)."""
    from .fixed_wing import fixed_wing_from_world

    return fixed_wing_from_world(world)


def check_state(name: str, x: ArrayLike, n: int | None = None, n_x: int = NX) -> np.ndarray:
    """Check an array of states of shape ``(n, n_x)`` (internal helper)."""
    return as_array(name, x, (n, n_x))

