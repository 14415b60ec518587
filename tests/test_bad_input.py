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
from sqp_tan.closed_loop import run_closed_loop
from sqp_tan.dem import GridTerrain
from sqp_tan.errors import (
    OffMapError,
    ParameterError,
    ShapeError,
    SqpTanError,
    TerrainFileError,
    UnknownNameError,
)
from sqp_tan.filter import FilterOptions, ParticleFilter
from sqp_tan.measurement import Altimeter
from sqp_tan.problem import ParticleOCP
from sqp_tan.resampling import get_resampler, systematic
from sqp_tan.scenario import Scenario, load_scenario
from sqp_tan.scp import SCPOptions, TrustRegionOptions
from sqp_tan.terrain import DefaultTerrain
from sqp_tan.terrain_io import TerrainFileNotFoundError, load_terrain, save_terrain_asc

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
    args = dict(sc=SC, particles=PARTS, weights=W, noise=NOISE, P_l=P_L)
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
     r"fisher_model must be one of .*hessian.*; got 'newton'"),
    ("dynamics", lambda d: Scenario(dynamics="quadrotor"), UnknownNameError,
     r"dynamics must be one of double-integrator, drag; got 'quadrotor'"),
    ("solver", lambda d: Scenario(solver="gurobi"), UnknownNameError,
     r"solver 'gurobi' is not installed; installed CVXPY solvers: .*osqp"),
    ("inv-pos with osqp", lambda d: Scenario(fisher_model="inv-pos", solver="osqp"),
     ParameterError, r"fisher_model 'inv-pos' .*solver 'osqp' solves QPs only.*clarabel"),
    ("resampling", lambda d: Scenario(resampling="magic"), UnknownNameError,
     r"resampling scheme 'magic'; valid names: .*systematic"),
    ("horizon word", lambda d: Scenario(horizon="long"), ParameterError,
     r"horizon .*'shrinking' or the m of m-MF.*got 'long'"),
    ("receding window 0", lambda d: Scenario(receding_window=0), ParameterError,
     r"receding_window .*>= 1; got 0"),
    ("planning set word", lambda d: Scenario(planning_set="best"), UnknownNameError,
     r"unknown planning_set 'best'; valid: most_likely, systematic"),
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
     r"unknown fisher_model 'newton'; valid: linear, gauss-newton, hessian"),
    ("SCP inv-pos with osqp", lambda d: SCPOptions(fisher_model="inv-pos", solver="osqp"),
     ParameterError, r"'inv-pos' is an SOCP.*clarabel"),
    ("SCP max_iter", lambda d: SCPOptions(max_iter=0), ParameterError,
     r"max_iter must be an integer >= 1; got 0"),
    ("SCP unknown option", lambda d: SCPOptions(maxiter=5), TypeError, r"maxiter"),
    ("trust region shrink", lambda d: TrustRegionOptions(shrink=1.5), ParameterError,
     r"shrink must be in \(0, 1\); got 1\.5"),
    # --- resampling
    ("resampler name", lambda d: get_resampler("magic"), UnknownNameError,
     r"unknown resampling scheme 'magic'; valid names: multinomial, residual"),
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
    ("run rng Generator", lambda d: run_closed_loop(TINY, "straight",
                                                    rng=np.random.default_rng(0)),
     ParameterError, r"rng must be a seed.*got Generator.*cannot be split"),
    ("run rng float", lambda d: run_closed_loop(TINY, "straight", rng=1.5), ParameterError,
     r"rng must be a seed: an int >= 0 .*got 1\.5"),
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
    assert "Traceback" not in str(err)


def test_the_table_is_big_and_distinct():
    assert len(CASES) >= 30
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


@pytest.mark.parametrize("argv, match", CLI_CASES, ids=[" ".join(a) for a, _ in CLI_CASES])
def test_cli_bad_input_exits_2_with_a_message(argv, match, tmp_path, capsys):
    (tmp_path / "bad.toml").write_text("T = = 3\n")
    (tmp_path / "key.toml").write_text("T = 3\nspeed = 4\n")
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    out = tmp_path / "out"
    code = cli.main(["run", *argv, "--out", str(out), "--quiet", "--no-plots"])
    _, err = capsys.readouterr()
    assert code == 2, err
    assert re.search(match, err), err
    assert err.startswith("usage:") or err.startswith("sqp-tan: error:"), err
    assert "Traceback" not in err
    assert not (out / "summary.json").exists()
