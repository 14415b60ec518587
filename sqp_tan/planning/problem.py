"""The deterministic problem ``P_CF^l`` at one receding step (the paper's ``(P~_CF^l)``).

Given the ``N_s`` most likely particles ``x^(i)`` with renormalised weights
``w_i`` at step ``l`` and fixed noise samples, the cost of a control sequence
``u = (u_l, ..., u_{l+n-1})`` is::

    C(u) = alpha sum_k |u_k|^2 + gamma sum_i w_i |x_n^(i) - target|^2
           + beta sum_{k=1..m} psi(J_k)

with ``x_{k+1}^(i) = f(x_k^(i), u_k) + noise[k, i]``, ``J_0 = P_l^{-1}``, ``J_k``
the Fisher recursion of :mod:`sqp_tan.estimation.fisher`, and ``psi`` a Fisher-cost
variant from the registry :data:`FISHER_COSTS`. ``m = n`` (the paper's
closed-loop class) unless ``fisher_steps`` limits the Fisher terms to the first
``m`` steps (the paper's m-measurement-feedback class). The cost variants:
``"trace"`` is the paper's ``1 / tr(diag(w) J)`` (eq. ``cout_fisher``), ``"inv_trace"`` is
``tr(diag(w) J^{-1})``, ``"logdet"`` is ``log det`` of the covariance bound of
the weighted coordinates.

>>> import numpy as np
>>> from sqp_tan import Scenario
>>> sc = Scenario.default(Ns=10)
>>> rng = np.random.default_rng(0)
>>> parts = sc.m0 + rng.normal(size=(10, 6)) * np.sqrt(np.diag(sc.P0))
>>> noise = sc.dynamics_model().sample_noise(rng, (sc.T, 10))
>>> ocp = ParticleOCP(sc, parts, np.full(10, 0.1), noise, sc.P0)
>>> u0 = ocp.straight_guidance()
>>> u0.shape, bool(ocp.cost(u0) < ocp.cost(np.zeros_like(u0)) + 1e-9)
((20, 3), True)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from .._typing import FloatArray
from .._validation import (
    MAX_STD,
    as_array,
    compact_repr,
    covariance,
    fields_equal,
    frozen_array,
    limited,
    one_of,
    plausible_states,
    positive,
    positive_int,
    state_vector,
)
from ..errors import ParameterError, ShapeError
from ..estimation.fisher import (
    FisherInformation,
    fisher_information,
    propagate_particles,
)
from ..world.measurement import Altimeter
from ..world.state_layout import state_layout
from ._fisher_costs import FISHER_COSTS, FisherCost, get_fisher_cost, register_fisher_cost
from ._ocp_linear import LinearEvaluator, numpy_fisher_hessian, resolve_backend

if TYPE_CHECKING:
    from ..world.dynamics import Dynamics

__all__ = [
    "Costs",
    "COST_LIMITS",
    "FisherCost",
    "FISHER_COSTS",
    "register_fisher_cost",
    "get_fisher_cost",
    "ParticleOCP",
    "OCPEvaluation",
]


@dataclass(frozen=True)
class OCPEvaluation:
    """Everything :class:`ParticleOCP` computes at one control sequence.

    Attributes
    ----------
    u : array (n, 3)
    cost : float
        Total true cost.
    control, terminal, fisher : float
        The three terms of the cost.
    s : array (m,)
        Fisher scalars ``s(J_k)`` for k = 1..m, ``m`` = :attr:`ParticleOCP.fisher_steps`
        (``tr(diag(w) J_k)`` for ``"trace"``).
    ds : array (m, 3n) or None
        Jacobian of ``s`` in ``u.ravel()``.
    grad : array (3n,) or None
        Gradient of the total cost in ``u.ravel()``.
    terminal_residual : array (Ns, n_x)
        ``x_n^(i) - target``.
    terminal_jac : array (n_x, 3n) or (Ns, n_x, 3n)
        ``dx_n / du`` (shared by all particles for linear dynamics).
    info : FisherInformation
    """

    u: np.ndarray
    cost: float
    control: float
    terminal: float
    fisher: float
    s: np.ndarray
    ds: np.ndarray | None
    grad: np.ndarray | None
    terminal_residual: np.ndarray
    terminal_jac: np.ndarray | None
    info: FisherInformation | None

    def __repr__(self) -> str:
        return compact_repr(self, ["cost", "control", "terminal", "fisher", "u"])


#: physically plausible ranges ``(low, high, unit)`` of the scalar fields of
#: :class:`Costs`; a value outside is refused with a message naming the range
COST_LIMITS: dict[str, tuple[float, float, str]] = {
    "alpha": (1e-12, 1e12, "s^4/m^2"),
    "beta": (0.0, 1e12, ""),
    "gamma": (1e-12, 1e12, "1/m^2"),
    "u_max": (1e-6, 1e4, "m/s^2"),
}


@dataclass(frozen=True, eq=False)
class Costs:
    """The weights, target and bound of the cost of :class:`ParticleOCP` (frozen,
    validated once); the ``costs`` part of a :class:`~sqp_tan.campaign.scenario.Scenario`.

    Parameters
    ----------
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
    target : array (6,) or (n_x,)
        Target state (position and velocity) of the terminal cost; for a model with
        another :class:`~sqp_tan.world.state_layout.StateLayout`, one entry per state
        component (the scenario checks the size).
    u_max : float
        Bound on each acceleration component (m/s^2).
    fisher_weights : array (6,) or (n_x,)
        Diagonal ``w`` of the Fisher cost; default horizontal position ``(1,1,0,0,0,0)``;
        all ones is the paper-literal ``tr(J)``; one per state component.
    fisher_cost : str
        Fisher-cost variant, a name of :data:`FISHER_COSTS`: ``"trace"`` (beta/tr,
        the paper), ``"inv_trace"``, ``"logdet"``, or a registered one.
    """

    alpha: float = 10.0
    beta: float = 1e-2
    gamma: float = 1e-2
    target: Any = (10000.0, 0.0, 1500.0, 50.0, 0.0, 0.0)
    u_max: float = 3.0
    fisher_weights: Any = (1.0, 1.0, 0.0, 0.0, 0.0, 0.0)
    fisher_cost: str = "trace"

    def __post_init__(self) -> None:
        s = object.__setattr__
        for name in ("alpha", "gamma", "beta", "u_max"):
            s(self, name, limited(name, getattr(self, name), COST_LIMITS))
        if np.ndim(self.target) != 1 or np.shape(self.target) == (6,):
            s(self, "target", frozen_array(state_vector("target", self.target)))
        else:   # another state size: the scenario checks it against the model's layout
            s(self, "target", frozen_array(as_array("target", self.target, (None,))))
        w = as_array("fisher_weights", self.fisher_weights, (None,))
        if np.any(w < 0) or not np.any(w > 0):
            raise ParameterError(
                f"fisher_weights must be >= 0 with at least one > 0; got {w.tolist()}")
        s(self, "fisher_weights", frozen_array(w))
        one_of("fisher_cost", self.fisher_cost, sorted(FISHER_COSTS))

    def __eq__(self, other: object) -> bool:
        return fields_equal(self, other)

    __hash__ = None  # type: ignore[assignment]  # holds arrays


class ParticleOCP:
    """The deterministic problem ``P_CF^l`` at one receding step.

    Parameters
    ----------
    costs : Costs or Scenario
        The cost weights, target, bound and Fisher cost. A
        :class:`~sqp_tan.campaign.scenario.Scenario` is accepted as a convenience: its
        ``costs``, and its dynamics and altimeter unless given (it is then kept as
        ``ocp.scenario``; ``None`` otherwise).
    particles : array (Ns, n_x)
        The ``N_s`` most likely particles at step ``l``.
    weights : array (Ns,)
        Their weights, non-negative, summing to 1.
    noise : array (n, Ns, n_x)
        Fixed process-noise samples; the horizon is ``n = noise.shape[0]``.
    P_l : array (n_x, n_x)
        Covariance at step ``l`` (positive definite); ``J_0 = P_l^{-1}``.
    dynamics, measurement : optional
        The dynamics and the altimeter (:class:`~sqp_tan.world.measurement.Altimeter`);
        required with a :class:`Costs`, the scenario's by default with a scenario.
    beta : float, optional
        Override the scenario's ``beta`` (the straight policy uses 0).
    fisher_steps : int, optional
        Count the Fisher terms of the first ``m = min(fisher_steps, n)`` steps only
        (the paper's m-MF class); default all ``n``.
    backend : {"auto", "numba", "numpy", "reference"}, optional
        How :meth:`evaluate` and :meth:`fisher_hessian` compute (the same results up
        to rounding): ``"auto"`` takes the compiled kernel for linear dynamics
        (``"numba"``), the NumPy adjoint (``"numpy"``) where the kernel does not apply,
        and the forward-mode ``"reference"`` for nonlinear dynamics
        (:mod:`sqp_tan.planning._ocp_linear`); resolved name in :attr:`backend`.
    """

    def __init__(self, costs: Costs | Any, particles: ArrayLike, weights: ArrayLike,
                 noise: ArrayLike, P_l: ArrayLike, *, dynamics: Dynamics | None = None,
                 measurement: Altimeter | None = None, beta: float | None = None,
                 fisher_steps: int | None = None, backend: str = "auto") -> None:
        self.scenario: Any = None  # the Scenario, when built from one
        if not isinstance(costs, Costs) and isinstance(getattr(costs, "costs", None), Costs):
            sc = self.scenario = costs  # a Scenario: its costs and its models
            costs = sc.costs
            if dynamics is None:
                dynamics = sc.dynamics_model()
            if measurement is None:
                measurement = Altimeter(sc.terrain_model(), sc.R, state_layout(dynamics))
        if not isinstance(costs, Costs):
            raise ParameterError("ParticleOCP needs a Costs (or a Scenario) as its first "
                                 f"argument; got {type(costs).__name__}")
        if dynamics is None or measurement is None:
            raise ParameterError("ParticleOCP built from a Costs needs dynamics= and "
                                 "measurement=")
        self.costs = costs
        self.layout = lay = state_layout(dynamics)
        nx = lay.n_x
        units = None if lay.is_default() else lay.units
        for name, value in (("target", costs.target), ("fisher_weights",
                                                       costs.fisher_weights)):
            if np.shape(value) != (nx,):
                raise ShapeError(f"{name} must have shape ({nx}); got shape "
                                 f"{np.shape(value)} (state {', '.join(lay.names)})")
        self.particles = plausible_states("particles", as_array("particles", particles,
                                                                 (None, nx)), units)
        ns = self.particles.shape[0]
        self.weights = as_array("weights", weights, (ns,))
        if np.any(self.weights < 0):
            raise ParameterError(
                f"weights must be >= 0; the smallest is {float(self.weights.min()):.6g}")
        if abs(self.weights.sum() - 1.0) > 1e-8:
            raise ParameterError(
                f"weights must sum to 1; they sum to {float(self.weights.sum()):.12g}")
        self.noise = plausible_states("noise", as_array("noise", noise, (None, ns, nx)),
                                      units)
        self.n = self.noise.shape[0]
        if self.n < 1:
            raise ShapeError(f"noise must have at least one step (shape (n, Ns, {nx}), "
                             "n >= 1)")
        self.P_l = as_array("P_l", P_l, (nx, nx))
        if np.abs(self.P_l).max() > MAX_STD ** 2:
            raise ParameterError(f"P_l must have entries <= {MAX_STD ** 2:g} (a standard "
                                 f"deviation of {MAX_STD:g}); its largest is "
                                 f"{np.abs(self.P_l).max():.3g}")
        self.P_l = covariance("P_l", self.P_l, nx, allow_singular=False)
        self.J0 = np.linalg.inv(self.P_l)
        self.J0 = 0.5 * (self.J0 + self.J0.T)
        self.dynamics = dynamics
        self.measurement = measurement
        self.alpha = costs.alpha
        self.gamma = costs.gamma
        self.beta = costs.beta if beta is None else positive("beta", beta, allow_zero=True)
        self.target = np.asarray(costs.target, dtype=float)
        self.u_max = costs.u_max
        self.fisher_steps = (self.n if fisher_steps is None
                             else min(self.n, positive_int("fisher_steps", fisher_steps)))
        self.fisher_weights = np.asarray(costs.fisher_weights, dtype=float)
        self.fisher_cost = get_fisher_cost(costs.fisher_cost)
        self.linear = bool(getattr(self.dynamics, "is_linear", False))
        self.n_evaluations = 0
        self._cache: tuple[bytes, bool, OCPEvaluation] | None = None
        self._position_jac: np.ndarray | None = None
        self._hess: tuple[bytes, np.ndarray] | None = None
        self.backend = resolve_backend(self, backend)
        self._fast = (LinearEvaluator(self, self.backend)
                      if self.backend in ("numba", "numpy") else None)

    @property
    def shape(self) -> tuple[int, int]:
        """Shape ``(n, 3)`` of a control sequence."""
        return (self.n, 3)

    def check_u(self, u: ArrayLike) -> FloatArray:
        """Validate a control sequence of shape ``(n, 3)``."""
        return as_array("u", u, (self.n, 3))

    def clip(self, u: ArrayLike) -> FloatArray:
        """Project ``u`` onto the control bounds."""
        return np.clip(np.asarray(u, dtype=float), -self.u_max, self.u_max)

    def evaluate(self, u: ArrayLike, derivatives: bool = True) -> OCPEvaluation:
        """True cost, its terms and (optionally) its gradient at ``u`` (cached)."""
        u = self.check_u(u)
        key = u.tobytes()
        if self._cache is not None and self._cache[0] == key and (self._cache[1] or
                                                                  not derivatives):
            return self._cache[2]
        self.n_evaluations += 1
        if self._fast is not None:
            ev = OCPEvaluation(**self._fast(u, derivatives)[0])
            self._cache = (key, derivatives, ev)
            return ev
        need_fisher = self.beta > 0
        m = self.fisher_steps
        info = fisher_information(self.dynamics, self.measurement, self.particles,
                                  self.weights, self.noise[:m], u[:m], self.J0,
                                  self.fisher_weights,
                                  derivatives=derivatives and need_fisher, check=False) \
            if need_fisher else None
        if info is None or m < self.n:
            X, S = propagate_particles(self.dynamics, self.particles, self.noise, u,
                                       sensitivities=derivatives)
        else:
            # the Fisher recursion propagated the same particles under the same noise
            X, S = info.X, info.S
        fc = self.fisher_cost
        w6 = self.fisher_weights
        if info is not None:
            Jk = info.J[1:]
            s = info.trace[1:] if fc.weighted_trace else fc.scalar(Jk, w6)
            fisher = float(self.beta * np.sum(fc.psi(s)))
        else:
            s = np.zeros(m)
            fisher = 0.0
        control = float(self.alpha * np.sum(u * u))
        res = X[-1] - self.target
        terminal = float(self.gamma * np.einsum("i,ia,ia->", self.weights, res, res))
        ds = grad = Sn = None
        if derivatives:
            ds = np.zeros((m, 3 * self.n))
            if info is not None:
                if fc.weighted_trace:
                    ds[:, :3 * m] = info.trace_jac[1:].reshape(m, -1)  # type: ignore[index]
                else:
                    Gs = fc.scalar_grad(Jk, w6)
                    ds[:, :3 * m] = np.einsum("kab,kpab->kp", Gs, info.dJ[1:])  # type: ignore[index]
            if S is None:
                _, S = propagate_particles(self.dynamics, self.particles, self.noise, u)
            Sn = S[-1]
            if self.linear:
                g_term = 2 * self.gamma * Sn.T @ (self.weights @ res)
            else:
                g_term = 2 * self.gamma * np.einsum("i,iap,ia->p", self.weights, Sn, res)
            grad = 2 * self.alpha * u.ravel() + g_term
            if info is not None:
                grad = grad + self.beta * (fc.dpsi(s) @ ds)
        ev = OCPEvaluation(u=u, cost=control + terminal + fisher, control=control,
                           terminal=terminal, fisher=fisher, s=np.asarray(s, float), ds=ds,
                           grad=grad, terminal_residual=res, terminal_jac=Sn, info=info)
        self._cache = (key, derivatives, ev)
        return ev

    def cost(self, u: ArrayLike) -> float:
        """True cost ``C(u)`` of a control sequence ``u (n, 3)`` (docs/contracts.md)."""
        return self.evaluate(u, derivatives=False).cost

    def gradient(self, u: ArrayLike) -> FloatArray:
        """Gradient of :meth:`cost` in ``u``, shape ``(n, 3)``."""
        return self.evaluate(u, derivatives=True).grad.reshape(self.n, 3)  # type: ignore[union-attr]

    @property
    def supports_exact_hessian(self) -> bool:
        """Whether :meth:`fisher_hessian` applies: linear dynamics, the ``trace`` cost
        (``s`` linear in ``J``) and a terrain with third derivatives."""
        return (self.linear and self.fisher_cost.weighted_trace
                and getattr(self.measurement.terrain, "has_third_derivatives", False))

    def fisher_hessian(self, u: ArrayLike) -> FloatArray:
        """Exact Hessian of the Fisher term in ``u.ravel()``, shape ``(3n, 3n)``.

        See :func:`sqp_tan.estimation.fisher.fisher_hessian`; raises
        :class:`~sqp_tan.errors.ParameterError` when :attr:`supports_exact_hessian`
        is false.
        """
        if not self.supports_exact_hessian:
            raise ParameterError(
                "the exact Fisher Hessian needs linear dynamics, fisher_cost 'trace' and a "
                "terrain with third derivatives (the built-in maps and GridTerrain have "
                "them); use fisher_model 'hessian' instead")
        if self._fast is not None:
            return self._fused_hessian(self.check_u(u))
        return numpy_fisher_hessian(self, self.evaluate(u, derivatives=True).info)  # type: ignore[arg-type]

    def _fused_hessian(self, u: np.ndarray) -> np.ndarray:
        """The exact Fisher Hessian (read-only) from one fused call that also
        evaluates the cost and gradient at ``u`` (both cached)."""
        key = u.tobytes()
        if self._hess is not None and self._hess[0] == key:
            return self._hess[1]
        cached = self._cache is not None and self._cache[0] == key and self._cache[1]
        if not cached:
            self.n_evaluations += 1
        fields, H = self._fast(u, True, hessian=True)  # type: ignore[misc]
        assert H is not None  # hessian=True computes it
        if not cached:
            self._cache = (key, True, OCPEvaluation(**fields))
        H.flags.writeable = False
        self._hess = (key, H)
        return H

    def position_jacobian(self, u: ArrayLike) -> FloatArray:
        """Sensitivity of the planned horizontal positions to the controls, ``(2n, 3n)``.

        Row ``2 (k - 1) + a`` is ``d E_w[x_k^(i)]_a / d u.ravel()`` for step
        ``k = 1..n`` and horizontal coordinate ``a`` (x, y): the weighted mean over
        the planning set under the fixed noise. For linear dynamics every particle
        has the same sensitivity and it does not depend on ``u`` (computed once);
        the position trust region of the SCP
        (:attr:`~sqp_tan.planning.trust_region.TrustRegionOptions.metric`) bounds it times
        the step.
        """
        u = self.check_u(u)
        if self.linear and self._position_jac is not None:
            return self._position_jac
        _, S = propagate_particles(self.dynamics, self.particles, self.noise, u)
        if self.linear:
            G = np.array(S[1:, self.layout.horizontal_index, :])
        else:
            G = np.einsum("i,kiap->kap", self.weights, S[1:, :, self.layout.horizontal_index, :])
        G = G.reshape(2 * self.n, 3 * self.n)
        G.flags.writeable = False
        if self.linear:
            self._position_jac = G
        return G

    def straight_guidance(self) -> np.ndarray:
        """Straight-line guidance to the target: the ``beta = 0`` optimum, clipped.

        For linear dynamics this solves ``min alpha |u|^2 + gamma E_w|x_n - target|^2``
        in closed form; for nonlinear dynamics it takes one Gauss-Newton step from
        ``u = 0``. The result is projected onto the control bounds.
        """
        u0 = np.zeros((self.n, 3))
        X, S = propagate_particles(self.dynamics, self.particles, self.noise, u0)
        res = X[-1] - self.target
        p = 3 * self.n
        if self.linear:
            A = S[-1]
            r = self.weights @ res
            Hm = self.alpha * np.eye(p) + self.gamma * A.T @ A
            rhs = -self.gamma * A.T @ r
        else:
            A = S[-1]
            Hm = self.alpha * np.eye(p) + self.gamma * np.einsum("i,iap,iaq->pq",
                                                                 self.weights, A, A)
            rhs = -self.gamma * np.einsum("i,iap,ia->p", self.weights, A, res)
        u = np.linalg.solve(Hm, rhs).reshape(self.n, 3)
        return self.clip(u)

    def lateral_detour(self, side: float, amplitude: float | None = None) -> np.ndarray:
        """A seeded start: the straight guidance plus a lateral detour to one side.

        The detour accelerates sideways (perpendicular to the line from the weighted
        particle mean to the target) in the first and last quarter of the horizon
        and back in the middle half, so it returns to the straight line with zero
        lateral velocity. ``side`` is +1 (left) or -1 (right); the default peak
        offset is a quarter of the distance to the target, limited by the bounds.
        A dynamics model with ``lateral_control(state, direction) -> (3,)`` (one whose
        controls are not accelerations along the axes, e.g. fixed-wing) says which
        control accelerates it sideways at the weighted mean.
        """
        if side not in (1, -1, 1.0, -1.0):
            raise ParameterError(f"side must be +1 or -1; got {side!r}")
        base = self.straight_guidance()
        mean = self.weights @ self.particles
        hor = list(self.layout.horizontal)
        d = self.target[hor] - mean[hor]
        dist = float(np.linalg.norm(d))
        if dist <= 0:
            return base
        perp = np.array([-d[1], d[0]]) / dist * side
        n, dt = self.n, self.dynamics.dt
        if amplitude is None:
            # peak offset of the +a/-a/+a profile is a * (n dt)^2 / 16
            amplitude = min(0.5 * self.u_max, 0.25 * dist * 16 / (n * dt) ** 2)
        prof = np.ones(n)
        q = max(1, n // 4)
        prof[q:n - q] = -1.0
        if n < 4:
            prof = np.array([1.0, -1.0, -1.0][:n]) if n > 1 else np.zeros(1)
        u = base.copy()
        lateral = getattr(self.dynamics, "lateral_control", None)
        if lateral is None:   # the controls are accelerations along x1, x2, x3
            u[:, :2] += amplitude * prof[:, None] * perp
        else:                 # the model knows which control moves it sideways
            u += amplitude * prof[:, None] * lateral(mean, perp)
        return self.clip(u)
