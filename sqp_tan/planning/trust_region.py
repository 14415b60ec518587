"""Trust-region logic of the SCP, as small pure functions (tested branch by branch).

The ratio test and radius update follow SCvx (Mao, Szmuk & Açıkmeşe 2016,
Algorithm 1) with the usual shrink-below-the-failed-step refinement (Nocedal &
Wright, Algorithm 4.1); :func:`stopping_reason` says why an SCP stops.

>>> tr = TrustRegionOptions()
>>> update_radius(0.9, 1.0, True, tr, radius_max=4.0)      # good step on the boundary
2.0
>>> update_radius(-1.0, 1.0, False, tr, radius_max=4.0, step=0.4)  # rejected interior step
0.2
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._validation import positive
from ..errors import ParameterError
from .status import StopReason

__all__ = ["METRICS", "TrustRegionOptions", "update_radius", "projected_gradient",
           "stopping_reason"]

#: what a trust-region radius can bound (:attr:`TrustRegionOptions.metric`)
METRICS = ("control", "position")


@dataclass(frozen=True)
class TrustRegionOptions:
    """Trust-region parameters.

    Attributes
    ----------
    metric : {"control", "position"}
        What the radius bounds. ``"control"`` (default): the step of every control,
        ``|du|_inf <= radius`` (m/s^2). ``"position"``: the change it makes to the
        planned horizontal positions, ``|G_k du|_inf <= radius`` (m) at every step
        ``k`` of the horizon, where ``G_k`` is the sensitivity of the planning set's
        weighted mean position at step ``k`` to the controls
        (:meth:`~sqp_tan.problem.ParticleOCP.position_jacobian`); the control bounds
        still apply. The model of the Fisher term loses validity with the distance
        the particles move over the terrain, which an early control moves more than a
        late one by its lever arm.
    radius0 : float or None
        Initial radius in the metric's units; ``None`` means ``0.5 * u_max``
        (``"control"``) or the prior's horizontal standard deviation
        ``sigma_h = sqrt((P_l[0, 0] + P_l[1, 1]) / 2)`` (``"position"``).
    radius_min : float
        Stop when the radius falls below this (relative to the metric's unit:
        ``u_max`` or ``sigma_h``).
    radius_max : float
        Largest radius (relative to ``u_max`` or ``sigma_h``).
    rho0 : float
        Accept a step when ``rho > rho0`` (a true decrease is then guaranteed).
    rho1 : float
        Shrink the radius when ``rho < rho1``.
    rho2 : float
        Grow the radius when ``rho > rho2`` and the step reached the boundary.
    shrink, grow : float
        Factors of the radius update.
    """

    radius0: float | None = None
    radius_min: float = 1e-7
    radius_max: float = 2.0
    rho0: float = 1e-4
    rho1: float = 0.25
    rho2: float = 0.75
    shrink: float = 0.5
    grow: float = 2.0
    metric: str = "control"

    def __post_init__(self) -> None:
        if self.metric not in METRICS:
            raise ParameterError(
                f"trust-region metric must be one of {', '.join(map(repr, METRICS))}; got "
                f"{self.metric!r}")
        if self.radius0 is not None:
            positive("radius0", self.radius0)
        positive("radius_min", self.radius_min)
        positive("radius_max", self.radius_max)
        if not (0.0 <= self.rho0 < self.rho1 < self.rho2 < 1.0):
            raise ParameterError(
                "trust-region thresholds must satisfy 0 <= rho0 < rho1 < rho2 < 1; got "
                f"rho0={self.rho0}, rho1={self.rho1}, rho2={self.rho2}")
        if not (0.0 < self.shrink < 1.0):
            raise ParameterError(f"shrink must be in (0, 1); got {self.shrink!r}")
        if not self.grow > 1.0:
            raise ParameterError(f"grow must be > 1; got {self.grow!r}")

    def unit(self, u_max: float, sigma_h: float) -> float:
        """The metric's unit: ``u_max`` (m/s^2) or ``sigma_h`` (m)."""
        return u_max if self.metric == "control" else sigma_h

    def initial_radius(self, u_max: float, sigma_h: float) -> float:
        """``radius0``, or its default in the metric's units, at most ``radius_max``."""
        unit = self.unit(u_max, sigma_h)
        r0 = self.radius0 if self.radius0 is not None else (
            0.5 * unit if self.metric == "control" else unit)
        return min(r0, self.radius_max * unit)


def update_radius(rho: float, radius: float, hit_boundary: bool,
                  options: TrustRegionOptions, radius_max: float,
                  step: float | None = None) -> float:
    """New trust-region radius after a step with ratio ``rho``.

    Parameters
    ----------
    rho : float
        Ratio of the actual to the predicted decrease of the step.
    radius : float
        Current radius (m/s^2).
    hit_boundary : bool
        Whether the step reached the trust-region boundary.
    options : TrustRegionOptions
        Thresholds ``rho1``, ``rho2`` and factors ``shrink``, ``grow``.
    radius_max : float
        Largest radius allowed (m/s^2).
    step : float, optional
        Inf-norm of the step (m/s^2).

    Returns
    -------
    float
        The new radius.

    Notes
    -----

    ``rho < rho1`` (poor model, or a rejected step): shrink to
    ``shrink * min(radius, step)`` (shrinking below the length of the step that
    failed, so an interior step is not retried unchanged; Nocedal & Wright,
    Algorithm 4.1 uses ``||p||`` likewise); ``rho > rho2`` with a step on the
    boundary: grow, up to ``radius_max``; otherwise keep the radius. A non-finite
    ``rho`` counts as a failure and shrinks.
    """
    if not np.isfinite(rho) or rho < options.rho1:
        ok_step = step is not None and np.isfinite(step) and step > 0
        new = (min(radius, step) if ok_step and step is not None else radius) * options.shrink
        # a zero or subnormal step must not zero the radius
        return new if new > 0 else radius * options.shrink
    if rho > options.rho2 and hit_boundary:
        return min(radius * options.grow, radius_max)
    return min(radius, radius_max)


def projected_gradient(u: np.ndarray, grad: np.ndarray, u_max: float) -> np.ndarray:
    """The gradient with the components that push against an active bound removed.

    Parameters
    ----------
    u : array_like
        Controls (any shape; flattened).
    grad : array_like
        Gradient of the cost at ``u`` (same size).
    u_max : float
        Bound on every component.

    Returns
    -------
    numpy.ndarray
        Flat projected gradient: zero where ``u`` is at a bound and the gradient
        points out of the box.
    """
    g = np.array(grad, dtype=float).reshape(-1)
    x = np.asarray(u, dtype=float).reshape(-1)
    tol = 1e-9 * u_max
    g[(x >= u_max - tol) & (g < 0)] = 0.0
    g[(x <= -u_max + tol) & (g > 0)] = 0.0
    return g


def stopping_reason(predicted: float, cost: float, step: float, it: int, radius: float, *,
                    tol_pred: float, tol_step: float, max_iter: int, radius_min: float,
                    pgrad: float = np.inf, tol_grad: float = 0.0) -> StopReason | None:
    """Why the SCP stops now, or ``None`` to continue.

    Parameters
    ----------
    predicted : float
        Predicted decrease of the last accepted step (``inf`` after a rejection).
    cost : float
        Current true cost.
    step : float
        Inf-norm of the last accepted step (``inf`` after a rejection).
    it : int
        Iterations done.
    radius : float
        Current trust-region radius.
    tol_pred, tol_step, max_iter, radius_min : float
        The tolerances of :class:`SCPOptions` (``tol_step`` and ``radius_min`` in
        m/s^2).
    pgrad : float
        Inf-norm of the projected gradient at the current point.
    tol_grad : float
        Stationarity tolerance for ``pgrad`` (in the gradient's units).

    Returns
    -------
    StopReason or None

    Notes
    -----

    Checked in order: the projected gradient's inf-norm ``pgrad <= tol_grad``
    ("converged: stationary"); predicted decrease ``<= tol_pred * max(1, |cost|)``
    ("converged: predicted decrease"); accepted step ``<= tol_step``
    ("converged: step"); ``it >= max_iter`` ("iteration limit"); radius below
    ``radius_min`` ("trust region collapsed").
    """
    if pgrad <= tol_grad:
        return StopReason.STATIONARY
    if predicted <= tol_pred * max(1.0, abs(cost)):
        return StopReason.PREDICTED_DECREASE
    if step <= tol_step:
        return StopReason.STEP
    if it >= max_iter:
        return StopReason.ITERATION_LIMIT
    if radius < radius_min:
        return StopReason.RADIUS_COLLAPSED
    return None
