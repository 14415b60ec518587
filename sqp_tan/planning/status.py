"""Statuses of the SCP and its subproblems, as constants (never prose parsed back).

- :class:`SCPStatus`: how an SCP ended (:attr:`SCPResult.status
  <sqp_tan.planning.scp.SCPResult>`);
- :class:`StopReason`: why it stopped, finer than the status; its value is the
  message shown to people (:attr:`SCPResult.message
  <sqp_tan.planning.scp.SCPResult>`), and :attr:`StopReason.status` maps it to
  the status;
- :data:`SOLVER_OK` and :data:`SOLVER_INACCURATE`: the subproblem statuses (as
  CVXPY and the raw OSQP path name them) whose solution is used.

Both enums are ``str`` subclasses whose value is the text: they compare equal to,
hash like, print and serialise (JSON, run files) as that text, so stored results
and code that compares with ``"converged"`` keep working.

>>> StopReason.STEP.status is SCPStatus.CONVERGED, f"{StopReason.STEP}"
(True, 'converged: step')
>>> SCPStatus.CONVERGED == "converged"
True
"""

from __future__ import annotations

import enum

__all__ = ["TextEnum", "SCPStatus", "StopReason", "SOLVER_OK", "SOLVER_INACCURATE",
           "solution_usable"]


class TextEnum(str, enum.Enum):
    """An enum whose members are their text: ``str()``, format, hash and ``==`` as ``str``."""

    __str__ = str.__str__
    __format__ = str.__format__  # type: ignore[assignment]
    __hash__ = str.__hash__

    def __repr__(self) -> str:
        return f"{type(self).__name__}.{self.name}"


class SCPStatus(TextEnum):
    """How an SCP ended."""

    CONVERGED = "converged"
    """A stopping test of convergence held (see :class:`StopReason`)."""
    ITERATION_LIMIT = "iteration_limit"
    """``max_iter`` iterations without convergence."""
    RADIUS_COLLAPSED = "radius_collapsed"
    """The trust region shrank below ``radius_min``."""
    SOLVER_FAILED = "solver_failed"
    """The subproblem solver failed repeatedly, or an iterate was not finite."""
    STOPPED = "stopped"
    """The caller's ``callback`` raised ``StopIteration``."""


class StopReason(TextEnum):
    """Why an SCP stopped; the value is the message."""

    STATIONARY = "converged: stationary"
    PREDICTED_DECREASE = "converged: predicted decrease"
    STEP = "converged: step"
    ITERATION_LIMIT = "iteration limit"
    RADIUS_COLLAPSED = "trust region collapsed"
    SOLVER_FAILURE = "solver failure"
    NON_FINITE = "non-finite iterate"
    CALLBACK = "stopped by the callback"

    @property
    def status(self) -> SCPStatus:
        """The :class:`SCPStatus` this reason ends an SCP with."""
        return _STATUS_OF[self]


_STATUS_OF = {
    StopReason.STATIONARY: SCPStatus.CONVERGED,
    StopReason.PREDICTED_DECREASE: SCPStatus.CONVERGED,
    StopReason.STEP: SCPStatus.CONVERGED,
    StopReason.ITERATION_LIMIT: SCPStatus.ITERATION_LIMIT,
    StopReason.RADIUS_COLLAPSED: SCPStatus.RADIUS_COLLAPSED,
    StopReason.SOLVER_FAILURE: SCPStatus.SOLVER_FAILED,
    StopReason.NON_FINITE: SCPStatus.SOLVER_FAILED,
    StopReason.CALLBACK: SCPStatus.STOPPED,
}

#: subproblem statuses with a solution the SCP takes as it is
SOLVER_OK = ("optimal",)
#: subproblem statuses with a solution the SCP takes with a warning
SOLVER_INACCURATE = ("optimal_inaccurate",)


def solution_usable(status: str) -> bool:
    """Whether a subproblem that ended with ``status`` gave a solution to use."""
    return status in SOLVER_OK or status in SOLVER_INACCURATE
