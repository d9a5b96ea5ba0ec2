"""The import contract: which module may import which, read from the source with ``ast``.

Every ``.py`` file of ``pa_compare/``, ``planners/`` and ``legibility/`` is parsed and every import in
it is collected, at module level or inside a function, ``if TYPE_CHECKING:`` included, as well as
``importlib.import_module("constant")``. The rules:

- layers, lowest first: core < compiled < costs < prediction < planning < {experiment, recording}
  < families < cli; no module imports a higher layer, and experiment and recording do not
  import each other (``pa_compare/__init__.py`` is in no layer; ``families/__init__.py`` is families);
- core imports none of numba, casadi, rerun, matplotlib;
- only ``pa_compare/recording/**`` and ``pa_compare/families/*/recorder.py`` import rerun;
- only ``pa_compare/recording/figures.py`` and ``pa_compare/families/*/figure.py`` import matplotlib;
- ``pa_compare`` never imports ``planners`` or ``legibility`` (they are found through entry points);
- ``planners/`` and ``legibility/`` import no family, experiment, recording or CLI module;
- a family package imports no other family package (``families/shared_metrics.py`` is shared);
- at most ``MAX_TOP_LEVEL_MODULES`` modules directly in ``pa_compare/``;
- every directory under ``tests/`` (but ``tests/data``) mirrors a package directory.

The checker is tested on a synthetic tree first, so that the contract cannot pass by finding nothing.
"""

from __future__ import annotations

import ast
import fnmatch
import functools
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SOURCE_ROOTS = ("pa_compare", "planners", "legibility")
#: Top-level directories outside ``pa_compare`` that a test directory may mirror.
MIRRORED_ROOTS = ("planners", "legibility", "benchmarks")
MAX_TOP_LEVEL_MODULES = 12

#: Layer ranks; a module may import its own rank or lower. Equal ranks with different names are
#: independent (experiment and recording).
LAYERS = {
    "core": 0,
    "compiled": 1,
    "costs": 2,
    "prediction": 3,
    "planning": 4,
    "experiment": 5,
    "recording": 5,
    "families": 6,
    "cli": 7,
}
INDEPENDENT = {frozenset({"experiment", "recording"})}
CORE_FORBIDDEN = ("numba", "casadi", "rerun", "matplotlib")
#: Third-party packages only some modules may import: package -> path patterns of those modules.
CONFINED = {
    "rerun": ("pa_compare/recording/*", "pa_compare/families/*/recorder.py"),
    "matplotlib": ("pa_compare/recording/figures.py", "pa_compare/families/*/figure.py"),
}
ENTRY_POINT_PACKAGES = ("planners", "legibility")
HIDDEN_FROM_PLANNERS = ("pa_compare.families", "pa_compare.experiment", "pa_compare.recording", "pa_compare.cli")


@dataclass(frozen=True)
class Module:
    path: str  # relative to the root, with "/"
    name: str  # dotted module name

    @property
    def is_package(self) -> bool:
        return self.path.endswith("__init__.py")


@dataclass(frozen=True)
class Import:
    module: Module
    target: str  # dotted name of what is imported
    line: int

    def __str__(self) -> str:
        return f"{self.module.path}:{self.line} imports {self.target}"


# --- reading the tree ------------------------------------------------------------------------------


def find_modules(root: Path) -> list[Module]:
    """Every ``.py`` file under the source roots of ``root``."""
    modules = []
    for top in SOURCE_ROOTS:
        for path in sorted((root / top).rglob("*.py")):
            relative = path.relative_to(root)
            if "__pycache__" in relative.parts:
                continue
            parts = list(relative.with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            modules.append(Module(relative.as_posix(), ".".join(parts)))
    return modules


def _resolve_relative(module: Module, level: int, name: str | None) -> str:
    package = module.name.split(".") if module.is_package else module.name.split(".")[:-1]
    base = package[: len(package) - (level - 1)] if level > 1 else package
    return ".".join([*base, name] if name else base)


def _constant_import_module(node: ast.Call) -> str | None:
    """``importlib.import_module("x.y")`` or ``import_module("x.y")`` with a constant name."""
    func = node.func
    called = func.attr if isinstance(func, ast.Attribute) else func.id if isinstance(func, ast.Name) else None
    if called not in ("import_module", "__import__") or not node.args:
        return None
    first = node.args[0]
    if isinstance(first, ast.Constant) and isinstance(first.value, str) and not first.value.startswith("."):
        return first.value
    return None


def imports_of(root: Path, module: Module, known: set[str]) -> list[Import]:
    """Every import in ``module``, anywhere in its body; ``from a import b`` is ``a.b`` when that is a module."""
    tree = ast.parse((root / module.path).read_text(encoding="utf-8"), filename=module.path)
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [Import(module, alias.name, node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = _resolve_relative(module, node.level, node.module) if node.level else node.module
            for alias in node.names:
                candidate = f"{base}.{alias.name}"
                found.append(Import(module, candidate if candidate in known else base, node.lineno))
        elif isinstance(node, ast.Call) and (target := _constant_import_module(node)):
            found.append(Import(module, target, node.lineno))
    return list(dict.fromkeys(found))  # "from a import b, c" of one module once per line


def all_imports(root: Path) -> list[Import]:
    modules = find_modules(root)
    known = {module.name for module in modules}
    return [found for module in modules for found in imports_of(root, module, known)]


def _top(name: str) -> str:
    return name.split(".")[0]


def _within(name: str, package: str) -> bool:
    return name == package or name.startswith(package + ".")


def layer_of(name: str) -> str | None:
    """The layer of dotted module ``name``: ``pa_compare.<layer>...``; ``pa_compare`` itself is in none."""
    parts = name.split(".")
    if parts[0] != "pa_compare" or len(parts) < 2:
        return None
    return parts[1] if parts[1] in LAYERS else None


def family_package_of(name: str, families: set[str]) -> str | None:
    """The family package ``name`` belongs to (``pa_compare.families.<family>...``), if any."""
    parts = name.split(".")
    if parts[:2] == ["pa_compare", "families"] and len(parts) > 2 and parts[2] in families:
        return parts[2]
    return None


# --- the rules: each returns its violations as readable lines ---------------------------------------


def check_layers(imports: list[Import]) -> list[str]:
    problems = []
    for found in imports:
        own, other = layer_of(found.module.name), layer_of(found.target)
        if own is None or other is None or own == other:
            continue
        if LAYERS[own] < LAYERS[other]:
            problems.append(f"{found}: layer {own} must not import the higher layer {other}")
        elif frozenset({own, other}) in INDEPENDENT:
            problems.append(f"{found}: layers {own} and {other} are independent")
    return problems


def check_core_dependencies(imports: list[Import]) -> list[str]:
    return [
        f"{found}: core must not depend on {_top(found.target)}"
        for found in imports
        if layer_of(found.module.name) == "core" and _top(found.target) in CORE_FORBIDDEN
    ]


def check_confined_packages(imports: list[Import]) -> list[str]:
    problems = []
    for found in imports:
        patterns = CONFINED.get(_top(found.target))
        if patterns and not any(fnmatch.fnmatch(found.module.path, pattern) for pattern in patterns):
            problems.append(f"{found}: only {' and '.join(patterns)} may import {_top(found.target)}")
    return problems


def check_entry_point_isolation(imports: list[Import]) -> list[str]:
    problems = []
    for found in imports:
        importer = _top(found.module.name)
        if importer == "pa_compare" and _top(found.target) in ENTRY_POINT_PACKAGES:
            problems.append(f"{found}: pa_compare finds {_top(found.target)} through entry points only")
        if importer in ENTRY_POINT_PACKAGES:
            hidden = [package for package in HIDDEN_FROM_PLANNERS if _within(found.target, package)]
            if hidden:
                problems.append(f"{found}: planners must not depend on {hidden[0]}")
    return problems


def check_family_isolation(root: Path, imports: list[Import]) -> list[str]:
    families_dir = root / "pa_compare" / "families"
    families = {path.parent.name for path in families_dir.glob("*/__init__.py")}
    problems = []
    for found in imports:
        own = family_package_of(found.module.name, families)
        other = family_package_of(found.target, families)
        if own and other and own != other:
            problems.append(f"{found}: family {own} must not import family {other}")
    return problems


def check_flat_package_size(root: Path) -> list[str]:
    modules = sorted(path.name for path in (root / "pa_compare").glob("*.py"))
    if len(modules) > MAX_TOP_LEVEL_MODULES:
        return [f"pa_compare/ holds {len(modules)} modules, at most {MAX_TOP_LEVEL_MODULES}: {', '.join(modules)}"]
    return []


def check_test_tree_mirrors_packages(root: Path) -> list[str]:
    tests = root / "tests"
    problems = []
    for directory in sorted(path for path in tests.rglob("*") if path.is_dir()):
        relative = directory.relative_to(tests)
        if relative.parts[0] == "data" or any(part == "__pycache__" or part.startswith(".") for part in relative.parts):
            continue
        mirrors = [root / "pa_compare" / relative]
        if relative.parts[0] in MIRRORED_ROOTS:
            mirrors.append(root / relative)
        if not any(mirror.is_dir() for mirror in mirrors):
            problems.append(
                f"tests/{relative.as_posix()} mirrors no package directory "
                f"(expected {' or '.join(mirror.relative_to(root).as_posix() for mirror in mirrors)})"
            )
    return problems


def violations(root: Path) -> dict[str, list[str]]:
    """Every rule's violations in the tree at ``root``, by rule."""
    imports = all_imports(root)
    return {
        "layers": check_layers(imports),
        "core dependencies": check_core_dependencies(imports),
        "confined packages": check_confined_packages(imports),
        "entry-point isolation": check_entry_point_isolation(imports),
        "family isolation": check_family_isolation(root, imports),
        "flat package size": check_flat_package_size(root),
        "test tree": check_test_tree_mirrors_packages(root),
    }


# --- the checker on a synthetic tree ------------------------------------------------------------------


def _write(root: Path, files: dict[str, str]) -> None:
    for relative, text in files.items():
        path = root / relative
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)


CLEAN = {
    "pa_compare/__init__.py": "",
    "pa_compare/cli.py": "from pa_compare.families import road\nimport pa_compare.experiment.config\n",
    "pa_compare/experiment/config.py": "from pa_compare.core import kl\n",
    "pa_compare/core/__init__.py": "",
    "pa_compare/core/kl.py": "import numpy\n",
    "pa_compare/costs/__init__.py": "",
    "pa_compare/costs/road.py": "from ..core import kl\nfrom . import symbolic\n",
    "pa_compare/costs/symbolic.py": "import casadi\n",
    "pa_compare/planning/__init__.py": "",
    "pa_compare/planning/registry.py": "import importlib\nfrom importlib.metadata import entry_points\n",
    "pa_compare/experiment/__init__.py": "",
    "pa_compare/experiment/runner.py": "from pa_compare.planning.registry import entry_points\n",
    "pa_compare/recording/__init__.py": "",
    "pa_compare/recording/stream.py": "import rerun as rr\n",
    "pa_compare/recording/figures.py": "import matplotlib.pyplot as plt\n",
    "pa_compare/families/__init__.py": "from pa_compare.planning import registry\n",
    "pa_compare/families/shared_metrics.py": "",
    "pa_compare/families/road/__init__.py": "",
    "pa_compare/families/road/recorder.py": "import rerun\nfrom pa_compare.recording import stream\n",
    "pa_compare/families/road/figure.py": "from matplotlib import pyplot\nfrom .. import shared_metrics\n",
    "pa_compare/families/road/command.py": "from pa_compare.experiment import runner\nfrom . import recorder\n",
    "pa_compare/families/swapping/__init__.py": "",
    "pa_compare/families/swapping/metrics.py": "from pa_compare.families.shared_metrics import x\n",
    "planners/__init__.py": "",
    "planners/mppi/__init__.py": "from pa_compare.planning.registry import PlannerEntry\nimport numba\n",
    "legibility/__init__.py": "from planners.mppi import x\nfrom pa_compare.costs import road\n",
    "tests/core/test_kl.py": "",
    "tests/families/road/test_road.py": "",
    "tests/planners/mppi/test_mppi.py": "",
    "tests/data/commonroad/deep/file.xml": "",
    "tests/__pycache__/x.pyc": "",
}


def _report(root: Path) -> list[str]:
    return [line for lines in violations(root).values() for line in lines]


def test_the_checker_finds_nothing_in_a_clean_synthetic_tree(tmp_path):
    _write(tmp_path, CLEAN)
    assert _report(tmp_path) == []
    found = {str(found) for found in all_imports(tmp_path)}
    # relative imports, "from package import module" and dotted imports resolve to modules
    assert "pa_compare/costs/road.py:1 imports pa_compare.core.kl" in found
    assert "pa_compare/costs/road.py:2 imports pa_compare.costs.symbolic" in found
    assert "pa_compare/families/road/figure.py:2 imports pa_compare.families.shared_metrics" in found
    assert "pa_compare/cli.py:1 imports pa_compare.families.road" in found


def test_the_checker_reports_an_upward_import_and_a_stray_rerun_import_even_inside_functions(tmp_path):
    _write(tmp_path, CLEAN)
    _write(
        tmp_path,
        {
            "pa_compare/core/kl.py": "def f():\n    from pa_compare.families.road import command\n",
            "pa_compare/costs/symbolic.py": "def g():\n    import rerun.blueprint\n",
        },
    )
    found = violations(tmp_path)
    assert found["layers"] == [
        "pa_compare/core/kl.py:2 imports pa_compare.families.road.command: layer core must not import the higher layer families"
    ]
    assert found["confined packages"] == [
        "pa_compare/costs/symbolic.py:2 imports rerun.blueprint: only pa_compare/recording/* and "
        "pa_compare/families/*/recorder.py may import rerun"
    ]
    assert sum(map(len, found.values())) == 2


@pytest.mark.parametrize(
    ("files", "rule", "expected"),
    [
        ({"pa_compare/experiment/runner.py": "from pa_compare.recording import stream\n"}, "layers", "independent"),
        ({"pa_compare/recording/stream.py": "import pa_compare.experiment.runner\n"}, "layers", "independent"),
        (
            {"pa_compare/planning/registry.py": "from ..costs import road\nfrom ..experiment import config\n"},
            "layers",
            "experiment",
        ),
        ({"pa_compare/core/kl.py": "import numba\n"}, "core dependencies", "numba"),
        ({"pa_compare/core/kl.py": "from casadi import SX\n"}, "core dependencies", "casadi"),
        ({"pa_compare/families/road/figure.py": "import rerun\n"}, "confined packages", "rerun"),
        ({"pa_compare/families/road/recorder.py": "import matplotlib\n"}, "confined packages", "matplotlib"),
        ({"pa_compare/recording/stream.py": "import matplotlib.pyplot\n"}, "confined packages", "matplotlib"),
        ({"legibility/__init__.py": "import rerun\n"}, "confined packages", "rerun"),
        ({"pa_compare/planning/registry.py": "import planners.mppi\n"}, "entry-point isolation", "planners"),
        (
            {"pa_compare/families/road/command.py": "import importlib\nimportlib.import_module('legibility')\n"},
            "entry-point isolation",
            "legibility",
        ),
        ({"planners/mppi/__init__.py": "from pa_compare.families import road\n"}, "entry-point isolation", "families"),
        ({"legibility/__init__.py": "from pa_compare import cli\n"}, "entry-point isolation", "cli"),
        (
            {"planners/mppi/__init__.py": "from pa_compare.experiment.runner import x\n"},
            "entry-point isolation",
            "experiment",
        ),
        (
            {"pa_compare/families/swapping/metrics.py": "from ..road.metrics import x\n"},
            "family isolation",
            "family road",
        ),
        ({f"pa_compare/m{i}.py": "" for i in range(11)}, "flat package size", "at most 12"),
        ({"tests/families/nowhere/test_x.py": ""}, "test tree", "tests/families/nowhere"),
        ({"tests/road_stuff/test_x.py": ""}, "test tree", "tests/road_stuff"),
    ],
)
def test_the_checker_reports_each_kind_of_violation(tmp_path, files, rule, expected):
    _write(tmp_path, CLEAN)
    _write(tmp_path, files)
    found = violations(tmp_path)
    assert len(found[rule]) == 1 and expected in found[rule][0], found
    assert sum(map(len, found.values())) == 1, found


# --- the contract on the real tree ----------------------------------------------------------------


@functools.cache
def real_violations() -> dict[str, list[str]]:
    return violations(REPO)


def test_the_real_tree_has_modules_and_imports_to_check():
    modules = find_modules(REPO)
    assert {"pa_compare.core.kl", "pa_compare.families", "planners.mppi", "legibility"} <= {m.name for m in modules}
    assert len(all_imports(REPO)) > 100


@pytest.mark.parametrize(
    "rule",
    [
        "layers",
        "core dependencies",
        "confined packages",
        "entry-point isolation",
        "family isolation",
        "flat package size",
        "test tree",
    ],
)
def test_the_real_tree_keeps_the_import_contract(rule):
    assert real_violations()[rule] == [], "\n".join(real_violations()[rule])


# --- the test tree: a skipped test fails the session (tests/conftest.py) --------------------------


def _pytest_with_our_conftest(tmp_path: Path, tests: str, *options: str) -> subprocess.CompletedProcess:
    (tmp_path / "conftest.py").write_text((REPO / "tests" / "conftest.py").read_text())
    (tmp_path / "test_sample.py").write_text(tests)
    env = {**os.environ, "PYTEST_ADDOPTS": ""}
    # Without hypothesis's plugin (the samples use no hypothesis; the conftest's skip rule does not
    # touch it): importing it was about 1 s of CPU per process, 5 of the 5.3 s of the -n 2 session.
    return subprocess.run(
        [
            sys.executable,
            "-m",
            "pytest",
            "-p",
            "no:cacheprovider",
            "-p",
            "no:hypothesispytest",
            *options,
            "test_sample.py",
        ],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )


# README's test command runs on two pytest-xdist workers: the skips reach the controller's report there.
@pytest.mark.parametrize("workers", [[], ["-n", "2"]], ids=["one process", "two xdist workers"])
def test_a_skipped_test_fails_the_session_and_its_reason_is_listed(tmp_path, workers):
    result = _pytest_with_our_conftest(
        tmp_path,
        "import pytest\n\ndef test_passes():\n    pass\n\n"
        "def test_skips():\n    pytest.skip('the frobnicator is missing')\n",
        *workers,
    )
    assert result.returncode == 1, result.stdout + result.stderr
    assert "1 passed, 1 skipped" in result.stdout
    assert "skipped tests fail the session" in result.stdout
    assert "test_sample.py::test_skips: Skipped: the frobnicator is missing" in result.stdout


def test_a_module_level_importorskip_fails_the_session_too(tmp_path):
    result = _pytest_with_our_conftest(tmp_path, "import pytest\n\npytest.importorskip('no_such_module_here')\n")
    assert result.returncode == 1, result.stdout + result.stderr
    assert "no_such_module_here" in result.stdout.split("skipped tests fail the session")[1]


def test_a_session_without_skips_passes(tmp_path):
    result = _pytest_with_our_conftest(tmp_path, "def test_passes():\n    pass\n")
    assert result.returncode == 0, result.stdout + result.stderr
    assert "skipped tests fail" not in result.stdout
