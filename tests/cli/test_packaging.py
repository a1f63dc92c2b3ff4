"""What `pip install` puts into site-packages: one top-level package, piflog, with the command
from cli/ as piflog.cli (no top-level ``cli`` that another project could own too), every module
of the source tree, and a ``piflog`` script that runs."""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> zipfile.ZipFile:
    """The wheel of this tree as `pip wheel . --no-deps` builds it, from a copy of the sources:
    setuptools would add whatever an earlier build left in build/lib (an old top-level cli/)."""
    tree = tmp_path_factory.mktemp("tree")
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, tree / name)
    for folder in ("piflog", "cli"):
        shutil.copytree(ROOT / folder, tree / folder, ignore=shutil.ignore_patterns("__pycache__"))
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", ".", "--no-deps", "--wheel-dir", str(out)],
        check=True,
        capture_output=True,
        cwd=tree,
    )
    (path,) = out.glob("piflog-*.whl")
    return zipfile.ZipFile(path)


@pytest.mark.slow
def test_the_wheel_holds_piflog_only_with_the_command_as_piflog_cli(wheel: zipfile.ZipFile):
    names = set(wheel.namelist())
    tops = {name.split("/")[0] for name in names if not name.startswith("piflog-")}
    assert tops == {"piflog"}
    info = next(n for n in names if n.endswith(".dist-info/top_level.txt"))
    assert wheel.read(info).decode().split() == ["piflog"]
    modules = {
        "piflog/" + str(f.relative_to(ROOT / "piflog")) for f in (ROOT / "piflog").rglob("*.py")
    }
    commands = {"piflog/cli/" + f.name for f in (ROOT / "cli").glob("*.py")}
    # every module of the tree: a package missing from pyproject's list would be left out
    assert modules | commands <= names
    assert "piflog/cli/__init__.py" in names and "piflog/cli/main.py" in names
    assert {"piflog/py.typed", "piflog/schemas/Session.json"} <= names
    scripts = next(n for n in names if n.endswith(".dist-info/entry_points.txt"))
    assert "piflog = piflog.cli.main:main" in wheel.read(scripts).decode()


def test_the_installed_command_runs_outside_the_tree(tmp_path: Path):
    """The installed ``piflog`` script and ``python -m piflog.cli.main``, from a folder that
    is not the source tree (so nothing is found through the working directory); ``cli`` is no
    importable package there."""
    script = Path(sys.executable).with_name("piflog")
    for command in ([str(script)], [sys.executable, "-m", "piflog.cli.main"]):
        r = subprocess.run([*command, "--help"], capture_output=True, text=True, cwd=tmp_path)
        assert r.returncode == 0, r.stderr
        assert "Usage: piflog" in r.stdout and "record" in r.stdout
    probe = "import importlib.util as u, piflog.cli; print(u.find_spec('cli'), piflog.cli.__name__)"
    r = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, cwd=tmp_path, check=True
    )
    assert r.stdout.split() == ["None", "piflog.cli"]
