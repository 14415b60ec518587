"""Hostile input, round 3 (issue 27), the map items left partly open: the region the
flight covers (6), a start too high for an altimeter (7), terrain sizes judged the same
on every machine (13), rasters crossing the antimeridian (21), polar and whole-world
rasters (22). Each at its mechanism, with a variation that is not the reproducer."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from sqp_tan.campaign.runner import run_campaign
from sqp_tan.campaign.scenario import Scenario
from sqp_tan.errors import ParameterError, SqpTanWarning, TerrainFileError


def _wave(lon, lat):
    """A smooth height field of longitude (taken past 180 as it is) and latitude."""
    return 300.0 + 80.0 * np.sin(np.radians(lon) * 400.0) + 40.0 * np.cos(np.radians(lat) * 300.0)


def _geo_tif(path, rows, cols, x0, y0, step, f=_wave, crs="EPSG:4326"):
    """A north-up raster whose pixel centres hold ``f(lon, lat)`` in its own coordinates."""
    rasterio = pytest.importorskip("rasterio")
    pytest.importorskip("pyproj")
    from affine import Affine

    j, i = np.mgrid[0:rows, 0:cols]
    z = f(x0 + (i + 0.5) * step, y0 - (j + 0.5) * step)
    with rasterio.open(path, "w", driver="GTiff", height=rows, width=cols, count=1,
                       dtype="float64", crs=crs, transform=Affine(step, 0, x0, 0, -step, y0)
                       ) as dst:
        dst.write(z, 1)
    return path


def _no_package_warning():
    ctx = warnings.catch_warnings()
    ctx.__enter__()
    warnings.simplefilter("error", SqpTanWarning)
    return ctx


# ----------------------------------------------------------------------------- item 21
@pytest.mark.parametrize("x0", [179.85, -180.15])       # stored east of 180, or west of -180
def test_an_antimeridian_raster_is_read_on_both_sides(x0, tmp_path):
    from sqp_tan.world.terrain_io import load_terrain

    tif = _geo_tif(tmp_path / "anti.tif", 60, 60, x0, -16.85, 0.005)
    ter = load_terrain(tif)
    frame = ter.georef.frame
    centre = x0 + 0.15                                    # 180 or -180: the antimeridian
    for d in (-0.12, -0.02, 0.02, 0.12):                  # both sides of it
        lon = centre + d
        xy = frame.to_local((lon + 180.0) % 360.0 - 180.0, -17.0)
        assert float(ter.height(xy)) == pytest.approx(float(_wave(lon, -17.0)), abs=0.05)
    # the windowed read keeps both sides: what a placed flight reads
    part = load_terrain(tif, window=(-3000.0, 3000.0, -1000.0, 1000.0))
    assert part.extent[0] < -3000.0 and part.extent[1] > 3000.0
    xy = np.array([[-2500.0, 0.0], [2500.0, 500.0]])
    np.testing.assert_allclose(part.height(xy), ter.height(xy), atol=0.01)


def test_a_flight_across_the_antimeridian_is_placed_and_flown(tmp_path):
    """The reproducer: a lon/lat start east of 180 and a metric target east of it."""
    from sqp_tan.campaign.scenario import load_scenario

    tif = _geo_tif(tmp_path / "anti.tif", 60, 60, 179.85, -16.85, 0.005)
    sc = load_scenario(None, terrain=str(tif), start_lonlat=(-179.97, -17.0),
                       target_xy=(12000.0, 0.0), T=3, N=100, Ns=5, runs=1)
    assert 3000.0 < sc.m0[0] < 3400.0                      # 0.03 deg east of the centre
    ter = sc.terrain_model()
    assert ter.extent[1] > 12000.0                         # the east half was read
    placed = load_scenario(None, terrain=str(tif), T=3)    # automatic start and target
    assert placed.target[0] > 10000.0


# ----------------------------------------------------------------------------- item 22
@pytest.mark.parametrize("rows, cols, x0, y0, step", [
    (200, 200, 10.0, 90.0, 0.005),       # the reproducer: touching the north pole
    (200, 200, 10.0, -89.0, 0.005),      # the south pole
    (100, 100, -180.0, 90.0, 0.1),       # a 10-degree wedge at the pole
])
def test_a_raster_touching_a_pole_is_read(rows, cols, x0, y0, step, tmp_path):
    from sqp_tan.world.terrain_io import load_terrain

    tif = _geo_tif(tmp_path / "polar.tif", rows, cols, x0, y0, step)
    with pytest.warns(SqpTanWarning, match=r"largest north-up rectangle inside the raster's "
                                           r"footprint.*meridians converge"):
        ter = load_terrain(tif)
    assert min(ter.z.shape) >= 50
    rng = np.random.default_rng(22)
    x0_, x1_, y0_, y1_ = ter.extent
    xy = np.column_stack([rng.uniform(x0_, x1_, 50), rng.uniform(y0_, y1_, 50)])
    lon, lat = ter.georef.frame.to_lonlat(xy[:, 0], xy[:, 1])
    lon = np.where(lon < x0, lon + 360.0, lon)
    assert np.all((lat > y0 - rows * step) & (lat < y0))    # every node on the raster
    np.testing.assert_allclose(ter.height(xy), _wave(lon, lat), atol=0.5)


def test_a_whole_world_raster_is_read_within_the_frames_reach(tmp_path):
    from sqp_tan.world.raster_resample import FRAME_MAX_REACH_M
    from sqp_tan.world.terrain_io import load_terrain

    tif = _geo_tif(tmp_path / "world.tif", 180, 360, -180.0, 90.0, 1.0,
                   f=lambda lon, lat: 500.0 + 3.0 * lon + 2.0 * lat)
    with pytest.warns(SqpTanWarning, match=r"reaches beyond 1000 km of its centre"):
        ter = load_terrain(tif)
    x0, x1, y0, y1 = ter.extent
    assert np.hypot(max(-x0, x1), max(-y0, y1)) <= FRAME_MAX_REACH_M
    assert min(ter.z.shape) >= 4
    assert float(ter.height(np.zeros(2))) == pytest.approx(500.0, abs=2.0)


def test_an_ordinary_tile_keeps_its_edge_box_silently(tmp_path):
    from sqp_tan.world.terrain_io import load_terrain

    tif = _geo_tif(tmp_path / "tile.tif", 80, 90, -84.0, 36.0, 0.001)
    ctx = _no_package_warning()
    try:
        ter = load_terrain(tif)
    finally:
        ctx.__exit__(None, None, None)
    assert ter.z.shape == (79, 89)


@pytest.mark.parametrize("rows, cols, x0, y0, step, crs", [
    (4, 4, 5e5, 4e6, 30.0, "EPSG:32617"),      # the smallest raster accepted, projected
    (4, 4, -84.0, 36.0, 0.001, "EPSG:4326"),   # and geographic: its meridians converge
    (4, 40, -84.0, -36.0, 0.001, "EPSG:4326"),
    (40, 4, 10.0, 70.0, 0.01, "EPSG:4326"),
])
def test_a_small_raster_with_a_crs_keeps_4_nodes_an_axis(rows, cols, x0, y0, step, crs,
                                                         tmp_path):
    """The reproducer's other half: a raster of 4 pixels an axis lost one in resampling
    (its footprint's edges are a fraction of a pixel inside 3 pixel steps) and was
    refused as "too small"."""
    from sqp_tan.world.terrain_io import load_terrain

    f = lambda a, b: 100.0 + 0.0 * a + 0.0 * b  # noqa: E731
    tif = _geo_tif(tmp_path / "small.tif", rows, cols, x0, y0, step, f=f, crs=crs)
    ter = load_terrain(tif)
    assert min(ter.z.shape) == 4 and max(ter.z.shape) >= 4
    np.testing.assert_allclose(ter.z, 100.0)


# ----------------------------------------------------------------------------- item 13
def test_the_terrain_size_limit_is_the_same_on_every_machine(tmp_path, monkeypatch):
    import sqp_tan._validation as val
    import sqp_tan.world.raster_resample as rr
    from sqp_tan.world.terrain_io import load_terrain

    tif = _geo_tif(tmp_path / "utm.tif", 120, 100, 5e5, 4e6, 30.0,
                   f=lambda x, y: 100.0 + 0.01 * (x - 5e5) + 0.02 * (y - 4e6), crs="EPSG:32617")
    monkeypatch.setattr(val, "available_memory", lambda: 10 ** 15)   # a huge machine
    monkeypatch.setattr(rr, "MAX_TERRAIN_NODES", 5000)
    with pytest.raises(ParameterError, match=r"utm\.tif: reading 100 x 120 pixels .* needs "
                                             r"about .* GB of memory \(1\.2e\+04 nodes\), more "
                                             r"than the 5e\+03 nodes"):
        load_terrain(tif)
    # a window under the limit is read; its resampled grid is judged by the same rule
    ter = load_terrain(tif, window=(-600.0, 600.0, -600.0, 600.0))
    assert ter.z.size <= 5000
    monkeypatch.setattr(rr, "MAX_TERRAIN_NODES", 10 ** 8)
    monkeypatch.setattr(val, "available_memory", lambda: 10 ** 3)     # a tiny machine
    with pytest.warns(SqpTanWarning, match="available now; it may run out of memory"):
        load_terrain(tif)


def test_running_out_of_memory_while_reading_names_the_file(tmp_path, monkeypatch):
    import sqp_tan.world.raster as raster
    from sqp_tan.world.terrain_io import load_terrain

    tif = _geo_tif(tmp_path / "utm.tif", 40, 40, 5e5, 4e6, 30.0,
                   f=lambda x, y: 100.0 + 0.01 * (x - 5e5), crs="EPSG:32617")

    def no_memory(*a, **k):
        raise MemoryError()

    monkeypatch.setattr(raster, "resample_to_frame", no_memory)
    with pytest.raises(TerrainFileError, match=r"utm\.tif: ran out of memory while reading "
                                               r"and resampling the raster .*--start and "
                                               r"--target"):
        load_terrain(tif)


def test_the_void_mask_growth_is_judged_by_the_same_limit(tmp_path, monkeypatch):
    import sqp_tan.world.raster_resample as rr
    from sqp_tan.world.terrain_io import load_terrain

    rasterio = pytest.importorskip("rasterio")
    from affine import Affine

    z = 300.0 + 0.01 * np.arange(200 * 200, dtype="float64").reshape(200, 200)
    z[90:110, 90:110] = -9999.0
    p = tmp_path / "void.tif"
    with rasterio.open(p, "w", driver="GTiff", height=200, width=200, count=1,
                       dtype="float64", crs="EPSG:32617", nodata=-9999.0,
                       transform=Affine(30.0, 0, 5e5, 0, -30.0, 4e6)) as dst:
        dst.write(z, 1)
    monkeypatch.setattr(rr, "MAX_TERRAIN_NODES", 9000)    # the window, not its growth
    with pytest.raises(ParameterError, match=r"reading the voids around the window"):
        load_terrain(p, window=(-1200.0, 0.0, -1200.0, 0.0))


# ----------------------------------------------------------------------------- item 7
def _map(tmp_path, width=2000.0, height=2000.0, base=100.0):
    from sqp_tan.world.grid_files import save_terrain_npz

    x = np.linspace(0.0, width, 21)
    y = np.linspace(0.0, height, 21)
    X, Y = np.meshgrid(x, y)
    z = base + 20.0 * np.sin(X / 300.0) * np.cos(Y / 400.0)
    save_terrain_npz(tmp_path / "map.npz", x, y, z)
    return str(tmp_path / "map.npz")


@pytest.mark.parametrize("clearance", [15000.5, 1e5, 1e7])
def test_a_start_beyond_an_altimeters_range_is_refused(clearance, tmp_path):
    terrain = _map(tmp_path)
    sc = Scenario.default(T=2, N=30, Ns=5, runs=1, terrain=terrain)
    sc = sc.placed_on(sc.terrain_model())
    m0 = np.array(sc.m0)
    ground = float(sc.terrain_model().height(m0[:2]).ravel()[0])
    m0[2] = ground + clearance
    with pytest.raises(ParameterError, match=r"m0 starts .* m above the ground .*beyond the "
                                             r"range of an altimeter.*read to about 15000 m"):
        run_campaign(sc.replace(m0=m0), "straight", tmp_path / "o", progress=False)
    assert not (tmp_path / "o").exists()
    m0[2] = ground + 14999.0
    sc.replace(m0=m0).check_on_map()                   # within range: a flight


def test_the_altimeter_range_holds_on_an_analytic_map_and_the_cli(tmp_path, capsys):
    from sqp_tan import cli

    sc = Scenario.default(T=2, N=30, Ns=5, runs=1)
    m0 = np.array(sc.m0)
    m0[2] = 40000.0
    with pytest.raises(ParameterError, match="beyond the range of an altimeter"):
        sc.replace(m0=m0).check_on_map()
    toml = tmp_path / "high.toml"
    toml.write_text("m0 = [0.0, 0.0, 40000.0, 50.0, 0.0, 0.0]\nT = 2\n")
    code = cli.main(["run", "--config", str(toml), "--particles", "30", "--ns", "5", "--runs",
                     "1", "--out", str(tmp_path / "o"), "-q", "--no-plots"])
    err = capsys.readouterr().err
    assert code == 2 and "beyond the range of an altimeter" in err, err
    assert len(err.strip().splitlines()) == 1


# ----------------------------------------------------------------------------- item 6
def test_a_flight_mostly_off_the_map_is_refused(tmp_path):
    """Wider than the prior (so the old check passes), but the flight runs along its
    southern edge: more than half of the region it covers is off the map."""
    terrain = _map(tmp_path, width=4000.0, height=2000.0)
    P0 = np.diag([900.0 ** 2, 900.0 ** 2, 400.0, 4.0, 4.0, 0.25])
    sc = Scenario.default(T=3, N=30, Ns=5, runs=1, terrain=terrain, P0=P0,
                          start=(100.0, 50.0), target_xy=(3900.0, 50.0))
    assert 2 * 900.0 < 2000.0
    with pytest.raises(ParameterError, match=r"\d+% of the region the flight covers .* lies "
                                             r"off the map .*no information; use a larger map"):
        run_campaign(sc, "straight", tmp_path / "o", progress=False)
    assert not (tmp_path / "o").exists()


def test_a_flight_partly_off_the_map_is_warned_about(tmp_path):
    terrain = _map(tmp_path, width=4000.0, height=2000.0)
    P0 = np.diag([300.0 ** 2, 300.0 ** 2, 400.0, 4.0, 4.0, 0.25])
    sc = Scenario.default(T=3, N=30, Ns=5, runs=1, terrain=terrain, P0=P0,
                          start=(100.0, 150.0), target_xy=(3900.0, 150.0))
    with pytest.warns(SqpTanWarning, match=r"of the region the flight covers .* lies off the "
                                           r"map"):
        sc.check_on_map()
    inside = sc.replace(start=(400.0, 1000.0), target_xy=(3600.0, 1000.0))
    ctx = _no_package_warning()
    try:
        inside.check_on_map()                       # well inside: silent
    finally:
        ctx.__exit__(None, None, None)


def test_the_region_grows_with_the_velocity_spread():
    from sqp_tan.campaign.map_checks import flown_region, off_map_share

    sc = Scenario.default(T=10, dt=10.0, start=(0.0, 0.0), target_xy=(1000.0, 0.0),
                          P0=np.diag([100.0 ** 2, 100.0 ** 2, 400.0, 5.0 ** 2, 5.0 ** 2, 0.25]))
    centre, half = flown_region(sc)
    np.testing.assert_allclose(centre[[0, -1]], [[0.0, 0.0], [1000.0, 0.0]])
    np.testing.assert_allclose(half[0], [100.0, 100.0])
    np.testing.assert_allclose(half[-1], np.hypot(100.0, 5.0 * 100.0) * np.ones(2))
    assert off_map_share(centre, half, (-1e5, 1e5, -1e5, 1e5)) == 0.0
    assert off_map_share(centre, half, (2e3, 3e3, 2e3, 3e3)) == 1.0
    half_map = off_map_share(np.zeros((1, 2)), np.ones((1, 2)), (0.0, 5.0, -5.0, 5.0))
    assert half_map == pytest.approx(0.5)
