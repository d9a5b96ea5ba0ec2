"""Every bad command-line input is a usage error: exit status 2, exactly one line on stderr that names
the argument (or config setting, or file) and what is valid, no traceback, and nothing started (no
output folder).

Oracle: the table below, one row per kind of bad input, with the words the line must hold.
``--lambdas 1,,2`` is refused (an empty entry is more likely a typo than a wish for ``1,2``).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from pa_compare import cli

DATA = Path(__file__).resolve().parent / "data" / "commonroad"

# name -> text of a config file
CONFIGS = {
    "syntax.toml": "prediction_std_m = = 1\n",
    "unknown.toml": "no_such_key = 1\n",
    "nested-unknown.toml": "[cost]\ngamma = 0.5\n",
    "text-for-number.toml": 'prediction_std_m = "abc"\n',
    "number-for-table.toml": "cost = 3\n",
    "array-for-number.toml": "max_time_s = [1, 2]\n",
    "bad-value.toml": "[cost]\ndiscount = 1.5\n",
    "option-type.toml": '[planner_options.mppi]\ntemperature = "hot"\n',
    "swap-type.toml": 'horizon_steps = "ten"\n',
    "road-type.toml": "dt_s = [0.1]\n",
}

# (argv, the words the one error line must hold); {tmp} is the test's folder.
CASES = {
    "runs 0": (["run", "single-agent", "--runs", "0"], ["--runs", "whole number >= 1", "'0'"]),
    "runs -1": (["run", "single-agent", "--runs", "-1"], ["--runs", "whole number >= 1"]),
    "runs x": (["run", "single-agent", "--runs", "x"], ["--runs", "whole number >= 1", "'x'"]),
    "runs 1.5": (["run", "single-agent", "--runs", "1.5"], ["--runs", "whole number >= 1"]),
    "seed -1": (["run", "single-agent", "--seed", "-1"], ["--seed", "whole number >= 0"]),
    "seed x": (["run", "swap-sym", "--seed", "x"], ["--seed", "whole number >= 0"]),
    "workers 0": (["run", "single-agent", "--workers", "0"], ["--workers", "whole number >= 1"]),
    "lambdas empty": (["run", "single-agent", "--lambdas", ""], ["--lambdas", "empty list"]),
    "lambdas comma": (["run", "single-agent", "--lambdas", ","], ["--lambdas", "empty entry"]),
    "lambdas 1,,2": (["run", "single-agent", "--lambdas", "1,,2"], ["--lambdas", "empty entry", "'1,,2'"]),
    "lambdas nan": (["run", "single-agent", "--lambdas", "nan"], ["--lambdas", "finite number >= 0", "'nan'"]),
    "lambdas inf": (["run", "swap-sym", "--lambdas", "0,inf"], ["--lambdas", "finite number >= 0", "'inf'"]),
    "lambdas -1": (["run", "t-junction", "--lambdas", "-1"], ["--lambdas", "finite number >= 0", "'-1'"]),
    "lambdas text": (["run", "single-agent", "--lambdas", "1,two"], ["--lambdas", "numbers >= 0", "'two'"]),
    "lambdas twice": (["run", "single-agent", "--lambdas", "1,1.0"], ["--lambdas", "listed twice"]),
    "planners empty": (["run", "single-agent", "--planners", ""], ["--planners", "empty list"]),
    "planners twice": (["run", "single-agent", "--planners", "mppi,mppi"], ["--planners", "mppi listed twice"]),
    "planner unknown": (["run", "single-agent", "--planners", "nope"], ["nope", "valid planners: "]),
    "planner wrong family": (["run", "swap-sym", "--planners", "legibility"], ["legibility", "planners that can: "]),
    "config missing": (["run", "single-agent", "--config", "/nope.toml"], ["--config", "no such file", "/nope.toml"]),
    "config folder": (["run", "single-agent", "--config", "{tmp}"], ["--config", "is a folder"]),
    "config syntax": (["run", "single-agent", "--config", "{tmp}/syntax.toml"], ["--config", "not valid TOML"]),
    "config unknown key": (
        ["run", "single-agent", "--config", "{tmp}/unknown.toml"],
        ["--config", "no_such_key: unknown setting; valid: bounds, cost,"],
    ),
    "config nested unknown key": (
        ["run", "single-agent", "--config", "{tmp}/nested-unknown.toml"],
        ["--config", "cost.gamma: unknown setting; valid:", "kl_method"],
    ),
    "config text for number": (
        ["run", "single-agent", "--config", "{tmp}/text-for-number.toml"],
        ["prediction_std_m: expected a number, got a string ('abc')"],
    ),
    "config number for table": (
        ["run", "single-agent", "--config", "{tmp}/number-for-table.toml"],
        ["cost: expected a table of settings"],
    ),
    "config array for number": (
        ["run", "single-agent", "--config", "{tmp}/array-for-number.toml"],
        ["max_time_s: expected a number, got an array"],
    ),
    "config bad value": (["run", "single-agent", "--config", "{tmp}/bad-value.toml"], ["cost.discount", "(0, 1]"]),
    "config option type": (
        ["run", "single-agent", "--config", "{tmp}/option-type.toml"],
        ["planner_options.mppi.temperature: expected a number"],
    ),
    "swap config type": (["run", "swap-sym", "--config", "{tmp}/swap-type.toml"], ["horizon_steps: expected a number"]),
    "road config type": (["run", "lane-merge", "--config", "{tmp}/road-type.toml"], ["dt_s: expected a number"]),
    "kl method unknown": (
        ["run", "single-agent", "--kl-method", "exact"],
        ["--kl-method", "'exact'", "'variational', 'weighted', 'monte_carlo'"],
    ),
    "kl method the planner cannot use": (
        ["run", "single-agent", "--planners", "casadi_mpc", "--kl-method", "monte_carlo", "--lambdas", "0,2"],
        ["kl_method", "'monte_carlo'", "valid: variational, weighted"],
    ),
    "kl method of convex_qp": (
        ["run", "single-agent", "--planners", "convex_qp", "--kl-method", "monte_carlo"],
        ["kl_method", "valid: variational, weighted"],
    ),
    "kl method on the road": (["run", "t-junction", "--kl-method", "weighted"], ["--kl-method", "single Gaussians"]),
    "workers with dask": (
        ["run", "single-agent", "--workers", "2", "--dask", "tcp://127.0.0.1:1"],
        ["--workers", "--dask", "leave --workers at 1"],
    ),
    "empty dask address": (["run", "single-agent", "--dask", " "], ["--dask", "tcp://HOST:8786"]),
    "unknown game solver": (
        ["run", "swap-sym", "--game-solver", "mumps"],
        ["--game-solver", "'mumps'", "valid: ipopt, fatrop, newton"],
    ),
    "game solver off the swaps": (
        ["run", "t-junction", "--game-solver", "newton"],
        ["--game-solver", "only the swapping tasks", "'t-junction'"],
    ),
    "no command": ([], ["a command is required: list, run, export, precompile"]),
    "unknown command": (["frobnicate"], ["COMMAND", "'frobnicate'", "'list'", "'export'", "'run'"]),
    "unknown option": (["run", "single-agent", "--bogus"], ["unrecognized arguments: --bogus"]),
    "no scenario": (["run"], ["required: scenario"]),
    "unknown scenario": (["run", "no-such-scenario"], ["no-such-scenario", "valid scenarios: single-agent"]),
    "missing scenario file": (["run", "/nope.xml"], ["/nope.xml", "no such CommonRoad file"]),
    "truncated scenario file": (["run", "{tmp}/t-junction.xml"], ["{tmp}/t-junction.xml", "broken XML at line"]),
    "export without a path": (["export", "t-junction"], ["export", "required: path"]),
    "export to no folder": (["export", "t-junction", "/nope/dir/x.xml"], ["argument path", "no such folder"]),
    "export an unknown scenario": (["export", "nope", "{tmp}/x.xml"], ["'nope'", "t-junction, lane-merge"]),
}


@pytest.fixture
def inputs(tmp_path: Path) -> Path:
    for name, text in CONFIGS.items():
        (tmp_path / name).write_text(text)
    document = (DATA / "t-junction.xml").read_bytes()
    (tmp_path / "t-junction.xml").write_bytes(document[: len(document) // 2])
    return tmp_path


@pytest.mark.parametrize("case", CASES)
def test_bad_input_is_one_usage_line_naming_the_argument(case, inputs, capsys):
    argv, words = CASES[case]
    argv = [part.replace("{tmp}", str(inputs)) for part in argv]
    out = inputs / "out"
    if argv[:1] == ["run"] and len(argv) > 1:
        argv += ["--out", str(out), "--no-record"]
    code = cli.main(argv)  # returns the status, argparse's errors included (no SystemExit)
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert code == cli.EXIT_USAGE, captured.err
    assert len(lines) == 1, captured.err
    assert "error: " in lines[0] and "Traceback" not in captured.err
    for word in words:
        assert word.replace("{tmp}", str(inputs)) in lines[0], lines[0]
    assert not out.exists(), "a usage error must not start the run"
    assert captured.out == ""


@pytest.mark.parametrize(
    "argv, words",
    [
        (["run", "single-agent", "--runs", "x"], ["--runs"]),  # argparse's own exit
        (["run", "/nope.xml"], ["/nope.xml"]),  # raised after parsing, in the family
        ([], ["command"]),
    ],
)
def test_the_installed_command_prints_one_line_and_no_traceback(tmp_path, argv, words):
    result = subprocess.run(
        [sys.executable, "-m", "pa_compare.cli", *argv], capture_output=True, text=True, cwd=tmp_path, timeout=120
    )
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and all(word in lines[0] for word in words), result.stderr
    assert list(tmp_path.iterdir()) == []  # nothing written, not even recordings/


@pytest.mark.parametrize("text, lambdas", [("0,2.5,5", [0.0, 2.5, 5.0]), (" 0 , 40 ", [0.0, 40.0]), ("1e1", [10.0])])
def test_good_lambda_lists_parse(text, lambdas):
    args = cli.build_parser().parse_args(["run", "single-agent", "--lambdas", text])
    assert args.lambdas == lambdas


def test_help_still_exits_0(capsys):
    assert cli.main(["run", "--help"]) == 0
    assert "--lambdas" in capsys.readouterr().out
