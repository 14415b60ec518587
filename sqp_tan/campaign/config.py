"""The campaign part of a scenario: its size, its seed and how the planner looks ahead.

A :class:`Campaign` holds how a closed-loop study is flown
(:func:`~sqp_tan.closed_loop.run_closed_loop`, :func:`~sqp_tan.experiments.run_campaign`):
the number of steps, of particles and of runs, the root seed, the horizon mode,
how the planner's particles are taken and which estimator runs. It is the
``campaign`` part of a :class:`~sqp_tan.scenario.Scenario` (``sc.campaign``).

>>> c = Campaign(T=10, horizon=3, receding_window=5)
>>> [c.horizon_length(l) for l in (0, 7)], [c.fisher_steps(l) for l in (0, 8)]
([5, 3], [3, 2])
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from .._validation import positive_int
from ..errors import ParameterError, UnknownNameError

__all__ = ["Campaign", "HORIZONS"]

#: horizon modes: "shrinking" (the paper's closed-loop class, CL) or an int m
#: (the paper's m-measurement-feedback class, m-MF)
HORIZONS = ("shrinking",)


@dataclass(frozen=True)
class Campaign:
    """Size, seed and look-ahead of a closed-loop study (frozen, validated once).

    Parameters
    ----------
    T : int
        Number of control steps; states and measurements at k = 0..T.
    N : int
        Number of particles of the estimator.
    Ns : int
        Number of particles used inside the controller (``Ns <= N``).
    seed : int
        Root seed of every random draw of a campaign.
    runs : int
        Number of Monte Carlo runs per policy.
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
        How the planner's ``Ns`` particles are taken from the estimator
        (:mod:`sqp_tan.planning_set`): ``"auto"`` (default: the estimator's own
        rule, :func:`~sqp_tan.estimators.planning_set_rule`: ``"most_likely"``
        for ``"pf"``, ``"systematic"`` for ``"mpf"``), ``"most_likely"`` (the
        paper's rule, ties broken at random) or ``"systematic"`` (a systematic
        draw from the weights).
    estimator : str
        State estimator: ``"auto"`` (default: ``"mpf"`` for linear 6-state dynamics,
        ``"pf"`` otherwise, :func:`~sqp_tan.estimators.estimator_name`) or a name
        of :func:`~sqp_tan.estimators.estimator_names`: ``"pf"`` (the regularised
        particle filter) or ``"mpf"`` (the marginalised particle filter, linear
        6-state dynamics only).
    converged_n : int or None
        A campaign option, not part of a run: ``None`` (default) or the
        particles ``N`` of the converged-filter yardstick, the scenario's
        estimator re-run with ``N`` particles on every run's recorded controls
        and readings (:func:`~sqp_tan.experiments.converged_summary`; e.g.
        10^5). Not in the run hash.
    """

    T: int = 20
    N: int = 2000
    Ns: int = 50
    seed: int = 0
    runs: int = 4
    horizon: Any = "shrinking"
    receding_window: Any = None
    planning_set: str = "auto"
    estimator: str = "auto"
    converged_n: Any = None

    def __post_init__(self) -> None:
        s = object.__setattr__
        s(self, "T", positive_int("T", self.T))
        s(self, "N", positive_int("N", self.N))
        s(self, "Ns", positive_int("Ns", self.Ns))
        if self.Ns > self.N:
            raise ParameterError(f"Ns must be <= N; got Ns={self.Ns}, N={self.N}")
        s(self, "seed", positive_int("seed", self.seed, minimum=0))
        s(self, "runs", positive_int("runs", self.runs))
        if not (isinstance(self.horizon, str) and self.horizon in HORIZONS):
            h = self.horizon
            if isinstance(h, str) and h.isascii() and h.isdecimal():
                h = int(h)
            s(self, "horizon", positive_int("horizon ('shrinking' or the m of m-MF)", h))
        if self.receding_window is not None:
            s(self, "receding_window", positive_int("receding_window", self.receding_window))
        from ..estimation.planning_set import get_planning_set

        if self.planning_set != "auto":  # "auto": the estimator's rule, checked at registration
            try:
                get_planning_set(self.planning_set)
            except UnknownNameError as exc:
                raise UnknownNameError(
                    f"{exc} (or 'auto': the estimator's own rule)") from None
        from ..estimation.estimators import AUTO_ESTIMATOR, get_estimator

        if self.estimator != AUTO_ESTIMATOR:
            try:
                get_estimator(self.estimator)  # UnknownNameError listing the valid names
            except UnknownNameError as exc:
                raise UnknownNameError(
                    f"{exc} (or 'auto': mpf for linear 6-state dynamics, pf otherwise)") from None
        if self.converged_n is not None:
            s(self, "converged_n", positive_int("converged_n", self.converged_n))

    def horizon_length(self, l: int) -> int:
        """Number of controls planned at receding step ``l``: ``T - l``, or
        ``min(receding_window, T - l)``.

        Parameters
        ----------
        l : int

        Returns
        -------
        int
        """
        left = self.T - l
        if self.receding_window is None:
            return left
        return min(int(self.receding_window), left)

    def fisher_steps(self, l: int) -> int | None:
        """Number of leading steps whose Fisher term counts at step ``l``: ``None``
        (all) for ``horizon = "shrinking"``, ``min(m, horizon_length(l))`` for m-MF.

        Parameters
        ----------
        l : int

        Returns
        -------
        int or None
        """
        if self.horizon == "shrinking":
            return None
        return min(int(self.horizon), self.horizon_length(l))
