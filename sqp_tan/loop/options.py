"""The options of the closed loop that are not part of the scenario (a frozen dataclass)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._validation import positive, positive_int
from ..errors import ParameterError

__all__ = ["ClosedLoopOptions"]


@dataclass(frozen=True)
class ClosedLoopOptions:
    """Settings of the closed loop that are not part of the scenario.

    Parameters
    ----------
    seeding : {"auto", "initial", "always", "never"}
        When a policy that supports seeded starts gets them: ``"auto"`` at ``l = 0``
        and when the warm start runs over flat ground (see ``flat_slope``),
        ``"initial"`` at ``l = 0`` only (and whenever there is no warm start),
        ``"always"`` at every step, ``"never"``. The scenario's ``seeded_starts =
        false`` switches them off whatever this says.
    flat_slope : float
        The warm start is "on flat ground" when the weighted RMS terrain slope
        along the ``Ns`` particles' nominal trajectories is below this value
        (dimensionless; the default map's flat land is below 0.01, its hills
        about 0.3).
    n_snapshots : int
        Number of steps at which a particle subsample is kept for figures
        (spread evenly over ``0..T``, always including 0 and T); 0 keeps none.
    snapshot_particles : int
        Particles kept per snapshot (an evenly spaced deterministic subset).
    accept_unconverged : bool
        Apply a finite plan whose SCP stopped at the iteration cap or with a
        collapsed trust region (status ``"iteration_limit"`` or
        ``"radius_collapsed"``): the trust-region SCP only accepts cost
        decreases, so such a plan is feasible and no worse than its start. Such
        solves are still counted as ``scp_not_success``. ``False`` is the strict
        rule: fall back whenever ``success`` is false.
    outlier_sigma : float
        A measurement is an outlier, and is skipped, when even the best particle
        misses it by more than ``outlier_sigma`` noise standard deviations,
        ``min_i |z - h(x_i)| > outlier_sigma * sqrt(R)``; ``inf`` disables the
        gate. > 0.
    reinit_after : int
        Re-initialise the cloud after this many consecutive measurements were
        rejected (outliers or :class:`~sqp_tan.errors.FilterCollapseError`);
        0 never re-initialises.
    reinit_inflation : float
        Factor on the last particle covariance of the re-initialised cloud, >= 1.
    reinit_prior : float
        Share of the prior covariance ``P0`` added to it, >= 0.
    """

    seeding: str = "auto"
    flat_slope: float = 0.05
    n_snapshots: int = 5
    snapshot_particles: int = 300
    accept_unconverged: bool = True
    outlier_sigma: float = 30.0
    reinit_after: int = 2
    reinit_inflation: float = 4.0
    reinit_prior: float = 0.25

    def __post_init__(self) -> None:
        if self.seeding not in ("auto", "initial", "always", "never"):
            raise ParameterError(
                f"seeding must be 'auto', 'initial', 'always' or 'never'; "
                f"got {self.seeding!r}")
        if not isinstance(self.accept_unconverged, (bool, np.bool_)):
            raise ParameterError(
                f"accept_unconverged must be True or False; got {self.accept_unconverged!r}")
        object.__setattr__(self, "flat_slope", positive("flat_slope", self.flat_slope))
        object.__setattr__(self, "n_snapshots",
                           positive_int("n_snapshots", self.n_snapshots, minimum=0))
        object.__setattr__(self, "snapshot_particles",
                           positive_int("snapshot_particles", self.snapshot_particles))
        try:
            sig = float(self.outlier_sigma)
        except (TypeError, ValueError):
            sig = float("nan")
        if not sig > 0:
            raise ParameterError(
                f"outlier_sigma must be > 0 (inf disables the gate); got {self.outlier_sigma!r}")
        object.__setattr__(self, "outlier_sigma", sig)
        object.__setattr__(self, "reinit_after",
                           positive_int("reinit_after", self.reinit_after, minimum=0))
        infl = positive("reinit_inflation", self.reinit_inflation)
        if infl < 1.0:
            raise ParameterError(f"reinit_inflation must be >= 1; got {self.reinit_inflation!r}")
        object.__setattr__(self, "reinit_inflation", infl)
        object.__setattr__(self, "reinit_prior",
                           positive("reinit_prior", self.reinit_prior, allow_zero=True))
