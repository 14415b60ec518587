"""Height-above-ground measurement ``z = x3 - h_map(x1, x2) + eta``, ``eta ~ N(0, R)``.

The components read follow the model's :class:`~sqp_tan.world.state_layout.StateLayout`
(``layout``): ``z = x[height] - h_map(x[horizontal]) (+ x[bias]) + eta``; the default is
the 6-state ``(x1, x2, x3, v1, v2, v3)``.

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
from .state_layout import POSITION_VELOCITY_LAYOUT, StateLayout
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
    layout : StateLayout or None
        Which state components are the horizontal position, the height (and an
        altimeter bias); ``None``: :data:`~sqp_tan.world.state_layout.POSITION_VELOCITY_LAYOUT`.
    """

    def __init__(self, terrain: Terrain, R: float, layout: StateLayout | None = None) -> None:
        if not isinstance(terrain, Terrain):
            raise TypeError(f"terrain must be a sqp_tan Terrain; got {type(terrain).__name__}")
        if layout is None:
            layout = POSITION_VELOCITY_LAYOUT
        if not isinstance(layout, StateLayout):
            raise TypeError(f"layout must be a StateLayout; got {type(layout).__name__}")
        self.terrain = terrain
        self.R = positive("R", R)
        self.layout = layout
        self.n_x = layout.n_x
        #: index of the horizontal position: a slice when contiguous (a view, no copy)
        self.horizontal = layout.horizontal_index
        self.height = layout.height
        self.bias = layout.bias
        # the last (terrain, states, prediction) of predict: a filter step predicts at
        # the same particles twice (the outlier gate, then the likelihood)
        self._last: tuple[Terrain, np.ndarray, np.ndarray] | None = None

    def __getstate__(self) -> dict[str, object]:
        state = self.__dict__.copy()
        state["_last"] = None
        return state

    def _check(self, x: ArrayLike) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        if x.shape[-1:] != (self.n_x,):
            raise ShapeError(f"x must have shape (..., {self.n_x}) (state "
                             f"{', '.join(self.layout.names)}); got {x.shape}")
        return x

    def predict(self, x: ArrayLike) -> np.ndarray:
        """Noise-free measurement ``x[height] - h_map(x[horizontal]) (+ x[bias])``, shape
        ``(...)``."""
        x = self._check(x)
        last = self._last
        if (last is not None and last[0] is self.terrain and last[1].shape == x.shape
                and np.array_equal(last[1], x)):
            return last[2].copy()
        z = x[..., self.height] - self.terrain.height(x[..., self.horizontal])
        if self.bias is not None:
            z = z + x[..., self.bias]
        if x.size >= _MEMO_MIN_SIZE:
            self._last = (self.terrain, x.copy(), z.copy())
        return z

    def jacobian(self, x: ArrayLike) -> np.ndarray:
        """``H = dz/dx = (-dh/dx1, -dh/dx2, 1, 0, 0, 0)`` (in the layout's components:
        ``-grad h`` on the horizontal position, 1 on the height and the bias), shape
        ``(..., n_x)``."""
        x = self._check(x)
        g = self.terrain.gradient(x[..., self.horizontal])
        H = np.zeros(x.shape)
        H[..., self.horizontal] = -g
        H[..., self.height] = 1.0
        if self.bias is not None:
            H[..., self.bias] = 1.0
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
        """Per-state Fisher information of one measurement, ``H^T H / R`` (..., n_x, n_x)."""
        H = self.jacobian(x)
        return H[..., :, None] * H[..., None, :] / self.R
