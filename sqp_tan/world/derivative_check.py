"""A derivative check for dynamics models: :func:`check_dynamics`.

A model of the :class:`~sqp_tan.world.dynamics.Dynamics` protocol supplies
``jac_x``, ``jac_u`` and the second-derivative tensors ``jac_x_dx`` and
``jac_x_du`` by hand. :func:`check_dynamics` compares each with central finite
differences of the function it differentiates (``step`` for the Jacobians, the
Jacobian ``jac_x`` for the tensors) at random points, and reports the worst
relative error per tensor, so a user's model can be checked before it is flown.

>>> from sqp_tan.world.dynamics import DragDoubleIntegrator
>>> report = check_dynamics(DragDoubleIntegrator(dt=5.0, Q=np.eye(6)), seed=0)
>>> report.ok, sorted(report.errors)
(True, ['jac_u', 'jac_x', 'jac_x_du', 'jac_x_dx'])
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from .._validation import as_generator
from ..errors import ParameterError

if TYPE_CHECKING:
    from .dynamics import Dynamics

__all__ = ["check_dynamics", "DerivativeReport"]

#: the central-difference step, relative to ``1 + |x|`` (about the cube root of
#: machine epsilon: the truncation and the rounding error balance there)
_REL_STEP = 6e-6


@dataclass(frozen=True)
class DerivativeReport:
    """The result of :func:`check_dynamics`.

    Attributes
    ----------
    errors : dict
        ``tensor -> worst relative error`` over the points:
        ``max |analytic - fd| / max(1, max |fd|)`` per point.
    tolerance : float
        The error below which a tensor passes.
    points : int
        Number of random points checked.
    """

    errors: dict
    tolerance: float
    points: int

    @property
    def ok(self) -> bool:
        """Every tensor within :attr:`tolerance`."""
        return all(e <= self.tolerance for e in self.errors.values())

    def __repr__(self) -> str:
        worst = ", ".join(f"{k} {v:.1e}" for k, v in sorted(self.errors.items()))
        return (f"DerivativeReport({'ok' if self.ok else 'FAILED'} at tolerance "
                f"{self.tolerance:.0e} over {self.points} points: {worst})")


def _central(fun: Callable[[np.ndarray], np.ndarray], z: np.ndarray,
             h: np.ndarray) -> np.ndarray:
    """``d fun / d z`` by central differences, the derivative axis last."""
    cols = []
    for i in range(z.size):
        e = np.zeros_like(z)
        e[i] = h[i]
        cols.append((np.asarray(fun(z + e), float) - np.asarray(fun(z - e), float))
                    / (2.0 * h[i]))
    return np.stack(cols, axis=-1)


def _rel_error(analytic: np.ndarray, fd: np.ndarray) -> float:
    analytic = np.asarray(analytic, dtype=float)
    if analytic.shape != fd.shape:
        raise ParameterError(f"derivative of shape {analytic.shape}, expected {fd.shape}")
    return float(np.max(np.abs(analytic - fd)) / max(1.0, float(np.max(np.abs(fd)))))


def _point_errors(model: Dynamics, x: np.ndarray, u: np.ndarray) -> dict[str, float]:
    """The four relative errors at one point ``(x, u)``."""
    hx = _REL_STEP * (1.0 + np.abs(x))
    hu = _REL_STEP * (1.0 + np.abs(u))
    checks = {
        "jac_x": (model.jac_x(x, u), _central(lambda z: model.step(z, u), x, hx)),
        "jac_u": (model.jac_u(x, u), _central(lambda z: model.step(x, z), u, hu)),
        "jac_x_dx": (model.jac_x_dx(x, u), _central(lambda z: model.jac_x(z, u), x, hx)),
        "jac_x_du": (model.jac_x_du(x, u), _central(lambda z: model.jac_x(x, z), u, hu)),
    }
    out = {}
    for name, (analytic, fd) in checks.items():
        try:
            out[name] = _rel_error(analytic, fd)
        except ParameterError as exc:
            raise ParameterError(f"{name}: {exc}") from None
    return out


def check_dynamics(model: Dynamics, *, points: int = 5,
                   seed: np.random.Generator | int | None = None,
                   scale_x: ArrayLike | None = None, scale_u: ArrayLike | None = None,
                   tolerance: float = 1e-6) -> DerivativeReport:
    """Compare a dynamics model's derivatives with central finite differences.

    Parameters
    ----------
    model : Dynamics
        With ``nx``, ``nu``, ``step``, ``jac_x``, ``jac_u``, ``jac_x_dx`` and
        ``jac_x_du``.
    points : int
        Random points ``(x, u)`` to check at.
    seed : int, numpy.random.Generator or None
        Where the points come from.
    scale_x, scale_u : array-like, optional
        Standard deviations of the random states and controls (default: the model's
        ``typical_state = (centre, spread)`` when it has one, which also centres the
        states, e.g. away from a singularity; else 1000 m and 50 m/s for the 6-state
        models, else 1; 3 m/s^2 for the controls).
    tolerance : float
        Worst relative error accepted.

    Returns
    -------
    DerivativeReport

    Raises
    ------
    ParameterError
        ``model`` lacks a method, or a derivative has the wrong shape.
    """
    for name in ("step", "jac_x", "jac_u", "jac_x_dx", "jac_x_du"):
        if not callable(getattr(model, name, None)):
            raise ParameterError(f"model has no method {name}(); see the Dynamics protocol")
    nx, nu = int(model.nx), int(model.nu)
    rng = as_generator(seed)
    centre, typical = getattr(model, "typical_state", (np.zeros(nx), None))
    if scale_x is None:
        scale_x = typical if typical is not None else (
            [1000.0] * 3 + [50.0] * 3 if nx == 6 else [1.0] * nx)
    if scale_u is None:
        scale_u = [3.0] * nu
    sx, su = np.asarray(scale_x, float), np.asarray(scale_u, float)
    centre = np.asarray(centre, float)
    errors = dict.fromkeys(("jac_x", "jac_u", "jac_x_dx", "jac_x_du"), 0.0)
    for _ in range(int(points)):
        x = centre + rng.standard_normal(nx) * sx
        u = rng.standard_normal(nu) * su
        for name, err in _point_errors(model, x, u).items():
            errors[name] = max(errors[name], err)
    return DerivativeReport(errors=errors, tolerance=float(tolerance), points=int(points))
