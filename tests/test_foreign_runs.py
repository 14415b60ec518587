"""Campaign inputs: a foreign or misplaced .npz under out/runs is recomputed, with a
warning; a single policy name is one policy."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from sqp_tan.campaign.runner import run_campaign, run_file_name
from sqp_tan.campaign.scenario import Scenario
from sqp_tan.errors import SqpTanWarning
from sqp_tan.loop.record import RunResult


def tiny() -> Scenario:
    return Scenario.default(T=2, dt=20.0, N=60, Ns=5, runs=2, seed=9)  # 250 m/s


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    return run_campaign(tiny(), out=tmp_path_factory.mktemp("c"), progress=False)


def foreign(victim, runs):
    """Someone else's .npz (valid, other arrays) under a run file's name."""
    with open(victim, "wb") as fh:
        np.savez(fh, x=np.arange(3.0), complete=np.array(True))


def pickled(victim, runs):
    """An object array (needs pickle, which is never allowed when loading)."""
    with open(victim, "wb") as fh:
        np.savez(fh, complete=np.array(True), policy=np.array([{"a": 1}], dtype=object))


def misplaced(victim, runs):
    """A complete run file of another run index, copied under this name."""
    shutil.copyfile(runs / run_file_name("fisher", 0), victim)


@pytest.mark.parametrize("damage", [foreign, pickled, misplaced])
def test_foreign_run_file_is_recomputed_with_a_warning(damage, campaign, tmp_path):
    out = tmp_path / "copy"
    shutil.copytree(campaign.out, out)
    runs = out / "runs"
    victim = runs / run_file_name("fisher", 1)
    damage(victim, runs)
    with pytest.warns(SqpTanWarning, match=victim.name):
        res = run_campaign(tiny(), out=out, progress=False)
    assert (res.computed, res.reused) == (1, 3)
    redone = RunResult.load(victim)
    orig = RunResult.load(campaign.out / "runs" / victim.name)
    assert (redone.policy, redone.run_index) == ("fisher", 1)
    np.testing.assert_array_equal(redone.x_est, orig.x_est)


def test_a_policy_name_is_one_policy(campaign, tmp_path):
    shutil.copytree(campaign.out, tmp_path / "c")
    res = run_campaign(tiny(), "straight", out=tmp_path / "c", progress=False)
    assert list(res.run_files) == ["straight"] and res.reused == 2
