"""The mcap package (piflog/recording/mcap/) imports no polars, numpy or protobuf with its
modules: ``piflog info`` reads file summaries and attachments through it without them (and
``piflog.recording`` itself imports its names only when they are first used)."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import piflog.recording as recording
import piflog.recording.mcap

HEAVY = ("polars", "numpy", "google.protobuf", "foxglove_schemas_protobuf", "mcap_protobuf")
MODULES = sorted(
    f"piflog.recording.mcap.{path.stem}"
    for path in Path(piflog.recording.mcap.__file__).parent.glob("*.py")
    if path.stem != "__init__"
)

PROGRAM = """
import importlib, sys
for name in sys.argv[1:]:
    importlib.import_module(name)
heavy = {heavy!r}
print(sorted(m for m in sys.modules if m.split(".")[0] in heavy or m.startswith(heavy)))
"""


def test_the_mcap_package_imports_no_polars_numpy_or_protobuf() -> None:
    assert {"reader", "summary", "write"} <= {m.rsplit(".", 1)[1] for m in MODULES}
    program = PROGRAM.format(heavy=HEAVY)
    done = subprocess.run(
        [sys.executable, "-c", program, "piflog.recording.mcap", *MODULES],
        capture_output=True,
        text=True,
        check=True,
    )
    assert done.stdout.strip() == "[]", done.stdout


def test_the_lazy_exports_and_their_typing_imports_agree() -> None:
    # piflog.recording names its exports twice (the lazy table and the imports mypy reads); an
    # export left out of one would type-check but fail at run time, or the other way round
    tree = ast.parse(Path(recording.__file__).read_text())
    typed = {
        alias.asname or alias.name: node.module.rsplit(".", 1)[1]
        for block in tree.body
        if isinstance(block, ast.If) and ast.unparse(block.test) == "TYPE_CHECKING"
        for node in block.body
        if isinstance(node, ast.ImportFrom) and node.module is not None
        for alias in node.names
    }
    assert typed == recording._MODULE_OF
    assert all(getattr(recording, name) is not None for name in recording.__all__)
