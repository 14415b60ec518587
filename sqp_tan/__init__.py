"""sqp_tan: dual control by sequential convex programming for terrain-aided navigation.

A drone measures only its height above a known terrain; a particle filter
localises it, and a receding-horizon controller chooses controls that also
make the future estimate better, by rewarding Fisher information
(``beta / tr(diag(w) J_k)``) in its cost. Each receding step solves the
deterministic particle problem ``P_CF^l`` by trust-region sequential convex
programming (CVXPY with OSQP or Clarabel).

The package has one subpackage per stage of the method, in the order data flows
through them; each imports only from the stages before it (a test holds that):

* :mod:`sqp_tan.world`: dynamics, the altimeter, terrain models, maps and DEMs,
  the geo-referenced frame, the information map;
* :mod:`sqp_tan.estimation`: the particle filters (``pf``, ``mpf``), resampling,
  the planning set, the estimator registry, Fisher information, the PCRB, the
  Kalman filter;
* :mod:`sqp_tan.planning`: the particle OCP ``P_CF^l``, the Fisher models, the
  trust-region SCP (:func:`~sqp_tan.planning.scp.solve_scp`) with its options,
  statuses, subproblems and solvers, the closed loop's planners;
* :mod:`sqp_tan.loop`: one closed-loop run (:class:`~sqp_tan.loop.closed_loop.ClosedLoop`,
  steppable), its record, provenance and replay on a fixed flight;
* :mod:`sqp_tan.campaign`: scenarios, campaigns, ``summary.json``, the xarray view
  and the figures;
* :mod:`sqp_tan.cli` (``sqp-tan``) and :mod:`sqp_tan.compare` (the solver
  comparison) on top.

The most used names are re-exported here (``sqp_tan.solve_scp``,
``sqp_tan.Scenario``, ...). The module paths of the flat layout of release 0.1
(``sqp_tan.scp``, ``sqp_tan.filter``, ...) still import, as the same module objects.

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

from ._lazy import lazy_attributes
from ._moved import MOVED, install
from ._version import __version__

# Every public name is imported on first use (PEP 562 module ``__getattr__``), so that
# ``import sqp_tan`` and ``sqp-tan --help`` stay fast: CVXPY, Matplotlib, CasADi and
# Dask are imported only by the modules that need them, when they are first used.
# ``sqp_tan.scp`` and the other module names of the flat layout are attributes that
# load the module at its new path (see ``sqp_tan._moved``); the stages are packages
_MODULES = {**{old: new for old, new in MOVED.items() if old not in ("campaign", "world")},
            "errors": "errors", "registry": "registry", "compare": "compare",
            "world": "world", "estimation": "estimation", "planning": "planning",
            "loop": "loop", "campaign": "campaign"}
_NAMES = {
    "loop.closed_loop": ("ClosedLoop", "run_closed_loop"),
    "loop.options": ("ClosedLoopOptions",),
    "loop.record": ("RunResult",),
    "world.dem": ("GridTerrain",),
    "world.derivative_check": ("check_dynamics",),
    "world.symbolic": ("SymbolicDynamics",),
    "world.fixed_wing": ("FixedWing",),
    "world.dynamics": ("DoubleIntegrator", "DragDoubleIntegrator", "Dynamics",
                 "acceleration_noise_cov", "register_dynamics", "StateLayout",
                 "state_layout"),
    "errors": ("FilterCollapseError", "FilterWarning", "MeasurementWarning", "OffMapError",
               "ParameterError", "ShapeError", "SolverFailure", "SolverWarning",
               "SqpTanError", "SqpTanWarning", "TerrainError", "TerrainFileError",
               "UnknownNameError"),
    "campaign.runner": ("CampaignResult", "run_campaign"),
    "campaign.summary": ("summarize",),
    "campaign.sweep": ("run_sweep", "open_sweep"),
    "campaign.analysis": ("open_campaign",),
    "estimation.filter": ("FilterOptions", "ParticleFilter", "UpdateInfo"),
    "loop.fixed_flight": ("EstimateResult", "estimate"),
    "estimation.estimators": ("Estimator", "estimator_names",
                   "get_estimator", "register_estimator"),
    "estimation.mpf": ("MarginalizedParticleFilter",),
    "estimation.fisher": ("FisherInformation", "fisher_hessian", "fisher_information"),
    "planning.fisher_models": ("FisherModel", "register_fisher_model"),
    "estimation.pcrb": ("PCRBTracker", "monte_carlo_pcrb"),
    "world.infomap": ("InformationMap", "information_map"),
    "estimation.kalman": ("kalman_filter",),
    "world.measurement": ("Altimeter",),
    "planning.problem": ("Costs", "FisherCost", "ParticleOCP", "register_fisher_cost"),
    "estimation.resampling": ("effective_sample_size", "register_resampler"),
    "campaign.scenario": ("Scenario", "load_scenario"),
    "planning.scp": ("SCPResult", "solve_scp"),
    "planning.trust_region": ("TrustRegionOptions", "update_radius"),
    "planning.options": ("SCPOptions",),
    "world.model": ("WorldModel",),
    "campaign.config": ("Campaign",),
    "world.terrain": ("DefaultTerrain", "PlanarTerrain", "QuadraticTerrain", "Terrain"),
    "world.terrain_io": ("load_terrain",),
    "world.grid_files": ("save_terrain_asc", "save_terrain_npz"),
}
__all__ = [
    # models
    "Dynamics", "DoubleIntegrator", "DragDoubleIntegrator", "acceleration_noise_cov",
    "register_dynamics", "check_dynamics", "SymbolicDynamics", "FixedWing",
    "StateLayout", "state_layout",
    "Terrain", "DefaultTerrain", "PlanarTerrain", "QuadraticTerrain", "GridTerrain",
    "load_terrain", "save_terrain_npz", "save_terrain_asc", "Altimeter",
    "information_map", "InformationMap",
    # estimation
    "ParticleFilter", "FilterOptions", "UpdateInfo", "effective_sample_size",
    "register_resampler", "fisher_information", "fisher_hessian", "FisherInformation",
    "PCRBTracker", "monte_carlo_pcrb", "MarginalizedParticleFilter", "Estimator",
    "register_estimator", "get_estimator", "estimator_names", "estimate", "EstimateResult",
    "kalman_filter",
    # control
    "ParticleOCP", "Costs", "FisherCost", "register_fisher_cost", "FisherModel",
    "register_fisher_model", "solve_scp", "SCPOptions",
    "SCPResult", "TrustRegionOptions", "update_radius",
    # studies
    "Scenario", "WorldModel", "Campaign", "load_scenario", "run_closed_loop", "ClosedLoop",
    "ClosedLoopOptions", "RunResult",
    "run_campaign", "CampaignResult", "summarize", "open_campaign", "run_sweep", "open_sweep",
    # errors and warnings
    "SqpTanError", "ParameterError", "ShapeError", "TerrainError", "TerrainFileError",
    "OffMapError", "UnknownNameError", "FilterCollapseError", "SolverFailure",
    "SqpTanWarning", "MeasurementWarning", "FilterWarning", "SolverWarning",
    # modules
    "closed_loop", "dem", "dynamics", "errors", "estimators", "experiments", "filter",
    "fixed_flight",
    "fisher", "fisher_models", "geo", "infomap", "kalman", "loop_parts", "measurement",
    "mpf", "pcrb", "planning_set", "policies", "registry", "problem",
    "resampling", "run_record",
    "scenario", "scp", "subproblem", "terrain", "terrain_io", "trust_region", "analysis",
    "world", "campaign", "scp_options", "solvers", "raster",
    # the stages
    "estimation", "planning", "loop",
]

install()  # the flat layout's module paths stay importable
__getattr__, __dir__ = lazy_attributes(__name__, _NAMES, _MODULES, __all__, globals())
