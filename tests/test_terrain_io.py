"""Terrain files (.npz, .asc, GeoTIFF), load_terrain dispatch, the Jacksboro map."""

import sys

import numpy as np
import pytest

from sqp_tan.errors import OffMapError, ParameterError, TerrainError, TerrainFileError
from sqp_tan.world.dem import GridTerrain
from sqp_tan.world.grid_files import (
    TerrainFileNotFoundError,
    load_geotiff,
    save_terrain_asc,
    save_terrain_npz,
)
from sqp_tan.world.terrain import DefaultTerrain, terrain_names
from sqp_tan.world.terrain_io import jacksboro_terrain, load_terrain


def _grid(nx=7, ny=5, dx=25.0, dy=25.0, x0=1000.0, y0=-500.0):
    x = x0 + dx * np.arange(nx)
    y = y0 + dy * np.arange(ny)
    rng = np.random.default_rng(20)
    z = 300.0 + rng.normal(0.0, 10.0, (ny, nx)) + 0.01 * x[None, :]
    return x, y, z


def _assert_same_grid(ter, x, y, z):
    assert isinstance(ter, GridTerrain)
    np.testing.assert_allclose(ter.x, x, rtol=1e-14, atol=1e-9)
    np.testing.assert_allclose(ter.y, y, rtol=1e-14, atol=1e-9)
    np.testing.assert_allclose(ter.z, z, rtol=1e-15, atol=0)
    X, Y = np.meshgrid(x, y)
    np.testing.assert_allclose(ter.height(np.stack([X, Y], -1)), z, rtol=1e-12, atol=1e-9)


def _write(path, text):
    path.write_text(text)
    return path


# --------------------------------------------------------------------------- npz
def test_npz_round_trip(tmp_path):
    x, y, z = _grid(dx=30.0, dy=40.0)
    path = tmp_path / "map.npz"
    save_terrain_npz(path, x, y, z)
    ter = load_terrain(path)
    _assert_same_grid(ter, x, y, z)
    assert ter.source == str(path)
    assert load_terrain(str(path), off_map="raise").off_map == "raise"


def test_npz_with_pickled_object_array_is_refused(tmp_path):
    x, y, z = _grid()
    path = tmp_path / "evil.npz"
    np.savez(path, x=x, y=y, z=np.array([z[0], "payload"], dtype=object))
    with pytest.raises(TerrainFileError, match=r"evil\.npz.*'z' is a pickled object array"):
        load_terrain(path)


def test_npz_missing_key_names_file_and_keys(tmp_path):
    x, y, z = _grid()
    path = tmp_path / "partial.npz"
    np.savez(path, x=x, heights=z)
    with pytest.raises(TerrainFileError,
                       match=r"partial\.npz: missing array\(s\) y, z.*holds: x, heights"):
        load_terrain(path)


def test_npz_bad_content(tmp_path):
    x, y, z = _grid()
    path = tmp_path / "bad.npz"
    np.savez(path, x=x[::-1], y=y, z=z)
    with pytest.raises(TerrainFileError, match=r"bad\.npz: x must be strictly increasing"):
        load_terrain(path)
    np.savez(path, x=x, y=y, z=z.T)
    with pytest.raises(TerrainFileError, match=r"bad\.npz: z must have shape"):
        load_terrain(path)
    path.write_bytes(b"not a zip file")
    with pytest.raises(TerrainFileError, match=r"bad\.npz: not a readable \.npz"):
        load_terrain(path)


# --------------------------------------------------------------------------- asc
def test_asc_round_trip_flips_rows_north_to_south(tmp_path):
    x, y, z = _grid()
    path = tmp_path / "map.asc"
    save_terrain_asc(path, x, y, z)
    lines = path.read_text().splitlines()
    assert lines[0].split() == ["ncols", "7"] and lines[1].split() == ["nrows", "5"]
    # the first data row of the file is the northern one (largest y)
    np.testing.assert_allclose(np.array(lines[6].split(), float), z[-1], rtol=0, atol=0)
    _assert_same_grid(load_terrain(path), x, y, z)


def test_asc_xllcenter_and_case_insensitive_keys(tmp_path):
    path = _write(tmp_path / "centre.ASC",
                  "NCOLS 4\nNROWS 4\nXLLCENTER 10\nYLLCENTER 20\nCELLSIZE 5\n"
                  "nodata_value -9999\n"
                  "13 14 15 16\n9 10 11 12\n5 6 7 8\n1 2 3 4\n")
    ter = load_terrain(path)
    assert ter.extent == (10.0, 25.0, 20.0, 35.0)
    np.testing.assert_allclose(ter.height([[10.0, 20.0], [25.0, 35.0], [15.0, 25.0]]),
                               [1.0, 16.0, 6.0], rtol=1e-12, atol=1e-12)
    # a linear ramp of the data is a plane: gradient (1/5, 4/5) everywhere
    np.testing.assert_allclose(ter.gradient([17.3, 31.1]), [0.2, 0.8], rtol=1e-10, atol=1e-12)


def test_asc_llcorner_puts_nodes_at_cell_centres(tmp_path):
    path = _write(tmp_path / "corner.asc",
                  "ncols 4\nnrows 4\nxllcorner 0\nyllcorner 100\ncellsize 10\n"
                  + "1 2 3 4\n" * 4)
    ter = load_terrain(path)
    assert ter.extent == (5.0, 35.0, 105.0, 135.0)


def test_asc_nodata_holes_say_how_many_and_where(tmp_path):
    path = _write(tmp_path / "holes.asc",
                  "ncols 5\nnrows 4\nxllcenter 0\nyllcenter 0\ncellsize 10\nNODATA_value -9999\n"
                  "1 2 3 4 5\n1 2 -9999 4 5\n1 2 3 4 5\n-9999 2 3 4 -9999\n")
    with pytest.raises(TerrainFileError,
                       match=r"holes\.asc: 3 of 20 cells are NODATA.*first is data row 2 "
                             r"\(from the north\), column 3 at x = 20, y = 20"):
        load_terrain(path)


@pytest.mark.parametrize("text, match", [
    ("ncols 4\nnrows 4\nxllcorner 0\nyllcorner 0\ncellsize 1\n1 2 3 4\n1 2 3 4\n1 2\n",
     r"truncated data: expected nrows x ncols = 4 x 4 = 16 values .*from line 6.*found 10; "
     r"the file ends at line 8 inside data row 3 of 4"),
    ("ncols 4\nnrows 4\nxllcorner 0\nyllcorner 0\ncellsize 1\n" + "1 2 3 4\n" * 4 + "5\n",
     r"1 value\(s\) beyond nrows x ncols = 16, starting at line 10"),
    ("ncols 4\nnrows 4\nxllcorner 0\nyllcorner 0\ncelsize 1\n" + "1 2 3 4\n" * 4,
     r"line 5: unknown header key 'celsize'"),
    ("ncols 4\nnrows 4\nxllcorner 0\nyllcorner 0\n" + "1 2 3 4\n" * 4,
     r"header lacks cellsize"),
    ("ncols 4\nnrows 4\nxllcorner 0\ncellsize 1\n" + "1 2 3 4\n" * 4,
     r"header lacks yllcorner\|yllcenter"),
    ("ncols four\nnrows 4\nxllcorner 0\nyllcorner 0\ncellsize 1\n" + "1 2 3 4\n" * 4,
     r"line 1: value of ncols is not a number: 'four'"),
    ("ncols 4.5\nnrows 4\nxllcorner 0\nyllcorner 0\ncellsize 1\n" + "1 2 3 4\n" * 4,
     r"ncols must be a positive integer"),
    ("ncols 4\nnrows 4\nxllcorner 0\nyllcorner 0\ncellsize -1\n" + "1 2 3 4\n" * 4,
     r"cellsize must be > 0"),
    ("ncols 4\nnrows 4\nxllcorner 0\nyllcorner 0\ncellsize 1\n1 2 3 4\n1 2 x3 4\n"
     "1 2 3 4\n1 2 3 4\n",
     r"line 7: non-numeric value 'x3' \(data row 2, column 3\)"),
    ("ncols 4\nnrows 4\nxllcorner 0\nxllcenter 0\nyllcorner 0\ncellsize 1\n" + "1 2 3 4\n" * 4,
     r"both xllcorner and xllcenter"),
    ("ncols 3\nnrows 4\nxllcorner 0\nyllcorner 0\ncellsize 1\n" + "1 2 3\n" * 4,
     r"x must have at least 4 nodes"),
])
def test_asc_malformed_files_give_line_information(tmp_path, text, match):
    path = _write(tmp_path / "bad.asc", text)
    with pytest.raises(TerrainFileError, match=match):
        load_terrain(path)


def test_asc_writer_needs_square_regular_cells(tmp_path):
    x, y, z = _grid(dx=25.0, dy=30.0)
    with pytest.raises(TerrainError, match="square cells"):
        save_terrain_asc(tmp_path / "rect.asc", x, y, z)


def test_asc_writer_marks_nan_as_nodata(tmp_path):
    x, y, z = _grid()
    z[1, 2] = np.nan
    path = tmp_path / "nan.asc"
    save_terrain_asc(path, x, y, z, nodata=-32768)
    assert "NODATA_value -32768" in path.read_text()
    with pytest.raises(TerrainFileError, match=r"1 of 35 cells are NODATA \(value -32768\)"):
        load_terrain(path)


# --------------------------------------------------------------- dispatch errors
def test_unknown_extension_lists_supported_formats(tmp_path):
    path = _write(tmp_path / "map.csv", "1,2\n")
    with pytest.raises(TerrainFileError,
                       match=r"unsupported terrain file type '\.csv'.*\.npz.*\.asc.*\.tif"):
        load_terrain(path)
    with pytest.raises(TerrainFileError, match=r"no file suffix.*terrain name: .*default"):
        load_terrain("no-such-map")


def test_missing_file(tmp_path):
    path = tmp_path / "absent.npz"
    with pytest.raises(TerrainFileError, match=r"terrain file not found: .*absent\.npz"):
        load_terrain(path)
    with pytest.raises(FileNotFoundError):
        load_terrain(tmp_path / "absent.asc")
    assert issubclass(TerrainFileNotFoundError, TerrainFileError)


def test_options_that_do_not_apply(tmp_path):
    x, y, z = _grid()
    path = tmp_path / "map.npz"
    save_terrain_npz(path, x, y, z)
    with pytest.raises(ParameterError, match="only to GeoTIFF"):
        load_terrain(path, cellsize=10.0)
    with pytest.raises(ParameterError, match="off_map must be one of"):
        load_terrain(path, off_map="bogus")
    with pytest.raises(ParameterError, match="analytic"):
        load_terrain("default", off_map="nan")
    with pytest.raises(TypeError):
        load_terrain(path, offmap="nan")         # unknown keyword


def test_named_analytic_terrain():
    assert isinstance(load_terrain("default"), DefaultTerrain)
    assert "jacksboro" in terrain_names()


# ----------------------------------------------------------------------- GeoTIFF
def _geokeys(model_type=1, raster_type=1, unit=9001):
    keys = [(1024, 0, 1, model_type), (1025, 0, 1, raster_type), (3076, 0, 1, unit)]
    return [1, 1, 0, len(keys)] + [v for k in keys for v in k]


@pytest.mark.filterwarnings("ignore:the tifffile GeoTIFF reader is deprecated:DeprecationWarning")
def test_geotiff_round_trip_with_georeferencing(tmp_path):
    tifffile = pytest.importorskip("tifffile")
    x, y, z = _grid(dx=20.0, dy=30.0, x0=500010.0, y0=4000015.0)
    path = tmp_path / "map.tif"
    # PixelIsArea: the tie point is the outer north-west corner of the first pixel
    tie = (0.0, 0.0, 0.0, x[0] - 10.0, y[-1] + 15.0, 0.0)
    tifffile.imwrite(path, z[::-1].astype(np.float32), extratags=[
        (33550, "d", 3, (20.0, 30.0, 0.0)), (33922, "d", 6, tie),
        (34735, "H", 16, _geokeys()), (42113, "s", 0, "-9999")])
    ter = load_geotiff(path)                          # the tifffile fallback
    _assert_same_grid(ter, x, y, z.astype(np.float32).astype(np.float64))
    # PixelIsPoint: the tie point is the centre of the first pixel
    path2 = tmp_path / "point.TIFF"
    tifffile.imwrite(path2, z[::-1], extratags=[
        (33550, "d", 3, (20.0, 30.0, 0.0)), (33922, "d", 6, (0, 0, 0, x[0], y[-1], 0)),
        (34735, "H", 16, _geokeys(raster_type=2))])
    _assert_same_grid(load_geotiff(path2), x, y, z)


@pytest.mark.filterwarnings("ignore:the tifffile GeoTIFF reader is deprecated:DeprecationWarning")
def test_geotiff_without_tags_needs_cellsize(tmp_path):
    tifffile = pytest.importorskip("tifffile")
    x, y, z = _grid()
    path = tmp_path / "plain.tif"
    tifffile.imwrite(path, z[::-1])
    with pytest.raises(TerrainFileError, match="no georeferencing tags.*pass cellsize="):
        load_geotiff(path)
    ter = load_geotiff(path, cellsize=25.0, origin=(x[0], y[0]))
    _assert_same_grid(ter, x, y, z)
    with pytest.raises(ParameterError, match="cellsize must be > 0"):
        load_geotiff(path, cellsize=-1.0)


@pytest.mark.filterwarnings("ignore:the tifffile GeoTIFF reader is deprecated:DeprecationWarning")
def test_geotiff_refuses_geographic_and_holes(tmp_path):
    tifffile = pytest.importorskip("tifffile")
    x, y, z = _grid()
    path = tmp_path / "lonlat.tif"
    tifffile.imwrite(path, z, extratags=[
        (33550, "d", 3, (0.001, 0.001, 0.0)), (33922, "d", 6, (0, 0, 0, -84.4, 36.7, 0)),
        (34735, "H", 16, _geokeys(model_type=2))])
    with pytest.raises(TerrainFileError, match="geographic.*projected CRS in metres"):
        load_geotiff(path)
    path = tmp_path / "feet.tif"
    tifffile.imwrite(path, z, extratags=[
        (33550, "d", 3, (1.0, 1.0, 0.0)), (33922, "d", 6, (0, 0, 0, 0, 0, 0)),
        (34735, "H", 16, _geokeys(unit=9002))])
    with pytest.raises(TerrainFileError, match="not metres"):
        load_geotiff(path)
    zh = z.copy()
    zh[0, 3] = -9999.0
    path = tmp_path / "holes.tif"
    tifffile.imwrite(path, zh, extratags=[(42113, "s", 0, "-9999")])
    with pytest.raises(TerrainFileError, match=r"1 of 35 pixels are NODATA.*row 0 .*column 3"):
        load_geotiff(path, cellsize=25.0)


@pytest.mark.filterwarnings("ignore:the tifffile GeoTIFF reader is deprecated:DeprecationWarning")
def test_geotiff_without_tifffile_says_what_to_install(tmp_path, monkeypatch):
    path = tmp_path / "map.tif"
    path.write_bytes(b"II*\x00")
    monkeypatch.setitem(sys.modules, "tifffile", None)      # import fails
    monkeypatch.setitem(sys.modules, "rasterio", None)
    with pytest.raises(TerrainFileError, match=r"pip install sqp_tan\[geotiff\]"):
        load_terrain(path)


def test_the_tifffile_fallback_is_deprecated_pointing_to_the_geo_extra(tmp_path, monkeypatch):
    """Called directly or reached through load_terrain without rasterio, the tifffile
    reader warns (DeprecationWarning, naming the geo extra) and still reads the file."""
    tifffile = pytest.importorskip("tifffile")
    from sqp_tan.world import terrain_io

    x, y, z = _grid()
    path = tmp_path / "plain.tif"
    tifffile.imwrite(path, z[::-1])
    with pytest.deprecated_call(match=r"tifffile GeoTIFF reader is deprecated.*sqp_tan\[geo\]"):
        ter = load_geotiff(path, cellsize=25.0, origin=(x[0], y[0]))
    _assert_same_grid(ter, x, y, z)
    monkeypatch.setattr(terrain_io, "_has_rasterio", lambda: False)
    with pytest.warns(DeprecationWarning, match=r"pip install 'sqp_tan\[geo\]'") as rec:
        ter = load_terrain(path, cellsize=25.0, origin=(x[0], y[0]))
    assert len(rec) == 1 and rec[0].filename == __file__     # points at the caller
    _assert_same_grid(ter, x, y, z)


# ---------------------------------------------------------------------- Jacksboro
def test_jacksboro_named_terrain():
    pytest.importorskip("matplotlib")
    ter = load_terrain("jacksboro")
    assert isinstance(ter, GridTerrain)
    assert ter.source == "jacksboro"
    assert ter.z.shape == (344, 403)
    np.testing.assert_allclose(ter.extent, (0.0, 29909.0, 0.0, 31783.0), rtol=1e-2, atol=1.0)
    np.testing.assert_allclose(ter.spacing, (74.40, 92.66), rtol=1e-2, atol=0)
    assert (ter.z.min(), ter.z.max()) == (236.0, 1076.0)
    # y increases northwards: the grid's north row is the file's first row
    from matplotlib import cbook
    with np.load(cbook.get_sample_data("jacksboro_fault_dem.npz", asfileobj=False)) as dem:
        np.testing.assert_array_equal(ter.z[-1], dem["elevation"][0])
    rng = np.random.default_rng(21)
    xy = np.column_stack([rng.uniform(0, ter.extent[1], 4000), rng.uniform(0, ter.extent[3], 4000)])
    rms_slope = np.sqrt(np.mean(np.sum(ter.gradient(xy) ** 2, axis=-1)))
    np.testing.assert_allclose(rms_slope, 0.30, rtol=0.05, atol=0)
    # cached and cheap; a new policy shares the fit
    strict = load_terrain("jacksboro", off_map="raise")
    assert strict.off_map == "raise" and strict._coef is ter._coef
    with pytest.raises(OffMapError):
        strict.height([-1.0, 0.0])
    assert jacksboro_terrain()._coef is ter._coef
