"""The crate's meshes as prisms, and the one OBJ writer for them: the deck's convex collision
pieces and the crate's and the target hole's visuals. Geometry only (no pybullet): the scene
(:mod:`piflog.sim.world`) loads the files.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from pathlib import Path

from piflog.scene import SceneGeometry

MM = 1e-3

#: One prism of a mesh: a convex polygon (mm) extruded from z0 to z1 (mm), shifted by (dx, dy).
Prism = tuple[Sequence[tuple[float, float]], float, float, tuple[float, float]]
#: A box of the crate: half extents and centre (mm, crate frame).
Box = tuple[tuple[float, float, float], tuple[float, float, float]]


def write_obj(path: Path, prisms: Iterable[Prism]) -> None:
    """An OBJ mesh (metres) of prisms: the one mesh writer of the scene's collision pieces
    and visuals."""
    verts: list[str] = []
    faces: list[str] = []
    for polygon, z0, z1, (dx, dy) in prisms:
        base = len(verts)
        n = len(polygon)
        for z in (z0, z1):
            verts.extend(
                f"v {(x + dx) * MM:.7f} {(y + dy) * MM:.7f} {z * MM:.7f}" for x, y in polygon
            )
        faces.append("f " + " ".join(str(base + i + 1) for i in reversed(range(n))))
        faces.append("f " + " ".join(str(base + n + i + 1) for i in range(n)))
        for i in range(n):
            j = (i + 1) % n
            faces.append(f"f {base + i + 1} {base + j + 1} {base + n + j + 1} {base + n + i + 1}")
    path.write_text("\n".join(verts + faces) + "\n")


def tile_pieces(
    geom: SceneGeometry, inner_mm: float, outer_mm: float | None = None
) -> list[list[tuple[float, float]]]:
    """The deck around one hole as convex pieces (mm, hole axis at the origin), one per side of
    the hole polygon (N flats, one facing +x): the part of its angular sector between the flat
    at distance ``inner_mm`` from the axis and either the flat at ``outer_mm`` (a ring) or the
    square tile's boundary. Each piece is convex: a wedge cut by the square and a half-plane."""
    n = geom.hole_segments
    sec = 1 / math.cos(math.pi / n)
    half = geom.hole_pitch_mm / 2
    pieces = []
    for k in range(n):
        a1, a2 = (k - 0.5) * 2 * math.pi / n, (k + 0.5) * 2 * math.pi / n
        pts = [(inner_mm * sec * math.cos(a1), inner_mm * sec * math.sin(a1))]
        if outer_mm is not None:
            pts.append((outer_mm * sec * math.cos(a1), outer_mm * sec * math.sin(a1)))
            pts.append((outer_mm * sec * math.cos(a2), outer_mm * sec * math.sin(a2)))
        else:
            pts.append(_ray_to_square(a1, half))
            for corner_angle in (math.pi / 4, 3 * math.pi / 4, 5 * math.pi / 4, 7 * math.pi / 4):
                a = corner_angle
                while a < a1:
                    a += 2 * math.pi
                if a1 < a < a2:
                    pts.append(
                        (half * math.copysign(1, math.cos(a)), half * math.copysign(1, math.sin(a)))
                    )
            pts.append(_ray_to_square(a2, half))
        pts.append((inner_mm * sec * math.cos(a2), inner_mm * sec * math.sin(a2)))
        pieces.append(pts)
    return pieces


def _ray_to_square(angle: float, half: float) -> tuple[float, float]:
    c, s = math.cos(angle), math.sin(angle)
    t = half / max(abs(c), abs(s))
    return (t * c, t * s)


def crate_boxes(geom: SceneGeometry) -> list[Box]:
    """The crate's boxes: floor, side and end walls, the handle ends' top decks."""
    g = geom
    sx, sy, sz = g.crate_size_mm
    w, t_top = g.crate_wall_mm, g.top_thickness_mm
    wall_h = sz - w
    boxes: list[Box] = [
        ((sx / 2, sy / 2, w / 2), (0, 0, -sz / 2 + w / 2)),  # floor
        # walls stand on the floor (only the floor touches the table: 4 contact points
        # instead of 20, which costs the solver ~3x less per step)
        ((sx / 2, w / 2, wall_h / 2), (0, sy / 2 - w / 2, w / 2)),  # side walls
        ((sx / 2, w / 2, wall_h / 2), (0, -sy / 2 + w / 2, w / 2)),
        ((w / 2, sy / 2, wall_h / 2), (sx / 2 - w / 2, 0, w / 2)),  # end walls
        ((w / 2, sy / 2, wall_h / 2), (-sx / 2 + w / 2, 0, w / 2)),
    ]
    ledge_x = g.hole_cols * g.hole_pitch_mm / 2 + g.crate_ledge_mm / 2
    for sign in (1, -1):  # the handle ends' top decks
        boxes.append(
            ((g.crate_ledge_mm / 2, sy / 2, t_top / 2), (sign * ledge_x, 0, sz / 2 - t_top / 2))
        )
    return boxes


def crate_visual_prisms(geom: SceneGeometry, boxes: Sequence[Box]) -> list[Prism]:
    """The crate's visual (crate frame): the walls, floor, ledges and every deck tile but the
    target's."""
    prisms: list[Prism] = []
    for (hx, hy, hz), (x, y, z) in boxes:
        square = [(-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy)]
        prisms.append((square, z - hz, z + hz, (x, y)))
    top = geom.crate_height_mm / 2
    for row in range(geom.hole_rows):
        for col in range(geom.hole_cols):
            if (row, col) == (geom.target_row, geom.target_col):
                continue
            cx, cy, _ = geom.hole_center_mm(row, col)
            for piece in tile_pieces(geom, geom.hole_radius_mm):
                prisms.append((piece, top - geom.top_thickness_mm, top, (cx, cy)))
    return prisms


def hole_visual_prisms(geom: SceneGeometry) -> list[Prism]:
    """The target hole's tile (hole frame), and its guide walls below the deck."""
    r = geom.hole_radius_mm
    prisms: list[Prism] = [
        (piece, -geom.top_thickness_mm, 0.0, (0.0, 0.0)) for piece in tile_pieces(geom, r)
    ]
    if geom.guide_depth_mm > geom.top_thickness_mm:
        prisms += [
            (piece, -geom.guide_depth_mm, -geom.top_thickness_mm, (0.0, 0.0))
            for piece in tile_pieces(geom, r, r + geom.hole_wall_mm)
        ]
    return prisms
