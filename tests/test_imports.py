"""Imports point one way: types -> parameters -> algorithms -> pipeline -> front ends.

Parses every module's imports (no execution) and holds these lines:
- the core never imports a front end, a device driver, the simulator or drawing code;
- inside the core, a module imports only from its own layer or below;
- the simulator never imports the pipeline or its algorithms (tests stay independent of what
  they test);
- every module of the package has a floor (LAYERS) and imports only from its floor or below;
  the front ends (GUI, ROS node, evaluation, bag writer) never import one another;
- inside imarker.recognition, a stage imports only earlier stages (RECOGNITION_STAGES);
- inside imarker.config, the stage models import only the shared base, and loading imports them
  (CONFIG_STAGES);
- no two modules import each other, directly or round a circle;
- numba (the compiled kernels) is imported on the first compiled call, not with the package.
"""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "src" / "imarker"

#: core module -> layer (lower layers never import higher ones)
CORE_LAYERS = {
    "imarker.types": 0,
    "imarker.fileio": 0,
    "imarker.kernels": 1,
    "imarker._compiled": 1,
    "imarker._hsv_range": 1,
    "imarker._spatial_diff": 1,
    "imarker.geometry": 1,
    "imarker.dictionaries": 1,
    "imarker.config": 1,
    "imarker.camera": 1,
    "imarker.rig": 1,
    "imarker.reveal": 2,
    "imarker.postprocess": 2,
    "imarker.recognition": 2,
    "imarker.pose": 2,
    "imarker.bundle": 2,
    "imarker.tracking": 2,
    "imarker.stream": 2,
    "imarker.pipeline": 3,
}
FORBIDDEN_THIRD_PARTY = {"rclpy", "aiohttp", "pyrealsense2", "ids_peak", "ray", "matplotlib", "rosbags", "rerun", "playwright"}
SIM_FORBIDDEN = {"imarker.pipeline", "imarker.reveal", "imarker.postprocess", "imarker.recognition", "imarker.pose"}


def _module_name(path: Path) -> str:
    rel = path.relative_to(PKG.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out.add(mod)
            out.update(f"{mod}.{a.name}" for a in node.names)
    return out


def _layer(mod: str) -> int | None:
    for prefix, layer in CORE_LAYERS.items():
        if mod == prefix or mod.startswith(prefix + "."):
            return layer
    return None


def _files(prefix: str) -> list[Path]:
    return [p for p in PKG.rglob("*.py") if _module_name(p) == prefix or _module_name(p).startswith(prefix + ".")]


CORE_FILES = sorted({f for m in CORE_LAYERS for f in _files(m)})


def test_core_module_list_is_not_empty():
    assert len(CORE_FILES) >= 10


@pytest.mark.parametrize("path", CORE_FILES, ids=lambda p: _module_name(p))
def test_core_imports_point_downward_only(path):
    own = _layer(_module_name(path))
    for mod in _imports(path):
        top = mod.split(".")[0]
        assert top not in FORBIDDEN_THIRD_PARTY, f"{path.name} imports {mod}"
        if top != "imarker" or mod == "imarker":
            continue
        layer = _layer(mod)
        assert layer is not None, f"core module {_module_name(path)} imports non-core {mod}"
        assert layer <= own, f"{_module_name(path)} (layer {own}) imports {mod} (layer {layer})"


def test_simulator_never_imports_the_pipeline():
    files = _files("imarker.sim")
    if not files:
        pytest.fail("imarker.sim is missing")
    for path in files:
        for mod in _imports(path):
            assert not any(mod == f or mod.startswith(f + ".") for f in SIM_FORBIDDEN), f"{path} imports {mod}"


def test_import_parser_resolves_relative_imports():
    mods = _imports(PKG / "pipeline.py")
    assert "imarker.recognition" in mods and "imarker.types" in mods


# ---- every layer ------------------------------------------------------------------------------
#: every top-level module or package of imarker -> its floor; a module imports only from its own
#: floor or below, and the front ends (floor 7) never import one another (the CLI, floor 8, is
#: the one entry point that dispatches to them)
LAYERS = {
    "imarker.types": 0,
    "imarker.fileio": 0,
    "imarker.kernels": 1,
    "imarker._compiled": 1,
    "imarker._hsv_range": 1,
    "imarker._spatial_diff": 1,
    "imarker.geometry": 1,
    "imarker.dictionaries": 1,
    "imarker.camera": 1,
    "imarker.rig": 1,
    "imarker.pose": 1,
    "imarker.drawing": 1,
    "imarker.pairing": 1,
    "imarker.config": 2,
    "imarker.rosmsg": 3,
    "imarker.reveal": 3,
    "imarker.postprocess": 3,
    "imarker.recognition": 3,
    "imarker.bundle": 3,
    "imarker.tracking": 3,
    "imarker.stream": 3,
    "imarker.pipeline": 4,
    "imarker.results_io": 4,
    "imarker.calibration": 4,
    "imarker.warmup": 4,
    "imarker.sources": 5,
    "imarker.api": 5,
    "imarker.sim": 6,
    "imarker.gui": 7,
    "imarker.ros": 7,
    "imarker.evaluation": 7,
    "imarker.bagio": 7,
    "imarker.cli": 8,
    "imarker.__main__": 9,
}
FRONT_ENDS = {m for m, floor in LAYERS.items() if floor == 7}

#: the modules of the imarker.recognition package (floor 3 as a unit) -> their order inside it: a
#: stage imports only earlier ones. Not LAYERS entries: modules of floor 3 (streaming) import the
#: package itself, which re-exports the last stage.
RECOGNITION_STAGES = {"_quads_compiled": 0, "_contours_compiled": 0, "quads": 1, "candidates": 1, "corners": 0, "decode": 1,
                      "escalation": 2, "detector": 3}


#: the modules of the imarker.config package (floor 2 as a unit) -> their order inside it: the stage
#: models import only the shared base; loading (the whole configuration) imports the stages.
CONFIG_STAGES = {"base": 0, "reveal": 1, "recognition": 1, "stream": 1, "pose": 1, "loading": 2}


def _unit(mod: str) -> str | None:
    """The LAYERS entry ``mod`` belongs to (None for the package root ``imarker``)."""
    parts = mod.split(".")
    return ".".join(parts[:2]) if len(parts) >= 2 and parts[0] == "imarker" else None


ALL_FILES = sorted(PKG.rglob("*.py"))


def test_every_module_has_a_floor():
    missing = sorted({_unit(_module_name(p)) for p in ALL_FILES} - set(LAYERS) - {None})
    assert not missing, f"add these to LAYERS: {missing}"


@pytest.mark.parametrize("path", ALL_FILES, ids=lambda p: _module_name(p))
def test_imports_never_run_back_up_a_floor(path):
    own = _unit(_module_name(path))
    if own is None:
        return
    for mod in _imports(path):
        other = _unit(mod)
        if other is None or other == own or other not in LAYERS:
            continue
        assert LAYERS[other] <= LAYERS[own], f"{_module_name(path)} (floor {LAYERS[own]}) imports {mod} (floor {LAYERS[other]})"
        assert not (own in FRONT_ENDS and other in FRONT_ENDS), f"front end {_module_name(path)} imports front end {mod}"


def _stages_import_one_way(package: str, stages: dict[str, int], root: bool = False) -> None:
    """Inside ``imarker.<package>``, a module imports only earlier stages (and the package root
    only where ``root``: ``from . import _module``)."""
    files = {p.stem: p for p in (PKG / package).glob("*.py") if p.stem != "__init__"}
    assert set(files) == set(stages), f"give these {package} modules an order: {sorted(set(files) ^ set(stages))}"
    for stage, path in files.items():
        for mod in _imports(path):
            parts = mod.split(".")
            if parts[:2] == ["imarker", package]:
                if root and len(parts) == 2:
                    continue
                assert len(parts) > 2 and parts[2] in stages, f"{package}.{stage} imports the package root ({mod})"
                other = parts[2]
                assert other == stage or stages[other] < stages[stage], f"{package}.{stage} imports {mod}"


def test_recognition_stages_import_one_way():
    _stages_import_one_way("recognition", RECOGNITION_STAGES, root=True)


def test_config_stages_import_one_way():
    _stages_import_one_way("config", CONFIG_STAGES)


def _graph() -> dict[str, set[str]]:
    names = {_module_name(p) for p in ALL_FILES}
    graph: dict[str, set[str]] = {}
    for p in ALL_FILES:
        name = _module_name(p)
        # "from .x import y" names module x.y when y is a module; else the module x
        graph[name] = {m for m in _imports(p) if m in names and m != name and not name.startswith(m + ".")}
    return graph


def _find_circle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import circle of ``graph`` (module -> modules it imports), or None."""
    state: dict[str, int] = {}

    def visit(node: str, path: list[str]) -> list[str] | None:
        state[node] = 1
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return path[path.index(nxt):] + [nxt]
            if nxt not in state:
                found = visit(nxt, path + [nxt])
                if found:
                    return found
        state[node] = 2
        return None

    for start in sorted(graph):
        if start not in state:
            found = visit(start, [start])
            if found:
                return found
    return None


def test_no_import_circles_between_modules():
    circle = _find_circle(_graph())
    assert circle is None, "import circle: " + " -> ".join(circle or [])


def test_circle_finder_finds_a_circle_and_reads_real_edges():
    assert _find_circle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == ["a", "b", "c", "a"]
    assert _find_circle({"a": {"b"}, "b": set()}) is None
    graph = _graph()
    assert "imarker.sources.base" in graph["imarker.sources.files"]
    # the sources mend: the source modules never import the opener back
    assert all("imarker.sources.opener" not in graph[m] for m in graph if m.startswith("imarker.sources.") and m != "imarker.sources")


def test_numba_is_imported_on_the_first_compiled_call_not_with_the_package():
    code = (
        "import sys, numpy as np\n"
        "import imarker.cli.main, imarker.pipeline\n"
        "assert 'numba' not in sys.modules, 'numba imported with the package'\n"
        "from imarker.kernels import quad_sides\n"
        "quad_sides(np.zeros((1, 4, 2)))\n"
        "assert 'numba' in sys.modules\n"
    )
    env = {**os.environ, "PYTHONPATH": str(PKG.parent)}
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert run.returncode == 0, run.stderr
