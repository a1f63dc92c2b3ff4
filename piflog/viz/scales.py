"""The colour scales of every map, shared by the Rerun views and the PNGs (``--auto-scale``:
each map its own range), and the diverging colours of a difference of two runs.
"""

from __future__ import annotations

import numpy as np

from piflog.model import FORCE_LIMIT_N

Scale = tuple[float, float]
#: The fixed colour scales of every map, in Rerun and in the PNGs (``--auto-scale``: each map
#: its own range): success rates and probabilities, forces in N, the combined maps and the
#: force score (all in [0, 1]), and a difference of two runs (diverging, 0 in the middle).
SUCCESS_SCALE: Scale = (0.0, 1.0)
FORCE_SCALE: Scale = (0.0, float(FORCE_LIMIT_N))
UNIT_SCALE: Scale = (0.0, 1.0)
DIFF_SCALE: Scale = (-1.0, 1.0)


def _diverging_lut() -> np.ndarray:
    """A 256-entry RGB colormap: blue (low) through white (the middle) to red (high)."""
    t = np.linspace(-1.0, 1.0, 256)[:, None]
    blue, white, red = np.array([30, 80, 200]), np.array([250, 250, 250]), np.array([210, 40, 40])
    rows = np.where(t < 0, white + (blue - white) * -t, white + (red - white) * t)
    lut: np.ndarray = np.clip(rows, 0, 255).astype(np.uint8)  # numpy's stubs type this Any
    return lut


#: The difference maps' colours (RGB), blue below 0, white at 0, red above; the PNGs use it
#: too (``piflog.outputs.figures``).
DIVERGING_RGB = _diverging_lut()
NO_DATA_RGB = (150, 150, 150)


def diverging_image(values: np.ndarray, scale: Scale) -> np.ndarray:
    """``values[i, j]`` (x, phi) as an RGB image over ``scale`` (rows phi descending), grey
    where NaN."""
    lo, hi = scale
    unit = np.clip((np.nan_to_num(values, nan=0.0) - lo) / (hi - lo), 0, 1)
    rgb = DIVERGING_RGB[(unit * 255).round().astype(int)]
    rgb[~np.isfinite(values)] = NO_DATA_RGB
    return np.ascontiguousarray(rgb.transpose(1, 0, 2)[::-1])


def common_scale(arrays: list[np.ndarray], fixed: Scale | None) -> Scale:
    """One colour range for several maps: ``fixed``, or their finite values' joint range."""
    if fixed is not None:
        return fixed
    finite = np.concatenate([a[np.isfinite(a)] for a in arrays]) if arrays else np.zeros(0)
    if not finite.size:
        return (0.0, 1.0)
    lo, hi = float(finite.min()), float(finite.max())
    return (lo, hi) if hi > lo else (lo, lo + 1.0)


def difference_scale(values: np.ndarray, auto_scale: bool) -> Scale:
    """-1..1, or with ``auto_scale`` symmetric about 0 up to the largest |difference|."""
    if not auto_scale:
        return DIFF_SCALE
    finite = np.abs(values[np.isfinite(values)])
    top = float(finite.max()) if finite.size and finite.max() > 0 else 1.0
    return (-top, top)
