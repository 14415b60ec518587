"""A scenario checked against its map before any run (:meth:`Scenario.check_on_map
<sqp_tan.campaign.Scenario.check_on_map>`): where the flight goes, and how high.

On a gridded map (one with an ``extent``):

- the start and the target must be on the map;
- the map must be at least as wide as the prior's +-1 standard deviation;
- **the region the flight covers** must lie mostly on the map. That region is
  the straight line from the start to the target over ``T dt`` (what the flight
  heads for), widened at each time ``t`` by the prior's 1-standard-deviation
  spread in position, propagated with its velocity spread:
  ``sqrt(sd_p**2 + (sd_v t)**2)`` on each axis (:func:`flown_region`). Off the map
  the terrain is clamped to its edge (flat: no information), so a flight there
  learns nothing from the map. The share of that region off the map, averaged
  over the flight, is a warning above :data:`OFF_MAP_WARN_SHARE` (25%) and refused
  above :data:`OFF_MAP_REFUSE_SHARE` (50%). (The window read from a raster,
  :func:`sqp_tan.world.geo.flight_window`, is far larger: it bounds every
  position that controls ``|u| <= u_max`` can reach from 5 standard deviations,
  and is for reading, not for judging a map.)

On every map, the prior's height (``m0[2]`` for the 6-state models) must be above the
ground at the start and at most :data:`MAX_ALTIMETER_CLEARANCE` (15 km) above it: an
altimeter reads the height above the ground only within its range, and the
longest-range radar altimeters of aircraft read to about 50,000 ft. The measurement
model has no range (its information, from the terrain's gradient, does not depend on
the clearance), so a flight higher than any altimeter reads would be simulated with
readings no instrument gives.
"""

from __future__ import annotations

import warnings
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import ParameterError, SqpTanWarning
from ..world.state_layout import POSITION_VELOCITY_LAYOUT

if TYPE_CHECKING:   # a Scenario is Any here: scenario.py imports this module
    from ..world.terrain import Terrain

__all__ = ["check_on_map", "flown_region", "off_map_share", "MAX_ALTIMETER_CLEARANCE",
           "OFF_MAP_WARN_SHARE", "OFF_MAP_REFUSE_SHARE"]

#: Highest start above the ground (m): 15 km, about 50,000 ft, the range of the
#: longest-range radar altimeters of aircraft.
MAX_ALTIMETER_CLEARANCE = 15000.0

#: Share of the region the flight covers that may lie off the map without a warning.
OFF_MAP_WARN_SHARE = 0.25

#: Share of the region the flight covers off the map above which it is refused.
OFF_MAP_REFUSE_SHARE = 0.5

# times sampled along the flight
_SAMPLES = 41
# the names of a state that starts with the position and its velocity
_XV_NAMES = POSITION_VELOCITY_LAYOUT.names


def flown_region(sc: Any) -> tuple[np.ndarray, np.ndarray]:
    """Centres and half-widths of the region the flight covers (module docstring).

    Parameters
    ----------
    sc : Scenario

    Returns
    -------
    centre, half : ndarray (41, 2)
        At 41 times from 0 to ``T dt``: the point of the line from the start to the
        target, and the prior's 1-standard-deviation spread about it (m) (the
        position's alone for a state whose first six components are not the position
        and velocity ``x1 .. v3``).
    """
    tf = float(sc.T * sc.dt)
    s = np.linspace(0.0, 1.0, _SAMPLES)[:, None]
    lay = sc.layout
    hor = lay.horizontal_index
    start, target = np.asarray(sc.m0[hor], float), np.asarray(sc.target[hor], float)
    sd = np.sqrt(np.diag(np.asarray(sc.P0, float)))
    # the velocity spread where the state holds the horizontal velocity (x1 .. v3 first)
    sd_v = sd[3:5] if lay.names[:6] == _XV_NAMES and lay.horizontal == (0, 1) else 0.0
    half = np.sqrt(sd[hor] ** 2 + (sd_v * s * tf) ** 2)
    return start + s * (target - start), half


def off_map_share(centre: np.ndarray, half: np.ndarray,
                  extent: tuple[float, float, float, float]) -> float:
    """Share of the boxes ``centre +- half`` outside ``extent``, averaged over them.

    Parameters
    ----------
    centre, half : ndarray (n, 2)
    extent : (float, float, float, float)
        ``(xmin, xmax, ymin, ymax)`` of the map.

    Returns
    -------
    float
        In [0, 1].
    """
    lo, hi = np.asarray(extent[0::2], float), np.asarray(extent[1::2], float)
    a, b = centre - half, centre + half
    width = np.maximum(b - a, 1e-300)
    inside = np.clip(np.minimum(b, hi) - np.maximum(a, lo), 0.0, None) / width
    # a zero spread (a point): inside when the point is on the map
    inside = np.where(b - a > 0, inside, ((centre >= lo) & (centre <= hi)).astype(float))
    return float(np.mean(1.0 - np.prod(inside, axis=1)))


def _check_region(sc: Any, ext: tuple[float, float, float, float]) -> None:
    x0, x1, y0, y1 = ext
    centre, half = flown_region(sc)
    share = off_map_share(centre, half, ext)
    if share <= OFF_MAP_WARN_SHARE:
        return
    lo, hi = np.min(centre - half, axis=0), np.max(centre + half, axis=0)
    what = (f"{100 * share:.3g}% of the region the flight covers (the line from the start to "
            f"the target, widened by the prior's 1 standard deviation over T dt: x "
            f"{lo[0]:.6g}..{hi[0]:.6g} m, y {lo[1]:.6g}..{hi[1]:.6g} m) lies off the map "
            f"{sc.terrain!r} (x {x0:g}..{x1:g} m, y {y0:g}..{y1:g} m), where the terrain is "
            "clamped to its edge and gives no information")
    if share > OFF_MAP_REFUSE_SHARE:
        raise ParameterError(f"{what}; use a larger map, a smaller P0, or a start and a target "
                             "farther inside the map")
    warnings.warn(what, SqpTanWarning, stacklevel=2)  # one location: printed once


def _check_height(sc: Any, ter: Terrain) -> None:
    lay = sc.layout
    h = lay.height
    ground = float(np.asarray(ter.height(np.asarray(sc.m0[lay.horizontal_index],
                                                    dtype=float))).ravel()[0])
    if not np.isfinite(ground):
        return
    if sc.m0[h] <= ground:
        # an altimeter measures height above the ground: a start in the ground is no
        # flight (the filter would weigh readings of a negative clearance)
        raise ParameterError(
            f"m0 starts at height {sc.m0[h]:g} m, at or below the ground ({ground:.6g} m "
            f"at the start on {sc.terrain!r}); give m0[{h}] above the terrain")
    if sc.m0[h] - ground > MAX_ALTIMETER_CLEARANCE:
        raise ParameterError(
            f"m0 starts {sc.m0[h] - ground:.6g} m above the ground (height {sc.m0[h]:g} m, "
            f"ground {ground:.6g} m at the start on {sc.terrain!r}), beyond the range of an "
            f"altimeter: the longest-range radar altimeters read to about "
            f"{MAX_ALTIMETER_CLEARANCE:g} m (50,000 ft); give m0[{h}] at most "
            f"{ground + MAX_ALTIMETER_CLEARANCE:.6g} m")


def check_on_map(sc: Any, ter: Terrain) -> None:
    """Refuse a scenario whose flight is off its map, or too low or too high for an
    altimeter; warn when a part of its region is off the map (module docstring).

    Parameters
    ----------
    sc : Scenario
    ter : Terrain
        The scenario's terrain. One without an ``extent`` (an analytic map, defined
        everywhere) accepts any position.

    Raises
    ------
    ParameterError
        A point off the map, a map narrower than the prior, a region mostly off the
        map, a start in the ground or beyond an altimeter's range.
    """
    ext = getattr(ter, "extent", None)
    hor = sc.layout.horizontal_index
    if ext is not None:
        x0, x1, y0, y1 = ext
        two_sd = 2.0 * np.sqrt(np.diag(sc.P0)[hor])
        if x1 - x0 < two_sd[0] or y1 - y0 < two_sd[1]:  # most particles off the map
            raise ParameterError(
                f"the map {sc.terrain!r} covers {x1 - x0:.4g} x {y1 - y0:.4g} m, less "
                f"than the prior's +-1 standard deviation ({two_sd[0]:.4g} x "
                f"{two_sd[1]:.4g} m); use a larger map or a smaller P0")
        for name, p in (("start", sc.m0[hor]), ("target", sc.target[hor])):
            if not (x0 <= p[0] <= x1 and y0 <= p[1] <= y1):
                raise ParameterError(
                    f"{name} ({p[0]:g}, {p[1]:g}) is off the map {sc.terrain!r}, which "
                    f"covers x {x0:g}..{x1:g} m and y {y0:g}..{y1:g} m")
        _check_region(sc, ext)
    _check_height(sc, ter)
