"""Hostile input, round 3 (issue 27): each cause at its mechanism, with a variation.

The one-line-error tables of the library and of the CLI are in ``test_bad_input.py``
(``ROUND3``, ``CLI_ROUND3``); this file holds the cases that need state: a campaign
on disk, a map edited in place, a process that is killed.
"""

from __future__ import annotations

import io
import os
import re

import numpy as np
import pytest

from sqp_tan import cli
from sqp_tan.campaign.runner import run_campaign
from sqp_tan.campaign.scenario import Scenario
from sqp_tan.errors import ParameterError, SqpTanWarning


def small_map_bytes(bump: float = 0.0) -> bytes:
    x = np.linspace(0.0, 2000.0, 21)
    y = np.linspace(0.0, 2000.0, 21)
    X, Y = np.meshgrid(x, y)
    z = 100.0 + 30.0 * np.sin(X / 300.0) * np.cos(Y / 400.0) + bump
    buf = io.BytesIO()
    np.savez(buf, x=x, y=y, z=z)
    return buf.getvalue()


def edit_in_place(path, data: bytes) -> None:
    """Rewrite ``path``'s bytes in place: same size, same inode, mtime restored."""
    st = os.stat(path)
    assert len(data) == st.st_size
    with open(path, "r+b") as fh:
        fh.write(data)
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))
    after = os.stat(path)
    assert (after.st_size, after.st_mtime_ns, after.st_ino) == (st.st_size, st.st_mtime_ns,
                                                                st.st_ino)


# ----------------------------------------------------------------------------- item 11
def test_a_map_edited_in_place_is_not_served_stale_by_the_next_campaign(tmp_path):
    terrain = tmp_path / "map.npz"
    terrain.write_bytes(small_map_bytes())
    sc = Scenario.default(T=3, N=100, Ns=5, runs=1, seed=7, terrain=str(terrain))
    sc = sc.placed_on(sc.terrain_model())
    out = tmp_path / "o"
    assert run_campaign(sc, "straight", out, progress=False).computed == 1
    z0 = float(sc.terrain_model().height(np.array([1000.0, 1000.0])))
    edit_in_place(terrain, small_map_bytes(bump=300.0))
    with pytest.warns(SqpTanWarning, match="terrain contents changed"):
        again = run_campaign(sc, "straight", out, progress=False)
    assert again.computed == 1
    assert float(sc.terrain_model().height(np.array([1000.0, 1000.0]))) == pytest.approx(z0 + 300.0)


def test_the_terrain_cache_is_keyed_on_the_bytes_not_the_stat(tmp_path, monkeypatch):
    """Variation: even with every stat field frozen (a file system with coarse
    timestamps), the next campaign's first look hashes the bytes again."""
    import sqp_tan.campaign.terrain_cache as scen

    terrain = tmp_path / "m.npz"
    terrain.write_bytes(small_map_bytes())
    frozen = os.stat(terrain)
    real_stat = os.stat
    monkeypatch.setattr(scen.os, "stat",
                        lambda p, *a, **k: frozen if os.fspath(p) == str(terrain)
                        else real_stat(p, *a, **k))
    sc = Scenario.default(terrain=str(terrain))
    first = sc.terrain_model()
    z0 = float(first.height(np.array([1000.0, 1000.0])))
    assert sc.terrain_model() is first                      # cached while nothing changed
    edit_in_place(terrain, small_map_bytes(bump=-50.0))
    scen.forget_file_digests()                              # what run_campaign does first
    assert float(sc.terrain_model().height(np.array([1000.0, 1000.0]))) == pytest.approx(z0 - 50.0)


# ----------------------------------------------------------------------------- items 8, 10
@pytest.mark.parametrize("kw, match", [
    (dict(resume="no"), r"resume must be true or false; got 'no'"),     # the reproducer
    (dict(resume=0), r"resume must be true or false; got 0"),
    (dict(resume=None), r"resume must be true or false; got None"),
    (dict(accept_versions="yes"), r"accept_versions must be true or false; got 'yes'"),
    (dict(progress="off"), r"progress must be true or false; got 'off'"),
])
def test_run_campaign_refuses_a_non_boolean_switch_before_any_work(kw, match, tmp_path):
    out = tmp_path / "o"
    with pytest.raises(ParameterError, match=match):
        run_campaign(Scenario.default(T=2, N=30, Ns=5, runs=1), "straight", out, **kw)
    assert not out.exists()


def test_run_sweep_refuses_resume_no_before_any_folder(tmp_path):
    from sqp_tan.campaign.sweep import run_sweep

    with pytest.raises(ParameterError, match=r"resume must be true or false; got 'no'"):
        run_sweep(Scenario.default(T=2, N=30, Ns=5, runs=1), {"R": [50.0, 100.0]},
                  "straight", tmp_path / "s", resume="no")
    assert not (tmp_path / "s").exists()


@pytest.mark.parametrize("policies", ["fisher", ("fisher", "straight")])
def test_fisher_with_beta_zero_is_refused(policies, tmp_path):
    with pytest.raises(ParameterError, match=r"policy 'fisher' with beta=0 .*straight"):
        run_campaign(Scenario.default(T=2, N=30, Ns=5, runs=1, beta=0.0), policies,
                     tmp_path / "o", progress=False)
    assert not (tmp_path / "o").exists()


def test_a_sweep_with_a_beta_zero_point_is_refused_up_front(tmp_path):
    from sqp_tan.campaign.sweep import run_sweep

    with pytest.raises(ParameterError, match=r"sweep point beta=0.*policy 'fisher' with beta"):
        run_sweep(Scenario.default(T=2, N=30, Ns=5, runs=1), {"beta": [0.0, 0.01]},
                  ("fisher", "straight"), tmp_path / "s")
    assert not (tmp_path / "s").exists()


def test_cli_fisher_beta_zero_exits_2(tmp_path, capsys):
    code = cli.main(["run", "--policy", "fisher", "--beta", "0", "--T", "2", "--particles",
                     "30", "--ns", "5", "--runs", "1", "--out", str(tmp_path / "o"), "-q",
                     "--no-plots"])
    err = capsys.readouterr().err
    assert code == 2 and "--policy straight" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o" / "runs" / "fisher_0000.npz").exists()
    # beta = 0 with the straight policy alone is the documented way to fly straight
    assert cli.main(["run", "--policy", "straight", "--beta", "0", "--T", "2", "--particles",
                     "30", "--ns", "5", "--runs", "1", "--out", str(tmp_path / "s"), "-q",
                     "--no-plots"]) == 0


# ----------------------------------------------------------------------------- item 15
@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    out = tmp_path_factory.mktemp("camp3")
    return run_campaign(Scenario.default(T=3, N=100, Ns=5, runs=2, seed=3), "straight", out,
                        progress=False)


def damaged_copy(campaign, tmp_path, damage):
    import shutil

    out = tmp_path / "c"
    shutil.copytree(campaign.out, out)
    victim = out / "runs" / "straight_0001.npz"
    data = victim.read_bytes()
    if damage == "truncated":
        victim.write_bytes(data[: len(data) // 2])
    elif damage == "empty":
        victim.write_bytes(b"")
    elif damage == "garbage":
        victim.write_bytes(b"not a zip at all" * 10)
    elif damage == "foreign":
        np.savez(victim, x=np.arange(3))
    elif damage == "flipped":     # a CRC error inside an array
        mid = len(data) // 2
        victim.write_bytes(data[:mid] + bytes([data[mid] ^ 0xFF]) + data[mid + 1:])
    return out, victim


DAMAGES = ["truncated", "empty", "garbage", "foreign", "flipped"]


@pytest.mark.parametrize("damage", DAMAGES)
def test_run_result_load_has_one_verdict_naming_the_file(campaign, tmp_path, damage):
    from sqp_tan.errors import RunFileError
    from sqp_tan.loop.record import RunResult

    _, victim = damaged_copy(campaign, tmp_path, damage)
    with pytest.raises(RunFileError, match=r"straight_0001\.npz"):
        RunResult.load(victim)
    with pytest.raises(FileNotFoundError):
        RunResult.load(tmp_path / "missing.npz")


@pytest.mark.parametrize("damage", DAMAGES)
def test_every_reader_skips_an_unreadable_run_file_with_a_warning(campaign, tmp_path, damage,
                                                                  capsys):
    from sqp_tan.campaign.summary import load_runs

    out, _ = damaged_copy(campaign, tmp_path, damage)
    files = sorted((out / "runs").glob("*.npz"))
    with pytest.warns(SqpTanWarning, match=r"1 unreadable run file\(s\) skipped.*straight_0001"):
        groups = load_runs(files)
    assert [r.run_index for r in groups["straight"]] == [0]
    png = tmp_path / "im.png"
    code = cli.main(["infomap", "--campaign", str(out), "--resolution", "20", "--out",
                     str(png)])
    err = capsys.readouterr().err
    assert code == 0 and png.is_file(), err
    assert "warning: 1 unreadable run file(s) skipped" in err and "Traceback" not in err
    xr = pytest.importorskip("xarray")
    from sqp_tan.campaign.analysis import open_campaign

    with pytest.warns(SqpTanWarning, match="straight_0001"):
        ds = open_campaign(out)
    assert isinstance(ds, xr.Dataset) and list(ds.run.values) == [0]
    code = cli.main(["export", str(out), "--netcdf", str(tmp_path / "c.nc")])
    err = capsys.readouterr().err
    assert code == 0 and "straight_0001" in err and "Traceback" not in err, err


def test_runs_that_differ_only_in_the_version_are_named_so(campaign, tmp_path, monkeypatch):
    xr = pytest.importorskip("xarray")  # noqa: F841
    import shutil

    import sqp_tan
    from sqp_tan.campaign.analysis import open_campaign

    out = tmp_path / "v"
    shutil.copytree(campaign.out, out)
    monkeypatch.setattr(sqp_tan, "__version__", sqp_tan.__version__ + ".post9")
    sc = Scenario.default(T=3, N=100, Ns=5, runs=3, seed=3)
    with pytest.warns(SqpTanWarning, match="package version changed"):
        run_campaign(sc, "straight", out, progress=False)   # runs 0-2 under another version
    (out / "runs" / "straight_0000.npz").unlink()
    shutil.copy(campaign.out / "runs" / "straight_0000.npz", out / "runs")
    with pytest.raises(ParameterError, match=r"2 different campaigns \(they differ in the "
                                             r"sqp_tan version\)"):
        open_campaign(out)


# ----------------------------------------------------------------------------- items 9, 26
@pytest.mark.parametrize("given, written", [
    ("{tmp}/name", "{tmp}/name.png"),           # the reproducer: matplotlib adds .png
    ("{tmp}/a.b/name", "{tmp}/a.b/name.png"),   # a dotted folder, a bare name
    ("{tmp}/map.png", "{tmp}/map.png"),
])
def test_infomap_reports_the_path_it_wrote(given, written, tmp_path, capsys):
    given, written = given.format(tmp=tmp_path), written.format(tmp=tmp_path)
    assert cli.main(["infomap", "--resolution", "20", "--out", given]) == 0
    out = capsys.readouterr().out
    assert f"written to {written} " in out and os.path.isfile(written), out


@pytest.mark.parametrize("make, match", [
    (lambda d: str(d), r"is not a file name"),                                 # a folder
    (lambda d: "", r"is not a file name"),
    (lambda d: str(d / "afile" / "x.png"), r"afile' exists and is not a folder"),
    (lambda d: (d / "c1").mkdir() or (d / "c1" / "summary.json").write_text("{bad") and "",
     r"summary\.json' is not valid JSON"),
    (lambda d: (d / "c2").mkdir() or (d / "c2" / "summary.json").write_text("{}") and "",
     r"has no 'scenario' table; it is not the summary\.json of a sqp-tan campaign"),
    (lambda d: (d / "c3").mkdir() or (d / "c3" / "summary.json").write_text("[1]") and "",
     r"has no 'scenario' table"),
])
def test_infomap_bad_input_names_the_input(make, match, tmp_path, capsys):
    (tmp_path / "afile").write_text("a file")
    out = make(tmp_path)
    argv = ["infomap", "--resolution", "20"]
    camp = [c for c in ("c1", "c2", "c3") if (tmp_path / c).exists()]
    if camp:
        argv += ["--campaign", str(tmp_path / camp[0]), "--out", str(tmp_path / "m.png")]
    else:
        argv += ["--out", out]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert re.search(match, err) and len(err.strip().splitlines()) == 1, err


# ----------------------------------------------------------------------------- items 17, 20
@pytest.mark.parametrize("address, match", [
    ("localhost", r"'localhost' is not a scheduler address: give 'tcp://HOST:PORT' \(e\.g\. "
                  r"'tcp://localhost:8786'\)"),                               # the reproducer
    ("127.0.0.1", r"is not a scheduler address"),
    ("host:99999", r"is not a scheduler address"),
    ("tcp:8786x", r"is not a scheduler address"),
    ("", r"is not a scheduler address"),
    ("local:99999", r"asks for 99999 local worker processes; this machine has \d+ core"),
    ("LOCAL:100000", r"asks for 100000 local worker processes"),
    ("local:1.5", r"expected 'local' or 'local:N'"),
])
def test_a_bad_dask_address_is_refused_before_any_work(address, match, tmp_path, capsys):
    out = tmp_path / "o"
    with pytest.raises(ParameterError, match=match):
        run_campaign(Scenario.default(T=2, N=30, Ns=5, runs=1), "straight", out,
                     dask_address=address, progress=False)
    assert not out.exists()
    code = cli.main(["run", "--T", "2", "--particles", "30", "--ns", "5", "--runs", "1",
                     "-q", "--no-plots", "--policy", "straight", "--dask", address,
                     "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and re.search(match, err) and "Traceback" not in err, err
    assert not (out / "summary.json").exists()


def test_local_workers_are_bounded_by_cores_and_memory(monkeypatch):
    import sqp_tan.campaign.runner as runner
    from sqp_tan.campaign.dask_address import WORKERS_PER_CORE, local_workers

    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    assert local_workers("LOCAL") == 2 and local_workers(" Local:3 ") == 3
    assert local_workers("tcp://h:1") is None
    assert local_workers(f"local:{2 * WORKERS_PER_CORE}") == 2 * WORKERS_PER_CORE
    with pytest.raises(ParameterError, match="at most 8"):
        local_workers(f"local:{2 * WORKERS_PER_CORE + 1}")
    run = runner.estimate_run_memory(Scenario.default(T=2, N=30, Ns=5))
    with pytest.raises(ParameterError, match=r"4 local workers needs about .* use local:2"):
        local_workers("local:4", run, available=500 * 10 ** 6)
    assert local_workers("local:2", run, available=500 * 10 ** 6) == 2


# ----------------------------------------------------------------------------- item 18
def _instance_files(d):
    from sqp_tan.compare import save_instances, small_instance

    good = save_instances(d / "good.npz", [small_instance(beta=1e-2, seed=3)])
    data = open(good, "rb").read()
    (d / "trunc.npz").write_bytes(data[: len(data) // 2])
    (d / "text.npz").write_text("not an archive")
    np.savez(d / "terrain.npz", x=np.arange(3.0), y=np.arange(3.0), z=np.zeros((3, 3)))
    with np.load(good) as f:
        arrays = {k: f[k] for k in f.files}
    np.savez(d / "short.npz", **{**arrays, "count": np.array(5)})
    np.savez(d / "zero.npz", **{**arrays, "count": np.array(0)})
    (d / "afile").write_text("a file")


@pytest.mark.parametrize("argv, match", [
    (["--methods", ""], r"argument --methods: expected comma-separated method names .*; got ''"),
    (["--methods", ","], r"argument --methods: expected comma-separated method names"),
    (["--beta", ""], r"argument --beta: expected comma-separated finite numbers >= 0"),
    (["--beta", "nan"], r"argument --beta: expected comma-separated finite numbers >= 0"),
    (["--steps", ",,"], r"argument --steps: expected comma-separated integers >= 0"),
    (["--instances", "{tmp}/missing.npz"], r"instances file '.*missing\.npz' not found"),
    (["--instances", "{tmp}/text.npz"], r"text\.npz' is not an instances file"),
    (["--instances", "{tmp}/terrain.npz"], r"terrain\.npz' is not an instances file.*count"),
    (["--instances", "{tmp}/trunc.npz"], r"trunc\.npz' is not an instances file"),
    (["--instances", "{tmp}/short.npz"], r"short\.npz' is not an instances file.*instance 1"),
    (["--instances", "{tmp}/zero.npz"], r"zero\.npz' .*count must be an integer >= 1"),
    (["--instances", "{tmp}", ], r"not found \(or not a file\)"),
    (["--out", "/proc/nope"], r"output folder '/proc/nope' is not writable"),
    (["--out", "{tmp}/afile"], r"output folder '.*afile' exists and is not a folder"),
    (["--save-instances", "/proc/nope/i.npz"], r"output folder '/proc/nope' is not writable"),
    (["--save-instances", "{tmp}"], r"--save-instances '.*' is not a file name"),
])
def test_compare_bad_input_exits_2_before_any_output(argv, match, tmp_path, capsys):
    _instance_files(tmp_path)
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    out = tmp_path / "cmp"
    if "--out" not in argv:
        argv += ["--out", str(out)]
    code = cli.main(["compare", "--small-only", "--quiet", "--methods", "slsqp", "--repeats",
                     "1", *argv])
    err = capsys.readouterr().err
    assert code == 2, err
    assert re.search(match, err), err
    assert "Traceback" not in err, err
    assert err.startswith("usage:") or len(err.strip().splitlines()) == 1, err
    assert not (out / "compare.csv").exists() and not (out / "machine.txt").exists()


def test_run_comparison_refuses_nothing_to_compare():
    from sqp_tan.compare import run_comparison, small_instance

    ocp = small_instance(beta=1e-2, seed=3)
    with pytest.raises(ParameterError, match="methods must be a non-empty list"):
        run_comparison([ocp], methods=[])
    with pytest.raises(ParameterError, match="instances is empty"):
        run_comparison([], methods=["slsqp"])


# ----------------------------------------------------------------------------- items 12, 19
def _tif(path, rows, cols, crs="EPSG:4326", x0=-84.0, y0=36.0, step=1e-3):
    rasterio = pytest.importorskip("rasterio")
    from affine import Affine

    z = 100.0 + 0.01 * np.arange(rows * cols, dtype="float64").reshape(rows, cols)
    with rasterio.open(path, "w", driver="GTiff", height=rows, width=cols, count=1,
                       dtype="float64", crs=crs, transform=Affine(step, 0, x0, 0, -step, y0)
                       ) as dst:
        dst.write(z, 1)
    return path


@pytest.mark.parametrize("rows, cols", [(1, 1), (3, 3), (1, 50), (50, 2)])
def test_a_raster_smaller_than_4_by_4_is_refused_naming_its_size(rows, cols, tmp_path,
                                                                   capsys):
    from sqp_tan.errors import TerrainFileError
    from sqp_tan.world.terrain_io import load_terrain

    tif = _tif(tmp_path / "tiny.tif", rows, cols)
    with pytest.raises(TerrainFileError, match=rf"tiny\.tif: the raster has {cols} x {rows} "
                                               r"pixels; a terrain needs at least 4 x 4"):
        load_terrain(tif)
    for argv in (["run", "--terrain", str(tif), "--out", str(tmp_path / "o"), "-q",
                  "--no-plots"], ["infomap", "--terrain", str(tif), "--out",
                                  str(tmp_path / "m.png")]):
        assert cli.main(argv) == 2
        err = capsys.readouterr().err
        assert "at least 4 x 4" in err and "Traceback" not in err, err


@pytest.mark.parametrize("window", [
    (1e7, 1e7 + 10, 0.0, 10.0),          # the reproducer: outside the projection
    (-3e7, -2e7, 2e7, 3e7),              # another quadrant, far outside
    (-1e12, -1e12 + 5, 0.0, 5.0),
])
def test_a_window_far_off_the_raster_is_refused_not_an_overflow(window, tmp_path):
    from sqp_tan.errors import TerrainFileError
    from sqp_tan.world.terrain_io import load_terrain

    tif = _tif(tmp_path / "utm.tif", 40, 40, crs="EPSG:32617", x0=500000.0, y0=4000000.0,
               step=30.0)
    with pytest.raises(TerrainFileError, match=r"utm\.tif: the window .*(cannot be placed|"
                                               r"off the raster)"):
        load_terrain(tif, window=window)


# ----------------------------------------------------------------------------- items 14, 26
@pytest.mark.parametrize("argv, match", [
    (["run", "--converged-n", "100000000"],                                  # the reproducer
     r"the converged re-run with converged_n=100000000 particles needs about .* GB of "
     r"memory.*lower converged_n"),
    (["run", "--converged-n", "30000000000", "--jobs", "2"], r"\(2 at once\) needs about"),
    (["infomap", "--resolution", "100000"],
     r"an information map of 100000 x \d+ points needs about .* lower resolution"),
    (["infomap", "--resolution", "1000000"], r"needs about .* of memory"),
    (["infomap", "--scale", "1e12"], r"scale 1e\+12 m is more than the map is wide"),
    (["infomap", "--scale", "1e7"], r"scale 1e\+07 m is more than the map is wide"),
    (["infomap", "--R", "1e308"], r"R must be between .*; got 1e\+308"),
    (["infomap", "--R", "1e-300"], r"R must be between"),
])
def test_every_size_is_checked_before_the_work(argv, match, tmp_path, capsys, monkeypatch):
    import sqp_tan.campaign.runner as runner

    monkeypatch.setattr(runner, "_run_one", lambda *a: pytest.fail("a run was started"))
    if argv[0] == "run":
        argv = [*argv, "--T", "2", "--particles", "30", "--ns", "5", "--runs", "1", "-q",
                "--no-plots", "--policy", "straight", "--out", str(tmp_path / "o")]
    else:
        argv = [*argv, "--out", str(tmp_path / "m.png")]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert re.search(match, err) and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "m.png").exists() and not (tmp_path / "o" / "summary.json").exists()


def test_check_memory_is_one_rule():
    from sqp_tan._validation import check_memory

    check_memory(10, "a thing", "lower it", available=11)
    with pytest.raises(ParameterError, match=r"^a thing needs about 2e-08 GB of memory, more "
                                             r"than the 1e-08 GB available; lower it$"):
        check_memory(20, "a thing", "lower it", available=10)


# ----------------------------------------------------------------------------- loky orphans
WORKER_PARENT = """
import os, sys, time
from joblib import delayed
from sqp_tan.campaign.runner import _local_results
from sqp_tan._workers import watch_parent

def task(i):
    watch_parent()
    return os.getpid()

pids = set(_local_results([delayed(task)(i) for i in range(6)], 2))
print(" ".join(map(str, sorted(pids))), flush=True)
time.sleep(600)
"""


def _alive(pid: int) -> bool:
    """A process that exists and is not a zombie."""
    try:
        with open(f"/proc/{pid}/status") as fh:
            return not any(line.startswith("State:") and "Z" in line.split()[1] for line in fh)
    except FileNotFoundError:
        return False


def _children(pid: int) -> set[int]:
    out = set()
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as fh:
                    if int(fh.read().rsplit(")", 1)[1].split()[1]) == pid:
                        out.add(int(d))
            except (OSError, ValueError, IndexError):
                pass
    return out


def _wait_gone(pids, what):
    import time

    deadline = time.monotonic() + 120  # a hang guard: the event is the workers' exit
    while any(_alive(p) for p in pids):
        assert time.monotonic() < deadline, f"{what} outlived their parent: {pids}"
        time.sleep(0.05)


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="reads /proc")
def test_local_workers_end_when_their_parent_is_killed():
    import signal
    import subprocess
    import sys

    proc = subprocess.Popen([sys.executable, "-c", WORKER_PARENT], stdout=subprocess.PIPE,
                            text=True)
    try:
        pids = [int(p) for p in proc.stdout.readline().split()]   # the workers are idle now
        assert pids and proc.pid not in pids
        assert all(_alive(p) for p in pids)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        _wait_gone(pids, "idle loky workers")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="reads /proc")
def test_kill_9_of_a_jobs_2_campaign_leaves_no_worker(tmp_path):
    """The reproducer: kill -9 of ``sqp-tan run --jobs 2`` once its first run is saved."""
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "o"
    # 400 runs: far more work than can be done between the first file and the kill, on
    # any machine (the campaign must still be running when its workers are listed)
    proc = subprocess.Popen([sys.executable, "-m", "sqp_tan", "run", "--T", "3", "--particles",
                             "100", "--ns", "5", "--runs", "200", "--jobs", "2", "-q",
                             "--no-plots", "--out", str(out)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 600  # a hang guard: the event is the first run file
        while not list((out / "runs").glob("*_000[0-9].npz")) if (out / "runs").is_dir() \
                else True:
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.02)
        workers = _children(proc.pid)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        assert workers, "no worker process was seen"
        _wait_gone(workers, "the campaign's workers")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


# ----------------------------------------------------------------------------- items 27, 28
@pytest.mark.parametrize("terrain", ["default", 3, None, np.zeros((3, 3))])
def test_information_map_names_a_wrong_type_of_terrain(terrain):
    from sqp_tan.world.infomap import information_map

    with pytest.raises(ParameterError, match=r"terrain must be a Terrain .*got "):
        information_map(terrain, 100.0, 10.0, extent=(0, 1000, 0, 1000))


@pytest.mark.parametrize("text", ["T = 3\n", "# comment\nT = 3\n", "\nT = 3\n"])
def test_a_toml_file_with_a_utf8_bom_is_read(text, tmp_path):
    from sqp_tan.campaign.scenario import load_scenario

    p = tmp_path / "bom.toml"
    p.write_bytes(b"\xef\xbb\xbf" + text.encode())
    assert load_scenario(p).T == 3
    p.write_bytes(b"\xef\xbb\xbf" + b"T = = 3\n")       # still refused when it is bad
    with pytest.raises(ParameterError, match=r"bom\.toml' is not valid TOML"):
        load_scenario(p)


def test_a_sweep_table_behind_a_bom_is_found(tmp_path, capsys):
    p = tmp_path / "sw.toml"
    p.write_bytes(b"\xef\xbb\xbf" + b'T = 2\n[sweep]\nfisher_model = ["nope"]\n')
    assert cli.main(["sweep", "--config", str(p), "--out", str(tmp_path / "s"), "-q",
                     "--no-plots"]) == 2
    assert "fisher_model" in capsys.readouterr().err


def test_python_only_keywords_are_said_to_be_python_only(tmp_path, capsys):
    """A raster without georeferencing: the message names load_terrain's keywords and what
    to do on the command line, where they do not exist."""
    rasterio = pytest.importorskip("rasterio")
    p = tmp_path / "plain.tif"
    with rasterio.open(p, "w", driver="GTiff", height=8, width=8, count=1,
                       dtype="float64") as dst:
        dst.write(np.full((8, 8), 100.0), 1)
    assert cli.main(["run", "--terrain", str(p), "--out", str(tmp_path / "o"), "-q",
                     "--no-plots"]) == 2
    err = capsys.readouterr().err
    assert "cellsize=" in err and "sqp-tan has no such flag" in err and "gdal_translate" in err


# ----------------------------------------------------------------------------- item 13
def test_a_huge_sparse_geotiff_is_refused_before_it_is_read(tmp_path, capsys):
    rasterio = pytest.importorskip("rasterio")
    from affine import Affine
    from rasterio.windows import Window

    from sqp_tan.errors import ParameterError as PE
    from sqp_tan.world.terrain_io import load_terrain

    p = tmp_path / "huge.tif"
    with rasterio.open(p, "w", driver="GTiff", height=100_000, width=100_000, count=1,
                       dtype="int16", crs="EPSG:32617", tiled=True, sparse_ok=True,
                       transform=Affine(1.0, 0, 500000.0, 0, -1.0, 4_000_000.0)) as dst:
        dst.write(np.full((256, 256), 100, dtype="int16"), 1, window=Window(0, 0, 256, 256))
    assert p.stat().st_size < 50e6
    with pytest.raises(PE, match=r"huge\.tif: reading 100000 x 100000 pixels .* needs about "
                                 r".* GB of memory.*give both --start and --target"):
        load_terrain(p)
    assert cli.main(["run", "--terrain", str(p), "--out", str(tmp_path / "o"), "-q",
                     "--no-plots"]) == 2
    err = capsys.readouterr().err
    assert "of memory" in err and len(err.strip().splitlines()) == 1, err


def test_the_read_estimate_judges_every_raster(tmp_path, monkeypatch):
    """Variation: an ordinary raster on a machine with little memory left is read, with a
    warning (the limit is the same on every machine; the free memory only warns)."""
    import sqp_tan._validation as val
    from sqp_tan.world.terrain_io import load_terrain

    tif = _tif(tmp_path / "small.tif", 200, 200, crs="EPSG:32617", x0=500000.0,
               y0=4000000.0, step=30.0)
    whole = load_terrain(tif)
    monkeypatch.setattr(val, "available_memory", lambda: 10 ** 6)
    with pytest.warns(SqpTanWarning, match=r"small\.tif: reading 200 x 200 pixels .* more "
                                           r"than the 0\.001 GB available now"):
        again = load_terrain(tif)
    np.testing.assert_array_equal(again.z, whole.z)


# ----------------------------------------------------------------------------- item 7
@pytest.mark.parametrize("z", [-5000.0, 100.0, 99.0])
def test_a_start_at_or_below_the_ground_is_refused(z, tmp_path):
    terrain = tmp_path / "map.npz"
    terrain.write_bytes(small_map_bytes(bump=400.0))      # heights 470..530 m
    sc = Scenario.default(T=2, N=30, Ns=5, runs=1, terrain=str(terrain))
    sc = sc.placed_on(sc.terrain_model())
    m0 = np.array(sc.m0, dtype=float)
    ground = float(sc.terrain_model().height(m0[:2]).ravel()[0])
    m0[2] = ground + (z - 100.0) if z > 0 else z             # 0 m and 1 m below, and -5 km
    below = sc.replace(m0=m0)
    with pytest.raises(ParameterError, match=r"m0 starts at height .* at or below the ground"):
        run_campaign(below, "straight", tmp_path / "o", progress=False)
    assert not (tmp_path / "o").exists()
    m0[2] = ground + 50.0
    sc.replace(m0=m0).check_on_map()                          # 50 m above: a flight


# ----------------------------------------------------------------------------- item 4
@pytest.mark.parametrize("dtype, stored, scale, offset, unit, metres", [
    ("int16", 7424, 0.1, 0.0, "", 742.4),            # the reproducer: decimetres
    ("int16", 1000, 0.5, 200.0, "m", 700.0),         # scale and offset
    ("float32", 1000.0, 1.0, 0.0, "ft", 304.8),      # heights in feet
    ("uint16", 30000, 0.01, -100.0, "metre", 200.0),
])
def test_a_rasters_declared_scale_offset_and_unit_are_applied(dtype, stored, scale, offset,
                                                              unit, metres, tmp_path):
    rasterio = pytest.importorskip("rasterio")
    from affine import Affine

    from sqp_tan.world.terrain_io import load_terrain

    p = tmp_path / "scaled.tif"
    with rasterio.open(p, "w", driver="GTiff", height=20, width=20, count=1, dtype=dtype,
                       crs="EPSG:32617", transform=Affine(30.0, 0, 5e5, 0, -30.0, 4e6)) as dst:
        dst.write(np.full((20, 20), stored, dtype=dtype), 1)
        dst.scales, dst.offsets, dst.units = (scale,), (offset,), (unit,)
    ter = load_terrain(p)
    np.testing.assert_allclose(ter.z, metres, rtol=1e-6)


def test_a_raster_height_unit_that_cannot_be_converted_is_refused(tmp_path):
    rasterio = pytest.importorskip("rasterio")
    from affine import Affine

    from sqp_tan.errors import TerrainFileError
    from sqp_tan.world.terrain_io import load_terrain

    p = tmp_path / "furlong.tif"
    with rasterio.open(p, "w", driver="GTiff", height=20, width=20, count=1, dtype="float32",
                       crs="EPSG:32617", transform=Affine(30.0, 0, 5e5, 0, -30.0, 4e6)) as dst:
        dst.write(np.full((20, 20), 5.0, dtype="float32"), 1)
        dst.units = ("furlong",)
    with pytest.raises(TerrainFileError, match=r"furlong\.tif: its heights are in 'furlong'"):
        load_terrain(p)


# ----------------------------------------------------------------------------- item 23
@pytest.mark.parametrize("keep", [200, 1000, 0.5, -100])
def test_a_truncated_tiff_is_called_truncated(keep, tmp_path):
    from sqp_tan.errors import TerrainFileError
    from sqp_tan.world.terrain_io import load_terrain

    full = _tif(tmp_path / "full.tif", 60, 60, crs="EPSG:32617", x0=5e5, y0=4e6, step=30.0)
    data = full.read_bytes()
    n = int(len(data) * keep) if isinstance(keep, float) else keep % len(data)
    cut = tmp_path / "cut.tif"
    cut.write_bytes(data[:n])
    with pytest.raises(TerrainFileError, match=r"cut\.tif: the file is truncated"):
        load_terrain(cut)
    load_terrain(full)


def test_a_vrt_with_a_missing_source_names_the_file_and_the_cause(tmp_path, capsys):
    pytest.importorskip("rasterio")
    vrt = tmp_path / "mosaic.vrt"
    vrt.write_text(
        '<VRTDataset rasterXSize="20" rasterYSize="20"><SRS>EPSG:32617</SRS>'
        "<GeoTransform>500000, 30, 0, 4000000, 0, -30</GeoTransform>"
        '<VRTRasterBand dataType="Float64" band="1"><SimpleSource>'
        '<SourceFilename relativeToVRT="1">gone.tif</SourceFilename>'
        "<SourceBand>1</SourceBand></SimpleSource></VRTRasterBand></VRTDataset>")
    assert cli.main(["run", "--terrain", str(vrt), "--out", str(tmp_path / "o"), "-q",
                     "--no-plots"]) == 2
    err = capsys.readouterr().err
    assert "mosaic.vrt" in err and "Read failed. See previous exception" not in err, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err


# ----------------------------------------------------------------------------- item 6
@pytest.mark.parametrize("width, p0_std", [(0.4, 300.0), (500.0, 300.0), (1000.0, 600.0)])
def test_a_map_narrower_than_the_prior_is_refused(width, p0_std, tmp_path):
    from sqp_tan.world.grid_files import save_terrain_npz

    x = np.linspace(0.0, width, 5)
    y = np.linspace(0.0, 2000.0, 21)
    save_terrain_npz(tmp_path / "strip.npz", x, y, np.full((21, 5), 100.0))
    P0 = np.diag([p0_std ** 2, p0_std ** 2, 400.0, 4.0, 4.0, 0.25])
    sc = Scenario.default(T=2, N=30, Ns=5, runs=1, terrain=str(tmp_path / "strip.npz"),
                          P0=P0)
    with pytest.raises(ParameterError, match=r"strip\.npz' covers .* less than the prior's "
                                             r"\+-1 standard deviation"):
        run_campaign(sc, "straight", tmp_path / "o", progress=False)
    assert not (tmp_path / "o").exists()


# ----------------------------------------------------------------------------- item 24
@pytest.mark.parametrize("where", ["start", "target"])
def test_an_asc_with_a_prj_takes_lonlat_positions(where, tmp_path):
    pytest.importorskip("rasterio")
    from sqp_tan.campaign.scenario import load_scenario

    n, cs = 41, 0.001                                   # degrees, about 90 x 111 m cells
    rows = "\n".join(" ".join(f"{300 + 5 * np.sin(i / 5) * np.cos(j / 7):.3f}"
                              for i in range(n)) for j in range(n))
    asc = tmp_path / "geo.asc"
    asc.write_text(f"ncols {n}\nnrows {n}\nxllcorner -84.02\nyllcorner 36.0\ncellsize {cs}\n"
                   f"NODATA_value -9999\n{rows}\n")
    asc.with_suffix(".prj").write_text('GEOGCS["WGS 84",DATUM["WGS_1984",SPHEROID["WGS 84",'
                                       '6378137,298.257223563]],PRIMEM["Greenwich",0],'
                                       'UNIT["degree",0.0174532925199433]]')
    kw = {f"{where}_lonlat": (-84.0, 36.02)}
    sc = load_scenario(None, terrain=str(asc), **kw)
    xy = sc.m0[:2] if where == "start" else sc.target[:2]
    assert np.all(np.abs(xy) < 100.0), xy              # about the centre of the tile


# ----------------------------------------------------------------------------- item 21
@pytest.mark.parametrize("x0", [180.0, 185.0, -190.0])
def test_a_raster_centred_past_the_antimeridian_gets_a_wrapped_frame(x0, tmp_path):
    from sqp_tan.world.terrain_io import load_terrain

    tif = _tif(tmp_path / "east.tif", 40, 40, x0=x0, y0=-17.0, step=0.005)
    ter = load_terrain(tif)
    assert -180.0 <= ter.georef.frame.lon0 < 180.0
    assert ter.extent[1] - ter.extent[0] > 10_000.0          # about 40 x 0.005 deg wide


@pytest.mark.parametrize("y0", [90.3, 95.0])
def test_a_raster_past_a_pole_is_refused_naming_the_file(y0, tmp_path):
    from sqp_tan.errors import TerrainFileError
    from sqp_tan.world.terrain_io import load_terrain

    tif = _tif(tmp_path / "polar.tif", 40, 40, x0=10.0, y0=y0, step=0.005)
    with pytest.raises(TerrainFileError, match=r"polar\.tif: its centre is at latitude .* "
                                               r"beyond a pole"):
        load_terrain(tif)


# ----------------------------------------------------------------------------- item 5
def _void_tif(path, void):
    """A 200 x 200 UTM raster (30 m pixels, centre at the frame's origin) with a void
    block ``void = (row0, row1, col0, col1)`` of nodata."""
    rasterio = pytest.importorskip("rasterio")
    from affine import Affine

    z = 300.0 + 0.01 * np.arange(200 * 200, dtype="float64").reshape(200, 200)
    r0, r1, c0, c1 = void
    z[r0:r1, c0:c1] = -9999.0
    with rasterio.open(path, "w", driver="GTiff", height=200, width=200, count=1,
                       dtype="float64", crs="EPSG:32617", nodata=-9999.0,
                       transform=Affine(30.0, 0, 5e5, 0, -30.0, 4e6)) as dst:
        dst.write(z, 1)
    return path


@pytest.mark.parametrize("window", [
    (-1500.0, -600.0, -1500.0, -600.0),     # a corner of the 60 x 60 void
    (-3000.0, 3000.0, -400.0, 0.0),         # a thin strip across it
])
def test_a_window_cannot_shrink_a_void_under_the_limit(window, tmp_path):
    from sqp_tan.errors import TerrainFileError
    from sqp_tan.world.terrain_io import load_terrain

    tif = _void_tif(tmp_path / "void.tif", (70, 130, 70, 130))     # 3600 cells
    with pytest.raises(TerrainFileError, match=r"larger than max_void_cells"):
        load_terrain(tif)                                          # the whole file
    with pytest.raises(TerrainFileError, match=r"the window the flight can reach cuts "
                                               r"through a void of at least \d+ connected "
                                               r"cells .*larger than max_void_cells = 2500"):
        load_terrain(tif, window=window)


def test_a_small_void_cut_by_the_window_is_filled_with_a_warning(tmp_path):
    from sqp_tan.world.terrain_io import load_terrain

    tif = _void_tif(tmp_path / "small_void.tif", (90, 110, 90, 110))  # 400 cells
    with pytest.warns(SqpTanWarning, match=r"cuts through void\(s\) of at most 400 cells"):
        ter = load_terrain(tif, window=(-3000.0, 0.0, -3000.0, 0.0))
    assert np.all(np.isfinite(ter.z))
    with warnings_as_errors():
        load_terrain(tif, window=(1000.0, 2500.0, 1000.0, 2500.0))  # away from it: silent


def warnings_as_errors():
    import warnings

    ctx = warnings.catch_warnings()
    ctx.__enter__()
    warnings.simplefilter("error", SqpTanWarning)

    class _Ctx:
        def __enter__(self):
            return self

        def __exit__(self, *exc):
            ctx.__exit__(*exc)

    return _Ctx()


# ----------------------------------------------------------------------------- estimate / solve_scp
@pytest.mark.parametrize("controls", [1e300, -2e4])
def test_estimate_names_implausible_controls(controls):
    import sqp_tan

    sc = sqp_tan.Scenario.default(T=3, N=100)
    with pytest.raises(sqp_tan.ParameterError, match="controls must be accelerations"):
        sqp_tan.estimate(sc, np.full((3, 3), controls), np.zeros(3), rng=0)


@pytest.mark.parametrize("scenario", ["nope", None, 3.0])
def test_estimate_names_a_wrong_type_scenario(scenario):
    import sqp_tan

    with pytest.raises(sqp_tan.ParameterError, match="scenario must be a Scenario"):
        sqp_tan.estimate(scenario, np.zeros((3, 3)), np.zeros(3), rng=0)


def test_estimate_checks_the_memory_of_its_particles_first(monkeypatch):
    import sqp_tan
    import sqp_tan._validation as validation

    sc = sqp_tan.Scenario.default(T=3, N=100)
    with pytest.raises(sqp_tan.ParameterError, match=r"estimate with 1000000000000 particles"):
        sqp_tan.estimate(sc, np.zeros((3, 3)), np.zeros(3), rng=0, n_particles=10**12)
    monkeypatch.setattr(validation, "available_memory", lambda: 10**6)   # a tiny machine
    with pytest.raises(sqp_tan.ParameterError, match="lower n_particles"):
        sqp_tan.estimate(sc, np.zeros((3, 3)), np.zeros(3), rng=0, n_particles=10**4)


@pytest.mark.parametrize("ocp", ["nope", None])
def test_solve_scp_names_a_wrong_type_problem(ocp):
    import sqp_tan

    with pytest.raises(sqp_tan.ParameterError, match="ocp must be a ParticleOCP"):
        sqp_tan.solve_scp(ocp)
    with pytest.raises(sqp_tan.ParameterError, match="ocp must be a ParticleOCP"):
        sqp_tan.solve_scp(sqp_tan.Scenario.default())
