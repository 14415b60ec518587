"""CF-1.10 netCDF and GeoJSON exports of a campaign, checked by cf_xarray, xarray, json
and pyproj against the run files."""

from __future__ import annotations

import json
import re
import shutil

import numpy as np
import pytest

xr = pytest.importorskip("xarray", reason="xarray is the optional extra [analysis]")
pyproj = pytest.importorskip("pyproj")
rasterio = pytest.importorskip("rasterio")
from rasterio.transform import from_origin  # noqa: E402

from sqp_tan.campaign.analysis import open_campaign, write_netcdf  # noqa: E402
from sqp_tan.campaign.cf import StateComponent, state_layout  # noqa: E402
from sqp_tan.campaign.runner import run_campaign  # noqa: E402
from sqp_tan.campaign.scenario import Scenario, load_scenario  # noqa: E402
from sqp_tan.cli import main  # noqa: E402
from sqp_tan.errors import ParameterError  # noqa: E402
from sqp_tan.loop.record import RunResult  # noqa: E402

LONC, LATC = -84.25, 36.30          # in UTM zone 16N
ENGINES = ["scipy", pytest.param("h5netcdf", marks=pytest.mark.skipif(
    not all(__import__("importlib").util.find_spec(m) for m in ("h5netcdf", "h5py")),
    reason="h5netcdf is in the analysis extra"))]


def _utm_tif(path, shape=(180, 180), cell=60.0):
    """A smooth terrain in UTM 16N metres (a real CRS, so the campaign is geo-referenced)."""
    fw = pyproj.Transformer.from_crs("EPSG:4326", "EPSG:32616", always_xy=True)
    back = pyproj.Transformer.from_crs("EPSG:32616", "EPSG:4326", always_xy=True)
    e0, n0 = fw.transform(LONC - 0.06, LATC + 0.05)
    tr = from_origin(e0, n0, cell, cell)
    c, r = np.meshgrid(np.arange(shape[1]) + 0.5, np.arange(shape[0]) + 0.5)
    lon, lat = back.transform(tr.c + tr.a * c, tr.f + tr.e * r)
    e = (lon - LONC) * 111320.0 * np.cos(np.radians(LATC))
    n = (lat - LATC) * 110540.0
    z = 300.0 + 40.0 * np.sin(2 * np.pi * e / 3000.0) * np.cos(2 * np.pi * n / 4000.0)
    with rasterio.open(path, "w", driver="GTiff", height=shape[0], width=shape[1], count=1,
                       dtype="float64", crs="EPSG:32616", transform=tr) as dst:
        dst.write(z, 1)
    return path


@pytest.fixture(scope="module")
def geo_campaign(tmp_path_factory):
    d = tmp_path_factory.mktemp("geo")
    tif = _utm_tif(d / "m.tif")
    sc = load_scenario(None, terrain=str(tif), start_lonlat=(LONC - 0.02, LATC),
                       target_lonlat=(LONC + 0.02, LATC), T=3, N=200, Ns=8, runs=3, seed=4)
    return run_campaign(sc, out=d / "out", progress=False)


@pytest.fixture(scope="module")
def plain_campaign(tmp_path_factory):
    sc = Scenario.default(T=3, N=100, Ns=8, runs=2, seed=3)
    return run_campaign(sc, out=tmp_path_factory.mktemp("plain"), progress=False)


def _records(campaign):
    return {(p, r): RunResult.load(f) for p, files in campaign.run_files.items()
            for r, f in enumerate(files)}


# ----------------------------------------------------------------------------- netCDF
@pytest.mark.parametrize("engine", ENGINES)
def test_the_netcdf_file_is_cf(geo_campaign, tmp_path, engine):
    cfx = pytest.importorskip("cf_xarray")  # noqa: F841 - registers the .cf accessor
    ds = open_campaign(geo_campaign.out)
    path = write_netcdf(ds, tmp_path / "c.nc", engine=engine)
    dt = geo_campaign.summary["scenario"]["dt"]
    with xr.open_dataset(path) as back:
        assert back.attrs["Conventions"] == "CF-1.10"
        hist = back.attrs["history"].splitlines()
        assert len(hist) == 2 and "write_netcdf" in hist[0] and "open_campaign" in hist[1]
        # cf_xarray finds the time, the coordinates, the standard names and the CRS
        assert back.cf["time"].name == "time" and back.cf["T"].name == "time"
        assert back.cf["longitude"].name == "lon" and back.cf["latitude"].name == "lat"
        assert back.cf["X"].name == "x" and back.cf["Y"].name == "y"
        assert {"time", "longitude", "latitude", "projection_x_coordinate",
                "projection_y_coordinate"} <= set(back.cf.standard_names)
        assert back.cf.grid_mapping_names == {"azimuthal_equidistant": ["crs"]}
        z = back.cf["z"]                     # with its grid mapping attached
        assert "crs" in z.coords and z.cf.grid_mapping_name == "azimuthal_equidistant"
        assert set(back.x_true.cf.coordinates) >= {"time", "longitude", "latitude"}
        # flags: integer flag_values, space-separated meanings, decoded by cf_xarray
        for name in ("measured", "resampled", "scp_success", "seeded", "present"):
            fv = back[name].attrs["flag_values"]
            assert np.asarray(fv).dtype.kind == "i" and list(fv) == [0, 1], name
            assert len(back[name].attrs["flag_meanings"].split()) == 2, name
        np.testing.assert_array_equal((back.measured.cf == "used").values,
                                      ds.measured.values)
        np.testing.assert_array_equal((back.fallback.cf == "planned_control").values,
                                      ds.fallback.values == 0)
        assert (back.fallback.cf == "no_run_file").sum() == 0
        # the time: dates from the reference, dt apart; seconds with decode_times=False
        secs = (back.time - back.time[0]).values / np.timedelta64(1, "s")
        np.testing.assert_allclose(secs, dt * np.arange(ds.sizes["k"]), rtol=0, atol=1e-6)
        np.testing.assert_array_equal(back.x_est.values, ds.x_est.values)
        for name in back.coords:       # every coordinate says what it is
            assert "long_name" in back[name].attrs or "standard_name" in back[name].attrs, name
    with xr.open_dataset(path, decode_times=False) as raw:
        assert raw.time.attrs["units"].startswith("seconds since ")
        np.testing.assert_array_equal(raw.time.values, ds.time.values)
        np.testing.assert_array_equal(raw.control_time.values, dt * np.arange(ds.sizes["l"]))


def test_state_units_statistics_and_intervals_are_those_of_the_summary(geo_campaign,
                                                                      tmp_path):
    ds = open_campaign(geo_campaign.out)
    assert list(ds.state_units.values) == ["m", "m", "m", "m s-1", "m s-1", "m s-1"]
    assert "units" not in ds.x_true.attrs and "state_units" in ds.x_true.attrs["comment"]
    assert ds.u.attrs["units"] == "m s-2" and ds.z.attrs["units"] == "m"
    summ = json.loads((geo_campaign.out / "summary.json").read_text())
    with xr.open_dataset(write_netcdf(ds, tmp_path / "s.nc", engine="scipy")) as back:
        for p in ("fisher", "straight"):
            pol = summ["policies"][p]
            one = back.sel(policy=p)
            for c in ("x1", "x2", "horizontal"):
                np.testing.assert_array_equal(one.pcrb_mc_std.sel(component=c).values,
                                              pol["pcrb_mc_std"][c])
                np.testing.assert_array_equal(one.rmse.sel(component=c).values, pol["rmse"][c])
                for e in ("low", "high"):
                    np.testing.assert_array_equal(
                        one.rmse_interval.sel(component=c, interval=e).values,
                        pol["intervals"]["rmse"][c][e])
            for name in ("rmse_horizontal_time_avg", "rmse_horizontal_final",
                         "nees_pooled_mean"):
                np.testing.assert_array_equal(one[f"{name}_interval"].values,
                                              pol["intervals"][name])
                assert np.isfinite(one[f"{name}_interval"]).all()   # 3 runs: intervals
        comp = summ["comparison"]
        assert float(back.ratio_rmse_horizontal_time_avg) == comp["rmse_horizontal_time_avg"]
        np.testing.assert_array_equal(back.ratio_rmse_horizontal_time_avg_interval.values,
                                      comp["intervals"]["rmse_horizontal_time_avg"])
        assert back.attrs["interval_n_resamples"] == summ["intervals"]["n_resamples"]


def test_lon_lat_and_crs_map_back_to_the_run_files(geo_campaign, tmp_path):
    ds = open_campaign(geo_campaign.out)
    with xr.open_dataset(write_netcdf(ds, tmp_path / "g.nc", engine="scipy")) as back:
        crs = pyproj.CRS.from_cf(back.crs.attrs)
        to_local = pyproj.Transformer.from_crs("EPSG:4326", crs, always_xy=True)
        for (p, r), rec in _records(geo_campaign).items():
            one = back.sel(policy=p, run=r)
            x, y = to_local.transform(one.lon.values, one.lat.values)
            np.testing.assert_allclose(np.c_[x, y], rec.x_true[:, :2], rtol=0, atol=1e-6)
            x, y = to_local.transform(one.lon_est.values, one.lat_est.values)
            np.testing.assert_allclose(np.c_[x, y], rec.x_est[:, :2], rtol=0, atol=1e-6)
            np.testing.assert_array_equal(one.x.values, rec.x_true[:, 0])
        assert back.attrs["terrain_crs"] == "EPSG:32616"


def test_a_campaign_without_georeferencing_has_no_crs(plain_campaign, tmp_path):
    ds = open_campaign(plain_campaign.out)
    assert "crs" not in ds and "lon" not in ds.coords
    assert ds.attrs["Conventions"] == "CF-1.10"
    assert "grid_mapping" not in ds.x_true.attrs
    with xr.open_dataset(write_netcdf(ds, tmp_path / "p.nc", engine="scipy")) as back:
        assert back.time.attrs["standard_name"] == "time"
        assert np.isnan(back.rmse_horizontal_time_avg_interval).all()   # 2 runs: none


def test_without_summary_json_the_statistics_are_computed_alike(geo_campaign, tmp_path):
    shutil.copytree(geo_campaign.out / "runs", tmp_path / "runs")
    a, b = open_campaign(geo_campaign.out), open_campaign(tmp_path)
    assert "summary_sqp_tan_version" not in b.attrs
    for name in ("pcrb_mc_std", "rmse_interval", "nees_pooled_mean_interval"):
        np.testing.assert_array_equal(a[name].values, b[name].values)


# ----------------------------------------------------------------------------- state layout
def test_state_layout_declared_or_default():
    assert [c.name for c in state_layout()] == ["x1", "x2", "x3", "v1", "v2", "v3"]
    declared = {"state_names": ["px", "vx"], "state_units": ["m", "m s-1"]}
    assert state_layout(declared, n=2) == (StateComponent("px", "m", "px"),
                                           StateComponent("vx", "m s-1", "vx"))

    class Dyn:
        state_layout = [{"name": "psi", "units": "rad", "long_name": "heading"}]

    assert state_layout(Dyn(), n=1)[0].units == "rad"
    rec = type("Rec", (), {"scenario": {"state_layout": [("a", "m", "along")]}})()
    assert state_layout(rec) == (StateComponent("a", "m", "along"),)
    with pytest.raises(ParameterError, match="declared state layout has 2 components"):
        state_layout(declared, n=6)
    assert [c.name for c in state_layout(None, n=4)] == ["s1", "s2", "s3", "s4"]


# ----------------------------------------------------------------------------- GeoJSON
def test_geojson_reads_back_onto_the_run_files(geo_campaign, tmp_path):
    path = tmp_path / "runs.geojson"
    assert main(["export", str(geo_campaign.out), "--geojson", str(path)]) == 0
    fc = json.loads(path.read_text())
    assert fc["type"] == "FeatureCollection" and "crs" not in fc     # RFC 7946: WGS 84 only
    to_local = pyproj.Transformer.from_crs(
        "EPSG:4326", pyproj.CRS.from_proj4(fc["sqp_tan"]["local_frame"]["proj4"]),
        always_xy=True)
    recs = _records(geo_campaign)
    assert len(fc["features"]) == len(recs) == 6
    lon0, lat0, lon1, lat1 = fc["bbox"]
    for f in fc["features"]:
        props = f["properties"]
        rec = recs[(props["policy"], props["run"])]
        true, est, start, target = f["geometry"]["geometries"]
        assert [g["type"] for g in (true, est, start, target)] == \
            ["LineString", "LineString", "Point", "Point"]
        for g, xy in ((true, rec.x_true[:, :2]), (est, rec.x_est[:, :2]),
                      (start, rec.x_true[:1, :2]), (target, rec.target[None, :2])):
            ll = np.atleast_2d(np.asarray(g["coordinates"]))
            assert ll.shape[1] == 2                                    # [lon, lat]
            assert np.all((lon0 <= ll[:, 0]) & (ll[:, 0] <= lon1))
            assert np.all((lat0 <= ll[:, 1]) & (ll[:, 1] <= lat1))
            np.testing.assert_allclose(np.column_stack(to_local.transform(ll[:, 0], ll[:, 1])), xy,
                                       rtol=0, atol=1e-6)
        assert abs(true["coordinates"][0][0] - LONC) < 0.1 and \
            abs(true["coordinates"][0][1] - LATC) < 0.1            # lon first, lat second
        e = rec.error[:, :2]
        assert props["rmse_horizontal_m"] == pytest.approx(
            np.sqrt(np.mean(np.sum(e ** 2, axis=1))), rel=1e-12)
        assert props["seed"] == 4 and props["spawn_key"] == props["run"]
        assert props["target_miss_m"] == pytest.approx(rec.target_miss, rel=1e-12)
        assert props["members"] == "true estimated start target"


def test_geojson_is_refused_for_a_campaign_without_georeferencing(plain_campaign, tmp_path,
                                                                 capsys):
    nc, gj = tmp_path / "c.nc", tmp_path / "r.geojson"
    code = main(["export", str(plain_campaign.out), "--netcdf", str(nc), "--geojson", str(gj)])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("sqp-tan: error:") and "not geo-referenced" in err, err
    assert len(err.strip().splitlines()) == 1
    assert not nc.exists() and not gj.exists()          # refused before anything is written
    from sqp_tan.campaign.gis import campaign_geojson

    with pytest.raises(ParameterError, match="not geo-referenced"):
        campaign_geojson(plain_campaign.out)


@pytest.mark.parametrize("target, match", [
    ("{camp}/summary.json", "is a file of the campaign"),
    ("{camp}/runs/fisher_0000.npz", "is a file of the campaign"),
    ("{camp}/runs/new.geojson", "is a file of the campaign"),
    ("{tmp}/notes.json", "exists and is not a GeoJSON file; it is not replaced"),
    ("{tmp}", "is a folder"),
])
def test_the_geojson_target_is_guarded_like_the_netcdf_one(geo_campaign, tmp_path, capsys,
                                                           target, match):
    (tmp_path / "notes.json").write_text('{"mine": 1}')
    before = {p: p.read_bytes() for p in geo_campaign.out.rglob("*") if p.is_file()}
    target = target.format(camp=geo_campaign.out, tmp=tmp_path)
    assert main(["export", str(geo_campaign.out), "--geojson", target]) == 2
    assert re.search(match, capsys.readouterr().err)
    assert {p: p.read_bytes() for p in geo_campaign.out.rglob("*") if p.is_file()} == before
    assert (tmp_path / "notes.json").read_text() == '{"mine": 1}'


def test_an_earlier_geojson_is_replaced_and_export_needs_a_target(geo_campaign, tmp_path,
                                                                  capsys):
    from sqp_tan.campaign.gis import write_geojson

    path = tmp_path / "r.geojson"
    path.write_text('{"type": "FeatureCollection", "features": []}')
    write_geojson(geo_campaign.out, path)
    assert len(json.loads(path.read_text())["features"]) == 6
    assert not list(tmp_path.glob(".tmp_*"))
    assert main(["export", str(geo_campaign.out)]) == 2
    assert "--netcdf FILE, --geojson FILE or both" in capsys.readouterr().err


def test_an_xarray_that_cannot_write_netcdf4_to_memory_writes_the_file_directly(
        plain_campaign, tmp_path, monkeypatch):
    """Before xarray 2025.07 a file-like target was written with scipy whatever the
    engine: write_netcdf sees netCDF-3 bytes and writes netCDF-4 to the file instead."""
    pytest.importorskip("h5netcdf")
    pytest.importorskip("h5py")
    ds = open_campaign(plain_campaign.out)
    real = xr.Dataset.to_netcdf

    def old_xarray(self, path=None, *args, engine=None, **kw):
        return real(self, path, *args, engine="scipy" if hasattr(path, "write") else engine,
                    **kw)

    monkeypatch.setattr(xr.Dataset, "to_netcdf", old_xarray)
    path = write_netcdf(ds, tmp_path / "c.nc", engine="h5netcdf")
    assert path.read_bytes()[:8] == b"\x89HDF\r\n\x1a\n"
    with xr.open_dataset(path, engine="h5netcdf") as back:
        np.testing.assert_array_equal(back.x_est.values, ds.x_est.values)
    assert not list(tmp_path.glob(".tmp_*"))


def test_the_cf_compliance_checker_finds_no_error(geo_campaign, tmp_path):
    """The IOOS compliance checker's CF-1.10 suite (when installed; not an extra): no
    high-priority failure, and only the documented warning (the estimates' lon/lat
    have no standard_name, so that ds.cf["longitude"] is the coordinate)."""
    runner = pytest.importorskip("compliance_checker.runner")
    path = write_netcdf(open_campaign(geo_campaign.out), tmp_path / "c.nc", engine="scipy")
    report = tmp_path / "cc.json"
    runner.CheckSuite.load_all_available_checkers()
    runner.ComplianceChecker.run_checker(str(path), ["cf:1.10"], 0, "normal",
                                         output_filename=str(report), output_format="json")
    res = json.loads(report.read_text())["cf:1.10"]
    failed = {pr: [(c["name"], m) for c in res[pr] for m in c["msgs"]
                   if c["value"][0] != c["value"][1]]
              for pr in ("high_priorities", "medium_priorities", "low_priorities")}
    assert failed["high_priorities"] == [] and failed["low_priorities"] == [], failed
    assert sorted(re.search(r"variable '(\w+)'", m).group(1)
                  for _, m in failed["medium_priorities"]) == \
        ["lat_est", "lon_est", "target_lat", "target_lon"], failed
