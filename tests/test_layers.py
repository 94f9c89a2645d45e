"""hdlr's layers import one way: each module imports only its own layer and the layers below.

    0 data and kernels   hdlr.models, hdlr._kernels, hdlr._edge_kernels
    1 algorithms         hdlr.kinematics, trajectories, alignment, consistency, gma, sequencing,
                         hdlr.calibration, hdlr.perception (plain numpy/torch/OpenCV)
    2 scenario           hdlr.scenario (the one Scenario; composes the algorithms' configs)
    3 systems            hdlr.systems (one thin LeafSystem per stage)
    4 diagrams           hdlr.diagrams (builders)
    5 experiments        hdlr.experiments (simulate harness, metrics, reports, campaigns, jobs)
    6 commands           hdlr.commands, hdlr.cli (argparse + one call)

Function-level imports count as much as top-level ones: a deferred import is still a dependency.
"""

import ast
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "hdlr"

LAYERS = {
    "hdlr.models": 0, "hdlr._kernels": 0, "hdlr._edge_kernels": 0,
    "hdlr.kinematics": 1, "hdlr.trajectories": 1, "hdlr.alignment": 1, "hdlr.consistency": 1,
    "hdlr.gma": 1, "hdlr.sequencing": 1, "hdlr.calibration": 1, "hdlr.perception": 1,
    "hdlr.faults": 1, "hdlr.servo": 1, "hdlr.servo_task": 1,
    "hdlr.scenario": 2,
    "hdlr.systems": 3,
    "hdlr.diagrams": 4,
    "hdlr.experiments": 5,
    "hdlr.commands": 6, "hdlr.cli": 6,
}
NAMES = {0: "data/kernels", 1: "algorithms", 2: "scenario", 3: "systems", 4: "diagrams",
         5: "experiments", 6: "commands"}

# Modules allowed past the ~400-line guide, each with its reason.
LONG_MODULES = {
}
MAX_LINES = 400


def layer_of(module: str) -> int | None:
    """The layer of a dotted module name (longest matching prefix), None outside hdlr."""
    parts = module.split(".")
    for n in range(len(parts), 0, -1):
        prefix = ".".join(parts[:n])
        if prefix in LAYERS:
            return LAYERS[prefix]
    return None


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def imported_modules(path: Path) -> list[tuple[int, str]]:
    """(line, module) of every hdlr import in the file, resolved to absolute names."""
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    return imports_in(path.read_text(), package)


def imports_in(source: str, package: str) -> list[tuple[int, str]]:
    """(line, module) of every hdlr import in `source`, a module of `package`."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = package.split(".")
                base = parts[: len(parts) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            if module == "hdlr":  # from hdlr import x: x is the module
                found += [(node.lineno, f"hdlr.{alias.name}") for alias in node.names]
            else:
                found.append((node.lineno, module))
    return [(line, m) for line, m in found if m == "hdlr" or m.startswith("hdlr.")]


def hdlr_modules() -> list[Path]:
    return sorted(p for p in PACKAGE.rglob("*.py") if "__pycache__" not in p.parts)


def test_every_module_has_a_layer():
    missing = [module_name(p) for p in hdlr_modules()
               if module_name(p) != "hdlr" and layer_of(module_name(p)) is None]
    assert not missing, f"modules outside every layer (add them to LAYERS): {missing}"


def test_imports_never_go_up_a_layer():
    upward = []
    for path in hdlr_modules():
        own = layer_of(module_name(path))
        if own is None:
            continue
        for line, module in imported_modules(path):
            target = layer_of(module)
            if target is not None and target > own:
                upward.append(f"{path.relative_to(ROOT)}:{line} ({NAMES[own]}) imports {module} "
                              f"({NAMES[target]})")
    assert not upward, "imports that go up a layer:\n" + "\n".join(upward)


def test_algorithms_hold_no_leaf_systems():
    offenders = []
    for path in hdlr_modules():
        if layer_of(module_name(path)) not in (0, 1, 2):
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                     [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            if any(n.startswith("pydrake.systems") for n in names):
                offenders.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    assert not offenders, f"algorithm/scenario modules that use pydrake.systems: {offenders}"


def test_notebooks_use_experiments_not_commands():
    offenders = []
    for notebook in sorted((ROOT / "notebooks").glob("*.ipynb")):
        cells = json.loads(notebook.read_text())["cells"]
        source = "\n".join("".join(c["source"]) for c in cells if c["cell_type"] == "code")
        if "hdlr.commands" in source or "hdlr.cli" in source:
            offenders.append(notebook.name)
    assert not offenders, f"notebooks importing commands: {offenders}"


def test_modules_stay_small_or_say_why():
    long = {module_name(p): len(p.read_text().splitlines()) for p in hdlr_modules()}
    too_long = {m: n for m, n in long.items() if n > MAX_LINES and m not in LONG_MODULES}
    assert not too_long, f"modules over {MAX_LINES} lines without a stated reason: {too_long}"


@pytest.mark.parametrize("source, expected", [
    ("from hdlr.diagrams.pipeline import make_pipeline\n", ["hdlr.diagrams.pipeline"]),
    ("from hdlr import _kernels\n", ["hdlr._kernels"]),
    ("def f():\n    import hdlr.commands.run\n", ["hdlr.commands.run"]),
    ("from .messages import EstimateSet\n", ["hdlr.systems.messages"]),
    ("from ..diagrams import pipeline\n", ["hdlr.diagrams"]),
    ("import numpy\n", []),
])
def test_the_import_walker_sees_deferred_and_relative_imports(source, expected):
    assert [m for _, m in imports_in(source, "hdlr.systems")] == expected
    assert layer_of("hdlr.systems.messages") == 3 and layer_of("numpy") is None
