"""Analytic terrains: derivatives against finite differences, shapes, registry."""

import numpy as np
import pytest

from sqp_tan import terrain as terrain_mod
from sqp_tan.errors import ShapeError, UnknownNameError
from sqp_tan.world.terrain import (
    DefaultTerrain,
    PlanarTerrain,
    QuadraticTerrain,
    named_terrain,
    register_terrain,
    terrain_names,
)

TERRAINS = {
    "default": DefaultTerrain(),
    "default_small": DefaultTerrain(centre=(100.0, -50.0), radius=300.0, amplitude=5.0, h0=0.0),
    "planar": PlanarTerrain(slope=(0.1, -0.05), h0=12.0),
    "quadratic": QuadraticTerrain(A=[[2e-4, 5e-5], [-1e-5, -3e-4]], b=(0.01, 0.02), h0=3.0),
}


def _points(rng, n=40):
    # cover the flat land and the hill region of the default map
    return np.column_stack([rng.uniform(-2000.0, 12000.0, n), rng.uniform(-3000.0, 8000.0, n)])


def _fd_gradient(fun, xy, eps):
    out = []
    for k in range(2):
        e = np.zeros(2)
        e[k] = eps
        out.append((fun(xy + e) - fun(xy - e)) / (2 * eps))
    return np.stack(out, axis=-1)


@pytest.mark.parametrize("name", sorted(TERRAINS))
def test_gradient_matches_central_differences(name):
    ter = TERRAINS[name]
    xy = _points(np.random.default_rng(1))
    g = ter.gradient(xy)
    g_fd = _fd_gradient(ter.height, xy, eps=1e-2)
    np.testing.assert_allclose(g, g_fd, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("name", sorted(TERRAINS))
def test_hessian_matches_central_differences_and_is_symmetric(name):
    ter = TERRAINS[name]
    xy = _points(np.random.default_rng(2))
    H = ter.hessian(xy)
    H_fd = _fd_gradient(ter.gradient, xy, eps=1e-2)      # H_fd[n, i, k] = d g_i / d x_k
    np.testing.assert_allclose(H, H_fd, rtol=1e-6, atol=1e-10)
    np.testing.assert_allclose(H, np.swapaxes(H, 1, 2), rtol=0, atol=1e-15)


def test_default_terrain_has_flat_land_and_hills():
    ter = DefaultTerrain()
    rng = np.random.default_rng(3)
    hills = ter.centre + rng.uniform(-800.0, 800.0, (500, 2))
    flat = np.column_stack([rng.uniform(0.0, 10000.0, 500), rng.uniform(-1000.0, 0.0, 500)])
    rms = [np.sqrt(np.mean(np.sum(ter.gradient(p) ** 2, axis=-1))) for p in (hills, flat)]
    assert rms[0] > 0.1
    assert rms[1] < 0.02


@pytest.mark.parametrize("name", sorted(TERRAINS))
@pytest.mark.parametrize("lead", [(), (7,), (3, 4)])
def test_output_shapes(name, lead):
    ter = TERRAINS[name]
    xy = np.random.default_rng(4).uniform(0.0, 5000.0, lead + (2,))
    h, g, H = ter.evaluate(xy, order=2)
    assert h.shape == lead
    assert g.shape == lead + (2,)
    assert H.shape == lead + (2, 2)
    assert ter.height(xy).shape == lead
    assert ter.gradient(xy).shape == lead + (2,)
    assert ter.hessian(xy).shape == lead + (2, 2)
    assert len(ter.evaluate(xy, order=0)) == 1
    assert len(ter.evaluate(xy, order=1)) == 2
    # the flat batch agrees with the reshaped one
    flat = ter.height(np.reshape(xy, (-1, 2)))
    np.testing.assert_allclose(np.reshape(h, -1), flat, rtol=1e-15, atol=0)


@pytest.mark.parametrize("xy", [np.zeros(3), np.zeros((5, 3)), np.zeros((2, 1)), 1.0,
                                np.zeros((0,))])
def test_bad_xy_shape_raises_shape_error(xy):
    with pytest.raises(ShapeError, match=r"shape \(\.\.\., 2\)"):
        DefaultTerrain().height(xy)


def test_bad_order_raises_shape_error():
    with pytest.raises(ShapeError, match="order"):
        PlanarTerrain().evaluate([0.0, 0.0], order=3)


def test_shape_error_is_a_value_error():
    with pytest.raises(ValueError):
        PlanarTerrain().height(np.zeros(4))


def test_unknown_name_lists_valid_names():
    with pytest.raises(UnknownNameError, match="valid: .*default") as info:
        named_terrain("no-such-map")
    for name in terrain_names():
        assert name in str(info.value)
    assert isinstance(info.value, ValueError)


def test_registry_builds_registered_factories():
    terrain_mod.TERRAINS.register("_test_plane", lambda: PlanarTerrain(slope=(1.0, 2.0)))
    try:
        assert "_test_plane" in terrain_names()
        ter = named_terrain("_test_plane")
    finally:
        terrain_mod.TERRAINS.unregister("_test_plane")
    assert "_test_plane" not in terrain_names()
    np.testing.assert_allclose(ter.gradient([0.0, 0.0]), [1.0, 2.0], rtol=0, atol=0)
    assert isinstance(named_terrain("default"), DefaultTerrain)
    np.testing.assert_allclose(named_terrain("flat").gradient([3.0, 4.0]), [0.0, 0.0],
                               rtol=0, atol=0)


def test_register_terrain_decorator_returns_factory():
    @register_terrain("_test_deco")
    def factory():
        return PlanarTerrain()

    try:
        assert callable(factory)
        assert isinstance(named_terrain("_test_deco"), PlanarTerrain)
    finally:
        terrain_mod.TERRAINS.unregister("_test_deco")


def test_default_terrain_formula_is_the_function():
    """The public description rebuilds the map's heights exactly as written."""
    ter = DefaultTerrain(centre=(400.0, -200.0), radius=900.0, amplitude=25.0, h0=30.0)
    f = ter.formula
    xy = np.random.default_rng(5).uniform(-2000.0, 2000.0, size=(50, 2))
    x, y = xy[:, 0], xy[:, 1]
    kx, ky = f["background_wavenumbers"]
    S = np.cos(xy @ f["wave_vectors"].T + f["phases"]) @ f["amplitudes"]
    q = ((x - f["centre"][0]) ** 2 + (y - f["centre"][1]) ** 2) / f["radius"] ** 2
    h = f["h0"] + f["background_amplitude"] * np.sin(kx * x) * np.cos(ky * y) \
        + np.exp(-0.5 * q * q) * S
    np.testing.assert_allclose(ter.height(xy), h, rtol=1e-13, atol=1e-10)
    f["amplitudes"][:] = 0.0                       # a copy: the map is unchanged
    assert np.any(ter.formula["amplitudes"] != 0)
