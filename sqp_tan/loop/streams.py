"""The randomness of one run: the pre-drawn truth and the run's three generators.

The truth (initial state, process and altimeter noise) is drawn from its own
stream and shared by every policy of the same run index, so policies are
compared on the same worlds (paired runs).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .._validation import as_generator
from ..errors import ParameterError

__all__ = ["Truth", "draw_truth", "run_streams"]

#: what a run's ``rng=`` accepts (:func:`run_streams`): None draws fresh entropy
SeedLike = int | np.random.SeedSequence | np.random.Generator | None


@dataclass(frozen=True)
class Truth:
    """The pre-drawn randomness of the simulated world for one run.

    Shared by every policy of the same run index (paired comparison).

    Attributes
    ----------
    x0 : array (n_x,)
        True initial state, drawn from ``N(m0, P0)``.
    process_noise : array (T, n_x)
        True process noise ``xi_k ~ N(0, Q)``, k = 0..T-1.
    measurement_noise : array (T+1,)
        True altimeter noise ``eta_k ~ N(0, R)``, k = 0..T.
    """

    x0: np.ndarray
    process_noise: np.ndarray
    measurement_noise: np.ndarray


def draw_truth(sc: Any, rng: np.random.Generator | int) -> Truth:
    """Draw a run's true initial state and noise sequences (in a fixed order).

    Parameters
    ----------
    sc : Scenario
    rng : numpy.random.Generator or int

    Returns
    -------
    Truth
    """
    rng = as_generator(rng)
    L = np.linalg.cholesky(np.asarray(sc.P0))
    x0 = np.asarray(sc.m0) + L @ rng.standard_normal(np.shape(sc.m0)[-1])
    xi = sc.dynamics_model().sample_noise(rng, sc.T)
    eta = np.sqrt(sc.R) * rng.standard_normal(sc.T + 1)
    return Truth(x0=x0, process_noise=xi, measurement_noise=eta)


def run_streams(seed: SeedLike
                ) -> tuple[np.random.Generator, np.random.Generator, np.random.Generator]:
    """The three independent generators of a run: truth, filter, controller.

    ``seed`` is an int, a :class:`numpy.random.SeedSequence`, a
    :class:`numpy.random.Generator` (the root is drawn from it, so the streams are
    reproducible from the Generator's state) or None (fresh entropy); the campaign passes
    ``SeedSequence(sc.seed, spawn_key=(r,))`` (equal to
    ``SeedSequence(sc.seed).spawn(K)[r]`` for any ``K > r``), so run ``r`` sees the
    same streams whatever the number of runs, jobs or execution order.
    """
    if isinstance(seed, np.random.SeedSequence):
        ss = seed
    elif isinstance(seed, np.random.Generator):
        # the run's root drawn from the Generator (reproducible from its state, and
        # advancing it, as scipy does with a Generator)
        ss = np.random.SeedSequence(seed.integers(0, 2**63, size=4, dtype=np.uint64))
    elif seed is None:
        ss = np.random.SeedSequence()                # fresh entropy: not reproducible
    elif isinstance(seed, (int, np.integer)) and not isinstance(seed, bool) and seed >= 0:
        ss = np.random.SeedSequence(int(seed))
    else:
        raise ParameterError("rng must be a seed (an int >= 0 or a numpy.random.SeedSequence), "
                             f"a numpy.random.Generator or None; got {seed!r}")
    truth, filt, ctrl = ss.spawn(3)
    return (np.random.default_rng(truth), np.random.default_rng(filt),
            np.random.default_rng(ctrl))
