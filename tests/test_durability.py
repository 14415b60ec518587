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
from sqp_tan.errors import SqpTanWarning
from sqp_tan.experiments import run_campaign, run_file_name
from sqp_tan.run_record import RunResult
from sqp_tan.scenario import Scenario

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")

ARGS = ["--T", "3", "--particles", "100", "--ns", "5", "--runs", "3", "--seed", "4",
        "--jobs", "1", "--quiet", "--no-plots"]
N_FILES = 6                                   # 3 runs x 2 policies
TIMING = {"time_s"}

# `sqp-tan run` with every run slowed down by a fixed delay, so that the signal
# reliably lands while the campaign is still going (the runs themselves take ms)
SLOW_CLI = """
import sys, time
import sqp_tan.experiments as ex
real = ex._run_one
def slow(*args):
    time.sleep(0.4)
    return real(*args)
ex._run_one = slow
from sqp_tan.cli import main
sys.exit(main(sys.argv[1:]))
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


def interrupt(out: Path, sig) -> tuple[int, str]:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-c", SLOW_CLI, "run", *ARGS, "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        deadline = time.monotonic() + 60
        while not finished(out):
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "no run file appeared"
            time.sleep(0.01)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return proc.returncode, err


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL], ids=["SIGINT", "SIGKILL"])
def test_interrupted_campaign_loses_nothing_and_resumes_exactly(sig, reference, tmp_path,
                                                                capsys):
    ref_summary, ref_out = reference
    out = tmp_path / "camp"
    code, err = interrupt(out, sig)
    if sig == signal.SIGINT:
        assert code == 130, err
        assert "interrupted; finished runs are kept" in err
        assert "Traceback" not in err
        assert not list((out / "runs").glob(".tmp_*"))      # cleaned up on the way out
    else:
        assert code == -signal.SIGKILL
    assert not (out / "summary.json").exists()
    kept = finished(out)
    assert 1 <= len(kept) < N_FILES, kept                   # really interrupted mid-way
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
    (out / "runs" / ".tmp_leftover.npz").write_bytes(b"half a run")   # a killed writer
    before = finished(out)
    with pytest.warns(SqpTanWarning, match=f"{victim.name} is incomplete"):
        res = run_campaign(tiny(), out=out, progress=False)
    assert (res.computed, res.reused) == (1, 3)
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
