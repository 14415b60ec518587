"""The information map E[grad h grad h^T] / R smoothed at a scale: closed forms and the CLI."""

import numpy as np
import pytest

import sqp_tan
from sqp_tan.errors import ParameterError
from sqp_tan.world.infomap import information_map, plot_information_map
from sqp_tan.world.terrain import PlanarTerrain, QuadraticTerrain


def test_planar_map_has_the_closed_form_information_everywhere():
    a = np.array([0.12, -0.05])
    R = 16.0
    im = sqp_tan.information_map(PlanarTerrain(slope=a, h0=50.0), R, 250.0,
                                 extent=(-2000.0, 3000.0, 0.0, 4000.0), resolution=81)
    expect = np.outer(a, a) / R                 # rank one: the slope direction only
    assert im.J.shape == (im.y.size, im.x.size, 2, 2)
    np.testing.assert_allclose(im.J, np.broadcast_to(expect, im.J.shape), rtol=1e-12, atol=0)
    np.testing.assert_allclose(im.trace, a @ a / R, rtol=1e-12)
    np.testing.assert_allclose(im.min_eig, 0.0, atol=1e-15)
    np.testing.assert_allclose(im.x[[0, -1]], (-2000.0, 3000.0))


def test_quadratic_map_matches_the_gaussian_average_in_closed_form():
    # grad h = A p + b; with p ~ N(c, s^2 I): E[g g^T] = (A c + b)(A c + b)^T + s^2 A A^T
    A = np.array([[2e-4, 5e-5], [5e-5, -1e-4]])
    b = np.array([0.05, 0.02])
    R, s = 9.0, 150.0
    im = information_map(QuadraticTerrain(A, b), R, s, extent=(0.0, 4000.0, 0.0, 3000.0),
                         resolution=201)
    XX, YY = np.meshgrid(im.x, im.y)
    inner = (XX > 4 * s) & (XX < 4000 - 4 * s) & (YY > 4 * s) & (YY < 3000 - 4 * s)
    g = np.stack([XX, YY], axis=-1) @ A.T + b
    expect = (np.einsum("...i,...j->...ij", g, g) + s**2 * A @ A.T) / R
    np.testing.assert_allclose(im.J[inner], expect[inner], rtol=2e-3, atol=0)
    # without smoothing the point value, with it strictly more (s^2 tr(A A^T) / R)
    im0 = information_map(QuadraticTerrain(A, b), R, 0.0, extent=(0.0, 4000.0, 0.0, 3000.0),
                          resolution=201)
    gain = (im.trace - im0.trace)[inner]
    np.testing.assert_allclose(gain, s**2 * np.trace(A @ A.T) / R, rtol=2e-3)


def test_bad_arguments():
    with pytest.raises(ParameterError, match="needs extent"):
        information_map(PlanarTerrain(), 1.0, 10.0)
    with pytest.raises(ParameterError, match="R must be"):
        information_map(PlanarTerrain(), -1.0, 10.0, extent=(0, 1, 0, 1))
    with pytest.raises(ParameterError, match="quantity"):
        plot_information_map(information_map(PlanarTerrain(), 1.0, 0.0, extent=(0, 10, 0, 10),
                                              resolution=5), quantity="det")


def test_gridded_map_uses_its_grid_and_draws(tmp_path):
    ter = sqp_tan.load_terrain("jacksboro")
    im = information_map(ter, 100.0, 300.0)
    assert im.x.size == ter.x.size and im.y.size == ter.y.size
    assert np.all(im.min_eig >= -1e-15) and np.all(im.min_eig <= 0.5 * im.trace + 1e-15)
    rng = np.random.default_rng(3)
    flown = {"fisher": [np.cumsum(rng.normal(size=(21, 2)) * 200, axis=0) + 15000.0]}
    fig = plot_information_map(im, tmp_path / "m.png", quantity="min-eig", start=(3000, 15000),
                               target=(27000, 15000), paths=flown, caption="a caption")
    assert (tmp_path / "m.png").stat().st_size > 1000
    assert "a caption" in [t.get_text() for t in fig.texts]


def test_cli_infomap(tmp_path, capsys):
    from sqp_tan.cli import main
    from sqp_tan.world.grid_files import save_terrain_npz

    x = np.arange(60) * 100.0
    y = np.arange(40) * 100.0
    z = 100.0 + 30.0 * np.sin(x[None, :] / 500.0) * np.cos(y[:, None] / 700.0)
    save_terrain_npz(tmp_path / "m.npz", x, y, z)
    out = tmp_path / "map.png"
    assert main(["infomap", "--terrain", str(tmp_path / "m.npz"), "--R", "25",
                 "--quantity", "min-eig", "--out", str(out)]) == 0
    assert out.stat().st_size > 1000 and "information map written" in capsys.readouterr().out
    assert main(["infomap", "--campaign", str(tmp_path / "nothing"), "--out", str(out)]) == 2
    assert "no summary.json" in capsys.readouterr().err
