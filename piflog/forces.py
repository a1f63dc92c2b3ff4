"""Force signals, one definition for the simulator and the robot: the causal moving average
behind every ``*_filtered_n`` series and the peak force a trial is judged by.

Core layer (numpy only): ``piflog.sim.trial`` filters the simulated contact forces with it and
``piflog.sessions.wrench.record`` the measured wrench, both with the scene's ``force_filter_ms``
(20 ms) and the window rule of :func:`filter_window`, so a real peak and a simulated one mean
the same thing.
"""

from __future__ import annotations

import numpy as np


def moving_average(values: np.ndarray, window: int) -> np.ndarray:
    """Causal moving average over the last ``window`` samples (fewer at the start)."""
    if window <= 1 or len(values) == 0:
        return np.array(values, dtype=float, copy=True)
    c = np.cumsum(np.concatenate([[0.0], values]))
    n = np.arange(1, len(values) + 1)
    lo = np.maximum(n - window, 0)
    return np.asarray((c[n] - c[lo]) / (n - lo))


def filter_window(filter_ms: float, period_s: float) -> int:
    """The moving average's window in samples: ``filter_ms`` at a sample period of
    ``period_s`` (the simulator's 1/240 s step: 5 samples for 20 ms; 500 Hz: 10)."""
    if not period_s > 0:
        return 1
    return max(1, round(filter_ms * 1e-3 / period_s))


def filter_name(filter_ms: float) -> str:
    """The ``filter`` field of the force channels, e.g. ``moving_average_20ms_causal``."""
    return f"moving_average_{filter_ms:g}ms_causal"
