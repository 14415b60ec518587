"""GridTerrain: C2 bicubic spline interpolant, exactness, off-map policies, bad input."""

import pickle

import numpy as np
import pytest
from scipy.interpolate import RectBivariateSpline

from sqp_tan import dem
from sqp_tan.errors import OffMapError, ParameterError, ShapeError, TerrainError
from sqp_tan.world.dem import GridTerrain

X0, Y0, DX, DY = -350.0, 1200.0, 30.0, 45.0
NX, NY = 23, 17


def _axes(nx=NX, ny=NY):
    return X0 + DX * np.arange(nx), Y0 + DY * np.arange(ny)


def _rough_heights():
    x, y = _axes()
    X, Y = np.meshgrid(x, y)
    rng = np.random.default_rng(10)
    z = (200.0 + 30.0 * np.sin(X / 90.0) * np.cos(Y / 130.0) + 0.05 * X
         + rng.normal(0.0, 2.0, X.shape))
    return x, y, z


@pytest.fixture(scope="module")
def rough():
    x, y, z = _rough_heights()
    return GridTerrain(x, y, z, source="rough")


def _random_points(rng, n, ter, margin=0.0):
    x0, x1, y0, y1 = ter.extent
    return np.column_stack([rng.uniform(x0 + margin, x1 - margin, n),
                            rng.uniform(y0 + margin, y1 - margin, n)])


def _edge_points(ter, rng):
    """Points exactly on, and within 1e-9 cell of, interior cell edges and nodes."""
    x, y = ter.x, ter.y
    i = rng.integers(2, x.size - 2, 12)
    j = rng.integers(2, y.size - 2, 12)
    along_y = rng.uniform(y[1], y[-2], 12)
    along_x = rng.uniform(x[1], x[-2], 12)
    eps = 1e-9
    pts = [np.column_stack([x[i], along_y]),                  # on vertical edges
           np.column_stack([x[i] + eps * DX, along_y]),
           np.column_stack([x[i] - eps * DX, along_y]),
           np.column_stack([along_x, y[j]]),                  # on horizontal edges
           np.column_stack([along_x, y[j] - eps * DY]),
           np.column_stack([x[i], y[j]])]                     # on nodes
    return np.concatenate(pts)


def _fd(fun, xy, eps):
    cols = []
    for k in range(2):
        e = np.zeros(2)
        e[k] = eps[k]
        cols.append((fun(xy + e) - fun(xy - e)) / (2 * eps[k]))
    return np.stack(cols, axis=-1)


# ------------------------------------------------------------------- derivatives
@pytest.mark.parametrize("where", ["random", "edges"])
def test_gradient_and_hessian_match_central_differences(rough, where):
    rng = np.random.default_rng(11)
    xy = _random_points(rng, 200, rough) if where == "random" else _edge_points(rough, rng)
    # A difference that straddles a cell edge is only O(eps) accurate (the third
    # derivative jumps there), hence a small step; rounding then limits atol.
    eps = (1e-6 * DX, 1e-6 * DY)
    h, g, H = rough.evaluate(xy, order=2)
    np.testing.assert_allclose(g, _fd(rough.height, xy, eps), rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(H, _fd(rough.gradient, xy, eps), rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(H, np.swapaxes(H, -1, -2), rtol=0, atol=1e-15)


def test_hessian_is_continuous_across_cell_edges(rough):
    """C2: no jump of h, grad h or Hessian across edges; the third derivative does jump."""
    i = np.arange(1, NX - 1)
    yy = np.full(i.size, Y0 + 7.3 * DY)
    d = 1e-7 * DX
    left = rough.evaluate(np.column_stack([rough.x[i] - d, yy]), order=2)
    right = rough.evaluate(np.column_stack([rough.x[i] + d, yy]), order=2)
    scale_H = np.abs(rough.hessian(_random_points(np.random.default_rng(12), 500, rough))).max()
    for a, b, scale in zip(left, right, (200.0, 1.0, scale_H), strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-6 * scale)
    # the same test one cell away from an edge sees d^3h/dx^3 * 2d; at an edge the
    # third derivative is discontinuous, so a finite jump over 2 * 0.1 cell remains
    dd = 0.1 * DX
    hl = rough.hessian(np.column_stack([rough.x[i] - dd, yy]))[:, 0, 0]
    hr = rough.hessian(np.column_stack([rough.x[i] + dd, yy]))[:, 0, 0]
    assert np.abs(hr - hl).max() > 1e-6 * scale_H


def test_same_function_as_rectbivariatespline(rough):
    """FITPACK's s=0 interpolating spline uses not-a-knot knots: the same spline."""
    spl = RectBivariateSpline(rough.y, rough.x, rough.z, kx=3, ky=3, s=0)
    xy = _random_points(np.random.default_rng(13), 300, rough)
    h, g, H = rough.evaluate(xy, order=2)
    px, py = xy[:, 0], xy[:, 1]
    np.testing.assert_allclose(h, spl(py, px, grid=False), rtol=1e-12, atol=1e-10)
    np.testing.assert_allclose(g[:, 0], spl(py, px, dy=1, grid=False), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(g[:, 1], spl(py, px, dx=1, grid=False), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(H[:, 0, 0], spl(py, px, dy=2, grid=False), rtol=1e-7, atol=1e-12)
    np.testing.assert_allclose(H[:, 0, 1], spl(py, px, dx=1, dy=1, grid=False),
                               rtol=1e-7, atol=1e-12)
    np.testing.assert_allclose(H[:, 1, 1], spl(py, px, dx=2, grid=False), rtol=1e-7, atol=1e-12)


def test_interpolates_the_data_at_the_nodes(rough):
    X, Y = np.meshgrid(rough.x, rough.y)
    np.testing.assert_allclose(rough.height(np.stack([X, Y], axis=-1)), rough.z,
                               rtol=1e-13, atol=1e-12)


# ---------------------------------------------------------------------- exactness
def _grid_of(fun, nx=NX, ny=NY):
    x, y = _axes(nx, ny)
    X, Y = np.meshgrid(x, y)
    return GridTerrain(x, y, fun(X, Y)[0])


def _everywhere(ter, rng):
    """Random points, edge points and the four corners and the boundary lines."""
    x0, x1, y0, y1 = ter.extent
    corners = np.array([[x0, y0], [x1, y0], [x0, y1], [x1, y1]])
    border = np.concatenate([
        np.column_stack([np.full(20, x0), rng.uniform(y0, y1, 20)]),
        np.column_stack([rng.uniform(x0, x1, 20), np.full(20, y1)]),
        np.column_stack([x0 + rng.uniform(0, 1.5, 20) * DX, rng.uniform(y0, y1, 20)])])
    return np.concatenate([_random_points(rng, 300, ter), _edge_points(ter, rng), corners,
                           border])


def _plane(X, Y):
    return (120.0 + 0.03 * X - 0.02 * Y, np.stack([np.full_like(X, 0.03),
                                                   np.full_like(X, -0.02)], -1),
            np.zeros(X.shape + (2, 2)))


def _quadratic(X, Y):
    u, v = X - 100.0, Y - 1500.0
    h = 50.0 + 0.01 * u + 0.02 * v + 1e-4 * u * u - 2e-4 * u * v + 3e-4 * v * v
    g = np.stack([0.01 + 2e-4 * u - 2e-4 * v, 0.02 - 2e-4 * u + 6e-4 * v], -1)
    H = np.broadcast_to(np.array([[2e-4, -2e-4], [-2e-4, 6e-4]]), X.shape + (2, 2))
    return h, g, H


def _bicubic(X, Y):
    u, v = (X - 100.0) / 300.0, (Y - 1500.0) / 300.0
    h = 10.0 * u**3 - 4.0 * u * u * v + 3.0 * v**3 * u - 2.0 * v * v + u * u * v**3
    gu = 30.0 * u * u - 8.0 * u * v + 3.0 * v**3 + 2.0 * u * v**3
    gv = -4.0 * u * u + 9.0 * v * v * u - 4.0 * v + 3.0 * u * u * v * v
    huu = 60.0 * u - 8.0 * v + 2.0 * v**3
    huv = -8.0 * u + 9.0 * v * v + 6.0 * u * v * v
    hvv = 18.0 * v * u - 4.0 + 6.0 * u * u * v
    g = np.stack([gu, gv], -1) / 300.0
    H = np.stack([np.stack([huu, huv], -1), np.stack([huv, hvv], -1)], -2) / 300.0**2
    return h, g, H


@pytest.mark.parametrize("surface", [_plane, _quadratic, _bicubic],
                         ids=["plane", "quadratic", "bicubic"])
def test_reproduces_cubic_surfaces_up_to_the_edges(surface):
    ter = _grid_of(surface)
    xy = _everywhere(ter, np.random.default_rng(14))
    h, g, H = ter.evaluate(xy, order=2)
    h_ref, g_ref, H_ref = surface(xy[:, 0], xy[:, 1])
    scale = [np.abs(a).max() for a in (h_ref, g_ref, H_ref)]
    np.testing.assert_allclose(h, h_ref, rtol=1e-9, atol=1e-11 * scale[0])
    np.testing.assert_allclose(g, g_ref, rtol=1e-9, atol=1e-9 * scale[1])
    np.testing.assert_allclose(H, H_ref, rtol=1e-8, atol=1e-8 * max(scale[2], 1e-6))


def test_minimum_grid_of_four_nodes_is_exact_for_cubics():
    ter = _grid_of(_bicubic, nx=4, ny=4)
    xy = _random_points(np.random.default_rng(15), 50, ter)
    np.testing.assert_allclose(ter.height(xy), _bicubic(xy[:, 0], xy[:, 1])[0],
                               rtol=1e-9, atol=1e-9)


# --------------------------------------------------------------- evaluation paths
def test_flat_gather_and_blocking_give_identical_results(monkeypatch):
    x, y, z = _rough_heights()
    ref = GridTerrain(x, y, z)
    xy = _random_points(np.random.default_rng(16), 101, ref)
    expected = ref.evaluate(xy, order=2)
    monkeypatch.setattr(dem, "_CELL_TABLE_MAX_BYTES", 0)
    monkeypatch.setattr(dem, "_BLOCK", 16)
    monkeypatch.setattr(dem, "_MATMUL_CHUNK", 5)
    lean = GridTerrain(x, y, z)
    assert lean._table is None
    for order in (0, 1, 2):
        got = lean.evaluate(xy, order=order)
        for a, b in zip(got, expected, strict=False):
            np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-12)


def test_shapes_empty_and_pickle(rough):
    for lead in [(), (5,), (2, 3)]:
        xy = np.full(lead + (2,), [0.0, 1500.0])
        h, g, H = rough.evaluate(xy, order=2)
        assert (h.shape, g.shape, H.shape) == (lead, lead + (2,), lead + (2, 2))
    h, g, H = rough.evaluate(np.zeros((0, 2)), order=2)
    assert (h.shape, g.shape, H.shape) == ((0,), (0, 2), (0, 2, 2))
    rough.height([0.0, 1500.0])                 # creates the thread-local workspace
    clone = pickle.loads(pickle.dumps(rough))
    xy = _random_points(np.random.default_rng(17), 20, rough)
    np.testing.assert_allclose(clone.hessian(xy), rough.hessian(xy), rtol=0, atol=0)


def test_threads_get_their_own_scratch_space(rough):
    from concurrent.futures import ThreadPoolExecutor

    rng = np.random.default_rng(18)
    batches = [_random_points(rng, 3000 + 100 * k, rough) for k in range(8)]
    expected = [rough.hessian(b) for b in batches]
    with ThreadPoolExecutor(max_workers=4) as pool:
        got = list(pool.map(rough.hessian, batches))
    for a, b in zip(got, expected, strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=0)


def test_attributes(rough):
    x, y, z = _rough_heights()
    assert rough.extent == (x[0], x[-1], y[0], y[-1])
    np.testing.assert_allclose(rough.spacing, (DX, DY), rtol=1e-12, atol=0)
    assert rough.source == "rough"
    assert rough.off_map == "clamp"
    assert "rough" in repr(rough)
    with pytest.raises(ValueError):
        rough.z[0, 0] = 1.0                      # read-only copies
    z_in = z.copy()
    GridTerrain(x, y, z_in)
    np.testing.assert_array_equal(z_in, z)       # the caller's array is untouched
    assert GridTerrain(x, y, z).source == "grid"


def test_integer_heights_are_accepted():
    x, y = _axes(5, 6)
    ter = GridTerrain(x, y, np.arange(30, dtype=np.int16).reshape(6, 5))
    np.testing.assert_allclose(ter.height([x[2], y[3]]), 17.0, rtol=1e-12, atol=1e-12)


# -------------------------------------------------------------------- off the map
def test_inside():
    ter = _grid_of(_plane)
    x0, x1, y0, y1 = ter.extent
    xy = np.array([[x0, y0], [x1, y1], [x0 - 1e-9, y0], [x1, y1 + 1.0], [np.nan, y0],
                   [0.5 * (x0 + x1), 0.5 * (y0 + y1)]])
    np.testing.assert_array_equal(ter.inside(xy), [True, True, False, False, False, True])
    assert ter.inside(xy.reshape(2, 3, 2)).shape == (2, 3)


def test_clamp_evaluates_at_the_nearest_map_point_with_zero_normal_derivatives():
    x, y, z = _rough_heights()
    ter = GridTerrain(x, y, z)                   # default policy
    x0, x1, y0, y1 = ter.extent
    pts = np.array([[x0 - 500.0, 0.5 * (y0 + y1)],   # west of the map: x clipped
                    [0.3 * x0 + 0.7 * x1, y1 + 80.0],  # north: y clipped
                    [x1 + 1.0, y0 - 1.0],            # south-east corner: both clipped
                    [0.5 * (x0 + x1), 0.5 * (y0 + y1)]])  # inside
    clipped = np.column_stack([np.clip(pts[:, 0], x0, x1), np.clip(pts[:, 1], y0, y1)])
    h, g, H = ter.evaluate(pts, order=2)
    hc, gc, Hc = ter.evaluate(clipped, order=2)
    np.testing.assert_allclose(h, hc, rtol=1e-15, atol=0)
    mask = np.array([[0, 1], [1, 0], [0, 0], [1, 1]], dtype=bool)   # axes kept
    np.testing.assert_allclose(g, np.where(mask, gc, 0.0), rtol=1e-15, atol=0)
    Hmask = mask[:, :, None] & mask[:, None, :]
    np.testing.assert_allclose(H, np.where(Hmask, Hc, 0.0), rtol=1e-15, atol=0)
    # the clamped height is continuous at the edge, and its x-derivative is FD-consistent
    west = np.array([[x0 - 1e-3, 1500.0], [x0 - 2e-3, 1500.0]])
    np.testing.assert_allclose(ter.height(west), ter.height([[x0, 1500.0]] * 2),
                               rtol=1e-15, atol=0)


def test_raise_policy_names_count_and_first_point():
    x, y, z = _rough_heights()
    ter = GridTerrain(x, y, z, off_map="raise")
    pts = np.array([[0.0, 1500.0], [x[-1] + 10.0, 1500.0], [0.0, y[0] - 3.0]])
    with pytest.raises(OffMapError, match=r"2 of 3 point\(s\) lie off the map.*point 1 at "
                                          r"\(320, 1500\)"):
        ter.height(pts)
    ter.height(pts[:1])                          # on the map: fine
    ter.height([x[-1], y[-1]])                   # the boundary is on the map


def test_nan_policy_and_nan_inputs():
    x, y, z = _rough_heights()
    ter = GridTerrain(x, y, z, off_map="nan")
    pts = np.array([[0.0, 1500.0], [x[-1] + 10.0, 1500.0], [np.nan, 1500.0]])
    h, g, H = ter.evaluate(pts, order=2)
    assert np.isfinite(h[0]) and np.all(np.isfinite(g[0])) and np.all(np.isfinite(H[0]))
    assert np.all(np.isnan(h[1:])) and np.all(np.isnan(g[1:])) and np.all(np.isnan(H[1:]))
    for policy in ("clamp", "raise"):            # NaN in, NaN out, whatever the policy
        h, g, H = ter.with_off_map(policy).evaluate(pts[[0, 2]], order=2)
        assert np.isfinite(h[0]) and np.isnan(h[1])
        assert np.all(np.isnan(g[1])) and np.all(np.isnan(H[1]))


def test_with_off_map_shares_the_fit_and_leaves_the_original():
    x, y, z = _rough_heights()
    ter = GridTerrain(x, y, z)
    strict = ter.with_off_map("raise")
    assert strict.off_map == "raise" and ter.off_map == "clamp"
    assert strict._coef is ter._coef
    with pytest.raises(ParameterError, match="'clamp', 'raise', 'nan'"):
        ter.with_off_map("wrap")


# ------------------------------------------------------------------- bad input
_x, _y = _axes(6, 5)
_z = np.zeros((5, 6))
_zhole = _z.copy()
_zhole[3, 4] = np.nan
_zhole[4, 0] = np.nan


@pytest.mark.parametrize("kwargs, exc, match", [
    (dict(x=_x[::-1], y=_y, z=_z), TerrainError, r"x must be strictly increasing"),
    (dict(x=_x, y=np.r_[_y[:2], _y[1], _y[3:]], z=_z), TerrainError,
     r"y must be strictly increasing"),
    (dict(x=np.r_[_x[:5], _x[5] + 1.0], y=_y, z=_z), TerrainError,
     r"x must be regularly spaced"),
    (dict(x=_x, y=_y, z=_z.T), ShapeError, r"z must have shape \(ny, nx\) = \(5, 6\).*transposed"),
    (dict(x=_x, y=_y, z=np.zeros((5, 5))), ShapeError, r"z must have shape"),
    (dict(x=_x, y=_y, z=np.zeros(30)), ShapeError, r"z must have shape"),
    (dict(x=_x, y=_y, z=_zhole), TerrainError,
     r"2 missing .* row 3, column 4 \(x = -230, y = 1335\)"),
    (dict(x=_x[:3], y=_y, z=_z[:, :3]), TerrainError, r"x must have at least 4 nodes; got 3"),
    (dict(x=_x, y=_y[:2], z=_z[:2]), TerrainError, r"y must have at least 4 nodes"),
    (dict(x=np.zeros((6, 1)), y=_y, z=_z), ShapeError, r"x must have shape"),
    (dict(x=np.r_[_x[:5], np.inf], y=_y, z=_z), ShapeError, r"x must be finite"),
    (dict(x=_x, y=_y, z=_z, off_map="wrap"), ParameterError,
     r"off_map must be one of 'clamp', 'raise', 'nan'; got 'wrap'"),
    (dict(x=_x, y=_y, z="heights"), ShapeError, r"z must be a numeric array"),
])
def test_bad_construction_input(kwargs, exc, match):
    with pytest.raises(exc, match=match):
        GridTerrain(**kwargs)


def test_errors_are_value_errors():
    with pytest.raises(ValueError):
        GridTerrain(_x[::-1], _y, _z)
    with pytest.raises(ValueError):
        GridTerrain(_x, _y, _z, off_map="wrap").height([0.0, 0.0])


# ------------------------------------------------------------------- third derivatives
def test_third_derivatives_match_central_differences_inside_cells(rough):
    rng = np.random.default_rng(11)
    x, y = rough.x, rough.y
    i = rng.integers(1, x.size - 2, 40)
    j = rng.integers(1, y.size - 2, 40)
    # away from cell edges, where the (piecewise) third derivative jumps
    xy = np.column_stack([x[i] + rng.uniform(0.2, 0.8, 40) * DX,
                          y[j] + rng.uniform(0.2, 0.8, 40) * DY])
    T = rough.third_derivatives(xy)
    fd = _fd(rough.hessian, xy, (1e-4 * DX, 1e-4 * DY))
    np.testing.assert_allclose(T, fd, rtol=0, atol=1e-6 * np.abs(fd).max())
    np.testing.assert_allclose(T, np.swapaxes(T, 1, 3), rtol=0, atol=0)
    assert rough.has_third_derivatives


def test_third_derivatives_same_on_the_memory_lean_path(rough):
    lean = GridTerrain(rough.x, rough.y, rough.z)
    lean._table = None                     # force the coefficient-gather path
    xy = _random_points(np.random.default_rng(12), 50, rough)
    np.testing.assert_allclose(lean.third_derivatives(xy), rough.third_derivatives(xy),
                               rtol=1e-9, atol=1e-18)


def test_third_derivatives_follow_the_off_map_policy(rough):
    x0, x1, y0, y1 = rough.extent
    off = np.array([[x1 + 50.0, 0.5 * (y0 + y1)]])
    T = rough.third_derivatives(off)
    assert np.all(T[0, 0] == 0.0) and np.all(T[0, :, 0] == 0.0)   # clipped in x
    assert np.isfinite(T).all()
    assert np.isnan(rough.with_off_map("nan").third_derivatives(off)).all()
    with pytest.raises(OffMapError):
        rough.with_off_map("raise").third_derivatives(off)
