"""The house in layers: every piflog module imports only from its own layer or below, never
back up (not even lazily inside a function), and the module import graph has no cycle.

Read from the source (ast), so an import inside a function counts as much as one at the top.
The layers, bottom up (docs/ARCHITECTURE.md draws them):

    core       model, errors, transforms, scene, forces, colors, csvfiles, files, displacement,
               closing
               (no pybullet, mcap, rerun or cv2)
    recording  the MCAP format
    vision     camera sources, calibration, detection, PBVS
    sim | sessions | analysis   (none of the three imports another)
    learn | fit   the incremental learner; the scene's fit to labels (each drives sim, reads
               analysis; neither imports the other)
    viz        Rerun
    outputs    files made from results
    cli        the command
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CORE = {
    "model",
    "errors",
    "transforms",
    "scene",
    "forces",
    "colors",
    "csvfiles",
    "files",
    "displacement",
    "closing",
    "py",
}
RANK = {
    "core": 0,
    "recording": 1,
    "vision": 2,
    "sim": 3,
    "sessions": 3,
    "analysis": 3,
    "learn": 4,
    "fit": 4,
    "viz": 5,
    "outputs": 6,
    "cli": 7,
}
DRAWING = ("rerun", "cv2", "matplotlib", "PIL")
HEAVY = ("pybullet", "mcap", "rerun", "cv2", "zstandard", "lz4", "google.protobuf")


def module_files() -> Iterator[tuple[str, Path]]:
    """(dotted name, file) of every module of the library and of the command (cli/ installs
    as piflog.cli)."""
    for base, prefix in ((ROOT / "piflog", ("piflog",)), (ROOT / "cli", ("piflog", "cli"))):
        for path in sorted(base.rglob("*.py")):
            parts = [*prefix, *path.relative_to(base).with_suffix("").parts]
            if parts[-1] == "__init__":
                parts = parts[:-1]
            yield ".".join(parts), path


def imports_of(name: str, path: Path) -> set[str]:
    """Every module ``path`` imports, anywhere in it (relative imports resolved)."""
    package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text("utf-8"))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                module = ".".join([*base, *([node.module] if node.module else [])])
            else:
                module = node.module or ""
            for alias in node.names:
                # `from piflog.sim import trial` imports the module piflog.sim.trial (as
                # import-linter counts it); `from piflog.sim.path import approach`, the module
                submodule = f"{module}.{alias.name}"
                found.add(submodule if submodule in KNOWN else module)
    return found


MODULES = dict(module_files())
KNOWN = set(MODULES)
GRAPH = {
    name: {m for m in imports_of(name, path) if m in MODULES and m != name}
    for name, path in MODULES.items()
}


def layer(module: str) -> str:
    parts = module.split(".")
    if len(parts) == 1 or parts[1] in CORE:
        return "core"
    return parts[1]


def test_every_module_has_a_layer() -> None:
    assert {layer(m) for m in MODULES} <= set(RANK), {layer(m) for m in MODULES} - set(RANK)


@pytest.mark.parametrize("module", sorted(MODULES))
def test_imports_go_down_the_layers(module: str) -> None:
    own = layer(module)
    wrong = []
    for target in sorted(GRAPH[module]):
        other = layer(target)
        if other == own or target == "piflog":
            continue
        if RANK[other] >= RANK[own]:  # up, or sideways between sim / sessions / analysis
            wrong.append(f"{target} ({other})")
    assert not wrong, f"{module} ({own}) imports {', '.join(wrong)}"


@pytest.mark.parametrize(
    ("which", "forbidden"),
    [
        ("core", HEAVY),  # the core needs no heavy library
        ("analysis", DRAWING),  # analysis computes; viz draws and outputs write, above it
    ],
)
def test_a_layer_stays_off_the_libraries_it_must_not_need(
    which: str, forbidden: tuple[str, ...]
) -> None:
    for module, path in MODULES.items():
        if layer(module) == which:
            found = sorted(m for m in imports_of(module, path) if m.startswith(forbidden))
            assert not found, f"{module} ({which}) imports {found}"


def test_the_import_graph_has_no_cycle() -> None:
    done: set[str] = set()
    path: list[str] = []

    def visit(node: str) -> None:
        if node in path:
            cycle = [*path[path.index(node) :], node]
            pytest.fail("import cycle: " + " -> ".join(cycle))
        if node in done:
            return
        path.append(node)
        for target in sorted(GRAPH[node]):
            visit(target)
        path.pop()
        done.add(node)

    for module in sorted(GRAPH):
        visit(module)


def test_the_mcap_package_is_the_bottom_of_recording() -> None:
    """piflog.recording.mcap (MCAP at the record level) imports nothing else of the recording
    layer: what piflog's channels mean sits above it."""
    for module in sorted(GRAPH):
        if module.startswith("piflog.recording.mcap"):
            above = sorted(
                m
                for m in GRAPH[module]
                if m.startswith("piflog.recording") and not m.startswith("piflog.recording.mcap")
            )
            assert not above, f"{module} imports {above}"
