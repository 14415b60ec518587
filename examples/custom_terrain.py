"""Fly your own map: write a terrain file and give it to ``sqp-tan run --terrain PATH``.

Builds a synthetic 12 km x 8 km map (flat plain with a field of rough hills in
the north-east), saves it as ``.npz`` (arrays ``x``, ``y``, ``z`` in metres) with
:func:`sqp_tan.world.terrain_io.save_terrain_npz`, and runs the command line on it.
The start and target are placed from the map's extent automatically; ``--start``
and ``--target`` override them. Small by default (2 runs, T=12); ``--full``
flies the default size (4 runs, T=20).

    python examples/custom_terrain.py [--full] [--out DIR]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from sqp_tan import cli
from sqp_tan.world.grid_files import save_terrain_npz


def make_map(path, seed: int = 0) -> Path:
    """Write a synthetic hilly map (50 m grid) to ``path`` and return the path."""
    rng = np.random.default_rng(seed)
    x = np.arange(0.0, 12_000.0 + 1, 50.0)
    y = np.arange(0.0, 8_000.0 + 1, 50.0)
    X, Y = np.meshgrid(x, y)
    z = 200.0 + 0.002 * X                                  # a gentle plain
    envelope = np.exp(-(((X - 7000) / 2500) ** 2 + ((Y - 5500) / 1500) ** 2))
    for _ in range(8):                                     # rough hills, random waves
        k = 2 * np.pi / rng.uniform(600, 1400) * np.array([np.cos(a := rng.uniform(0, np.pi)),
                                                            np.sin(a)])
        z += envelope * rng.uniform(10, 30) * np.cos(k[0] * X + k[1] * Y + rng.uniform(0, 6))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_terrain_npz(path, x, y, z)
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--full", action="store_true", help="default size (4 runs, T=20)")
    ap.add_argument("--out", default="custom_terrain_out", help="output directory")
    args = ap.parse_args(argv)
    terrain = make_map(Path(args.out) / "hills.npz")
    size = [] if args.full else ["--runs", "2", "--T", "12"]
    return cli.main(["run", "--terrain", str(terrain), *size, "--out", args.out])


if __name__ == "__main__":
    raise SystemExit(main())
