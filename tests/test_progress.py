"""Progress bars on stderr, messages through logging, no bare print in the library."""

from __future__ import annotations

import ast
import logging
from pathlib import Path

import pytest

import sqp_tan
from sqp_tan._progress import advance, configure_logging, progress_bar
from sqp_tan.campaign.runner import run_campaign
from sqp_tan.campaign.scenario import Scenario

PKG = Path(sqp_tan.__file__).parent
# the command-line front ends may print their tables and messages
CLI_FILES = {PKG / "cli" / "__init__.py", PKG / "cli" / "commands.py", PKG / "compare" / "cli.py"}


def tiny() -> Scenario:
    return Scenario.default(T=2, dt=20.0, N=60, Ns=5, runs=1, seed=2)  # 250 m/s


def test_bar_counts_done_and_left(capsys):
    bar = progress_bar(3, True, desc="runs")
    advance(bar)
    advance(bar)
    bar.refresh()
    err = capsys.readouterr().err
    bar.close()
    assert "2/3 done, 1 left [" in err and "ETA" in err


def test_no_bar_when_disabled_or_empty():
    assert progress_bar(3, False) is None
    assert progress_bar(0, True) is None
    advance(None)  # a missing bar is ignored


def test_campaign_bar_and_quiet(tmp_path, capsys):
    run_campaign(tiny(), ("straight",), tmp_path / "a", progress=True)
    # the bar is drawn at the start (its later redraws depend on timing)
    assert "runs:" in (err := capsys.readouterr().err) and "/1 done, " in err
    run_campaign(tiny(), ("straight",), tmp_path / "b", progress=False)
    assert capsys.readouterr().err == ""


def test_cli_verbose_logs_and_quiet_is_silent(tmp_path, capsys):
    from sqp_tan.cli import main

    args = ["run", "--policy", "straight", "--runs", "1", "--T", "2", "--target", "1000,0",
            "--particles", "60",
            "--ns", "5", "--no-plots"]
    assert main(["-v", *args, "--out", str(tmp_path / "v")]) == 0
    out = capsys.readouterr()
    assert "run(s) to compute" in out.err and "policy" in out.out
    assert main([*args, "--quiet", "--out", str(tmp_path / "q")]) == 0
    out = capsys.readouterr()
    assert out.out == "" and out.err == ""
    logging.getLogger("sqp_tan").handlers.clear()


def test_configure_logging_levels():
    logger = configure_logging(0)
    assert logger.level == logging.WARNING
    assert configure_logging(1).level == logging.INFO
    assert configure_logging(2).level == logging.DEBUG
    assert configure_logging(3, quiet=True).level == logging.ERROR
    assert sum(1 for h in logger.handlers if type(h).__name__ == "TqdmHandler") == 1
    logger.handlers.clear()
    logger.setLevel(logging.NOTSET)


@pytest.mark.parametrize("path", sorted(set(PKG.rglob("*.py")) - CLI_FILES),
                         ids=lambda p: str(p.relative_to(PKG)))
def test_library_does_not_print(path):
    tree = ast.parse(path.read_text(encoding="utf-8"))
    prints = [n.lineno for n in ast.walk(tree) if isinstance(n, ast.Call)
              and isinstance(n.func, ast.Name) and n.func.id == "print"]
    assert prints == [], f"{path.name}: print at lines {prints}; use logging"


def test_comparison_bar_and_row_log(capsys, caplog):
    from sqp_tan.compare import run_comparison, small_instance

    ocp = small_instance(beta=1e-3, seed=0)
    with caplog.at_level(logging.INFO, logger="sqp_tan"):
        run_comparison([ocp], methods=["slsqp"], repeats=1, progress=True)
    assert "compare:" in (err := capsys.readouterr().err) and "/1 done, " in err
    assert any("slsqp" in r.getMessage() for r in caplog.records)


def test_help_lists_files_and_exit_codes(capsys):
    from sqp_tan.cli import main

    assert main(["run", "--help"]) == 0
    text = capsys.readouterr().out
    for item in ("summary.json", "runs/<policy>_<r>.npz", "rmse.png", "exit codes:", "130"):
        assert item in text, item
    assert main(["--help"]) == 0
    assert "exit codes:" in capsys.readouterr().out
