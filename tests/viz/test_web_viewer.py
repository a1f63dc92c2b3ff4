"""`piflog view --serve-web` in a real headless browser: the screenshot shows the recording.

Needs Debian's chromium and playwright-core (``.ci/install-system-deps``); skips, saying which is
missing, where they are not installed. Takes 40-50 s: the server and the wasm viewer need ~35 s
to load and draw in a software-rendered browser, and the screenshot is taken again in the same
page every 3 s until the recording is drawn.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from synthetic_trials import FRAME_BGR, write_recording
from web_screenshot import free_port, missing_browser, screenshot_served, view_command

from piflog.model import Grid

pytestmark = [
    pytest.mark.browser,
    pytest.mark.slow,
    pytest.mark.skipif(missing_browser() is not None, reason=str(missing_browser())),
]


def _read(png: Path) -> np.ndarray:
    img = cv2.imread(str(png))
    assert img is not None, png
    return img


def _near(img: np.ndarray, bgr: tuple[int, int, int], tol: int = 40) -> int:
    """How many pixels are within ``tol`` of colour ``bgr`` on every channel."""
    return int(np.all(np.abs(img.astype(int) - np.array(bgr)) <= tol, axis=-1).sum())


def test_serve_web_screenshot_shows_the_trial(tmp_path: Path) -> None:
    recording = write_recording(tmp_path / "sweep.mcap", Grid.parse("x=0|10,phi=0"))
    web, grpc = free_port(), free_port()
    out = tmp_path / "trial.png"
    log = screenshot_served(
        view_command(recording, web, grpc, "--trial", "2"),
        web,
        grpc,
        out,
        wait_s=10,
        # a loaded machine (the suite runs on every core) may take minutes to draw: the
        # screenshot is retaken every 3 s until it is drawn, so waiting costs nothing when fast
        patience_s=240,
        ready=lambda png: _near(_read(png), FRAME_BGR) > 20_000,  # else wait longer
    )
    assert f"{tmp_path / 'sweep.trial2.view.rrd'}: open http://127.0.0.1:{web}/" in log
    img = cv2.imread(str(out))
    assert img is not None and img.shape == (1000, 1600, 3)
    # not a blank or loading page: real contrast and many distinct colours (measured: the empty
    # viewer page has std 20 and 80 colour bins, this recording std ~54 and ~520 bins)
    assert img.std() > 35
    assert len(np.unique(img.reshape(-1, 3) // 16, axis=0)) > 200
    # the camera frames of the recording (solid magenta, a colour nothing else in the viewer
    # has) are drawn in the camera view
    assert _near(img, FRAME_BGR) > 20_000
    # the filtered hole force curve (orange) is drawn in the force plot
    assert _near(img, (0, 100, 230), tol=30) > 200
