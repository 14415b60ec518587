"""Type information for the names this package loads on first use (written by
``python tests/test_typing.py --write-stubs`` from ``_NAMES`` and
``_MODULES``; a test checks it is current)."""

from . import campaign as campaign
from . import compare as compare
from . import errors as errors
from . import estimation as estimation
from . import loop as loop
from . import planning as planning
from . import registry as registry
from . import world as world
from ._version import __version__ as __version__
from .campaign import analysis as analysis
from .campaign import plots as plots
from .campaign import runner as experiments
from .campaign import scenario as scenario
from .campaign.analysis import open_campaign as open_campaign
from .campaign.config import Campaign as Campaign
from .campaign.runner import CampaignResult as CampaignResult
from .campaign.runner import run_campaign as run_campaign
from .campaign.scenario import Scenario as Scenario
from .campaign.scenario import load_scenario as load_scenario
from .campaign.summary import summarize as summarize
from .campaign.sweep import open_sweep as open_sweep
from .campaign.sweep import run_sweep as run_sweep
from .errors import FilterCollapseError as FilterCollapseError
from .errors import FilterWarning as FilterWarning
from .errors import MeasurementWarning as MeasurementWarning
from .errors import OffMapError as OffMapError
from .errors import ParameterError as ParameterError
from .errors import ShapeError as ShapeError
from .errors import SolverFailure as SolverFailure
from .errors import SolverWarning as SolverWarning
from .errors import SqpTanError as SqpTanError
from .errors import SqpTanWarning as SqpTanWarning
from .errors import TerrainError as TerrainError
from .errors import TerrainFileError as TerrainFileError
from .errors import UnknownNameError as UnknownNameError
from .estimation import _weights as _weights
from .estimation import estimators as estimators
from .estimation import filter as filter
from .estimation import fisher as fisher
from .estimation import kalman as kalman
from .estimation import mpf as mpf
from .estimation import pcrb as pcrb
from .estimation import planning_set as planning_set
from .estimation import resampling as resampling
from .estimation.estimators import Estimator as Estimator
from .estimation.estimators import estimator_names as estimator_names
from .estimation.estimators import get_estimator as get_estimator
from .estimation.estimators import register_estimator as register_estimator
from .estimation.filter import FilterOptions as FilterOptions
from .estimation.filter import ParticleFilter as ParticleFilter
from .estimation.filter import UpdateInfo as UpdateInfo
from .estimation.fisher import FisherInformation as FisherInformation
from .estimation.fisher import fisher_hessian as fisher_hessian
from .estimation.fisher import fisher_information as fisher_information
from .estimation.kalman import kalman_filter as kalman_filter
from .estimation.mpf import MarginalizedParticleFilter as MarginalizedParticleFilter
from .estimation.pcrb import PCRBTracker as PCRBTracker
from .estimation.pcrb import monte_carlo_pcrb as monte_carlo_pcrb
from .estimation.resampling import effective_sample_size as effective_sample_size
from .estimation.resampling import register_resampler as register_resampler
from .loop import closed_loop as closed_loop
from .loop import fixed_flight as fixed_flight
from .loop import parts as loop_parts
from .loop import record as run_record
from .loop.closed_loop import ClosedLoop as ClosedLoop
from .loop.closed_loop import run_closed_loop as run_closed_loop
from .loop.fixed_flight import EstimateResult as EstimateResult
from .loop.fixed_flight import estimate as estimate
from .loop.options import ClosedLoopOptions as ClosedLoopOptions
from .loop.record import RunResult as RunResult
from .planning import _qp_osqp as _qp_osqp
from .planning import fisher_models as fisher_models
from .planning import options as scp_options
from .planning import policies as policies
from .planning import problem as problem
from .planning import scp as scp
from .planning import solvers as solvers
from .planning import subproblem as subproblem
from .planning import trust_region as trust_region
from .planning.fisher_models import FisherModel as FisherModel
from .planning.fisher_models import register_fisher_model as register_fisher_model
from .planning.options import SCPOptions as SCPOptions
from .planning.problem import Costs as Costs
from .planning.problem import FisherCost as FisherCost
from .planning.problem import ParticleOCP as ParticleOCP
from .planning.problem import register_fisher_cost as register_fisher_cost
from .planning.scp import SCPResult as SCPResult
from .planning.scp import solve_scp as solve_scp
from .planning.trust_region import TrustRegionOptions as TrustRegionOptions
from .planning.trust_region import update_radius as update_radius
from .world import dem as dem
from .world import dynamics as dynamics
from .world import geo as geo
from .world import grid_files as grid_files
from .world import infomap as infomap
from .world import measurement as measurement
from .world import raster as raster
from .world import terrain as terrain
from .world import terrain_io as terrain_io
from .world.dem import GridTerrain as GridTerrain
from .world.derivative_check import check_dynamics as check_dynamics
from .world.dynamics import DoubleIntegrator as DoubleIntegrator
from .world.dynamics import DragDoubleIntegrator as DragDoubleIntegrator
from .world.dynamics import Dynamics as Dynamics
from .world.dynamics import StateLayout as StateLayout
from .world.dynamics import acceleration_noise_cov as acceleration_noise_cov
from .world.dynamics import register_dynamics as register_dynamics
from .world.dynamics import state_layout as state_layout
from .world.fixed_wing import FixedWing as FixedWing
from .world.grid_files import save_terrain_asc as save_terrain_asc
from .world.grid_files import save_terrain_npz as save_terrain_npz
from .world.infomap import InformationMap as InformationMap
from .world.infomap import information_map as information_map
from .world.measurement import Altimeter as Altimeter
from .world.model import WorldModel as WorldModel
from .world.symbolic import SymbolicDynamics as SymbolicDynamics
from .world.terrain import DefaultTerrain as DefaultTerrain
from .world.terrain import PlanarTerrain as PlanarTerrain
from .world.terrain import QuadraticTerrain as QuadraticTerrain
from .world.terrain import Terrain as Terrain
from .world.terrain_io import load_terrain as load_terrain

__all__ = [
    "Dynamics",
    "DoubleIntegrator",
    "DragDoubleIntegrator",
    "acceleration_noise_cov",
    "register_dynamics",
    "check_dynamics",
    "SymbolicDynamics",
    "FixedWing",
    "StateLayout",
    "state_layout",
    "Terrain",
    "DefaultTerrain",
    "PlanarTerrain",
    "QuadraticTerrain",
    "GridTerrain",
    "load_terrain",
    "save_terrain_npz",
    "save_terrain_asc",
    "Altimeter",
    "information_map",
    "InformationMap",
    "ParticleFilter",
    "FilterOptions",
    "UpdateInfo",
    "effective_sample_size",
    "register_resampler",
    "fisher_information",
    "fisher_hessian",
    "FisherInformation",
    "PCRBTracker",
    "monte_carlo_pcrb",
    "MarginalizedParticleFilter",
    "Estimator",
    "register_estimator",
    "get_estimator",
    "estimator_names",
    "estimate",
    "EstimateResult",
    "kalman_filter",
    "ParticleOCP",
    "Costs",
    "FisherCost",
    "register_fisher_cost",
    "FisherModel",
    "register_fisher_model",
    "solve_scp",
    "SCPOptions",
    "SCPResult",
    "TrustRegionOptions",
    "update_radius",
    "Scenario",
    "WorldModel",
    "Campaign",
    "load_scenario",
    "run_closed_loop",
    "ClosedLoop",
    "ClosedLoopOptions",
    "RunResult",
    "run_campaign",
    "CampaignResult",
    "summarize",
    "open_campaign",
    "run_sweep",
    "open_sweep",
    "SqpTanError",
    "ParameterError",
    "ShapeError",
    "TerrainError",
    "TerrainFileError",
    "OffMapError",
    "UnknownNameError",
    "FilterCollapseError",
    "SolverFailure",
    "SqpTanWarning",
    "MeasurementWarning",
    "FilterWarning",
    "SolverWarning",
    "closed_loop",
    "dem",
    "dynamics",
    "errors",
    "estimators",
    "experiments",
    "filter",
    "fixed_flight",
    "fisher",
    "fisher_models",
    "geo",
    "infomap",
    "kalman",
    "loop_parts",
    "measurement",
    "mpf",
    "pcrb",
    "planning_set",
    "policies",
    "registry",
    "problem",
    "resampling",
    "run_record",
    "scenario",
    "scp",
    "subproblem",
    "terrain",
    "terrain_io",
    "trust_region",
    "analysis",
    "world",
    "campaign",
    "scp_options",
    "solvers",
    "raster",
    "estimation",
    "planning",
    "loop",
]
