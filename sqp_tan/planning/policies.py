"""Policies of the closed loop: planners and their registry.

A *planner* turns the data of one receding step (a :class:`PlanRequest`: the
filter's most likely particles, fixed noise, covariance, warm start) into a
:class:`Plan`. :class:`SCPPlanner` builds :class:`~sqp_tan.problem.ParticleOCP`
and calls :func:`~sqp_tan.scp.solve_scp` (the paper's ``P_CF^l``); policies are
registered by name, ``"fisher"`` (the scenario's beta) and ``"straight"``
(beta = 0).

>>> sorted(policy_names())[:2]
['fisher', 'straight']
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from ..errors import ParameterError
from ..registry import Registry
from ..world.measurement import Altimeter
from ..world.state_layout import state_layout
from .status import SOLVER_INACCURATE, solution_usable

if TYPE_CHECKING:
    from ..world.dynamics import Dynamics
    from .options import SCPOptions
    from .problem import Costs

__all__ = ["PlanRequest", "Plan", "Planner", "SCPPlanner", "register_policy",
           "policy_names", "make_planner"]


@dataclass(frozen=True)
class PlanRequest:
    """What a planner receives at receding step ``l``.

    Attributes
    ----------
    step : int
        The receding step ``l``.
    particles : array (Ns, n_x)
        The planning set: the filter's ``Ns`` particles chosen by the scenario's
        ``planning_set`` rule (:mod:`sqp_tan.planning_set`).
    weights : array (Ns,)
        Their weights, renormalised to sum to one.
    noise : array (n, Ns, n_x)
        Fixed process-noise samples over the horizon ``n``.
    P : array (n_x, n_x)
        Covariance of the current estimate: all the filter's particles after the
        update, before resampling (``J_l^{-1}`` of the controller).
    warm_start : array (n, 3) or None
        The previous plan shifted by one step (``None`` at the first step).
    seeded : bool
        Whether the planner should also try seeded starts (detours).
    """

    step: int
    particles: np.ndarray
    weights: np.ndarray
    noise: np.ndarray
    P: np.ndarray
    warm_start: np.ndarray | None
    seeded: bool


@dataclass(frozen=True)
class Plan:
    """A planner's answer.

    Attributes
    ----------
    u : array (n, 3)
        Planned controls ``u_l .. u_{l+n-1}``.
    success, status, message, nit, cost
        As the SCP result reports them.
    nominal : array (n, 3) or None
        Straight guidance for this step (used as a fallback).
    timings : dict
        ``total_s``, ``solver_s``, ``cvxpy_s``, ``linearize_s`` (seconds).
    start : str
        Which start won (``"warm"``, a seeded detour, ...).
    solver_events : dict
        Counts of subproblem-solver events over the SCP iterations of the
        reported start (``SCPResult.history``; the other seeded starts are not
        recorded by the SCP): ``solver_errors``, ``solver_inaccurate``,
        ``solver_nonfinite`` (added to :attr:`RunResult.events`).
    """

    u: np.ndarray
    success: bool
    status: str
    message: str = ""
    nit: int = 0
    cost: float = float("nan")
    nominal: np.ndarray | None = None
    timings: dict = field(default_factory=dict)
    start: str = ""
    solver_events: dict = field(default_factory=dict)


class Planner(Protocol):
    """A policy: turns a :class:`PlanRequest` into a :class:`Plan`."""

    name: str
    supports_seeding: bool

    def __call__(self, request: PlanRequest) -> Plan:  # pragma: no cover - protocol
        ...


class SCPPlanner:
    """Plan by building :class:`~sqp_tan.problem.ParticleOCP` and calling
    :func:`~sqp_tan.scp.solve_scp` (the paper's ``P_CF^l``).

    Parameters
    ----------
    costs : Costs or Scenario
        The cost part (:class:`~sqp_tan.problem.Costs`). A
        :class:`~sqp_tan.scenario.Scenario` is accepted as a convenience: its
        ``costs``, ``scp``, dynamics, altimeter and ``campaign.fisher_steps``
        (the arguments below are then taken from it).
    scp : SCPOptions, optional
        The SCP options (:class:`~sqp_tan.scp_options.SCPOptions`, default
        ``SCPOptions()``); ``seeded_starts`` is set per request
        (:attr:`PlanRequest.seeded`).
    dynamics, measurement : optional
        The dynamics and the altimeter (required with a :class:`~sqp_tan.problem.Costs`).
    fisher_steps : callable, optional
        ``fisher_steps(step) -> int or None``, the Fisher terms counted at a
        receding step (:meth:`~sqp_tan.campaign.Campaign.fisher_steps`); default all.
    beta : float, optional
        Override of the costs' ``beta`` (``0`` gives the straight policy).
    name : str
        Policy name recorded in the results.
    seeding : bool
        Whether this policy uses seeded starts at all (pointless for ``beta = 0``).
    """

    def __init__(self, costs: Costs | Any, scp: SCPOptions | None = None, *,
                 dynamics: Dynamics | None = None, measurement: Altimeter | None = None,
                 fisher_steps: Callable[[int], int | None] | None = None,
                 beta: float | None = None, name: str = "fisher",
                 seeding: bool = True) -> None:
        from .options import SCPOptions
        from .problem import Costs

        if not isinstance(costs, Costs) and isinstance(getattr(costs, "costs", None), Costs):
            sc = costs  # a Scenario: its parts and its models
            costs, scp = sc.costs, sc.scp
            dynamics = sc.dynamics_model() if dynamics is None else dynamics
            measurement = (Altimeter(sc.terrain_model(), sc.R, state_layout(dynamics))
                           if measurement is None else measurement)
            fisher_steps = sc.campaign.fisher_steps if fisher_steps is None else fisher_steps
        if not isinstance(costs, Costs):
            raise ParameterError("SCPPlanner needs a Costs (or a Scenario) as its first "
                                 f"argument; got {type(costs).__name__}")
        scp = SCPOptions() if scp is None else scp
        if not isinstance(scp, SCPOptions):
            raise ParameterError(f"scp must be an SCPOptions; got {type(scp).__name__}")
        if dynamics is None or measurement is None:
            raise ParameterError("SCPPlanner built from a Costs needs dynamics= and "
                                 "measurement=")
        self.costs = costs
        self.beta = float(costs.beta if beta is None else beta)
        self.name = name
        self.supports_seeding = bool(seeding) and self.beta > 0
        self._dynamics = dynamics
        self._measurement = measurement
        self._fisher_steps = fisher_steps if fisher_steps is not None else _all_steps
        self._options = {seeded: dataclasses.replace(scp, seeded_starts=seeded)
                         for seeded in (False, True)}

    def __call__(self, request: PlanRequest) -> Plan:
        from .problem import ParticleOCP
        from .scp import solve_scp

        ocp = ParticleOCP(self.costs, request.particles, request.weights, request.noise,
                          request.P, dynamics=self._dynamics, measurement=self._measurement,
                          beta=self.beta, fisher_steps=self._fisher_steps(request.step))
        nominal = np.asarray(ocp.straight_guidance(), dtype=float)
        u0 = nominal if request.warm_start is None else request.warm_start
        res = solve_scp(ocp, u0, options=self._options[bool(request.seeded)])
        return Plan(u=np.asarray(res.u, dtype=float), success=bool(res.success),
                    status=str(res.status), message=str(getattr(res, "message", "")),
                    nit=int(res.nit), cost=float(res.cost), nominal=nominal,
                    timings=dict(getattr(res, "timings", {}) or {}),
                    start=str(getattr(res, "start", "")),
                    solver_events=_solver_events(getattr(res, "history", ())))


def _all_steps(step: int) -> None:
    """Every Fisher term counts (the shrinking horizon)."""
    return None


def _solver_events(history: Any) -> dict[str, int]:
    """Count failed, inaccurate and non-finite subproblem solves in an SCP history.

    A solve "failed" when it gave no solution (its record has a NaN predicted
    decrease and a status other than optimal / optimal_inaccurate); it was
    "non-finite" when the solver reported a solution status but the model step it
    led to is not finite.
    """
    out = dict(solver_errors=0, solver_inaccurate=0, solver_nonfinite=0)
    for rec in history or ():
        status = str(getattr(rec, "solver_status", ""))
        pred = float(getattr(rec, "predicted", 0.0))
        if solution_usable(status):
            out["solver_inaccurate"] += int(status in SOLVER_INACCURATE)
            out["solver_nonfinite"] += int(not np.isfinite(pred))
        else:
            out["solver_errors"] += 1
    return out


#: Registry ``name -> factory(scenario) -> Planner`` of the policies.
POLICIES = Registry("policy")


def register_policy(name: str) -> Callable[[Callable[[Any], Planner]],
                                            Callable[[Any], Planner]]:
    """Decorator registering ``factory(scenario) -> Planner`` under a policy ``name``.

    >>> @register_policy("my-policy")
    ... def _my(sc):
    ...     return SCPPlanner(sc, beta=10 * sc.beta, name="my-policy")
    >>> "my-policy" in policy_names()
    True
    >>> del POLICIES["my-policy"]
    """

    return POLICIES.register(name)


def policy_names() -> list[str]:
    """Names accepted by :func:`make_planner` (and ``sqp-tan run --policy``)."""
    return POLICIES.names()


def make_planner(name: str, sc: Any) -> Planner:
    """The planner of policy ``name`` for scenario ``sc`` (a
    :class:`~sqp_tan.campaign.scenario.Scenario`); unknown names list the valid ones."""
    return POLICIES.get(name)(sc)


@register_policy("fisher")
def _fisher(sc: Any) -> Planner:
    return SCPPlanner(sc, name="fisher", seeding=True)


@register_policy("straight")
def _straight(sc: Any) -> Planner:
    return SCPPlanner(sc, beta=0.0, name="straight", seeding=False)
