"""sqp_tan: dual control by sequential convex programming for terrain-aided navigation.

A drone measures only its height above a known terrain; a particle filter
localises it, and a receding-horizon controller chooses controls that also
make the future estimate better, by rewarding Fisher information
(``beta / tr(diag(w) J_k)``) in its cost. Each receding step solves the
deterministic particle problem ``P_CF^l`` by trust-region sequential convex
programming (CVXPY with OSQP or Clarabel).

The layers, in the order data flows through them:

* models: :mod:`~sqp_tan.dynamics`, :mod:`~sqp_tan.terrain`, :mod:`~sqp_tan.dem`,
  :mod:`~sqp_tan.terrain_io`, :mod:`~sqp_tan.measurement`;
* estimation: :mod:`~sqp_tan.filter`, :mod:`~sqp_tan.mpf`,
  :mod:`~sqp_tan.estimators` (registry, :func:`~sqp_tan.estimators.estimate`),
  :mod:`~sqp_tan.resampling`,
  :mod:`~sqp_tan.fisher` (PCRB and its control derivatives), :mod:`~sqp_tan.kalman`;
* control: :mod:`~sqp_tan.problem` (``ParticleOCP``), :mod:`~sqp_tan.scp`
  (``solve_scp``) with :mod:`~sqp_tan.trust_region`, :mod:`~sqp_tan.subproblem` and
  :mod:`~sqp_tan.qp_osqp`;
* studies: :mod:`~sqp_tan.scenario`, :mod:`~sqp_tan.policies`,
  :mod:`~sqp_tan.closed_loop`, :mod:`~sqp_tan.run_record`,
  :mod:`~sqp_tan.experiments`, :mod:`~sqp_tan.plots`, :mod:`~sqp_tan.cli`,
  :mod:`sqp_tan.compare` (the solver comparison, imported on demand).

>>> import numpy as np, sqp_tan
>>> sc = sqp_tan.Scenario.default(T=5, Ns=8)
>>> rng = np.random.default_rng(0)
>>> parts = sc.m0 + rng.normal(size=(8, 6)) * np.sqrt(np.diag(sc.P0))
>>> noise = sc.dynamics_model().sample_noise(rng, (5, 8))
>>> ocp = sqp_tan.ParticleOCP(sc, parts, np.full(8, 1 / 8), noise, sc.P0)
>>> res = sqp_tan.solve_scp(ocp, ocp.straight_guidance())
>>> res.u.shape, res.cost <= ocp.cost(ocp.straight_guidance())
((5, 3), True)
"""

from . import (
    closed_loop,
    dem,
    dynamics,
    errors,
    estimators,
    experiments,
    filter,
    fisher,
    kalman,
    measurement,
    mpf,
    policies,
    problem,
    qp_osqp,
    resampling,
    run_record,
    scenario,
    scp,
    subproblem,
    terrain,
    terrain_io,
    trust_region,
)
from .closed_loop import ClosedLoopOptions, RunResult, run_closed_loop
from .dem import GridTerrain
from .dynamics import (
    DoubleIntegrator,
    DragDoubleIntegrator,
    Dynamics,
    acceleration_noise_cov,
    register_dynamics,
)
from .errors import (
    FilterCollapseError,
    FilterWarning,
    MeasurementWarning,
    OffMapError,
    ParameterError,
    ShapeError,
    SolverFailure,
    SolverWarning,
    SqpTanError,
    SqpTanWarning,
    TerrainError,
    TerrainFileError,
    UnknownNameError,
)
from .estimators import (
    EstimateResult,
    Estimator,
    estimate,
    estimator_names,
    get_estimator,
    register_estimator,
)
from .experiments import CampaignResult, run_campaign, summarize
from .filter import FilterOptions, ParticleFilter, UpdateInfo
from .fisher import FisherInformation, PCRBTracker, fisher_hessian, fisher_information
from .kalman import kalman_filter
from .measurement import Altimeter
from .mpf import MarginalizedParticleFilter
from .problem import FisherCost, ParticleOCP, register_fisher_cost
from .resampling import effective_sample_size, register_resampler
from .scenario import Scenario, load_scenario
from .scp import SCPOptions, SCPResult, TrustRegionOptions, solve_scp, update_radius
from .terrain import DefaultTerrain, PlanarTerrain, QuadraticTerrain, Terrain
from .terrain_io import load_terrain, save_terrain_asc, save_terrain_npz

__version__ = "0.1.0"

__all__ = [
    # models
    "Dynamics", "DoubleIntegrator", "DragDoubleIntegrator", "acceleration_noise_cov",
    "register_dynamics",
    "Terrain", "DefaultTerrain", "PlanarTerrain", "QuadraticTerrain", "GridTerrain",
    "load_terrain", "save_terrain_npz", "save_terrain_asc", "Altimeter",
    # estimation
    "ParticleFilter", "FilterOptions", "UpdateInfo", "effective_sample_size",
    "register_resampler", "fisher_information", "fisher_hessian", "FisherInformation",
    "PCRBTracker", "MarginalizedParticleFilter", "Estimator", "register_estimator",
    "get_estimator", "estimator_names", "estimate", "EstimateResult",
    "kalman_filter",
    # control
    "ParticleOCP", "FisherCost", "register_fisher_cost", "solve_scp", "SCPOptions",
    "SCPResult", "TrustRegionOptions", "update_radius",
    # studies
    "Scenario", "load_scenario", "run_closed_loop", "ClosedLoopOptions", "RunResult",
    "run_campaign", "CampaignResult", "summarize",
    # errors and warnings
    "SqpTanError", "ParameterError", "ShapeError", "TerrainError", "TerrainFileError",
    "OffMapError", "UnknownNameError", "FilterCollapseError", "SolverFailure",
    "SqpTanWarning", "MeasurementWarning", "FilterWarning", "SolverWarning",
    # modules
    "closed_loop", "dem", "dynamics", "errors", "estimators", "experiments", "filter", "fisher",
    "kalman", "measurement", "mpf", "policies", "problem", "qp_osqp", "resampling", "run_record",
    "scenario", "scp", "subproblem", "terrain", "terrain_io", "trust_region",
]
