"""The scene's colours, one table for the simulator's bodies and the views that draw them.

The pybullet scene paints its bodies with these (RGBA, 0..1) and the Rerun views draw the same
bodies with :func:`rgb8` of them, so a replayed 3D scene matches the simulator's camera frames.
"""

from __future__ import annotations

#: RGBA (0..1) of each body of the simulated scene.
SCENE_COLORS: dict[str, tuple[float, float, float, float]] = {
    "table": (0.62, 0.5, 0.38, 1.0),
    "crate": (0.1, 0.45, 0.2, 1.0),
    "hole": (0.15, 0.55, 0.25, 1.0),
    "bottle": (0.35, 0.2, 0.05, 0.95),
    "gripper": (0.3, 0.3, 0.35, 1.0),
    "marker": (1.0, 1.0, 1.0, 1.0),
}


def rgb8(name: str) -> tuple[int, int, int]:
    """The 8-bit RGB of a scene body's colour (``name`` a key of :data:`SCENE_COLORS`)."""
    r, g, b, _ = SCENE_COLORS[name]
    return (round(r * 255), round(g * 255), round(b * 255))
