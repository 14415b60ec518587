"""Height-above-ground measurement ``z = x3 - h_map(x1, x2) + eta``, ``eta ~ N(0, R)``.

>>> import numpy as np
>>> from sqp_tan.terrain import PlanarTerrain
>>> meas = Altimeter(PlanarTerrain(slope=(0.1, 0.0)), R=25.0)
>>> x = np.array([100.0, 0.0, 500.0, 0, 0, 0])
>>> float(meas.predict(x))
490.0
>>> meas.jacobian(x) + 0.0      # + 0.0 prints a zero of either sign as 0.
array([-0.1,  0. ,  1. ,  0. ,  0. ,  0. ])
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from .._validation import positive
from ..errors import ShapeError
from .terrain import Terrain

__all__ = ["Altimeter"]


#: predict remembers its last call from this many numbers of states on (filter clouds;
#: a comparison costs far less than the terrain there, while small calls are not worth it)
_MEMO_MIN_SIZE = 6 * 512


class Altimeter:
    """Radar-altimeter model over a known terrain.

    Parameters
    ----------
    terrain : Terrain
        The known map ``h_map``.
    R : float
        Measurement-noise variance (m^2), > 0.
    """

    def __init__(self, terrain: Terrain, R: float) -> None:
        if not isinstance(terrain, Terrain):
            raise TypeError(f"terrain must be a sqp_tan Terrain; got {type(terrain).__name__}")
        self.terrain = terrain
        self.R = positive("R", R)
        # the last (terrain, states, prediction) of predict: a filter step predicts at
        # the same particles twice (the outlier gate, then the likelihood)
        self._last: tuple[Terrain, np.ndarray, np.ndarray] | None = None

    def __getstate__(self) -> dict[str, object]:
        state = self.__dict__.copy()
        state["_last"] = None
        return state

    @staticmethod
    def _check(x: ArrayLike) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        if x.shape[-1:] != (6,):
            raise ShapeError(f"x must have shape (..., 6); got {x.shape}")
        return x

    def predict(self, x: ArrayLike) -> np.ndarray:
        """Noise-free measurement ``x3 - h_map(x1, x2)``, shape ``(...)``."""
        x = self._check(x)
        last = self._last
        if (last is not None and last[0] is self.terrain and last[1].shape == x.shape
                and np.array_equal(last[1], x)):
            return last[2].copy()
        z = x[..., 2] - self.terrain.height(x[..., :2])
        if x.size >= _MEMO_MIN_SIZE:
            self._last = (self.terrain, x.copy(), z.copy())
        return z

    def jacobian(self, x: ArrayLike) -> np.ndarray:
        """``H = dz/dx = (-dh/dx1, -dh/dx2, 1, 0, 0, 0)``, shape ``(..., 6)``."""
        x = self._check(x)
        g = self.terrain.gradient(x[..., :2])
        H = np.zeros(x.shape)
        H[..., :2] = -g
        H[..., 2] = 1.0
        return H

    def sample(self, x: ArrayLike, rng: np.random.Generator) -> np.ndarray:
        """A noisy measurement at the true state(s) ``x``."""
        pred = self.predict(x)
        return pred + np.sqrt(self.R) * rng.standard_normal(np.shape(pred))

    def loglik(self, z: float, x: ArrayLike, temper: float = 1.0) -> np.ndarray:
        """Gaussian log-likelihood ``log p(z | x)`` (times ``temper``), shape ``(...)``."""
        r = z - self.predict(x)
        return temper * (-0.5 * r * r / self.R - 0.5 * np.log(2 * np.pi * self.R))

    def info(self, x: ArrayLike) -> np.ndarray:
        """Per-state Fisher information of one measurement, ``H^T H / R`` (..., 6, 6)."""
        H = self.jacobian(x)
        return H[..., :, None] * H[..., None, :] / self.R
