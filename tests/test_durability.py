"""Campaign durability: interrupted campaigns lose no finished run and resume exactly.

- ``sqp-tan run`` in a subprocess is interrupted (SIGINT, and SIGKILL) as soon as
  its first run file appears; every run file on disk is then complete, and a rerun
  computes only the missing runs and writes the same ``summary.json`` numbers
  (timing fields excepted) as an uninterrupted campaign with the same seed.
- Damaged run files (truncated, bit-flipped, garbage, empty, flagged incomplete)
  and leftover temporary files are never taken for finished runs: they are
  recomputed, with a warning.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from sqp_tan import cli
from sqp_tan.campaign.runner import RunFileVerdict, run_campaign, run_file_name
from sqp_tan.campaign.scenario import Scenario
from sqp_tan.errors import SqpTanWarning
from sqp_tan.loop.record import RunResult

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")

ARGS = ["--T", "3", "--particles", "100", "--ns", "5", "--runs", "3", "--seed", "4",
        "--jobs", "1", "--quiet", "--no-plots"]
N_FILES = 6                                   # 3 runs x 2 policies
TIMING = {"time_s"}

# `sqp-tan run` with a gate at one phase of the campaign (env GATE_PHASE): on reaching
# it the process writes GATE_DIR/reached and waits until GATE_DIR/release exists. The
# test acts (signals, or starts a rival campaign) only once `reached` is there, so
# "the campaign finished first" cannot happen, whatever the machine's speed or load.
# Phases: startup (scenario built, no campaign yet), run (inside the second run, after
# the first run file is written), between (a run file written, the next not started),
# summary (all runs written, summary.json not yet), figures (summary written).
GATED_CLI = """
import os, signal, sys, time
from pathlib import Path
# Ctrl-C raises KeyboardInterrupt here whatever this process inherited: a parent started
# as a background job of a non-interactive shell ignores SIGINT, and so would we
signal.signal(signal.SIGINT, signal.default_int_handler)
gate, phase = Path(os.environ["GATE_DIR"]), os.environ["GATE_PHASE"]

def wait_here():
    (gate / "reached").write_text(phase)
    deadline = time.monotonic() + 600
    while not (gate / "release").exists():
        if time.monotonic() > deadline:
            raise SystemExit("gate never released")
        time.sleep(0.01)

def gated(fn, when=lambda n: True):
    calls = [0]
    def wrapper(*args, **kw):
        calls[0] += 1
        if when(calls[0]):
            wait_here()
        return fn(*args, **kw)
    return wrapper

import sqp_tan.cli as cli
import sqp_tan.cli.commands as commands
import sqp_tan.campaign.runner as ex
import sqp_tan.campaign.plots as plots
if phase == "startup":
    commands._scenario = gated(commands._scenario)
elif phase == "run":
    ex._run_one = gated(ex._run_one, when=lambda n: n == 2)
elif phase == "between":
    real_advance = ex.advance
    def advance(bar, *a, **kw):
        real_advance(bar, *a, **kw)
        wait_here()
    ex.advance = advance
elif phase == "summary":
    ex.write_json_atomic = gated(ex.write_json_atomic)
elif phase == "figures":
    plots.save_campaign_figures = gated(plots.save_campaign_figures)
sys.exit(cli.main(sys.argv[1:]))
"""


def strip_timing(obj):
    """The summary without its timing fields (the only non-deterministic numbers)."""
    if isinstance(obj, dict):
        return {k: strip_timing(v) for k, v in obj.items() if k not in TIMING}
    if isinstance(obj, list):
        return [strip_timing(v) for v in obj]
    return obj


def finished(out: Path) -> dict[str, int]:
    return {f.name: f.stat().st_mtime_ns for f in (out / "runs").glob("*.npz")
            if not f.name.startswith(".tmp_")}


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The uninterrupted campaign."""
    out = tmp_path_factory.mktemp("reference")
    assert cli.main(["run", *ARGS, "--out", str(out)]) == 0
    return json.loads((out / "summary.json").read_text()), out


def start_gated(out: Path, phase: str, gate: Path, args=ARGS) -> subprocess.Popen:
    gate.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, PYTHONUNBUFFERED="1", GATE_DIR=str(gate), GATE_PHASE=phase)
    return subprocess.Popen([sys.executable, "-c", GATED_CLI, "run", *args, "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)


def wait_for_gate(proc: subprocess.Popen, gate: Path) -> None:
    """Block until the campaign has reached its gate (an event, not a timing)."""
    deadline = time.monotonic() + 600  # a hang guard only: reaching the gate is the event
    while not (gate / "reached").exists():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "the campaign never reached its gate"
        time.sleep(0.01)


def interrupt(out: Path, sig, phase: str = "run", args=ARGS) -> tuple[int, str]:
    """Start a gated campaign, signal it once it waits at ``phase``; (exit code, stderr)."""
    gate = out.parent / f"gate_{out.name}"
    proc = start_gated(out, phase, gate, args)
    try:
        wait_for_gate(proc, gate)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=600)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return proc.returncode, err


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGKILL],
                         ids=["SIGINT", "SIGTERM", "SIGKILL"])
@pytest.mark.parametrize("phase", ["run", "between"])
def test_interrupted_campaign_loses_nothing_and_resumes_exactly(sig, phase, reference,
                                                                tmp_path, capsys):
    ref_summary, ref_out = reference
    out = tmp_path / "camp"
    code, err = interrupt(out, sig, phase)
    if sig in (signal.SIGINT, signal.SIGTERM):
        assert code == (130 if sig == signal.SIGINT else 143), err
        said = "interrupted" if sig == signal.SIGINT else "terminated (SIGTERM)"
        assert f"{said}; finished runs are kept, run the same command again" in err, err
        assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
        assert not list((out / "runs").glob(".tmp_*"))      # cleaned up on the way out
    else:
        assert code == -signal.SIGKILL
    assert not (out / "summary.json").exists()
    kept = finished(out)
    assert len(kept) == 1, kept                             # the gate: one run file written
    # every file on disk is a complete run, identical to the uninterrupted one's
    for name in kept:
        run, ref = RunResult.load(out / "runs" / name), RunResult.load(ref_out / "runs" / name)
        np.testing.assert_array_equal(run.x_est, ref.x_est)
        np.testing.assert_array_equal(run.u, ref.u)
    # resume: only the missing runs are computed, the finished files are not touched
    assert cli.main(["run", *ARGS[:-2], "--no-plots", "--out", str(out)]) == 0
    stdout = capsys.readouterr().out
    assert f"{N_FILES - len(kept)} run(s) computed, {len(kept)} reused" in stdout
    after = finished(out)
    assert len(after) == N_FILES
    assert {k: after[k] for k in kept} == kept
    summary = json.loads((out / "summary.json").read_text())
    assert strip_timing(summary) == strip_timing(ref_summary)
    # a second rerun has nothing left to do
    assert cli.main(["run", *ARGS, "--out", str(out)]) == 0
    assert finished(out) == after


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
@pytest.mark.parametrize("phase", ["startup", "summary", "figures"])
def test_ctrl_c_at_every_phase_exits_130(phase, sig, tmp_path):
    """A SIGINT (SIGTERM) is never swallowed: at start-up, while writing the summary and
    while drawing the figures the command exits 130 (143) with its one-line message."""
    out = tmp_path / "camp"
    args = [a for a in ARGS if a != "--no-plots"] if phase == "figures" else ARGS
    code, err = interrupt(out, sig, phase, args)
    assert code == (130 if sig == signal.SIGINT else 143), err
    assert "finished runs are kept" in err
    assert "Traceback" not in err
    runs = out / "runs"
    assert not list(runs.glob(".tmp_*")) and not list(out.glob(".tmp_*"))
    n_files = len(finished(out)) if runs.exists() else 0
    assert n_files == (0 if phase == "startup" else N_FILES)
    assert (out / "summary.json").exists() == (phase == "figures")


# ----------------------------------------------------------------------------- torn files
def tiny() -> Scenario:
    return Scenario.default(T=3, N=100, Ns=5, runs=2, seed=7)


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    out = tmp_path_factory.mktemp("torn")
    return run_campaign(tiny(), out=out, progress=False)


def truncate(p: Path):
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])


def flip_a_byte(p: Path):
    """Corrupt the stored data of one array (a CRC error when it is read)."""
    data = bytearray(p.read_bytes())
    k = data.find(b"x_true.npy")
    assert k > 0
    data[k + 200] ^= 0xFF                       # inside x_true's data, past its header
    p.write_bytes(bytes(data))


def garbage(p: Path):
    p.write_bytes(b"PK\x03\x04" + os.urandom(300))


def empty(p: Path):
    p.write_bytes(b"")


def incomplete(p: Path):
    with np.load(p, allow_pickle=False) as f:
        arrays = {k: f[k] for k in f.files}
    arrays["complete"] = np.array(False)
    with open(p, "wb") as fh:
        np.savez(fh, **arrays)


@pytest.mark.parametrize("damage", [truncate, flip_a_byte, garbage, empty, incomplete])
def test_damaged_run_file_is_recomputed_with_a_warning(damage, campaign, tmp_path):
    import shutil

    out = tmp_path / "copy"
    shutil.copytree(campaign.out, out)
    victim = out / "runs" / run_file_name("fisher", 1)
    damage(victim)
    from sqp_tan._io import _HOST

    (out / "runs" / f".tmp_{dead_pid()}_{_HOST}_leftover.npz").write_bytes(b"half a run")  # killed
    before = finished(out)
    with pytest.warns(SqpTanWarning, match=f"{victim.name} is incomplete"):
        res = run_campaign(tiny(), out=out, progress=False)
    assert (res.computed, res.reused) == (1, 3)
    assert res.recomputed == {RunFileVerdict.UNREADABLE: 1}
    assert not list((out / "runs").glob(".tmp_*"))
    after = finished(out)
    assert {k: v for k, v in after.items() if k != victim.name} == \
        {k: v for k, v in before.items() if k != victim.name}
    redone = RunResult.load(victim)
    orig = RunResult.load(campaign.out / "runs" / victim.name)
    np.testing.assert_array_equal(redone.x_est, orig.x_est)
    assert strip_timing(res.summary) == strip_timing(campaign.summary)


def test_a_write_interrupted_midway_leaves_no_file_under_the_final_name(campaign, tmp_path,
                                                                        monkeypatch):
    run = RunResult.load(campaign.run_files["straight"][0])
    real = np.savez

    def torn(fh, **arrays):
        fh.write(b"PK\x03\x04 half")
        raise KeyboardInterrupt

    monkeypatch.setattr(np, "savez", torn)
    target = tmp_path / "r.npz"
    with pytest.raises(KeyboardInterrupt):
        run.save(target)
    assert not target.exists()
    assert not list(tmp_path.glob(".tmp_*"))
    monkeypatch.setattr(np, "savez", real)
    run.save(target)
    np.testing.assert_array_equal(RunResult.load(target).x_est, run.x_est)


# ----------------------------------------------------------------------------- the output folder
def small_grid(path: Path, bump: float = 0.0) -> Path:
    """A small gridded map (2 km square); ``bump`` raises one height."""
    from sqp_tan.world.grid_files import save_terrain_npz

    x = np.linspace(0.0, 2000.0, 21)
    y = np.linspace(0.0, 2000.0, 21)
    X, Y = np.meshgrid(x, y)
    z = 100.0 + 30.0 * np.sin(X / 300.0) * np.cos(Y / 400.0)
    z[10, 10] += bump
    save_terrain_npz(path, x, y, z)
    return path


def dead_pid() -> int:
    """The pid of a process that has exited (and been reaped)."""
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_second_writer_is_refused_naming_the_holder_and_loses_nothing(tmp_path, capsys):
    """Two campaigns on one folder: the second one is refused at once with the
    holder's pid; the first finishes with every one of its runs."""
    out = tmp_path / "shared"
    one_run = [a if a != "3" else "1" for a in ARGS]          # --runs 1: 2 files
    gate = tmp_path / "gate"
    a = start_gated(out, "run", gate, one_run)     # holds the lock, waits inside its 2nd run
    try:
        wait_for_gate(a, gate)
        assert (out / ".sqp_tan.lock").read_text()
        code = cli.main(["run", *ARGS[:-6], "--seed", "5", "--quiet", "--no-plots",
                         "--out", str(out)])
        b_err = capsys.readouterr().err
        assert a.poll() is None, "the first campaign ended before the second was tried"
        assert code == 2, b_err
        assert f"in use by another campaign (pid {a.pid} " in b_err
        assert "Traceback" not in b_err and len(b_err.strip().splitlines()) == 1
        (gate / "release").write_text("")
        _, err = a.communicate(timeout=600)
    finally:
        if a.poll() is None:
            a.kill()
            a.wait()
    assert a.returncode == 0, err
    assert len(finished(out)) == 2
    summary = json.loads((out / "summary.json").read_text())
    assert summary["scenario"]["seed"] == 4
    assert not list(out.glob(".tmp_*")) and not list((out / "runs").glob(".tmp_*"))


def test_lock_in_process_is_exclusive_and_released(tmp_path):
    from sqp_tan._io import OutputLock
    from sqp_tan.errors import OutputLockedError

    with OutputLock(tmp_path, "first"):
        with pytest.raises(OutputLockedError, match=rf"pid {os.getpid()} .*: first"):
            with OutputLock(tmp_path, "second"):
                pass  # pragma: no cover
    with OutputLock(tmp_path, "third"):          # released on exit
        pass


@pytest.mark.parametrize("where", ["out", "runs"])
@pytest.mark.parametrize("suffix", [".json", ".npz", ".probe"])
def test_temp_files_of_dead_writers_are_cleaned_live_ones_kept(where, suffix, tmp_path):
    from sqp_tan._io import _HOST

    out = tmp_path / "o"
    d = out if where == "out" else out / "runs"
    d.mkdir(parents=True)
    dead = d / f".tmp_{dead_pid()}_{_HOST}_abc_1234{suffix}"        # a kill -9 mid-write
    live = d / f".tmp_{os.getppid()}_{_HOST}_abc_1234{suffix}"      # a live writer's
    other_host = d / f".tmp_{dead_pid()}_00000000_abc_1234{suffix}"  # cannot tell: kept
    old_style = d / f".tmp_xyz{suffix}"                  # no pid: not provably ours, kept
    for p in (dead, live, other_host, old_style):
        p.write_bytes(b"half")
    run_campaign(tiny(), policies="straight", out=out, progress=False)
    assert not dead.exists()
    assert live.exists() and other_host.exists() and old_style.exists()


@pytest.mark.parametrize("name", [
    ".tmp_notes.txt",                                  # the reproducer: a user's file
    ".tmp_{dead}_{host}_notes.txt",                    # the pattern's start, a user's tail
    ".tmp_{dead}_{host}_abcd1234.docx",                # exact shape, a suffix we never write
    ".tmp_{dead}_{host}_ABCD1234.json",                # upper case: mkstemp never makes it
    ".tmp_{dead}_{host}_abcd12345.json",               # 9 random characters, not 8
    ".tmp_{dead}_{host}_abcd1234",                     # no suffix
])
def test_temp_cleaning_keeps_every_file_not_provably_the_packages(name, tmp_path):
    """Only the exact name of a temporary of the package, by a dead writer, is removed."""
    from sqp_tan._io import _HOST, clean_stale_temps, is_own_temp

    name = name.format(dead=dead_pid(), host=_HOST)
    user = tmp_path / name
    user.write_text("mine")
    ours = tmp_path / f".tmp_{dead_pid()}_{_HOST}_q_w3rt7y.json"
    ours.write_text("half")
    assert not is_own_temp(name)
    assert clean_stale_temps(tmp_path) == [ours]
    assert user.read_text() == "mine"
    # a folder named like a temporary is never touched either
    (tmp_path / f".tmp_{dead_pid()}_{_HOST}_abcd1234.npz").mkdir()
    assert clean_stale_temps(tmp_path) == []


def test_the_package_names_its_temporaries_with_the_pattern_it_cleans(tmp_path):
    """atomic_write's real temporary names match is_own_temp (the two cannot drift)."""
    from sqp_tan import _io

    seen = []
    real = _io.tempfile.mkstemp

    def spy(*a, **kw):
        fd, name = real(*a, **kw)
        seen.append(os.path.basename(name))
        return fd, name

    for suffix in (".json", ".npz", ".png", ".nc", ".csv"):
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(_io.tempfile, "mkstemp", spy)
            _io.atomic_write(tmp_path / f"f{suffix}", lambda fh: fh.write(b"x"), binary=True,
                             suffix=suffix)
            _io.atomic_save(tmp_path / f"g{suffix}", lambda t: open(t, "wb").close())
    assert len(seen) == 10 and all(_io.is_own_temp(n) for n in seen), seen


def test_fresh_replaces_only_the_runs_it_recomputes(tmp_path, capsys):
    out = tmp_path / "home"
    own = out / "runs" / "thesis" / "chapter1.tex"
    own.parent.mkdir(parents=True)
    own.write_text("my thesis")
    (out / "notes.txt").write_text("keep me")
    assert cli.main(["run", *ARGS, "--out", str(out)]) == 0
    straight = {f: f.read_bytes() for f in (out / "runs").glob("straight_*.npz")}
    fisher = {f: f.stat().st_mtime_ns for f in (out / "runs").glob("fisher_*.npz")}
    assert len(straight) == len(fisher) == 3
    capsys.readouterr()
    assert cli.main(["run", *ARGS[:-2], "--no-plots", "--out", str(out), "--policy",
                     "fisher", "--fresh"]) == 0
    assert "3 run(s) recomputed: fresh requested" in capsys.readouterr().err
    assert cli.main(["run", *ARGS, "--out", str(out), "--policy", "fisher", "--fresh"]) == 0
    assert capsys.readouterr().err == ""                    # -q: only errors
    assert own.read_text() == "my thesis" and (out / "notes.txt").read_text() == "keep me"
    assert {f: f.read_bytes() for f in (out / "runs").glob("straight_*.npz")} == straight
    assert all(f.stat().st_mtime_ns != t for f, t in fisher.items())


def test_fresh_through_a_symlinked_runs_folder(tmp_path, capsys):
    real = tmp_path / "elsewhere"
    real.mkdir()
    out = tmp_path / "o"
    out.mkdir()
    (out / "runs").symlink_to(real, target_is_directory=True)
    assert cli.main(["run", *ARGS, "--out", str(out), "--fresh"]) == 0
    assert len(list(real.glob("*.npz"))) == N_FILES
    (out / "runs").unlink()
    (out / "runs").symlink_to(tmp_path / "gone", target_is_directory=True)
    assert cli.main(["run", *ARGS, "--out", str(out), "--fresh"]) == 2
    err = capsys.readouterr().err
    assert "broken symbolic link" in err and "Traceback" not in err


@pytest.mark.parametrize("change, reason", [
    ("terrain", RunFileVerdict.TERRAIN_CHANGED),
    ("options", RunFileVerdict.OPTIONS_CHANGED),
    ("version", RunFileVerdict.VERSION_CHANGED),
    ("scenario", RunFileVerdict.SCENARIO_CHANGED),
])
def test_stale_runs_are_recomputed_with_the_reason(change, reason, tmp_path, monkeypatch):
    import sqp_tan
    from sqp_tan.loop.options import ClosedLoopOptions

    terrain = small_grid(tmp_path / "map.npz")
    sc = Scenario.default(T=3, N=100, Ns=5, runs=2, seed=7, terrain=str(terrain))
    sc = sc.placed_on(sc.terrain_model())
    out = tmp_path / "o"
    first = run_campaign(sc, "straight", out, progress=False)
    assert (first.computed, first.reused) == (2, 0)
    opts = None
    if change == "terrain":
        time.sleep(0.01)
        small_grid(terrain, bump=0.5)                   # one height, same file name
    elif change == "options":
        opts = ClosedLoopOptions(outlier_sigma=25.0)
    elif change == "version":
        monkeypatch.setattr(sqp_tan, "__version__", sqp_tan.__version__ + ".post1")
    else:
        sc = sc.replace(alpha=sc.alpha * 2)
    with pytest.warns(SqpTanWarning, match=f"2 run file.* recomputed: {reason}"):
        again = run_campaign(sc, "straight", out, progress=False, options=opts)
    assert (again.computed, again.reused) == (2, 0)
    assert again.recomputed == {reason: 2}
    same = run_campaign(sc, "straight", out, progress=False, options=opts)
    assert (same.computed, same.reused) == (0, 2)


def test_cli_says_why_runs_were_recomputed(tmp_path, capsys):
    terrain = small_grid(tmp_path / "map.npz")
    argv = ["run", *ARGS[:-2], "--terrain", str(terrain), "--out", str(tmp_path / "o"),
            "--no-plots"]
    assert cli.main([*argv, "--quiet"]) == 0
    time.sleep(0.01)
    small_grid(terrain, bump=-1.0)                  # not the highest point: same placement
    capsys.readouterr()
    assert cli.main(argv) == 0
    out, err = capsys.readouterr()
    assert f"{N_FILES} run(s) recomputed: terrain contents changed" in err
    assert f"{N_FILES} run(s) computed, 0 reused" in out


def test_read_only_output_fails_before_any_work(tmp_path, monkeypatch, capsys):
    """A folder where no file can be created: exit 2 at once, nothing computed."""
    import tempfile

    import sqp_tan._io as io
    import sqp_tan.campaign.runner as ex

    out = tmp_path / "o"
    (out / "runs").mkdir(parents=True)
    real = tempfile.mkstemp

    def refuse(*args, dir=None, **kw):
        if Path(dir).name == "runs":
            raise PermissionError(13, "Permission denied")
        return real(*args, dir=dir, **kw)

    monkeypatch.setattr(io.tempfile, "mkstemp", refuse)
    monkeypatch.setattr(ex, "_run_one", lambda *a: pytest.fail("a run was started"))
    assert cli.main(["run", *ARGS, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "runs' is not writable: permission denied" in err and "Traceback" not in err


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0,
                    reason="root writes into read-only folders")
def test_read_only_runs_folder_really_read_only(tmp_path, capsys):  # pragma: no cover
    out = tmp_path / "o"
    (out / "runs").mkdir(parents=True)
    (out / "runs").chmod(0o555)
    try:
        assert cli.main(["run", *ARGS, "--out", str(out)]) == 2
    finally:
        (out / "runs").chmod(0o755)
    assert "not writable" in capsys.readouterr().err


def test_full_disk_while_saving_keeps_the_finished_runs(tmp_path, monkeypatch, capsys):
    import errno

    calls = {"n": 0}
    real = RunResult.save

    def save(self, path):
        calls["n"] += 1
        if calls["n"] == 3:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(self, path)

    monkeypatch.setattr(RunResult, "save", save)
    out = tmp_path / "o"
    assert cli.main(["run", *ARGS, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "No space left on device" in err and "finished run files are kept" in err
    assert "Traceback" not in err
    assert len(finished(out)) == 2
    monkeypatch.setattr(RunResult, "save", real)
    assert cli.main(["run", *ARGS[:-2], "--no-plots", "--out", str(out)]) == 0
    assert f"{N_FILES - 2} run(s) computed, 2 reused" in capsys.readouterr().out


def test_a_run_file_without_provenance_is_recomputed(campaign, tmp_path):
    """A file of an older version (no provenance, another hash) is not reused."""
    import shutil

    out = tmp_path / "old"
    shutil.copytree(campaign.out, out)
    victim = out / "runs" / run_file_name("straight", 0)
    with np.load(victim, allow_pickle=False) as f:
        arrays = {k: f[k] for k in f.files if k != "provenance_json"}
    arrays["scenario_hash"] = np.array("0123456789abcdef")
    with open(victim, "wb") as fh:
        np.savez(fh, **arrays)
    assert RunResult.load(victim).provenance == {}
    with pytest.warns(SqpTanWarning, match="1 run file.* recomputed: written by an older"):
        res = run_campaign(tiny(), out=out, progress=False)
    assert res.recomputed == {RunFileVerdict.OLDER_VERSION: 1}
    assert RunResult.load(victim).provenance["version"]


def _fake_versions(path: Path, **changes) -> None:
    """Rewrite a run file as if it had been flown with other dependency versions."""
    import dataclasses

    run = RunResult.load(path)
    dataclasses.replace(run, versions={**run.versions, **changes}).save(path)


def test_a_dependency_version_change_recomputes_unless_accepted(campaign, tmp_path):
    import shutil

    from sqp_tan.loop.provenance import dependency_versions

    out = tmp_path / "copy"
    shutil.copytree(campaign.out, out)
    victim = out / "runs" / run_file_name("straight", 0)
    assert RunResult.load(victim).versions == dependency_versions()
    _fake_versions(victim, numpy="1.0.0")
    before = finished(out)
    accepted = run_campaign(tiny(), out=out, progress=False, accept_versions=True)
    assert (accepted.computed, accepted.reused) == (0, 4)
    assert finished(out) == before
    with pytest.warns(SqpTanWarning, match=r"numpy 1\.0\.0 -> "):
        again = run_campaign(tiny(), out=out, progress=False)
    assert (again.computed, again.reused) == (1, 3)
    assert again.recomputed == {RunFileVerdict.DEPENDENCIES_CHANGED: 1}
    assert RunResult.load(victim).versions == dependency_versions()
    assert strip_timing(again.summary) == strip_timing(campaign.summary)
