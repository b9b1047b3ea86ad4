"""Imports point one way: types -> parameters -> algorithms -> pipeline -> front ends.

Parses every module's imports (no execution) and holds three lines:
- the core never imports a front end, a device driver, the simulator or drawing code;
- inside the core, a module imports only from its own layer or below;
- the simulator never imports the pipeline or its algorithms (tests stay independent of what
  they test).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "src" / "imarker"

#: core module -> layer (lower layers never import higher ones)
CORE_LAYERS = {
    "imarker.types": 0,
    "imarker.dictionaries": 1,
    "imarker.config": 1,
    "imarker.camera": 1,
    "imarker.rig": 1,
    "imarker.reveal": 2,
    "imarker.postprocess": 2,
    "imarker.recognition": 2,
    "imarker.pose": 2,
    "imarker.streaming": 2,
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
