"""`piflog compare A B` end to end on recordings written here with the real recorder: two
sweeps of different scenes side by side (terminal, compare.json against its schema, the .rrd's
one blueprint and entities read back with Rerun's reader, the PNGs), --json and --auto-scale,
line designs' curves, and bad input (one line, exit 2, no traceback)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import jsonschema
import polars as pl
import pytest
from rerun.chunk import RrdReader
from rrd_helpers import column, rrd_chunks
from synthetic_sweep import write_real_session, write_sim_sweep

from piflog.analysis.session_groups import scene_digest
from piflog.cli.main import main
from piflog.model import Grid
from piflog.outputs.figures import MARGIN_LEFT, MARGIN_RIGHT, PLOT_PX
from piflog.scene import SceneConfig

SCHEMA = json.loads((Path(__file__).parents[2] / "schemas" / "CompareSummary.json").read_text())
GRID = Grid.parse("x=-5:10:5,phi=0:8:4")
DEFAULT = SceneConfig().to_dict()
WIDE = SceneConfig.from_dict({"geometry": {"hole_clearance_mm": 4.0}}).to_dict()


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("runs")
    for name, scene, rate in (("sweep", DEFAULT, 1.0), ("lab", WIDE, 0.5)):
        (root / name).mkdir()
        write_sim_sweep(root / name / "shard-000.mcap", GRID, reps=20, poses_per_trial=0,
                        scene=scene, rate=rate, seed=int(rate * 10))  # fmt: skip
    for name, rate in (("line", 1.0), ("line2", 0.5)):
        write_sim_sweep(root / f"{name}.mcap", Grid.parse("x=3.5,phi=-20:20:10"), reps=10,
                        poses_per_trial=0, rate=rate)  # fmt: skip
    write_real_session(root / "real.mcap", [(5.0, 4.0, 5), (-5.0, 0.0, 1)], reps=4,
                       poses_per_trial=0)  # fmt: skip
    return root


def view_names(rrd: Path) -> list[str]:
    reader = RrdReader(rrd)
    (blueprint,) = reader.blueprints()
    names: list[str] = []
    for chunk in reader.stream(store=blueprint).to_chunks():
        batch = chunk.to_record_batch()
        if "ViewBlueprint:display_name" in batch.schema.names:
            for value in batch.column("ViewBlueprint:display_name").to_pylist():
                names += value or []
    return names


def test_two_sweeps_of_different_scenes_side_by_side(
    runs: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    capsys.readouterr()
    assert main(["compare", str(runs / "sweep"), str(runs / "lab")]) == 0
    printed = capsys.readouterr().out
    out = runs / "sweep-vs-lab"  # the default: A-vs-B beside A
    lines = printed.splitlines()
    assert lines[0].startswith("A: sweep (sim, 1 session, 240 trials, a map of 12 tested sets)")
    assert lines[1].startswith("B: lab (sim, 1 session, 240 trials")
    assert lines[2] == (
        f"scenes differ ({scene_digest(DEFAULT)} vs {scene_digest(WIDE)}): "
        "geometry.hole_clearance_mm: 1.8 -> 4.0"
    )
    row = next(s for s in lines if "19/20" in s and "10/20" in s)  # the best set, (5, 4)
    assert "0.75-1.00" in row and "0.27-0.73" in row and "-0.45" in row and row.endswith("! │")
    assert any(s.startswith("12 sets tested by both: ") for s in lines)
    assert any(s.startswith("success map B - A: mean -") for s in lines)

    data = json.loads((out / "compare.json").read_text())
    jsonschema.validate(data, SCHEMA)
    assert (data["a"]["name"], data["b"]["name"]) == ("sweep", "lab")
    assert data["scenes"]["same"] is False and data["agreement"]["sets_compared"] == 12
    sets = pl.read_parquet(out / "sets.parquet")
    assert sets.height == 12 and sets["a_trials"].to_list() == [20] * 12
    best = sets.filter((pl.col("x_mm") == 5.0) & (pl.col("phi_deg") == 4.0)).row(0, named=True)
    assert best["disjoint"] is True and best == {
        k: v
        for k, v in next(s for s in data["sets"] if (s["x_mm"], s["phi_deg"]) == (5, 4)).items()
    }

    # one blueprint: a tab per map with A, B and B - A, the per-set table, the summary
    views = view_names(out / "compare.rrd")
    for title in ("success map (kernel regression)", "combined: product (decision)"):
        assert f"A: sweep · {title}" in views and f"B: lab · {title}" in views
        assert f"B - A · {title}" in views
    assert "per set" in views and "summary" in views
    chunks = rrd_chunks(out / "compare.rrd")
    for side in ("a", "b"):  # A and B on one fixed colour scale
        assert column(chunks, f"/{side}/success", "DepthImage:depth_range") == [[[0.0, 1.0]]]
    assert "Image:buffer" in {n for _, b in chunks["/difference/success"] for n in b.schema.names}
    ((table,),) = column(chunks, "/sets", "TextDocument:text")
    assert "| 5 | 4 | 19/20 | 0.75-1.00 | 10/20 | 0.27-0.73 | -0.45 |" in table

    # the PNGs: A | B | B - A in one image per map, the figure code of analyze
    image = cv2.imread(str(out / "compare_success.png"))
    assert image is not None
    panel = MARGIN_LEFT + PLOT_PX + MARGIN_RIGHT
    assert image.shape[1] == 3 * panel + 2 * 12
    assert {p.name for p in out.glob("*.png")} == {
        "compare_success.png",
        "compare_force_score.png",
        "compare_product.png",
    }


def test_json_and_auto_scale(runs: Path, capsys: pytest.CaptureFixture[str], tmp_path: Path):
    out = tmp_path / "cmp"
    capsys.readouterr()
    args = ["compare", str(runs / "sweep"), str(runs / "lab"), "-o", str(out)]
    assert main([*args, "--json", "--auto-scale"]) == 0
    printed = capsys.readouterr().out
    data = json.loads(printed)  # one document, nothing else on stdout
    written = json.loads((out / "compare.json").read_text())
    assert data == {"outdir": str(out), "files": data["files"], **written}
    assert "compare.rrd" in data["files"]
    chunks = rrd_chunks(out / "compare.rrd")
    ranges = [column(chunks, f"/{s}/success", "DepthImage:depth_range")[0][0] for s in "ab"]
    assert ranges[0] == ranges[1] and ranges[0] != [0.0, 1.0]  # joint, from the values
    assert main(args) == 0  # an earlier comparison there is replaced
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".cmp")]


def test_line_designs_and_a_real_run(runs: Path, capsys: pytest.CaptureFixture[str], tmp_path):
    out = tmp_path / "lines"
    assert main(["compare", str(runs / "line.mcap"), str(runs / "line2.mcap"), "-o", str(out)]) == 0
    assert (out / "compare_curve.png").exists()
    data = json.loads((out / "compare.json").read_text())
    jsonschema.validate(data, SCHEMA)
    assert [(c["run"], c["axis"], c["sets"]) for c in data["curves"]] == [
        ("line", "phi_deg", 5),
        ("line2", "phi_deg", 5),
    ]
    assert "success per set along the line (A and B)" in view_names(out / "compare.rrd")
    out = tmp_path / "real"
    capsys.readouterr()
    assert main(["compare", str(runs / "sweep"), str(runs / "real.mcap"), "-o", str(out)]) == 0
    captured = capsys.readouterr()
    assert "no simulated trials" not in captured.err  # a real run alone is no surprise here
    assert "scenes: not compared" in captured.out
    data = json.loads((out / "compare.json").read_text())
    jsonschema.validate(data, SCHEMA)
    assert data["b"]["kind"] == "real" and data["agreement"]["sets_compared"] == 2
    assert (out / "compare_success.png").exists()  # the sweep's map, the real sets over it


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (("sweep", "missing"), "run B: "),
        (("sweep", "sweep"), "A and B are the same recordings"),
        (("mixed", "lab"), "holds 240 simulated and 8 real trials; compare takes one kind"),
        (("both", "lab"), "compare takes one scene per run"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(
    runs: Path,
    args: tuple[str, str],
    expected: str,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    for name, parts in (("mixed", ("sweep", "real.mcap")), ("both", ("sweep", "lab"))):
        folder = runs / name
        if not folder.exists():
            folder.mkdir()
            for part in parts:
                src = runs / part
                for f in [src] if src.is_file() else sorted(src.glob("*.mcap")):
                    (folder / f"{part.split('.')[0]}-{f.name}").write_bytes(f.read_bytes())
    out = tmp_path / "out"
    capsys.readouterr()
    # in process: any exception but the one-line InputError would fail the test right here
    code = main(["compare", *(str(runs / a) for a in args), "-o", str(out)])
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.count("\n") == 1 and err.startswith("piflog: error: ") and expected in err, err
    assert not out.exists()


def test_refuses_an_outdir_that_is_no_comparison(runs: Path, capsys, tmp_path: Path) -> None:
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep me")
    code = main(["compare", str(runs / "sweep"), str(runs / "lab"), "-o", str(mine)])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "not a piflog comparison folder" in err
    assert [p.name for p in mine.iterdir()] == ["notes.txt"]
