"""Bad input at the public boundary: one table, one clear exception per case.

Every case must raise an exception of the :mod:`sqp_tan.errors` family that also
subclasses the matching built-in (``ValueError`` for bad values and shapes,
``FileNotFoundError`` for a missing file, ``TypeError`` for unknown keywords), with
a message that names the parameter and the offending value (the ``match``
regular expression) and says what is allowed.
"""

from __future__ import annotations

import pickle
import re

import numpy as np
import pytest

from sqp_tan import cli
from sqp_tan.campaign.scenario import Scenario, load_scenario
from sqp_tan.errors import (
    OffMapError,
    OutputDirError,
    ParameterError,
    ShapeError,
    SqpTanError,
    TerrainFileError,
    UnknownNameError,
)
from sqp_tan.estimation.filter import FilterOptions, ParticleFilter
from sqp_tan.estimation.resampling import get_resampler, systematic
from sqp_tan.loop.closed_loop import run_closed_loop
from sqp_tan.planning.options import SCPOptions
from sqp_tan.planning.problem import ParticleOCP
from sqp_tan.planning.trust_region import TrustRegionOptions
from sqp_tan.world.dem import GridTerrain
from sqp_tan.world.grid_files import TerrainFileNotFoundError, save_terrain_asc
from sqp_tan.world.measurement import Altimeter
from sqp_tan.world.terrain import DefaultTerrain
from sqp_tan.world.terrain_io import load_terrain

# ----------------------------------------------------------------------------- fixtures
X = np.arange(6) * 50.0
Y = np.arange(5) * 50.0
Z = 100.0 + 0.1 * X[None, :] + 0.05 * Y[:, None]
SC = Scenario.default(T=3, N=50, Ns=5)
RNG = np.random.default_rng(0)
PARTS = np.asarray(SC.m0) + RNG.normal(size=(5, 6))
W = np.full(5, 0.2)
NOISE = np.zeros((3, 5, 6))
P_L = np.asarray(SC.P0)
NOT_PSD = np.diag([1.0, 1.0, -1.0, 1.0, 1.0, 1.0])


def asc_text() -> str:
    return ("ncols 6\nnrows 5\nxllcorner -25.0\nyllcorner -25.0\ncellsize 50.0\n"
            "NODATA_value -9999\n"
            + "\n".join(" ".join(f"{v:g}" for v in row) for row in Z[::-1]) + "\n")


def write(d, name, text):
    p = d / name
    p.write_text(text)
    return p


def asc_with(d, name, row, col, token):
    lines = asc_text().splitlines()
    vals = lines[6 + row].split()
    vals[col] = token
    lines[6 + row] = " ".join(vals)
    return write(d, name, "\n".join(lines) + "\n")


def npz(d, name, **arrays):
    p = d / name
    np.savez(p, **arrays)
    return p


def pickled_npz(d):
    p = d / "pickle.npz"
    np.savez(p, x=np.array([{"evil": 1}] * 6, dtype=object), y=Y, z=Z)
    return p


def raw_pickle(d):
    p = d / "raw.npz"
    p.write_bytes(pickle.dumps({"x": X, "y": Y, "z": Z}))
    return p


def toml(d, text):
    return write(d, "sc.toml", text)


def pf():
    f = ParticleFilter(SC.dynamics_model(), Altimeter(DefaultTerrain(), SC.R), 20,
                       np.random.default_rng(1))
    f.initialize(SC.m0, SC.P0)
    return f


def ocp(**kw):
    args = dict(costs=SC, particles=PARTS, weights=W, noise=NOISE, P_l=P_L)
    args.update(kw)
    return ParticleOCP(**args)


def grid(**kw):
    return GridTerrain(X, Y, Z, **kw)


TINY = Scenario.default(T=2, N=30, Ns=5)


# ----------------------------------------------------------------------------- the table
# make(d): d is a fresh temporary directory for cases that need files
CASES = [
    # --- Scenario fields
    ("dt<0", lambda d: Scenario(dt=-1.0), ParameterError, r"dt .*> 0; got -1"),
    ("dt=0", lambda d: Scenario(dt=0), ParameterError, r"dt .*> 0; got 0"),
    ("dt=nan", lambda d: Scenario(dt=float("nan")), ParameterError, r"dt .*got nan"),
    ("T=0", lambda d: Scenario(T=0), ParameterError, r"T must be an integer >= 1; got 0"),
    ("T=2.5", lambda d: Scenario(T=2.5), ParameterError, r"T must be an integer.*got 2\.5"),
    ("N=0", lambda d: Scenario(N=0), ParameterError, r"N must be an integer >= 1; got 0"),
    ("N=True", lambda d: Scenario(N=True), ParameterError, r"N must be an integer.*got True"),
    ("Ns>N", lambda d: Scenario(N=10, Ns=20), ParameterError, r"Ns must be <= N; got Ns=20, N=10"),
    ("R=0", lambda d: Scenario(R=0.0), ParameterError, r"R must be finite and > 0; got 0"),
    ("R<0", lambda d: Scenario(R=-4.0), ParameterError, r"R must be finite and > 0; got -4"),
    ("R=str", lambda d: Scenario(R="ten"), ParameterError, r"R must be a number; got 'ten'"),
    ("seed<0", lambda d: Scenario(seed=-1), ParameterError, r"seed must be .*>= 0; got -1"),
    ("runs=0", lambda d: Scenario(runs=0), ParameterError, r"runs must be .*got 0"),
    ("u_max=0", lambda d: Scenario(u_max=0), ParameterError, r"u_max .*> 0; got 0"),
    ("beta<0", lambda d: Scenario(beta=-1e-3), ParameterError, r"beta .*>= 0; got -0\.001"),
    ("P0 not PSD", lambda d: Scenario(P0=NOT_PSD), ParameterError,
     r"P0 must be positive semi-definite; its smallest eigenvalue is -1"),
    ("P0 singular", lambda d: Scenario(P0=np.diag([1.0, 1, 1, 1, 1, 0])), ParameterError,
     r"P0 must be positive definite; its smallest eigenvalue is 0"),
    ("P0 asymmetric", lambda d: Scenario(P0=np.eye(6) + np.triu(np.ones((6, 6)), 1)),
     ParameterError, r"P0 must be symmetric"),
    ("P0 shape", lambda d: Scenario(P0=np.eye(5)), ShapeError,
     r"P0 must have shape \(6, 6\); got shape \(5, 5\)"),
    ("Q not PSD", lambda d: Scenario(Q=NOT_PSD), ParameterError,
     r"Q must be positive semi-definite; its smallest eigenvalue is -1"),
    ("m0 shape", lambda d: Scenario(m0=[0.0] * 5), ShapeError,
     r"m0 must have shape \(6\); got shape \(5,\)"),
    ("m0 NaN", lambda d: Scenario(m0=[0, 0, np.nan, 0, 0, 0]), ShapeError,
     r"m0 must be finite; it holds NaN"),
    ("target shape", lambda d: Scenario(target=np.zeros((2, 3))), ShapeError,
     r"target must have shape \(6\); got shape \(2, 3\)"),
    ("start shape", lambda d: Scenario(start=(1.0, 2.0, 3.0)), ShapeError,
     r"start must have shape \(2\); got shape \(3,\)"),
    ("fisher_weights shape", lambda d: Scenario(fisher_weights=[1, 1]), ShapeError,
     r"fisher_weights must have shape \(6\); got shape \(2,\)"),
    ("fisher_weights<0", lambda d: Scenario(fisher_weights=[-1, 1, 0, 0, 0, 0]),
     ParameterError, r"fisher_weights must be >= 0.*got \[-1\.0, 1\.0"),
    ("fisher_cost", lambda d: Scenario(fisher_cost="trace2"), UnknownNameError,
     r"fisher_cost must be one of inv_trace, logdet, trace; got 'trace2'"),
    ("fisher_model", lambda d: Scenario(fisher_model="newton"), UnknownNameError,
     r"unknown fisher_model 'newton'; valid: .*hessian"),
    ("dynamics", lambda d: Scenario(dynamics="quadrotor"), UnknownNameError,
     r"dynamics must be one of biased-altimeter, double-integrator, drag, fixed-wing; "
     r"got 'quadrotor'"),
    ("solver", lambda d: Scenario(solver="gurobi"), UnknownNameError,
     r"solver 'gurobi' is not installed; installed CVXPY solvers: .*osqp"),
    ("inv-pos with osqp", lambda d: Scenario(fisher_model="inv-pos", solver="osqp"),
     ParameterError, r"fisher_model 'inv-pos' .*solver 'osqp' solves QPs only.*clarabel"),
    ("resampling", lambda d: Scenario(resampling="magic"), UnknownNameError,
     r"resampling scheme 'magic'; valid: .*systematic"),
    ("horizon word", lambda d: Scenario(horizon="long"), ParameterError,
     r"horizon .*'shrinking' or the m of m-MF.*got 'long'"),
    ("receding window 0", lambda d: Scenario(receding_window=0), ParameterError,
     r"receding_window .*>= 1; got 0"),
    ("planning set word", lambda d: Scenario(planning_set="best"), UnknownNameError,
     r"unknown planning_set 'best'; valid: most_likely, most_likely_resampled, systematic"),
    ("horizon 0", lambda d: Scenario(horizon=0), ParameterError, r"horizon .*>= 1; got 0"),
    ("ess_threshold=0", lambda d: Scenario(ess_threshold=0.0), ParameterError,
     r"ess_threshold must be in \(0, 1\]; got 0\.0"),
    ("ess_threshold>1", lambda d: Scenario(ess_threshold=1.5), ParameterError,
     r"ess_threshold must be in \(0, 1\]; got 1\.5"),
    ("ess_threshold=str", lambda d: Scenario(ess_threshold="half"), ParameterError,
     r"ess_threshold must be in \(0, 1\]; got 'half'"),
    ("regularize=str", lambda d: Scenario(regularize="yes"), ParameterError,
     r"regularize must be true or false; got 'yes'"),
    ("regularize=1", lambda d: Scenario(regularize=1), ParameterError,
     r"regularize must be true or false; got 1"),
    ("terrain=int", lambda d: Scenario(terrain=3), ParameterError,
     r"terrain must be a name or a file path; got int"),
    ("unknown field", lambda d: Scenario(speed=3), TypeError, r"speed"),
    # --- TOML scenario files
    ("unknown TOML key", lambda d: load_scenario(toml(d, "T = 3\nspeed = 4\n")),
     ParameterError, r"unknown scenario key\(s\) speed; valid keys: .*dt"),
    ("invalid TOML", lambda d: load_scenario(toml(d, "T = = 3\n")), ParameterError,
     r"sc\.toml' is not valid TOML"),
    ("binary TOML", lambda d: load_scenario(d / "b.toml") if (d / "b.toml").write_bytes(
        b"\xff\xfe\x00") else None, ParameterError, r"b\.toml' is not valid TOML"),
    ("TOML bad value", lambda d: load_scenario(toml(d, 'T = "ten"\n')), ParameterError,
     r"T must be an integer >= 1; got 'ten'"),
    ("TOML bad shape", lambda d: load_scenario(toml(d, "m0 = [1.0, 2.0]\n")), ShapeError,
     r"m0 must have shape \(6\); got shape \(2,\)"),
    ("missing TOML", lambda d: load_scenario(d / "nope.toml"), ParameterError,
     r"nope\.toml' does not exist"),
    ("TOML is a dir", lambda d: load_scenario(d), ParameterError, r"is a directory"),
    ("unknown override", lambda d: load_scenario(None, Tmax=3), ParameterError,
     r"unknown scenario key\(s\) Tmax"),
    # --- terrain files
    ("truncated .asc", lambda d: load_terrain(write(d, "t.asc", asc_text()[:150])),
     TerrainFileError, r"t\.asc: truncated data: expected nrows x ncols = 5 x 6 = 30"),
    ("wrong .asc header", lambda d: load_terrain(
        write(d, "h.asc", asc_text().replace("ncols", "numcols"))),
     TerrainFileError, r"h\.asc, line 1: unknown header key 'numcols'"),
    ("non-numeric .asc header", lambda d: load_terrain(
        write(d, "v.asc", asc_text().replace("cellsize 50.0", "cellsize fifty"))),
     TerrainFileError, r"value of cellsize is not a number: 'fifty'"),
    ("cellsize 0 .asc", lambda d: load_terrain(
        write(d, "c.asc", asc_text().replace("cellsize 50.0", "cellsize 0"))),
     TerrainFileError, r"cellsize must be > 0; got 0"),
    ("NaN hole .asc", lambda d: load_terrain(asc_with(d, "n.asc", 1, 2, "nan")),
     TerrainFileError, r"n\.asc: 1 of 30 cells are NODATA .*not finite.*row 2.*column 3"),
    ("NODATA hole .asc", lambda d: load_terrain(asc_with(d, "nd.asc", 3, 0, "-9999")),
     TerrainFileError, r"nd\.asc: 1 of 30 cells are NODATA \(value -9999\)"),
    ("non-numeric .asc cell", lambda d: load_terrain(asc_with(d, "x.asc", 0, 4, "abc")),
     TerrainFileError, r"x\.asc, line 7: non-numeric value 'abc'"),
    ("extra .asc data", lambda d: load_terrain(write(d, "e.asc", asc_text() + "1 2 3\n")),
     TerrainFileError, r"e\.asc: 3 value\(s\) beyond nrows x ncols = 30"),
    ("non-monotone x", lambda d: load_terrain(npz(d, "m.npz", x=X[::-1], y=Y, z=Z)),
     TerrainFileError, r"x must be strictly increasing; x\[0\] = 250 is followed by"),
    ("repeated y", lambda d: load_terrain(npz(d, "r.npz", x=X, y=np.array([0, 50, 50, 100,
                                                                           150.0]), z=Z)),
     TerrainFileError, r"y must be strictly increasing; y\[1\] = 50 is followed by y\[2\] = 50"),
    ("irregular x", lambda d: load_terrain(npz(d, "i.npz", x=np.array([0, 50, 100, 160, 200,
                                                                        250.0]), y=Y, z=Z)),
     TerrainFileError, r"x must be regularly spaced; its steps range from 40 to 60"),
    ("NaN hole .npz", lambda d: load_terrain(npz(d, "h.npz", x=X, y=Y,
                                                 z=np.where(Z > 120, np.nan, Z))),
     TerrainFileError, r"z has \d+ missing \(NaN or infinite\) cell"),
    ("pickle in .npz", lambda d: load_terrain(pickled_npz(d)), TerrainFileError,
     r"array 'x' is a pickled object array, which is refused"),
    ("raw pickle as .npz", lambda d: load_terrain(raw_pickle(d)), TerrainFileError,
     r"raw\.npz: not a readable \.npz archive.*pickle"),
    ("missing key", lambda d: load_terrain(npz(d, "k.npz", x=X, y=Y, height=Z)),
     TerrainFileError, r"missing array\(s\) z; .*holds: x, y, height"),
    ("z transposed", lambda d: load_terrain(npz(d, "zt.npz", x=X, y=Y, z=Z.T)),
     TerrainFileError, r"z must have shape \(ny, nx\) = \(5, 6\).*got \(6, 5\)"),
    ("string axis", lambda d: load_terrain(npz(d, "s.npz", x=np.array(list("abcdef")),
                                               y=Y, z=Z)),
     TerrainFileError, r"array 'x' must be numeric; got dtype <U1"),
    ("npy as .npz", lambda d: load_terrain(d / "a.npz") if np.save(d / "a.npy", Z) is None
     and (d / "a.npy").rename(d / "a.npz") else None,
     TerrainFileError, r"a\.npz: holds a single array"),
    ("garbage .npz", lambda d: load_terrain(write(d, "g.npz", "not a zip")),
     TerrainFileError, r"g\.npz: not a readable \.npz archive"),
    ("unknown extension", lambda d: load_terrain(d / "map.xyz"), TerrainFileError,
     r"map\.xyz'.*unsupported terrain file type '\.xyz'; supported formats: \.npz"),
    ("unknown map name", lambda d: load_terrain("atlantis"), TerrainFileError,
     r"'atlantis'.*or a terrain name: default"),
    ("missing file", lambda d: load_terrain(d / "nope.npz"), TerrainFileNotFoundError,
     r"terrain file not found: '.*nope\.npz'"),
    ("missing file is FileNotFoundError", lambda d: load_terrain(d / "nope.asc"),
     FileNotFoundError, r"nope\.asc"),
    ("cellsize for .npz", lambda d: load_terrain(npz(d, "o.npz", x=X, y=Y, z=Z), cellsize=5),
     ParameterError, r"cellsize and origin apply only to GeoTIFF"),
    # --- terrain models
    ("off_map policy", lambda d: grid(off_map="wrap"), ParameterError,
     r"off_map must be one of 'clamp', 'raise', 'nan'; got 'wrap'"),
    ("off-map point, raise", lambda d: grid(off_map="raise").height([[1e4, 0.0]]), OffMapError,
     r"1e\+04|10000"),
    ("evaluate xy (3,)", lambda d: grid().evaluate([1.0, 2.0, 3.0]), ShapeError,
     r"xy must have shape \(\.\.\., 2\); got \(3,\)"),
    ("evaluate xy (4, 3)", lambda d: DefaultTerrain().evaluate(np.zeros((4, 3))), ShapeError,
     r"xy must have shape \(\.\.\., 2\); got \(4, 3\)"),
    ("evaluate xy scalar", lambda d: grid().height(5.0), ShapeError, r"got \(\)"),
    ("evaluate xy text", lambda d: grid().evaluate("ab"), ShapeError,
     r"xy must be numeric .*got 'ab'"),
    ("evaluate order", lambda d: grid().evaluate([[1.0, 2.0]], order=3), ShapeError,
     r"order must be 0, 1 or 2; got 3"),
    ("grid too small", lambda d: GridTerrain(X[:3], Y, Z[:, :3]), ValueError,
     r"x must have at least 4 nodes; got 3"),
    # --- SCP options: solvers and Fisher models
    ("SCP solver", lambda d: SCPOptions(solver="gurobi"), UnknownNameError,
     r"solver 'gurobi' is not installed; installed CVXPY solvers:"),
    ("SCP fisher_model", lambda d: SCPOptions(fisher_model="newton"), UnknownNameError,
     r"unknown fisher_model 'newton'; valid: auto, bfgs, exact, exact-abs, gauss-newton, "
     r"hessian, inv-pos, linear"),
    ("SCP inv-pos with osqp", lambda d: SCPOptions(fisher_model="inv-pos", solver="osqp"),
     ParameterError, r"'inv-pos' is an SOCP.*clarabel"),
    ("SCP max_iter", lambda d: SCPOptions(max_iter=0), ParameterError,
     r"max_iter must be an integer >= 1; got 0"),
    ("SCP unknown option", lambda d: SCPOptions(maxiter=5), TypeError, r"maxiter"),
    ("trust region shrink", lambda d: TrustRegionOptions(shrink=1.5), ParameterError,
     r"shrink must be in \(0, 1\); got 1\.5"),
    # --- resampling
    ("resampler name", lambda d: get_resampler("magic"), UnknownNameError,
     r"unknown resampling scheme 'magic'; valid: multinomial, residual"),
    ("filter resampling", lambda d: FilterOptions(resampling="magic"), UnknownNameError,
     r"'magic'.*systematic"),
    ("resample weights<0", lambda d: systematic(np.array([1.2, -0.2]), RNG), ParameterError,
     r"weights must be >= 0; the smallest is -0\.2"),
    ("resample weights NaN", lambda d: systematic(np.array([0.5, np.nan]), RNG),
     ParameterError, r"weights must be finite"),
    # --- ParticleOCP shapes
    ("OCP particles", lambda d: ocp(particles=PARTS[:, :5]), ShapeError,
     r"particles must have shape \(\*, 6\); got shape \(5, 5\)"),
    ("OCP particles NaN", lambda d: ocp(particles=PARTS * np.nan), ShapeError,
     r"particles must be finite"),
    ("OCP weights length", lambda d: ocp(weights=W[:4]), ShapeError,
     r"weights must have shape \(5\); got shape \(4,\)"),
    ("OCP weights sum", lambda d: ocp(weights=W * 0.9), ParameterError,
     r"weights must sum to 1; they sum to 0\.9"),
    ("OCP weights negative", lambda d: ocp(weights=np.array([0.5, 0.5, 0.2, 0.1, -0.3])),
     ParameterError, r"weights must be >= 0; the smallest is -0\.3"),
    ("OCP noise", lambda d: ocp(noise=np.zeros((3, 4, 6))), ShapeError,
     r"noise must have shape \(\*, 5, 6\); got shape \(3, 4, 6\)"),
    ("OCP empty horizon", lambda d: ocp(noise=np.zeros((0, 5, 6))), ShapeError,
     r"noise must have at least one step"),
    ("OCP P_l shape", lambda d: ocp(P_l=np.eye(5)), ShapeError,
     r"P_l must have shape \(6, 6\); got shape \(5, 5\)"),
    ("OCP P_l singular", lambda d: ocp(P_l=np.zeros((6, 6))), ParameterError,
     r"P_l must be positive definite; its smallest eigenvalue is 0"),
    ("OCP u shape", lambda d: ocp().cost(np.zeros((2, 3))), ShapeError,
     r"u must have shape \(3, 3\); got shape \(2, 3\)"),
    # --- run_closed_loop seeds (a run spawns three streams from one seed)
    ("run rng float", lambda d: run_closed_loop(TINY, "straight", rng=1.5), ParameterError,
     r"rng must be a seed \(an int >= 0 .*got 1\.5"),
    ("run rng bool", lambda d: run_closed_loop(TINY, "straight", rng=True), ParameterError,
     r"rng must be a seed.*got True"),
    ("run rng negative", lambda d: run_closed_loop(TINY, "straight", rng=-3), ParameterError,
     r"rng must be a seed.*got -3"),
    ("run rng text", lambda d: run_closed_loop(TINY, "straight", rng="0"), ParameterError,
     r"rng must be a seed.*got '0'"),
    # --- ParticleFilter inputs
    ("filter n_particles", lambda d: ParticleFilter(SC.dynamics_model(), Altimeter(
        DefaultTerrain(), 1.0), 0, RNG), ParameterError, r"n_particles must be .*got 0"),
    ("filter m0", lambda d: pf().initialize(np.zeros(5), np.eye(6)), ShapeError,
     r"m0 must have shape \(6\); got shape \(5,\)"),
    ("filter P0", lambda d: pf().initialize(np.zeros(6), NOT_PSD), ParameterError,
     r"P0 must be positive semi-definite; its smallest eigenvalue is -1"),
    ("filter u", lambda d: pf().predict(np.zeros(2)), ShapeError,
     r"u must have shape \(3\); got shape \(2,\)"),
    ("filter u NaN", lambda d: pf().predict(np.array([0.0, np.nan, 0.0])), ShapeError,
     r"u must be finite"),
    ("filter z vector", lambda d: pf().update(np.zeros(2)), ShapeError,
     r"z must be a scalar measurement; got shape \(2,\)"),
    ("filter z text", lambda d: pf().update("high"), ShapeError,
     r"z must be a scalar measurement .*got 'high'"),
    ("filter ns > N", lambda d: pf().most_likely(21), ParameterError,
     r"ns must be <= the number of particles 20; got 21"),
    ("filter set_particles", lambda d: pf().set_particles(np.zeros((3, 5))), ShapeError,
     r"particles must have shape \(\*, 6\); got shape \(3, 5\)"),
    ("altimeter R", lambda d: Altimeter(DefaultTerrain(), -1.0), ParameterError,
     r"R must be finite and > 0; got -1"),
]


# ----------------------------------------------------------------------------- round 2
# Each kind of hostile or careless input is tried with several values: the mechanism
# (a range, a type check, a size estimate, ...) is what is tested, not one value.
HUGE_LIST = ["x"] * 200_000


def small_map(d, **over):
    """A 2 km square map as .npz (``x``/``y``/``z`` overridable)."""
    x = np.linspace(0.0, 1900.0, 20)
    y = np.linspace(0.0, 1900.0, 20)
    arrays = dict(x=x, y=y, z=100.0 + 0.01 * x[None, :] + 0.02 * y[:, None])
    arrays.update(over)
    return npz(d, "small.npz", **arrays)


def asc_header(d, key, value):
    """The reference .asc with one header value replaced."""
    lines = asc_text().splitlines()
    for i, line in enumerate(lines):
        if line.split()[0].lower() == key.lower():
            lines[i] = f"{line.split()[0]} {value}"
    return write(d, f"{key}.asc", "\n".join(lines) + "\n")


def nodata_asc(d, nodata, cell):
    text = asc_text().replace("NODATA_value -9999", f"NODATA_value {nodata}")
    lines = text.splitlines()
    vals = lines[8].split()
    vals[1] = cell
    lines[8] = " ".join(vals)
    return write(d, "nd.asc", "\n".join(lines) + "\n")


def solve(**kw):
    from sqp_tan.planning.scp import solve_scp

    return solve_scp(ocp(), **kw)


def campaign(d, sc=SC, policies=("straight",), out="out", **kw):
    from sqp_tan.campaign.runner import run_campaign

    return run_campaign(sc, policies, d / out, progress=False, **kw)


ROUND2 = [
    # --- physical magnitudes of the scenario, named with their range
    *[(f"dt={v!r}", lambda d, v=v: Scenario(dt=v), ParameterError,
       r"dt must be between 0\.001 and 100000 s; got " + re.escape(f"{v!r}"))
      for v in (1e308, 5e-324, 1e6, 1e-4)],
    *[(f"R={v!r}", lambda d, v=v: Scenario(R=v), ParameterError,
       r"R must be between 1e-08 and 1e\+10 m\^2; got " + re.escape(f"{v!r}"))
      for v in (1e308, 5e-324, 1e11, 1e-9)],
    *[(f"{k}={v!r}", lambda d, k=k, v=v: Scenario(**{k: v}), ParameterError,
       rf"{k} must be between .*; got " + re.escape(f"{v!r}"))
      for k, v in (("alpha", 1e308), ("alpha", 5e-324), ("gamma", 1e13), ("beta", 1e300),
                   ("u_max", 1e5), ("sigma_a", 1e9), ("drag", 1e6))],
    ("m0 position 1e308", lambda d: Scenario(m0=[1e308, 0, 1500, 50, 0, 0]), ParameterError,
     r"m0 must have \|position\| <= 1e\+08 m and \|velocity\| <= 100000 m/s"),
    ("m0 speed 1e6", lambda d: Scenario(m0=[0, 0, 1500, 1e6, 0, 0]), ParameterError,
     r"m0 must have .*velocity"),
    ("target -1e9", lambda d: Scenario(target=[-1e9, 0, 1500, 50, 0, 0]), ParameterError,
     r"target must have \|position\| <= 1e\+08 m"),
    ("start 1e308", lambda d: Scenario(start=(1e308, 0.0)), ParameterError,
     r"start must be within 1e\+08 m of the origin"),
    ("target_xy -1e300", lambda d: Scenario(target_xy=(0.0, -1e300)), ParameterError,
     r"target_xy must be within 1e\+08 m"),
    ("P0 1e300", lambda d: Scenario(P0=1e300 * np.eye(6)), ParameterError,
     r"P0 must have entries <= 1e\+16 .*its largest is 1e\+300"),
    ("Q 1e20", lambda d: Scenario(Q=1e20 * np.eye(6)), ParameterError,
     r"Q must have entries <= 1e\+16"),
    # --- no bool where a number is meant
    *[(f"{k}=True", lambda d, k=k: load_scenario(None, **{k: True}), ParameterError,
       rf"{k} must be a number, not true/false; got True")
      for k in ("dt", "alpha", "R", "gamma", "beta", "u_max", "sigma_a")],
    ("R=np.True_", lambda d: Scenario(R=np.True_), ParameterError, r"R must be a number, not"),
    ("m0 of bools", lambda d: Scenario(m0=[True] * 6), ShapeError,
     r"m0 must be numeric, not true/false"),
    ("ess_threshold=True", lambda d: Scenario(ess_threshold=True), ParameterError,
     r"ess_threshold must be in \(0, 1\]; got True"),
    ("horizon=True", lambda d: Scenario(horizon=True), ParameterError,
     r"horizon .*got True"),
    ("TOML dt = true", lambda d: load_scenario(toml(d, "dt = true\n")), ParameterError,
     r"dt must be a number, not true/false"),
    # --- names in messages
    *[(f"horizon={v!r}", lambda d, v=v: Scenario(horizon=v), ParameterError,
       r"horizon \('shrinking' or the m of m-MF\) must be an integer >= 1; got "
       + re.escape(repr(v))) for v in ("²", "3.5", "-2", "", "٣")],
    # --- long values are cut short in messages
    ("T = 200000 strings", lambda d: Scenario(T=HUGE_LIST), ParameterError,
     r"T must be an integer >= 1; got <list of 200000 items>$"),
    ("m0 = 200000 strings", lambda d: Scenario(m0=HUGE_LIST), ShapeError,
     r"m0 must be numeric array-like; got <list of 200000 items>$"),
    ("fisher_cost = long", lambda d: Scenario(fisher_cost="y" * 100_000), UnknownNameError,
     r"fisher_cost must be one of .*; got 'y{10,}\.\.\.$"),
    ("TOML 50000 strings", lambda d: load_scenario(toml(d, "dt = [" + ", ".join(
        ['"x"'] * 50_000) + "]\n")), ParameterError, r"dt must be a number; got <list of "),
    ("TOML long unknown key", lambda d: load_scenario(toml(d, "k" * 5000 + " = 1\n")),
     ParameterError, r"unknown scenario key\(s\) 'k{10,}\.\.\.; valid keys"),
    # --- start and target on the map
    *[(f"{k}={v} off the map", lambda d, k=k, v=v: load_scenario(
        None, terrain=str(small_map(d)), **{k: v}), ParameterError,
       rf"{k[:5] if k == 'start' else 'target'} \(.*\) is off the map .*small\.npz.*covers "
       r"x 0\.\.1900 m and y 0\.\.1900 m")
      for k, v in (("start", (-50000.0, 700.0)), ("start", (700.0, 5000.0)),
                   ("target_xy", (1901.0, 700.0)), ("target_xy", (0.0, -1.0)))],
    # --- terrain files: header values, NODATA, plausible coordinates and heights
    *[(f".asc {k} {v}", lambda d, k=k, v=v: load_terrain(asc_header(d, k, v)),
       TerrainFileError, rf"{k}\.asc, line \d: value of {k} must be finite; got '{v}'")
      for k, v in (("ncols", "inf"), ("ncols", "nan"), ("nrows", "-inf"), ("cellsize", "inf"),
                   ("xllcorner", "nan"))],
    *[(f".asc {k} {v}", lambda d, k=k, v=v: load_terrain(asc_header(d, k, v)),
       TerrainFileError, rf"value of {k} is beyond the plausible 1e\+08 m; got '{v}'")
      for k, v in (("xllcorner", "1e300"), ("yllcorner", "-2e9"), ("cellsize", "1e12"))],
    *[(f"NODATA {nd} as {cell}", lambda d, nd=nd, cell=cell: load_terrain(
        nodata_asc(d, nd, cell)), TerrainFileError,
       r"nd\.asc: 1 of 30 cells are NODATA")
      for nd, cell in (("-3.4028234663852886e+38", "-3.40282e+38"),
                       ("-3.4028234663852886e+38", "-3.4028e+38"),
                       ("-3.40282e+38", "-3.4028234663852886e+38"),
                       ("-9999", "-9999.00001"), ("1e30", "1.00000e+30"))],
    *[(f"heights {v}", lambda d, v=v: load_terrain(asc_with(d, "hh.asc", 2, 2, v)),
       TerrainFileError, r"hh\.asc: heights range from .* outside the plausible "
       r"-12000\.\.10000 m .*height_range=None")
      for v in ("-3.4e38", "20000", "-50000", "1e300")],
    *[(f".npz {k} x {f:g}", lambda d, k=k, f=f: load_terrain(small_map(
        d, **{k: np.linspace(0.0, 1900.0, 20) * f})), TerrainFileError,
       rf"small\.npz: {k} coordinates reach .* beyond the plausible 1e\+08 m")
      for k, f in (("x", 1e300), ("y", 1e300), ("x", 1e6))],
    ("height_range reversed", lambda d: load_terrain(small_map(d), height_range=(5, 1)),
     ParameterError, r"height_range must be \(low, high\) with low < high; got \(5, 1\)"),
    # --- solve_scp options
    *[(f"solver_options {solver} {key}", lambda d, solver=solver, key=key: solve(
        solver=solver, solver_options={key: 5}), ParameterError,
       rf"unknown solver_options for solver '{solver}': '{key}'; valid names: .*{valid}")
      for solver, key, valid in (("osqp", "max_iterr", "max_iter"),
                                 ("osqp-raw", "eps", "eps_abs"),
                                 ("clarabel", "eps_abs", "tol_gap_abs"),
                                 ("osqp", "verbosity", "verbose"))],
    ("solver_options list", lambda d: solve(solver_options=[("max_iter", 5)]), ParameterError,
     r"solver_options must be a dict; got \[\('max_iter', 5\)\]"),
    *[(f"trust_region={v!r}", lambda d, v=v: solve(trust_region=v), ParameterError,
       r"trust_region must be a TrustRegionOptions or a dict of its fields; got "
       + re.escape(repr(v))) for v in ("big", 3.0, None)],
    ("starts one array", lambda d: solve(starts=np.zeros((3, 3))), ShapeError,
     r"starts must be a sequence of control sequences of shape \(n, 3\); got one array "
     r"of shape \(3, 3\)"),
    ("starts wrong shape", lambda d: solve(starts=[np.zeros((4, 3))]), ShapeError,
     r"starts\[0\] must have shape \(3, 3\); got shape \(4, 3\)"),
    ("starts=5", lambda d: solve(starts=5), ParameterError,
     r"starts must be a sequence of control sequences"),
    ("raise_on_failure='yes'", lambda d: solve(raise_on_failure="yes"), ParameterError,
     r"raise_on_failure must be True or False; got 'yes'"),
    # --- ParticleOCP
    *[(f"OCP costs={v!r}", lambda d, v=v: ocp(costs=v), ParameterError,
       rf"ParticleOCP needs a Costs \(or a Scenario\) as its first argument; got "
       rf"{type(v).__name__}")
      for v in (None, "default", {})],
    *[(f"OCP particles x {f:g}", lambda d, f=f: ocp(particles=PARTS * f),
       ParameterError, r"particles must have \|position\| <= 1e\+08 m")
      for f in (1e300, 1e10)],
    ("OCP noise 1e300", lambda d: ocp(noise=NOISE + 1e300), ParameterError,
     r"noise must have \|position\| <= 1e\+08 m"),
    *[(f"OCP P_l {f:g} I", lambda d, f=f: ocp(P_l=f * np.eye(6)), ParameterError,
       r"P_l must have entries <= 1e\+16") for f in (1e300, 1e20)],
    # --- campaigns
    *[(f"campaign sc={v!r}", lambda d, v=v: campaign(d, sc=v), ParameterError,
       rf"sc must be a Scenario; got {type(v).__name__}") for v in (None, "default")],
    ("campaign policies=[3]", lambda d: campaign(d, policies=[3]), ParameterError,
     r"policies must be names \(str\); got 3"),
    ("campaign policies=5", lambda d: campaign(d, policies=5), ParameterError,
     r"policies must be a policy name or a sequence of names; got 5"),
    ("campaign policy 'fishr'", lambda d: campaign(d, policies="fishr"), UnknownNameError,
     r"unknown policy 'fishr'; valid: .*fisher"),
    ("campaign options", lambda d: campaign(d, options={"seeding": "never"}), ParameterError,
     r"options must be a ClosedLoopOptions; got dict"),
    *[(f"campaign {k}={v:g}", lambda d, k=k, v=v: campaign(d, sc=SC.replace(**{k: v})),
       ParameterError, r"a run with .*needs about .* of memory, more than the .* "
       "available; lower N, T or Ns") for k, v in (("T", 10**10), ("N", 10**11))],
    *[(f"campaign runs={v:g}", lambda d, v=v: campaign(d, sc=SC.replace(runs=v, T=1)),
       ParameterError, rf"{v} run file\(s\) of T=1 steps need about .* of disk, more "
       "than the .* free") for v in (10**11, 10**14)],
    *[(f"campaign out={name[:10]}", lambda d, name=name: campaign(d, out=name),
       OutputDirError, rf"output folder .* {why}")
      for name, why in (("afile", "exists and is not a folder"),
                        ("afile/sub", "is not writable: a part of the path is a file"),
                        ("loop", "is a broken symbolic link"),
                        ("a" * 300, "is not usable: the path .* is too long"))],
]


def _prepare(d):
    (d / "afile").write_text("a file, not a folder")
    (d / "loop").symlink_to(d / "loop2")
    (d / "loop2").symlink_to(d / "loop")


@pytest.mark.parametrize("make, exc, match", [c[1:] for c in ROUND2],
                         ids=[c[0] for c in ROUND2])
def test_round2_bad_input_raises_a_clear_short_error(make, exc, match, tmp_path):
    _prepare(tmp_path)
    with pytest.raises(exc, match=match) as info:
        make(tmp_path)
    err = info.value
    assert isinstance(err, SqpTanError), type(err)
    assert isinstance(err, (ValueError, OSError)), type(err)
    assert len(str(err)) < 1200, len(str(err))
    assert "\n" not in str(err)


def test_round2_case_names_are_distinct():
    assert len({c[0] for c in ROUND2}) == len(ROUND2)


@pytest.mark.parametrize("make, exc, match", [c[1:] for c in CASES],
                         ids=[c[0] for c in CASES])
def test_bad_input_raises_a_clear_error(make, exc, match, tmp_path):
    with pytest.raises(exc, match=match) as info:
        make(tmp_path)
    err = info.value
    # the family, and the matching built-in
    if not isinstance(err, TypeError):
        assert isinstance(err, SqpTanError), type(err)
        assert isinstance(err, ValueError), type(err)
    assert "\n" not in str(err) and len(str(err)) < 1200, str(err)


def test_case_names_are_distinct():
    assert len({c[0] for c in CASES}) == len(CASES)


def test_save_asc_round_trip_is_the_reference(tmp_path):
    """The hand-written .asc of the table is a valid map: the faults above are the only ones."""
    ter = load_terrain(write(tmp_path, "ok.asc", asc_text()))
    np.testing.assert_allclose(ter.z, Z, rtol=0, atol=1e-12)
    save_terrain_asc(tmp_path / "w.asc", X, Y, Z)
    np.testing.assert_allclose(load_terrain(tmp_path / "w.asc").z, Z, rtol=0, atol=1e-9)


# ----------------------------------------------------------------------------- CLI
CLI_CASES = [
    (["--terrain", "map.xyz"], r"unsupported terrain file type '\.xyz'"),
    (["--terrain", "{tmp}/missing.npz"], r"terrain file not found: '.*missing\.npz'"),
    (["--runs", "-2"], r"argument --runs: expected a positive integer; got '-2'"),
    (["--runs", "0"], r"argument --runs: expected a positive integer; got '0'"),
    (["--start", "1;2"], r"argument --start: expected two numbers X,Y .*got '1;2'"),
    (["--start", "nan,0"], r"argument --start: X,Y must be finite; got 'nan,0'"),
    (["--target", "1,2,3"], r"argument --target: expected two numbers X,Y"),
    (["--particles", "0"], r"argument --particles: expected a positive integer; got '0'"),
    (["--particles", "10", "--ns", "20"], r"Ns must be <= N; got Ns=20, N=10"),
    (["--solver", "gurobi"], r"argument --solver: invalid choice: 'gurobi'"),
    (["--fisher-model", "newton"], r"argument --fisher-model: invalid choice: 'newton'"),
    (["--dt", "0"], r"argument --dt: expected a finite number > 0; got '0'"),
    (["--beta", "-1"], r"argument --beta: expected a finite number >= 0; got '-1'"),
    (["--seed", "-3"], r"argument --seed: expected an integer >= 0; got '-3'"),
    (["--jobs", "-5"], r"argument --jobs: expected a positive integer or -1"),
    (["--policy", "zigzag"], r"argument --policy: invalid choice: 'zigzag'"),
    (["--config", "{tmp}/none.toml"], r"none\.toml' does not exist"),
    (["--config", "{tmp}/bad.toml"], r"bad\.toml' is not valid TOML"),
    (["--config", "{tmp}/key.toml"], r"unknown scenario key\(s\) speed"),
]


CLI_ROUND2 = [
    # magnitudes, named with their range
    *[([opt, v], rf"{key} must be between .*; got {re.escape(got)}")
      for opt, key, v, got in (("--dt", "dt", "1e308", "1e+308"), ("--dt", "dt", "5e-324",
                                                                   "5e-324"),
                               ("--R", "R", "1e308", "1e+308"), ("--R", "R", "5e-324", "5e-324"),
                               ("--alpha", "alpha", "1e308", "1e+308"),
                               ("--alpha", "alpha", "5e-324", "5e-324"),
                               ("--gamma", "gamma", "1e300", "1e+300"),
                               ("--beta", "beta", "1e300", "1e+300"))],
    (["--start", "1e308,0"], r"start must be within 1e\+08 m"),
    (["--target", "0,-1e300"], r"target_xy must be within 1e\+08 m"),
    # negative numbers work without '=' (and are then judged on their value)
    (["--start", "-1e9,0"], r"start must be within 1e\+08 m"),
    (["--target", "-5e9,-2"], r"target_xy must be within 1e\+08 m"),
    (["--beta", "-1e-3"], r"argument --beta: expected a finite number >= 0; got '-1e-3'"),
    (["--dt", "-.5"], r"argument --dt: expected a finite number > 0; got '-.5'"),
    (["--R", "-inf"], r"argument --R: expected a finite number > 0; got '-inf'"),
    # off the map
    (["--terrain", "{tmp}/small.npz", "--start", "-50000,700"],
     r"start \(-50000, 700\) is off the map .*small\.npz.*covers x 0\.\.1900 m"),
    (["--terrain", "{tmp}/small.npz", "--start=700,-1"], r"start \(700, -1\) is off the map"),
    (["--terrain", "{tmp}/small.npz", "--target", "5000,700"],
     r"target \(5000, 700\) is off the map"),
    # sizes: memory and disk estimated up front
    (["--T", "10000000000"], r"needs about .* GB of memory, more than the .* available"),
    (["--particles", "100000000000", "--ns", "10"], r"N=100000000000 particles.*of memory"),
    (["--T", "100000", "--ns", "1000", "--particles", "1000"], r"of memory"),
    (["--runs", "100000000000", "--T", "1"], r"run file\(s\) of T=1 steps need about .* of "
                                            r"disk"),
    (["--runs", "10000000000000"], r"20000000000000 run file\(s\) .* of disk"),
    (["--T", "2000000", "--ns", "5"], r"T=2000000 steps and Ns=5 needs about .* of memory"),
    # the output folder: checked before any work
    (["--out", "{tmp}/afile"], r"output folder '.*afile' exists and is not a folder"),
    (["--out", "/dev/null"], r"output folder '/dev/null' exists and is not a folder"),
    (["--out", "{tmp}/loop"], r"output folder '.*loop' is a broken symbolic link"),
    (["--out", "{tmp}/afile/sub"], r"not writable: a part of the path is a file"),
    (["--out", "{tmp}/" + "a" * 300], r"is not usable: the path \(or one of its names\) is "
                                      r"too long"),
    (["--out", "{tmp}/" + "b" * 300 + "/c"], r"too long"),
    (["--out", "{tmp}/loop/runs"], r"symbolic-link loop"),
    # terrain files
    (["--terrain", "{tmp}/inf.asc"], r"inf\.asc, line 1: value of ncols must be finite; got "
                                     r"'inf'"),
    (["--terrain", "{tmp}/nan.asc"], r"nan\.asc, line 1: value of ncols must be finite"),
    (["--terrain", "{tmp}/f32.asc"], r"f32\.asc: 1 of 30 cells are NODATA"),
    (["--terrain", "{tmp}/high.asc"], r"high\.asc: heights range from .* outside the "
                                      r"plausible"),
    (["--terrain", "{tmp}/far.npz"], r"far\.npz: x coordinates reach .* beyond the plausible"),
    # TOML files: no bool for a number, long values cut
    (["--config", "{tmp}/bool.toml"], r"dt must be a number, not true/false; got True"),
    (["--config", "{tmp}/alpha.toml"], r"alpha must be a number, not true/false"),
    (["--config", "{tmp}/long.toml"], r"m0 must be numeric array-like; got <list of 50000 "
                                      r"items>"),
    (["--config", "{tmp}/horizon.toml"], r"horizon \('shrinking' or the m of m-MF\) must "
                                         r"be an integer >= 1; got '²'"),
]


def _cli_files(d):
    (d / "bad.toml").write_text("T = = 3\n")
    (d / "key.toml").write_text("T = 3\nspeed = 4\n")
    (d / "bool.toml").write_text("dt = true\n")
    (d / "alpha.toml").write_text("alpha = false\n")
    (d / "long.toml").write_text("m0 = [" + ", ".join(['"x"'] * 50_000) + "]\n")
    (d / "horizon.toml").write_text('horizon = "²"\n')
    (d / "afile").write_text("not a folder")
    (d / "loop").symlink_to(d / "loop2")
    (d / "loop2").symlink_to(d / "loop")
    small_map(d, x=np.linspace(0.0, 1900.0, 20) * 1e300).rename(d / "far.npz")
    small_map(d)
    asc_header(d, "ncols", "inf").rename(d / "inf.asc")
    asc_header(d, "ncols", "nan").rename(d / "nan.asc")
    nodata_asc(d, "-3.4028234663852886e+38", "-3.40282e+38").rename(d / "f32.asc")
    asc_with(d, "high.asc", 1, 1, "25000")


ALL_CLI = [*CLI_CASES, *CLI_ROUND2]


@pytest.mark.parametrize("argv, match", ALL_CLI, ids=[" ".join(a)[:60] for a, _ in ALL_CLI])
def test_cli_bad_input_exits_2_with_a_message(argv, match, tmp_path, capsys, monkeypatch):
    import sqp_tan.campaign.runner as ex

    _cli_files(tmp_path)
    monkeypatch.setattr(ex, "_run_one", lambda *a: pytest.fail("a run was started"))
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    out = tmp_path / "out"
    if "--out" not in argv:
        argv += ["--out", str(out)]
    code = cli.main(["run", *argv, "--quiet", "--no-plots"])
    _, err = capsys.readouterr()
    assert code == 2, err
    assert re.search(match, err), err
    assert err.startswith("usage:") or err.startswith("sqp-tan: error:"), err
    assert "Traceback" not in err
    if err.startswith("sqp-tan: error:"):
        assert len(err.strip().splitlines()) == 1 and len(err) < 1200, err
    assert not (out / "summary.json").exists()


def test_cli_cases_are_distinct():
    assert len({" ".join(a) for a, _ in ALL_CLI}) == len(ALL_CLI)


def test_negative_coordinates_parse_without_equals():
    from sqp_tan.cli import _join_negative_values, build_parser

    parser = build_parser()
    for argv, want in ((["--start", "-50000,700"], (-50000.0, 700.0)),
                       (["--start", "-1.5e3,-2"], (-1500.0, -2.0)),
                       (["--start", "-.5,0"], (-0.5, 0.0))):
        args = parser.parse_args(_join_negative_values(parser, ["run", *argv]))
        assert args.start == want
    # a real option after a value-taking option is left alone
    assert _join_negative_values(parser, ["run", "--out", "-q"]) == ["run", "--out", "-q"]
    args = parser.parse_args(_join_negative_values(parser, ["run", "--beta", "-0", "-q"]))
    assert args.beta == 0.0 and args.quiet
