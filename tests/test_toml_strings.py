"""Strings in the TOML the package writes (Scenario.to_toml): escaped as TOML 1.0 says."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sqp_tan.campaign.scenario import load_scenario
from sqp_tan.campaign.toml_file import toml_string, tomllib
from sqp_tan.errors import ParameterError
from sqp_tan.world.grid_files import save_terrain_npz


@settings(max_examples=300, deadline=None)
@given(st.text())   # any Unicode scalar values: controls, DEL, quotes, backslashes, emoji
def test_any_text_reads_back_as_itself(text):
    assert tomllib.loads(f"v = {toml_string(text)}\n")["v"] == text


@pytest.mark.parametrize("ch", [chr(c) for c in (*range(0x20), 0x7F)])
def test_every_control_character_is_escaped(ch):
    quoted = toml_string(f"a{ch}b")
    assert ch not in quoted[1:-1]
    assert tomllib.loads(f"v = {quoted}")["v"] == f"a{ch}b"


def test_a_lone_surrogate_is_refused():
    with pytest.raises(ParameterError, match="lone surrogate U\\+DC80"):
        toml_string("map\udc80.npz")       # an undecodable file name (surrogateescape)


def test_a_terrain_file_name_with_quotes_tabs_and_backslashes_round_trips(tmp_path):
    """The old writer escaped only \\ and ": a newline (any control but tab) made the file
    unreadable."""
    rng = np.random.default_rng(5)
    folder = tmp_path / 'odd "maps"\\\tand\nnewlines é'
    folder.mkdir()
    x, y = np.linspace(0.0, 3000.0, 16), np.linspace(-1000.0, 1000.0, 12)
    save_terrain_npz(folder / "m.npz", x, y, 50.0 + 5.0 * rng.standard_normal((12, 16)))
    sc = load_scenario(None, terrain=str(folder / "m.npz"), T=3)
    path = tmp_path / "s.toml"
    sc.to_toml(path)
    back = load_scenario(path)
    assert back.terrain == sc.terrain
    np.testing.assert_array_equal(back.terrain_model().z, sc.terrain_model().z)
    assert path.read_bytes().decode("utf-8").count("\n") == len(sc.to_toml().splitlines())
