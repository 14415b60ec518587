"""Type information for the names this package loads on first use (written by
``python tests/test_typing.py --write-stubs`` from ``_NAMES`` and
``_MODULES``; a test checks it is current)."""

from . import casadi_model as casadi_model
from . import cli as cli
from . import instances as instances
from . import methods as methods
from . import results as results
from . import runner as runner
from .casadi_model import CasadiProblem as CasadiProblem
from .casadi_model import CasadiUnavailable as CasadiUnavailable
from .casadi_model import build_casadi_problem as build_casadi_problem
from .cli import add_compare_parser as add_compare_parser
from .cli import compare_command as compare_command
from .cli import main as main
from .instances import load_instances as load_instances
from .instances import make_instances as make_instances
from .instances import save_instances as save_instances
from .instances import small_instance as small_instance
from .methods import METHODS as METHODS
from .methods import Method as Method
from .methods import default_methods as default_methods
from .methods import method_names as method_names
from .methods import register_method as register_method
from .results import MethodResult as MethodResult
from .runner import markdown_table as markdown_table
from .runner import pivot_markdown as pivot_markdown
from .runner import read_rows as read_rows
from .runner import run_comparison as run_comparison
from .runner import summarize_goals as summarize_goals
from .runner import write_outputs as write_outputs

__all__ = [
    "MethodResult",
    "Method",
    "METHODS",
    "register_method",
    "method_names",
    "default_methods",
    "CasadiUnavailable",
    "CasadiProblem",
    "build_casadi_problem",
    "small_instance",
    "make_instances",
    "save_instances",
    "load_instances",
    "run_comparison",
    "summarize_goals",
    "write_outputs",
    "read_rows",
    "markdown_table",
    "pivot_markdown",
    "add_compare_parser",
    "compare_command",
    "main",
]
