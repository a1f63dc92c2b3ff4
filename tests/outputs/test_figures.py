"""The PNG figures (piflog.outputs.figures) compare: fixed colour scales by default, round
colour-bar ticks, a legend for the dots and crosses, labels kept inside the image, titles with
the run's name and trials; and the analysis .rrd on the same fixed scales."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from rrd_helpers import column, rrd_chunks
from synthetic_sweep import write_sim_sweep

from piflog.analysis.run import analyze
from piflog.cli.main import main
from piflog.model import Grid
from piflog.outputs.figures import (
    MARGIN_LEFT,
    MARGIN_TOP,
    PLOT_PX,
    SAMPLE_LEGEND,
    Legend,
    Mark,
    nice_ticks,
    render_map,
    run_title,
    tick_label,
    write_images,
)
from piflog.recording.dataset import open_dataset

LIMITS = ((-10.0, 10.0), (-20.0, 20.0))


def test_colour_bar_ticks_are_round() -> None:
    assert nice_ticks(0.0, 1.0) == [0.0, 0.2, 0.4, 0.6, 0.8, 1.0]
    assert nice_ticks(0.0, 150.0) == [0.0, 50.0, 100.0, 150.0]
    # an auto range's odd ends (the 0.655 and 147) get round ticks inside them
    assert nice_ticks(0.0123, 0.655) == [0.2, 0.4, 0.6]
    assert nice_ticks(2.1, 147.0) == [50.0, 100.0]
    assert [tick_label(t, nice_ticks(0.0, 1.0)) for t in (0.0, 0.2, 1.0)] == ["0.0", "0.2", "1.0"]
    assert [tick_label(t, [0.0, 50.0, 100.0]) for t in (0.0, 50.0)] == ["0", "50"]
    assert tick_label(0.25, [0.0, 0.25, 0.5]) == "0.25"


def plot(image: np.ndarray) -> np.ndarray:
    return image[MARGIN_TOP : MARGIN_TOP + PLOT_PX, MARGIN_LEFT : MARGIN_LEFT + PLOT_PX]


def test_fixed_scales_colour_one_value_alike_in_two_images() -> None:
    low, high = np.full((64, 64), 0.5), np.full((64, 64), 0.5)
    low[:32], high[:32] = 0.0, 1.0  # the left halves differ: own ranges move 0.5's colour
    pixel = (PLOT_PX // 2, PLOT_PX - 10)  # row, column: inside the right half (0.5 in both)
    fixed = [plot(render_map(v, LIMITS, title="t", unit="P", scale=(0, 1))) for v in (low, high)]
    assert (fixed[0][pixel] == fixed[1][pixel]).all()
    own = [plot(render_map(v, LIMITS, title="t", unit="P", scale=None)) for v in (low, high)]
    assert not (own[0][pixel] == own[1][pixel]).all()


def test_legend_and_labels_stay_inside_the_image() -> None:
    values = np.linspace(0, 1, 64 * 64).reshape(64, 64)
    bare = render_map(values, LIMITS, title="t", unit="P(success)", scale=(0, 1))
    legend = render_map(
        values,
        LIMITS,
        title="t",
        unit="P(success)",
        scale=(0, 1),
        legend=[*SAMPLE_LEGEND, Legend("peak", (255, 255, 255), cv2.MARKER_CROSS)],
    )
    band = slice(MARGIN_TOP + PLOT_PX + 50, None)
    assert (bare[band] == 255).all() and not (legend[band] == 255).all()  # the legend is drawn
    # a long label at a mark on the right edge goes to its left, inside the plot
    edge = Mark(9.5, 0.0, "1: [9.5, 0.0] a long label")
    marked = render_map(values, LIMITS, title="t", unit="P(success)", scale=(0, 1), marks=[edge])
    changed = np.nonzero((marked != bare).any(axis=2))[1]
    assert changed.min() >= MARGIN_LEFT and changed.max() <= MARGIN_LEFT + PLOT_PX + 1
    for image in (bare, legend, marked):  # nothing drawn to the image's edges
        assert (image[:, -2:] == 255).all() and (image[:, :2] == 255).all()


def test_titles_name_the_run_and_its_trials(tmp_path: Path) -> None:
    assert run_title("sweep", 40, "success map") == ["sweep: 40 trials", "success map"]
    assert run_title("", 1, "x") == ["1 trial", "x"]
    path = tmp_path / "s.mcap"
    write_sim_sweep(path, Grid.parse("x=-10:10:5,phi=-8:8:4"), reps=2, poses_per_trial=0)
    result = analyze(open_dataset(path), displacement=False)
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    one = write_images(result, tmp_path / "a", name="sweep")
    two = write_images(result, tmp_path / "b", name="lab")
    a, b = cv2.imread(str(one["kde_success"])), cv2.imread(str(two["kde_success"]))
    assert a is not None and b is not None
    assert (plot(a) == plot(b)).all()  # the same map on the same scale
    assert not (a[:MARGIN_TOP] == b[:MARGIN_TOP]).all()  # another name in the title


def test_analysis_rrd_maps_use_the_fixed_scales(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    write_sim_sweep(path, Grid.parse("x=-10:10:5,phi=-8:8:4"), reps=2, poses_per_trial=0)
    for flag, expect_fixed in (([], True), (["--auto-scale"], False)):
        out = tmp_path / f"out{len(flag)}"
        assert main(["analyze", str(path), "-o", str(out), "--no-displacement", *flag]) == 0
        chunks = rrd_chunks(out / "analysis.rrd")
        ranges = {
            entity: column(chunks, entity, "DepthImage:depth_range")[0][0]
            for entity in ("/kde/success", "/combined/product", "/maps/mean_force_n")
        }
        if expect_fixed:
            assert ranges == {
                "/kde/success": [0.0, 1.0],
                "/combined/product": [0.0, 1.0],
                "/maps/mean_force_n": [0.0, 150.0],
            }
        else:
            assert ranges["/kde/success"] != [0.0, 1.0]
            assert ranges["/maps/mean_force_n"] != [0.0, 150.0]
        assert json.loads((out / "summary.json").read_text())["best"] is not None


@pytest.mark.parametrize("name", ["kde_success", "map_mean_force"])
def test_cli_images_use_the_fixed_scale_unless_auto(tmp_path: Path, name: str) -> None:
    path = tmp_path / "s.mcap"
    write_sim_sweep(path, Grid.parse("x=-10:10:5,phi=-8:8:4"), reps=2, poses_per_trial=0)
    assert main(["analyze", str(path), "-o", str(tmp_path / "f"), "--no-displacement"]) == 0
    auto = ["analyze", str(path), "-o", str(tmp_path / "g"), "--no-displacement", "--auto-scale"]
    assert main(auto) == 0
    fixed = cv2.imread(str(tmp_path / "f" / f"{name}.png"))
    own = cv2.imread(str(tmp_path / "g" / f"{name}.png"))
    assert fixed is not None and own is not None
    assert fixed.shape == own.shape and (fixed[:40] == own[:40]).all()  # the same title
    assert not (plot(fixed) == plot(own)).all()  # the values span less than 0-1 / 0-150 N
