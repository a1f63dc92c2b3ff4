"""The colours of a trial's view: phases, the scene's bodies (the simulator's own, so the 3D
scene matches its camera frames), detections, forces and the measured wrench.
"""

from __future__ import annotations

from piflog.colors import rgb8

#: Phase colours (sim phases of the paper's action, then real-robot phases); others cycle.
PHASE_COLORS: dict[str, tuple[int, int, int]] = {
    "approach": (66, 133, 244),
    "first_linear": (251, 188, 5),
    "circular": (234, 67, 53),
    "second_linear": (52, 168, 83),
    "servo": (155, 89, 182),
    "action": (26, 188, 156),
    "release": (127, 140, 141),
}
_EXTRA_COLORS = ((230, 126, 34), (41, 128, 185), (192, 57, 43), (22, 160, 133))

# the simulator's colours (piflog.colors), so the 3D scene matches its camera frames
CRATE_COLOR = rgb8("crate")
HOLE_COLOR = (25, 45, 30)
TARGET_HOLE_COLOR = (255, 230, 0)
BOTTLE_COLOR = rgb8("bottle")
EXECUTED_COLOR = (30, 30, 30)
DETECTION_COLOR = (0, 255, 255)
LIMIT_COLOR = (220, 20, 60)
FORCE_COLORS = {
    "hole_raw": (255, 190, 130),
    "hole_filtered": (230, 100, 0),
    "crate_raw": (150, 190, 255),
    "crate_filtered": (30, 90, 220),
    "contact_filtered": (200, 20, 20),
}
#: A real trial's measured wrench: |F| raw and filtered, and the force's components.
WRENCH_COLORS = {
    "measured_raw": (255, 160, 160),
    "measured_filtered": (200, 20, 20),
    "fx": (230, 126, 34),
    "fy": (39, 174, 96),
    "fz": (41, 128, 185),
}

#: Filtered-force colours of the 2nd, 3rd, ... trial shown (the 1st uses FORCE_COLORS).
TRIAL_TINTS = {
    "hole_filtered": ((170, 0, 170), (120, 60, 0), (200, 0, 60), (90, 90, 0)),
    "crate_filtered": ((0, 150, 150), (60, 0, 160), (0, 110, 40), (40, 40, 120)),
    "contact_filtered": ((150, 0, 90), (140, 70, 0), (90, 0, 0), (120, 0, 160)),
}


def phase_color(phase: str, index: int = 0) -> tuple[int, int, int]:
    return PHASE_COLORS.get(phase, _EXTRA_COLORS[index % len(_EXTRA_COLORS)])
