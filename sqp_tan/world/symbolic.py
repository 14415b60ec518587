"""A dynamics model from one function: :class:`SymbolicDynamics`.

The user writes the model once, ``f(x, u)``, with CasADi operations (``casadi.sin``,
``casadi.norm_2``, ``x[3:]``, ...). The package builds the discrete step from it,
derives ``jac_x``, ``jac_u`` and the second-derivative tensors ``jac_x_dx`` and
``jac_x_du`` exactly (CasADi's algorithmic differentiation on the expression
graph, no finite differences), and evaluates all five over many particles at once
(compiled C, see :mod:`sqp_tan.world._symbolic_build`). The result follows the
:class:`~sqp_tan.world.dynamics.Dynamics` protocol, so it flies in the closed loop,
the filters, the PCRB and the SCP like the built-in models.

Two kinds of ``f``:

- ``time="discrete"`` (default): ``f(x, u)`` *is* the step ``x[k+1]`` (noise added by
  the package);
- ``time="continuous"``: ``f(x, u)`` is the derivative ``dx/dt``; the step is
  ``substeps`` steps of the classical Runge-Kutta scheme (``integrator="rk4"``) or of
  explicit Euler (``"euler"``) over ``dt``, with ``u`` held (zero-order hold), built
  into the expression before it is differentiated (so the derivatives are those of
  the discrete step that is flown).

When the step is linear, ``x' = F x + B u`` (its Jacobians do not depend on ``x``
or ``u``, and ``f(0, 0) = 0``), the model says so (``is_linear``) and carries ``F``
and ``B``: the compiled SCP kernel, the exact Fisher Hessian and the information
form of the PCRB then apply as for :class:`~sqp_tan.world.dynamics.DoubleIntegrator`.

CasADi is the ``symbolic`` extra (``pip install sqp_tan[symbolic]``).

>>> import numpy as np
>>> def xdot(x, u):                      # the double integrator, written as dx/dt
...     return casadi.vertcat(x[3:], u)
>>> import casadi
>>> dyn = SymbolicDynamics(xdot, 6, 3, dt=10.0, Q=np.eye(6), time="continuous")
>>> dyn.is_linear, dyn.step(np.array([0, 0, 1000.0, 50, 0, 0]), np.zeros(3))[:4]
(True, array([ 500.,    0., 1000.,   50.]))
"""

from __future__ import annotations

from collections.abc import Callable
from types import ModuleType
from typing import Any, TypeVar

import numpy as np
from numpy.typing import ArrayLike

from .._typing import FloatArray
from .._validation import covariance, positive, positive_int
from ..errors import ParameterError, ShapeError
from ._symbolic_build import BACKENDS, Evaluator
from .state_layout import check_state_control

__all__ = ["SymbolicDynamics", "casadi_module"]

TIMES = ("discrete", "continuous")
INTEGRATORS = ("rk4", "euler")
#: the five functions of a model, in the protocol's order
_FUNCTIONS = ("step", "jac_x", "jac_u", "jac_x_dx", "jac_x_du")


def casadi_module() -> ModuleType:
    """``casadi``, or a :class:`~sqp_tan.errors.ParameterError` naming the extra."""
    try:
        import casadi
    except ImportError as exc:  # pragma: no cover - casadi is in the dev extra
        raise ParameterError("SymbolicDynamics needs CasADi: pip install "
                             "'sqp_tan[symbolic]'") from exc
    return casadi


def _integrate(ca: ModuleType, rhs: Callable[[Any, Any], Any], x: Any, u: Any, dt: float,
               integrator: str, substeps: int) -> Any:
    """The discrete step of ``dx/dt = rhs(x, u)`` over ``dt`` (an SX expression)."""
    h = dt / substeps
    y = x
    for _ in range(substeps):
        if integrator == "euler":
            y = y + h * rhs(y, u)
            continue
        k1 = rhs(y, u)
        k2 = rhs(y + 0.5 * h * k1, u)
        k3 = rhs(y + 0.5 * h * k2, u)
        k4 = rhs(y + h * k3, u)
        y = y + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return y


def _as_expression(ca: ModuleType, value: Any, n_x: int, what: str) -> Any:
    """``f``'s return value as an SX column of ``n_x`` entries."""
    if isinstance(value, (list, tuple)):
        value = ca.vertcat(*value)
    value = ca.SX(value) if not isinstance(value, ca.SX) else value
    if value.shape not in ((n_x, 1), (1, n_x)):
        raise ShapeError(f"{what} must return {n_x} values; got shape {value.shape}")
    return ca.reshape(value, n_x, 1)


def _row_major(ca: ModuleType, M: Any) -> Any:
    """The entries of ``M`` in row-major order, as a column."""
    return ca.vec(M.T)


def _tensor(ca: ModuleType, A: Any, z: Any) -> Any:
    """``d A[a, b] / d z[c]`` of an ``(n, m)`` expression, row-major ``(a, b, c)``."""
    rows = [ca.jacobian(A[a, b], z) for a in range(A.shape[0]) for b in range(A.shape[1])]
    return _row_major(ca, ca.vertcat(*rows))


class SymbolicDynamics:
    """A :class:`~sqp_tan.world.dynamics.Dynamics` model from one CasADi function.

    Parameters
    ----------
    f : callable or casadi.Function
        ``f(x, u)`` with ``x`` and ``u`` CasADi ``SX`` columns of ``n_x`` and ``n_u``
        symbols, returning ``n_x`` expressions (an ``SX`` column or a list): the next
        state (``time="discrete"``) or ``dx/dt`` (``"continuous"``). A
        ``casadi.Function`` of two inputs is accepted too.
    n_x, n_u : int
        State and control sizes.
    dt : float
        Time step (s), > 0.
    Q : array_like (n_x, n_x)
        Process-noise covariance (symmetric PSD, may be singular).
    time : {"discrete", "continuous"}
        What ``f`` returns (see the module docstring).
    integrator : {"rk4", "euler"}
        Scheme of ``time="continuous"``.
    substeps : int
        Integration steps per ``dt`` (continuous time).
    backend : {"auto", "compiled", "casadi"}
        How the functions are evaluated over particles: compiled C (``"auto"``
        when a C compiler is found) or CasADi's virtual machine.
    name : str
        Shown in ``repr``.

    Attributes
    ----------
    nx, nu, n_x, n_u : int
    dt : float
    Q : ndarray (n_x, n_x)
    is_linear : bool
        The step is ``F x + B u`` (then ``F`` and ``B`` are set).
    step_function : casadi.Function
        The discrete step ``(x, u) -> x'`` without noise.
    """

    def __init__(self, f: Callable[[Any, Any], Any], n_x: int, n_u: int, dt: float,
                 Q: ArrayLike, *, time: str = "discrete",
                 integrator: str = "rk4", substeps: int = 1, backend: str = "auto",
                 name: str = "symbolic") -> None:
        ca = casadi_module()
        self.n_x = self.nx = positive_int("n_x", n_x)
        self.n_u = self.nu = positive_int("n_u", n_u)
        self.dt = positive("dt", dt)
        self.Q = covariance("Q", Q, self.n_x)
        if time not in TIMES:
            raise ParameterError(f"time must be one of {list(TIMES)}; got {time!r}")
        if integrator not in INTEGRATORS:
            raise ParameterError(
                f"integrator must be one of {list(INTEGRATORS)}; got {integrator!r}")
        if backend not in BACKENDS:
            raise ParameterError(f"backend must be one of {list(BACKENDS)}; got {backend!r}")
        substeps = positive_int("substeps", substeps)
        self.name, self.time = str(name), time
        x = ca.SX.sym("x", self.n_x)
        u = ca.SX.sym("u", self.n_u)

        def rhs(xx: Any, uu: Any) -> Any:
            return _as_expression(ca, f(xx, uu), self.n_x, "f")

        y = rhs(x, u) if time == "discrete" else _integrate(ca, rhs, x, u, self.dt,
                                                             integrator, substeps)
        self.step_function = ca.Function("step", [x, u], [y], ["x", "u"], ["x_next"])
        self._build(ca, x, u, y, backend)

    def _build(self, ca: ModuleType, x: Any, u: Any, y: Any, backend: str) -> None:
        A = ca.jacobian(y, x)
        Bm = ca.jacobian(y, u)
        exprs = {"step": y, "jac_x": _row_major(ca, A), "jac_u": _row_major(ca, Bm),
                 "jac_x_dx": _tensor(ca, A, x), "jac_x_du": _tensor(ca, A, u)}
        funs = {k: ca.Function(f"sym_{k}", [x, u], [ca.densify(e)]) for k, e in exprs.items()}
        self._eval = Evaluator(funs, self.n_x, self.n_u, backend)
        self.backend = self._eval.backend
        nx, nu = self.n_x, self.n_u
        self._shapes = {"step": (nx,), "jac_x": (nx, nx), "jac_u": (nx, nu),
                        "jac_x_dx": (nx, nx, nx), "jac_x_du": (nx, nx, nu)}
        constant = not ca.depends_on(ca.vertcat(ca.vec(A), ca.vec(Bm)), ca.vertcat(x, u))
        zero_x, zero_u = np.zeros((1, nx)), np.zeros(nu)
        origin = self._eval("step", zero_x, zero_u)[0]
        self.is_linear = bool(constant and np.all(origin == 0.0))
        if self.is_linear:
            self.F = self._eval("jac_x", zero_x, zero_u)[0].reshape(nx, nx)
            self.B = self._eval("jac_u", zero_x, zero_u)[0].reshape(nx, nu)

    # -- the protocol
    def _check(self, x: ArrayLike, u: ArrayLike) -> tuple[FloatArray, FloatArray]:
        return check_state_control(x, u, self.n_x, self.n_u)

    def _evaluate(self, name: str, x: ArrayLike, u: ArrayLike) -> FloatArray:
        x, u = self._check(x, u)
        shape = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        X = np.broadcast_to(x, shape + (self.n_x,)).reshape(-1, self.n_x)
        U = u if u.ndim == 1 else np.broadcast_to(u, shape + (self.n_u,)).reshape(-1, self.n_u)
        return self._eval(name, X, U).reshape(shape + self._shapes[name])

    def step(self, x: ArrayLike, u: ArrayLike, noise: ArrayLike | None = None) -> FloatArray:
        """``f(x, u) + noise``, shape ``(..., n_x)``."""
        y = self._evaluate("step", x, u)
        if noise is None:
            return y
        noise = np.asarray(noise, dtype=float)
        if noise.shape[-1:] != (self.n_x,):
            raise ShapeError(f"noise must have shape (..., {self.n_x}); got {noise.shape}")
        return y + noise

    def jac_x(self, x: ArrayLike, u: ArrayLike) -> FloatArray:
        """``df/dx``, shape ``(..., n_x, n_x)``."""
        return self._evaluate("jac_x", x, u)

    def jac_u(self, x: ArrayLike, u: ArrayLike) -> FloatArray:
        """``df/du``, shape ``(..., n_x, n_u)``."""
        return self._evaluate("jac_u", x, u)

    def jac_x_dx(self, x: ArrayLike, u: ArrayLike) -> FloatArray:
        """``d(df/dx)[a, b] / dx[c]``, shape ``(..., n_x, n_x, n_x)``."""
        return self._evaluate("jac_x_dx", x, u)

    def jac_x_du(self, x: ArrayLike, u: ArrayLike) -> FloatArray:
        """``d(df/dx)[a, b] / du[c]``, shape ``(..., n_x, n_x, n_u)``."""
        return self._evaluate("jac_x_du", x, u)

    def sample_noise(self, rng: np.random.Generator,
                     size: int | tuple[int, ...]) -> FloatArray:
        """Process noise ``xi ~ N(0, Q)`` of shape ``size + (n_x,)`` (Q may be singular)."""
        shape = (size,) if isinstance(size, (int, np.integer)) else tuple(size)
        w, V = np.linalg.eigh(self.Q)
        L = V * np.sqrt(np.clip(w, 0.0, None))
        return rng.standard_normal(shape + (self.n_x,)) @ L.T

    # -- pickling (worker processes): the step function is serialised, the rest rebuilt
    def __reduce__(self) -> tuple[Any, ...]:
        extra = {k: v for k, v in self.__dict__.items() if k not in _BUILT}
        return (_rebuild, (type(self), self.step_function.serialize(), self.n_x, self.n_u,
                           self.dt, np.array(self.Q), self.backend, self.name, extra))

    def __repr__(self) -> str:
        return (f"SymbolicDynamics({self.name!r}, n_x={self.n_x}, n_u={self.n_u}, "
                f"dt={self.dt}, linear={self.is_linear}, backend={self.backend!r})")


#: the attributes :class:`SymbolicDynamics` builds (the others are pickled as they are)
_BUILT = frozenset({"n_x", "nx", "n_u", "nu", "dt", "Q", "name", "step_function",
                    "_eval", "backend", "_shapes", "is_linear", "F", "B"})


_Model = TypeVar("_Model", bound=SymbolicDynamics)


def _rebuild(cls: type[_Model], serialized: str, n_x: int, n_u: int, dt: float, Q: FloatArray,
             backend: str, name: str, extra: dict[str, Any]) -> _Model:
    """A pickled model (or one of a subclass) rebuilt from its serialised step."""
    ca = casadi_module()
    step = ca.Function.deserialize(serialized)
    model = cls.__new__(cls)
    SymbolicDynamics.__init__(model, lambda x, u: step(x, u), n_x, n_u, dt, Q,
                              backend=backend, name=name)
    model.__dict__.update(extra)
    return model
