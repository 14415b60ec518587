"""Geo-referenced rasters (rasterio + pyproj): CRS, local frame, units, voids, windows, lon/lat."""

import json

import numpy as np
import pytest

rasterio = pytest.importorskip("rasterio")
pyproj = pytest.importorskip("pyproj")
from rasterio.transform import from_origin  # noqa: E402

from sqp_tan import geo, raster  # noqa: E402
from sqp_tan.campaign.scenario import Scenario, load_scenario  # noqa: E402
from sqp_tan.errors import ParameterError, TerrainFileError  # noqa: E402
from sqp_tan.world.terrain_io import load_terrain  # noqa: E402

pytestmark = pytest.mark.geo

LONC, LATC = -84.25, 36.30          # in UTM zone 16N
D = 1.0 / 1200.0                    # 3 arc-seconds


def _h(lon, lat):
    """A smooth analytic height field of lon/lat (m)."""
    e = (lon - LONC) * 111320.0 * np.cos(np.radians(LATC))
    n = (lat - LATC) * 110540.0
    return 300.0 + 40.0 * np.sin(2 * np.pi * e / 3000.0) * np.cos(2 * np.pi * n / 4000.0) \
        + 0.01 * e


def _write(path, crs, transform, shape, lonlat_of=None, z=None, nodata=None):
    rows, cols = shape
    if z is None:
        c, r = np.meshgrid(np.arange(cols) + 0.5, np.arange(rows) + 0.5)
        X = transform.c + transform.a * c
        Y = transform.f + transform.e * r
        z = _h(*lonlat_of(np.asarray(X), np.asarray(Y)))
    kw = {} if nodata is None else {"nodata": nodata}
    with rasterio.open(path, "w", driver="GTiff", height=rows, width=cols, count=1,
                       dtype="float64", crs=crs, transform=transform, **kw) as dst:
        dst.write(z, 1)
    return path


def _lonlat_tif(path, shape=(120, 144)):
    return _write(path, "EPSG:4326", from_origin(LONC - 0.06, LATC + 0.05, D, D), shape,
                  lambda X, Y: (X, Y))


def _utm_tif(path, shape=(180, 180), cell=60.0):
    fw = pyproj.Transformer.from_crs("EPSG:4326", "EPSG:32616", always_xy=True)
    back = pyproj.Transformer.from_crs("EPSG:32616", "EPSG:4326", always_xy=True)
    e0, n0 = fw.transform(LONC - 0.06, LATC + 0.05)
    return _write(path, "EPSG:32616", from_origin(e0, n0, cell, cell), shape,
                  lambda X, Y: back.transform(X, Y))


# ---------------------------------------------------------------------- CRS round trip
def test_lonlat_and_utm_geotiffs_give_the_same_heights_at_the_same_lonlat(tmp_path):
    a = load_terrain(_lonlat_tif(tmp_path / "ll.tif"))
    b = load_terrain(_utm_tif(tmp_path / "utm.tif"))
    assert a.georef.crs == "EPSG:4326" and b.georef.crs == "EPSG:32616"
    for ter in (a, b):
        fr = ter.georef.frame
        assert ter.georef.units == "from the CRS"
        assert abs(fr.lon0 - LONC) < 0.01 and abs(fr.lat0 - LATC) < 0.01
        x0, x1, y0, y1 = ter.extent                    # centred on the map
        assert abs(x0 + x1) < 0.02 * (x1 - x0) and abs(y0 + y1) < 0.02 * (y1 - y0)
    # the lon/lat raster's cells become metres: 3" = 74.85 m east, 92.47 m north here (WGS 84)
    np.testing.assert_allclose(a.spacing, (74.85, 92.47), rtol=3e-4)
    rng = np.random.default_rng(13)
    lon = rng.uniform(LONC - 0.03, LONC + 0.03, 400)
    lat = rng.uniform(LATC - 0.025, LATC + 0.025, 400)
    ha = a.height(a.georef.frame.to_local(lon, lat).T)
    hb = b.height(b.georef.frame.to_local(lon, lat).T)
    # interpolation error only (a one-pixel frame error would be ~6 m here)
    np.testing.assert_allclose(ha, _h(lon, lat), rtol=0, atol=0.01)
    np.testing.assert_allclose(hb, _h(lon, lat), rtol=0, atol=0.01)
    np.testing.assert_allclose(ha, hb, rtol=0, atol=0.01)


def test_local_frame_round_trip_and_distances():
    fr = geo.LocalFrame(lon0=LONC, lat0=LATC)
    assert fr.to_dict()["projection"].startswith("azimuthal equidistant")
    np.testing.assert_allclose(fr.to_local(LONC, LATC), [0.0, 0.0], atol=1e-6)
    lon, lat = LONC + 0.2, LATC - 0.1
    x, y = fr.to_local(lon, lat)
    dist = pyproj.Geod(ellps="WGS84").inv(LONC, LATC, lon, lat)[2]
    np.testing.assert_allclose(np.hypot(x, y), dist, rtol=1e-9)   # exact from the centre
    np.testing.assert_allclose(fr.to_lonlat(x, y), [lon, lat], rtol=0, atol=1e-9)
    with pytest.raises(ParameterError, match="lat0"):
        geo.LocalFrame(lon0=0.0, lat0=95.0)


# ---------------------------------------------------------------------- units
def test_degree_asc_without_crs_is_refused(tmp_path):
    path = tmp_path / "deg.asc"
    z = np.add.outer(np.arange(6.0), np.arange(7.0))
    head = f"ncols 7\nnrows 6\nxllcorner {LONC}\nyllcorner {LATC}\ncellsize {D!r}\n"
    path.write_text(head + "\n".join(" ".join(f"{v:g}" for v in row) for row in z) + "\n")
    with pytest.raises(TerrainFileError, match=r"looks like longitude/latitude.*no deg\.prj.*"
                                                r"units='m'"):
        load_terrain(path)
    np.testing.assert_allclose(load_terrain(path, units="m").spacing, (D, D), rtol=1e-9)
    # with a .prj sidecar it is read through rasterio in the local frame
    path.with_suffix(".prj").write_text(pyproj.CRS("EPSG:4326").to_wkt("WKT1_ESRI"))
    ter = load_terrain(path)
    assert ter.georef.crs in ("EPSG:4326", "OGC:CRS84")      # WGS 84 lon/lat either way
    np.testing.assert_allclose(ter.spacing, (74.85, 92.47), rtol=3e-4)


def test_raster_without_crs_needs_stated_units(tmp_path):
    z = np.add.outer(np.arange(8.0), np.arange(9.0)) * 3.0
    path = _write(tmp_path / "nocrs.tif", None, from_origin(1000.0, 2000.0, 10.0, 10.0),
                  z.shape, z=z)
    with pytest.raises(TerrainFileError, match="no coordinate reference system.*units='m'"):
        load_terrain(path)
    ter = load_terrain(path, units="m")
    assert ter.georef.frame is None and ter.georef.units.startswith("metres, stated")
    np.testing.assert_allclose(ter.x, 1005.0 + 10.0 * np.arange(9))
    np.testing.assert_allclose(ter.y, 1925.0 + 10.0 * np.arange(8))
    np.testing.assert_allclose(ter.z, z[::-1])
    # or the CRS is stated: then the grid goes into the local frame
    assert load_terrain(path, crs="EPSG:32616").georef.crs == "EPSG:32616"
    with pytest.raises(ParameterError, match="drop units"):
        load_terrain(_utm_tif(tmp_path / "u.tif"), units="m")


def test_tiff_without_any_georeferencing_needs_cellsize(tmp_path):
    z = np.add.outer(np.arange(6.0), np.arange(5.0))
    path = tmp_path / "plain.tif"
    with rasterio.open(path, "w", driver="GTiff", height=6, width=5, count=1,
                       dtype="float64") as dst:
        dst.write(z, 1)
    with pytest.raises(TerrainFileError, match="no georeferencing.*cellsize="):
        load_terrain(path)
    with pytest.raises(TerrainFileError, match="crs= alone cannot place"):
        load_terrain(path, crs="EPSG:32616")
    ter = load_terrain(path, cellsize=25.0, origin=(100.0, 200.0))
    np.testing.assert_allclose(ter.x, 100.0 + 25.0 * np.arange(5))
    np.testing.assert_allclose(ter.z, z[::-1])


# ---------------------------------------------------------------------- voids
def _plane_with_voids(tmp_path, voids, name="void.tif"):
    rows, cols = 40, 50
    c, r = np.meshgrid(np.arange(cols), np.arange(rows))
    z = 200.0 + 0.3 * c - 0.2 * r + 0.01 * c * r      # bilinear: harmonic too
    truth = z.copy()
    z = z.copy()
    for sl in voids:
        z[sl] = -9999.0
    path = _write(tmp_path / name, None, from_origin(0.0, 400.0, 10.0, 10.0), z.shape, z=z,
                  nodata=-9999.0)
    return path, truth


def test_small_voids_are_filled_harmonically_and_large_ones_refused(tmp_path):
    path, truth = _plane_with_voids(
        tmp_path, [np.s_[10:14, 20:26], np.s_[0:2, 0:3], np.s_[39, 49]])
    ter = load_terrain(path, units="m")
    assert ter.georef.voids_filled == 24 + 6 + 1
    assert np.isfinite(ter.z).all()
    # away from the map edge the harmonic fill reproduces a harmonic (here bilinear)
    # surface exactly; at the edge (no-flux boundary) it stays within the neighbours' range
    zf = ter.z[::-1]
    np.testing.assert_allclose(zf[10:14, 20:26], truth[10:14, 20:26], rtol=0, atol=1e-9)
    np.testing.assert_allclose(zf[3:39, 3:49], truth[3:39, 3:49], rtol=0, atol=1e-9)
    assert truth[0:3, 0:4].min() <= zf[0:2, 0:3].min() <= zf[0:2, 0:3].max() \
        <= truth[0:3, 0:4].max()
    with pytest.raises(TerrainFileError, match=r"a void of 24 connected cells.*max_void_cells "
                                                r"= 20"):
        load_terrain(path, units="m", max_void_cells=20)
    with pytest.raises(TerrainFileError, match=r"31 of 2000 cells are voids"):
        load_terrain(path, units="m", voids="refuse")
    with pytest.raises(ParameterError, match="voids must be one of"):
        raster.fill_voids(truth, truth < 0, policy="ignore")


def test_void_on_the_flight_line_never_reaches_filter_or_planner(tmp_path):
    from sqp_tan.loop.closed_loop import run_closed_loop

    # a rough UTM map with a void across the straight line from start to target
    rows = cols = 120
    cell = 60.0
    c, r = np.meshgrid(np.arange(cols) * cell, np.arange(rows) * cell)
    z = 300.0 + 25.0 * np.sin(c / 400.0) * np.cos(r / 500.0) + 15.0 * np.sin((c + r) / 300.0)
    z[55:65, 50:58] = np.nan                                     # 80 cells on the line
    fw = pyproj.Transformer.from_crs("EPSG:4326", "EPSG:32616", always_xy=True)
    e0, n0 = fw.transform(LONC - 0.04, LATC + 0.03)
    path = _write(tmp_path / "void_line.tif", "EPSG:32616", from_origin(e0, n0, cell, cell),
                  z.shape, z=z)
    ter = load_terrain(path)
    assert ter.georef.voids_filled == 80 and np.isfinite(ter.z).all()
    sc = load_scenario(None, terrain=str(path), start=(-2500.0, 0.0), target_xy=(2500.0, 0.0),
                       T=4, N=300, Ns=12, runs=1, scp_max_iter=5)
    res = run_closed_loop(sc, "fisher", rng=5)
    assert np.isfinite(res.x_est).all() and np.isfinite(res.u).all()
    assert res.events["measurement_skipped"] == 0
    # the flight line crosses the filled void
    vx, vy = ter.georef.frame.to_local(*pyproj.Transformer.from_crs(
        "EPSG:32616", "EPSG:4326", always_xy=True).transform(e0 + 54 * cell, n0 - 60 * cell))
    assert -2500.0 < vx < 2500.0 and abs(vy) < 400.0


# ---------------------------------------------------------------------- windows
def test_windowed_read_matches_the_whole_raster_inside_the_window(tmp_path):
    path = _utm_tif(tmp_path / "big.tif", shape=(300, 300), cell=40.0)
    whole = load_terrain(path)
    win = (-2000.0, 1500.0, -1000.0, 2500.0)
    part = load_terrain(path, window=win)
    r0, c0, nr, nc = part.georef.window
    assert nr * nc < 0.2 * 300 * 300 and part.georef.shape == (300, 300)
    assert part.georef.frame == whole.georef.frame                 # the file's frame
    x0, x1, y0, y1 = part.extent
    assert x0 <= win[0] and x1 >= win[1] and y0 <= win[2] and y1 >= win[3]
    assert x1 - x0 < win[1] - win[0] + 600 and y1 - y0 < win[3] - win[2] + 600
    rng = np.random.default_rng(17)
    xy = np.column_stack([rng.uniform(win[0], win[1], 300), rng.uniform(win[2], win[3], 300)])
    np.testing.assert_allclose(part.height(xy), whole.height(xy), rtol=0, atol=0.01)
    with pytest.raises(TerrainFileError, match="off the raster"):
        load_terrain(path, window=(1e6, 1.1e6, 0.0, 1e5))


def test_flight_window_covers_prior_reach_and_target():
    sc = Scenario.default()
    w = geo.flight_window(sc.m0, sc.P0, sc.target, sc.u_max, sc.T * sc.dt, margin=0.0,
                          nsigma=0.0)
    tf = sc.T * sc.dt
    reach = 0.5 * sc.u_max * tf**2
    # west: the slowest start (v = 50 m/s) braking all the way, 50 T dt - reach
    np.testing.assert_allclose(w, (sc.m0[3] * tf - reach, sc.m0[3] * tf + reach, -reach, reach))
    w5 = geo.flight_window(sc.m0, sc.P0, sc.target, sc.u_max, tf)
    assert w5[0] < w[0] - 2000 - 5 * 300 + 1 and w5[1] > w[1] + 2000


def test_scenario_reads_only_the_flight_window_of_a_raster(tmp_path):
    path = _utm_tif(tmp_path / "tile.tif", shape=(400, 400), cell=60.0)
    sc = load_scenario(None, terrain=str(path), start=(-1000.0, 0.0), target_xy=(1000.0, 0.0),
                       T=3, dt=10.0, u_max=1.0)
    ter = sc.terrain_model()
    r0, c0, nr, nc = ter.georef.window
    assert nr < 400 and nc < 400
    w = geo.terrain_window(sc)
    assert ter.extent[0] <= w[0] and ter.extent[1] >= w[1]


# ---------------------------------------------------------------------- lon/lat flights
def test_start_and_target_in_lonlat(tmp_path):
    path = str(_utm_tif(tmp_path / "m.tif"))
    frame = raster.raster_frame(path)
    s_ll, t_ll = (LONC - 0.02, LATC + 0.01), (LONC + 0.02, LATC - 0.01)
    sc = load_scenario(None, terrain=path, start_lonlat=s_ll, target_lonlat=t_ll, T=5)
    np.testing.assert_allclose(sc.m0[:2], frame.to_local(*s_ll), atol=1e-6)
    np.testing.assert_allclose(sc.target[:2], frame.to_local(*t_ll), atol=1e-6)
    assert sc.start_lonlat == s_ll
    # TOML round trip keeps both, consistently
    toml = tmp_path / "s.toml"
    sc.to_toml(toml)
    sc2 = load_scenario(toml)
    np.testing.assert_allclose(sc2.m0, sc.m0)
    with pytest.raises(ParameterError, match="disagree"):
        Scenario(terrain=path, start_lonlat=s_ll, start=(0.0, 0.0))
    with pytest.raises(ParameterError, match="needs a geo-referenced terrain"):
        Scenario(start_lonlat=s_ll)


def test_cli_lonlat_flight_records_the_frame_in_summary(tmp_path, capsys):
    from sqp_tan.cli import main

    path = str(_utm_tif(tmp_path / "m.tif"))
    out = tmp_path / "out"
    code = main(["run", "--terrain", path, f"--start-lonlat={LONC - 0.02},{LATC}",
                 f"--target-lonlat={LONC + 0.02},{LATC}", "--T", "3", "--particles", "200",
                 "--ns", "8", "--runs", "1", "--out", str(out), "--quiet", "--no-plots"])
    assert code == 0, capsys.readouterr().err
    summ = json.loads((out / "summary.json").read_text())
    rec = summ["scenario"]["terrain_georef"]
    assert rec["crs"] == "EPSG:32616" and rec["source"] == path
    assert rec["frame"]["projection"].startswith("azimuthal equidistant")
    assert summ["scenario"]["start_lonlat"] == [LONC - 0.02, LATC]
    from sqp_tan.campaign.plots import frame_caption

    cap = frame_caption(load_terrain(path))
    assert f"lon {rec['frame']['lon0']:.5f}, lat {rec['frame']['lat0']:.5f}" in cap
    assert "EPSG:32616" in cap and frame_caption(load_terrain("default")) == ""
    # the information map of the campaign: its terrain, start, target and flown paths
    png = tmp_path / "map.png"
    assert main(["infomap", "--campaign", str(out), "--out", str(png)]) == 0
    assert png.stat().st_size > 1000
    assert main(["run", "--start-lonlat", "200,1", "--out", str(out)]) == 2
    assert "LON must be in" in capsys.readouterr().err


def test_save_terrain_geotiff_round_trip_with_a_void(tmp_path):
    lon = LONC + D * np.arange(40)
    lat = LATC + D * np.arange(30)
    z = _h(*np.meshgrid(lon, lat))
    z[12, 20] = np.nan
    path = tmp_path / "w.tif"
    raster.save_terrain_geotiff(path, lon, lat, z, "EPSG:4326")
    with rasterio.open(path) as src:
        assert src.crs.to_epsg() == 4326 and src.nodata == -9999.0
        np.testing.assert_allclose(src.xy(0, 0), (lon[0], lat[-1]), rtol=0, atol=1e-12)
    ter = load_terrain(path)
    assert ter.georef.voids_filled == 1
    pts = ter.georef.frame.to_local(lon[15:25], lat[10:15][:, None] + 0 * lon[15:25])
    np.testing.assert_allclose(ter.height(np.moveaxis(pts, 0, -1)),
                               _h(lon[15:25], lat[10:15][:, None]), rtol=0, atol=0.05)
