"""The pybullet world: table, dynamic crate with round holes, bottle, the markers and the
gripper; each step it applies the compliant drive (:mod:`piflog.sim.drive`) and reads the
contact forces, and it renders the camera (:mod:`piflog.sim.camera`). The meshes it loads are
written by :mod:`piflog.sim.meshes`.

One :class:`Scene` per process (build it once per worker). Hooks for the other parts
(documented in ``docs/parts/sim.md``): :meth:`Scene.render` (a BGR frame and its time),
:attr:`Scene.intrinsics`, :meth:`Scene.camera_pose`, :meth:`Scene.gripper_pose`,
:meth:`Scene.move_gripper` (an incremental step of the arm, simulated with the drive) and
:meth:`Scene.ground_truth` (every frame's pose).
"""

from __future__ import annotations

import math
import shutil
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from piflog import transforms as tf
from piflog.closing import Closing
from piflog.colors import SCENE_COLORS
from piflog.model import CameraIntrinsics, Pose
from piflog.scene import SceneConfig
from piflog.sim._pybullet import p
from piflog.sim.camera import camera_intrinsics, camera_pose, render_bgr
from piflog.sim.drive import GRAVITY, drive_wrench
from piflog.sim.meshes import (
    MM,
    crate_boxes,
    crate_visual_prisms,
    hole_visual_prisms,
    tile_pieces,
    write_obj,
)

HOLE_LINK = 0  # the crate's link holding the target hole's walls
#: pybullet gives convex mesh hulls a fixed 1 mm collision margin (measured: the gap seen by
#: getClosestPoints is 1 mm short of the geometry); the deck pieces are inset by it.
HULL_MARGIN_MM = 1.0
PARK = (3.0, 3.0, 1.0)  # where the bottle waits between trials: off the table, touching nothing


@dataclass(frozen=True)
class ContactSample:
    """Contact force magnitudes (N) on the bottle in one physics step: against the target
    hole's walls, against the rest of the crate, and in total (the magnitude of the vector sum
    of both: the paper's bottle-crate force)."""

    hole_n: float
    crate_n: float
    total_n: float


class Scene(Closing):
    """The simulated Peg-in-Hole cell. Connects its own pybullet client (``DIRECT``)."""

    def __init__(self, config: SceneConfig | None = None) -> None:
        #: the scene description this pybullet scene is built from (checked when it was made)
        self.config = config or SceneConfig()
        self.geom = self.config.geometry
        self.drive = self.config.drive
        self.markers = self.config.markers
        self.camera = self.config.camera
        self._tmp = Path(tempfile.mkdtemp(prefix="piflog-scene-"))
        self.cid = p.connect(p.DIRECT)
        try:
            self._build()
        except BaseException:
            self.close()
            raise

    # ------------------------------------------------------------------ building

    def _build(self) -> None:
        d, cid = self.drive, self.cid
        p.resetSimulation(physicsClientId=cid)
        p.setGravity(0, 0, -GRAVITY, physicsClientId=cid)
        p.setPhysicsEngineParameter(
            fixedTimeStep=d.timestep_s,
            numSolverIterations=d.solver_iterations,
            deterministicOverlappingPairs=1,
            physicsClientId=cid,
        )
        margin = d.collision_margin_mm * MM
        # table: a static box, top face at world z = 0
        table_half = (0.8, 0.6, 0.02)
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=table_half, physicsClientId=cid)
        vis = p.createVisualShape(
            p.GEOM_BOX, halfExtents=table_half, rgbaColor=SCENE_COLORS["table"], physicsClientId=cid
        )
        self.table = p.createMultiBody(0, col, vis, (0, 0, -table_half[2]), physicsClientId=cid)
        p.changeDynamics(self.table, -1, lateralFriction=1.0, physicsClientId=cid)
        self._build_crate(margin)
        self._build_bottle(margin)
        self._build_visual_bodies()
        # settle the crate on the table, then keep that state: every trial starts from it
        for _ in range(240):
            p.stepSimulation(physicsClientId=cid)
        self._park_bottle()
        p.resetBaseVelocity(self.crate, (0, 0, 0), (0, 0, 0), physicsClientId=cid)
        self.crate_rest = self._body_pose(self.crate)
        self.hole_rest = tf.compose(self.crate_rest, self._hole_in_crate)
        self._check_clearance()
        self._state = p.saveState(physicsClientId=cid)

    def _build_crate(self, margin: float) -> None:
        g, cid = self.geom, self.cid
        sz, t_top = g.crate_size_mm[2], g.top_thickness_mm
        boxes = crate_boxes(g)
        # convex hulls carry pybullet's fixed 1 mm margin (changeDynamics does not reach a
        # compound's children): inset them by it so that the effective surfaces are the
        # geometry's. Checked by _check_clearance after building.
        m = HULL_MARGIN_MM
        r_hole = g.hole_radius_mm
        full = self._prisms("deck", tile_pieces(g, r_hole + m), -t_top + m, -m)
        # the hole's wall ring reaches guide_depth_mm down: the deck, and below it the
        # compartment's dividers (their thickness is the wall's)
        guide = max(t_top, g.guide_depth_mm)
        ring = self._prisms(
            "ring", tile_pieces(g, r_hole + m, r_hole + g.hole_wall_mm), -guide + m, -m
        )
        rest = self._prisms("rest", tile_pieces(g, r_hole + g.hole_wall_mm), -t_top + m, -m)
        types, halves, files, positions = [], [], [], []
        for half, pos in boxes:
            types.append(p.GEOM_BOX)
            halves.append([v * MM for v in half])
            files.append("")
            positions.append([v * MM for v in pos])
        for row in range(g.hole_rows):
            for col in range(g.hole_cols):
                target = (row, col) == (g.target_row, g.target_col)
                centre = [v * MM for v in g.hole_center_mm(row, col)]
                for f in rest if target else full:
                    types.append(p.GEOM_MESH)
                    halves.append([0, 0, 0])
                    files.append(f)
                    positions.append(centre)
        base_col = p.createCollisionShapeArray(
            shapeTypes=types,
            halfExtents=halves,
            fileNames=files,
            meshScales=[[1, 1, 1]] * len(types),
            collisionFramePositions=positions,
            physicsClientId=cid,
        )
        hole_col = p.createCollisionShapeArray(
            shapeTypes=[p.GEOM_MESH] * len(ring),
            fileNames=ring,
            meshScales=[[1, 1, 1]] * len(ring),
            collisionFramePositions=[[0, 0, 0]] * len(ring),
            physicsClientId=cid,
        )
        crate_obj = self._tmp / "crate_visual.obj"
        write_obj(crate_obj, crate_visual_prisms(g, boxes))
        base_vis = p.createVisualShape(
            p.GEOM_MESH,
            fileName=str(crate_obj),
            rgbaColor=SCENE_COLORS["crate"],
            physicsClientId=cid,
        )
        hole_obj = self._tmp / "hole_visual.obj"
        write_obj(hole_obj, hole_visual_prisms(g))
        hole_vis = p.createVisualShape(
            p.GEOM_MESH,
            fileName=str(hole_obj),
            rgbaColor=SCENE_COLORS["hole"],
            physicsClientId=cid,
        )
        hole_pos = [v * MM for v in g.target_hole_mm]
        self._hole_in_crate = Pose((hole_pos[0], hole_pos[1], hole_pos[2]))
        self.crate = p.createMultiBody(
            baseMass=g.crate_mass_kg - g.hole_link_mass_kg,
            baseCollisionShapeIndex=base_col,
            baseVisualShapeIndex=base_vis,
            basePosition=(0, 0, (sz / 2 + 0.5) * MM),
            linkMasses=[g.hole_link_mass_kg],
            linkCollisionShapeIndices=[hole_col],
            linkVisualShapeIndices=[hole_vis],
            linkPositions=[hole_pos],
            linkOrientations=[(0, 0, 0, 1)],
            linkInertialFramePositions=[(0, 0, -t_top / 2 * MM)],
            linkInertialFrameOrientations=[(0, 0, 0, 1)],
            linkParentIndices=[0],
            linkJointTypes=[p.JOINT_FIXED],
            linkJointAxis=[(0, 0, 1)],
            physicsClientId=cid,
        )
        for link in (-1, HOLE_LINK):
            p.changeDynamics(
                self.crate,
                link,
                lateralFriction=g.table_crate_friction if link == -1 else g.bottle_crate_friction,
                collisionMargin=margin,
                physicsClientId=cid,
            )

    def _prisms(
        self, name: str, polygons: list[list[tuple[float, float]]], z0: float, z1: float
    ) -> list[str]:
        files = []
        for k, polygon in enumerate(polygons):
            f = self._tmp / f"{name}_{k:02d}.obj"
            write_obj(f, [(polygon, z0, z1, (0.0, 0.0))])
            files.append(str(f))
        return files

    def _check_clearance(self) -> None:
        """The bottle upright on the hole axis must see the clearance all round (the hull
        margin compensation holds)."""
        cid = self.cid
        bottom = tf.compose(self.hole_rest, Pose((0.0, 0.0, -self.geom.top_thickness_mm / 2 * MM)))
        com = tf.compose(bottom, self._bottom_to_com)
        p.resetBasePositionAndOrientation(
            self.bottle, com.position_m, com.quaternion_xyzw, physicsClientId=cid
        )
        pts = p.getClosestPoints(self.bottle, self.crate, 0.01, physicsClientId=cid)
        gap_mm = min(c[8] for c in pts) / MM
        if abs(gap_mm - self.geom.hole_clearance_mm) > 0.05:
            raise RuntimeError(
                f"scene: effective hole clearance {gap_mm:.3f} mm, expected "
                f"{self.geom.hole_clearance_mm} mm (pybullet's hull margin changed?)"
            )
        self._park_bottle()

    def _build_bottle(self, margin: float) -> None:
        g, cid = self.geom, self.cid
        com = g.bottle_com_height_mm
        body_h = g.bottle_body_height_mm
        shoulder_h = 30.0
        neck_h = g.bottle_height_mm - body_h - shoulder_h
        shoulder_r = (g.bottle_radius_mm + g.bottle_neck_radius_mm) / 2
        parts = [  # (radius, length, centre height above the bottom) in mm
            (g.bottle_radius_mm, body_h, body_h / 2),
            (shoulder_r, shoulder_h, body_h + shoulder_h / 2),
            (g.bottle_neck_radius_mm, neck_h, body_h + shoulder_h + neck_h / 2),
        ]
        radii = [r * MM for r, _, _ in parts]
        lengths = [h * MM for _, h, _ in parts]
        frames = [[0, 0, (z - com) * MM] for _, _, z in parts]
        col = p.createCollisionShapeArray(
            shapeTypes=[p.GEOM_CYLINDER] * 3,
            radii=radii,
            lengths=lengths,
            collisionFramePositions=frames,
            physicsClientId=cid,
        )
        vis = p.createVisualShapeArray(
            shapeTypes=[p.GEOM_CYLINDER] * 3,
            radii=radii,
            lengths=lengths,
            visualFramePositions=frames,
            rgbaColors=[SCENE_COLORS["bottle"]] * 3,
            physicsClientId=cid,
        )
        self.bottle = p.createMultiBody(g.bottle_mass_kg, col, vis, PARK, physicsClientId=cid)
        p.changeDynamics(
            self.bottle,
            -1,
            lateralFriction=g.bottle_crate_friction,
            collisionMargin=margin,
            linearDamping=0.0,
            angularDamping=0.0,
            physicsClientId=cid,
        )
        self._bottom_to_com = Pose((0.0, 0.0, com * MM))
        self._com_to_bottom = Pose((0.0, 0.0, -com * MM))
        self.grip_from_com_m = (g.grip_height_mm - com) * MM

    def _park_bottle(self) -> None:
        """Put the bottle out of the way (beside the table, in the void), at rest."""
        p.resetBasePositionAndOrientation(self.bottle, PARK, (0, 0, 0, 1), physicsClientId=self.cid)
        p.resetBaseVelocity(self.bottle, (0, 0, 0), (0, 0, 0), physicsClientId=self.cid)

    def _build_visual_bodies(self) -> None:
        """Marker quads and the gripper: visual only (no collision, no mass), placed when a
        frame is rendered.

        Each marker is two quads: the ArUco pattern textured on a quad exactly the size of its
        black square, and a white quiet zone (one module wide) behind it. With the border
        inside the texture the tiny renderer's texture sampling shrank the black square by
        ~1 % (1 % too far in depth); as polygon edges the square's corners are where the
        geometry says."""
        import cv2

        cid = self.cid
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.markers.dictionary))
        self.marker_bodies: dict[str, int] = {}
        for name in self.markers.ids:
            marker_id = self.markers.ids[name]
            img = cv2.aruco.generateImageMarker(dictionary, marker_id, 240)
            png = self._tmp / f"marker_{name}.png"
            cv2.imwrite(str(png), cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))
            half = self.markers.role_size(name) / 2
            modules = dictionary.markerSize + 2  # the pattern and its black border
            quiet = half * (1 + 2 / modules)  # one module of white all round
            face = self._quad(half, uvs=True)
            white = self._quad(quiet, uvs=False, z=-0.0002)
            body = p.createMultiBody(
                0,
                -1,
                face,
                (0, 0, -5),
                linkMasses=[0],
                linkCollisionShapeIndices=[-1],
                linkVisualShapeIndices=[white],
                linkPositions=[(0, 0, 0)],
                linkOrientations=[(0, 0, 0, 1)],
                linkInertialFramePositions=[(0, 0, 0)],
                linkInertialFrameOrientations=[(0, 0, 0, 1)],
                linkParentIndices=[0],
                linkJointTypes=[p.JOINT_FIXED],
                linkJointAxis=[(0, 0, 1)],
                physicsClientId=cid,
            )
            tex = p.loadTexture(str(png), physicsClientId=cid)
            p.changeVisualShape(
                body, -1, textureUniqueId=tex, rgbaColor=SCENE_COLORS["marker"], physicsClientId=cid
            )
            p.changeVisualShape(body, 0, rgbaColor=SCENE_COLORS["marker"], physicsClientId=cid)
            self.marker_bodies[name] = body
        hand = p.createVisualShape(
            p.GEOM_BOX,
            halfExtents=(0.02, 0.045, 0.03),
            rgbaColor=SCENE_COLORS["gripper"],
            physicsClientId=cid,
        )
        self.gripper_body = p.createMultiBody(0, -1, hand, (0, 0, -5), physicsClientId=cid)

    def _quad(self, half: float, *, uvs: bool, z: float = 0.0) -> int:
        """A square visual of side 2 * ``half`` (m) in the marker plane, facing +z. With
        ``uvs`` it carries the texture upright as ArUco draws it: image x to the marker's +x,
        image rows down its -y (u and v run against pybullet's tiny renderer's own axes)."""
        verts = [[-half, half, z], [half, half, z], [half, -half, z], [-half, -half, z]]
        return int(
            p.createVisualShape(
                p.GEOM_MESH,
                vertices=verts,
                indices=[0, 2, 1, 0, 3, 2],
                uvs=[[0, 1], [1, 1], [1, 0], [0, 0]] if uvs else [[0, 0]] * 4,
                normals=[[0, 0, 1]] * 4,
                physicsClientId=self.cid,
            )
        )

    # ------------------------------------------------------------------ state

    def reset(self) -> None:
        """Back to the saved start state (crate at rest on the table, bottle parked).

        ``restoreState`` alone keeps the contact manifolds (and their warm-start impulses) of
        the last trial, so results would depend on what ran before. Moving every body apart
        and running collision detection first drops them: each trial then starts from exactly
        the same state (checked by the determinism tests)."""
        cid = self.cid
        p.restoreState(self._state, physicsClientId=cid)
        for i, body in enumerate((self.crate, self.bottle)):
            p.resetBasePositionAndOrientation(
                body, (50.0 * (i + 1), 50.0, 50.0), (0, 0, 0, 1), physicsClientId=cid
            )
        p.performCollisionDetection(physicsClientId=cid)
        p.restoreState(self._state, physicsClientId=cid)

    def close(self) -> None:
        if getattr(self, "cid", None) is not None and p.isConnected(self.cid):
            p.disconnect(self.cid)
        shutil.rmtree(self._tmp, ignore_errors=True)

    # ------------------------------------------------------------------ poses

    def _body_pose(self, body: int) -> Pose:
        pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=self.cid)
        return Pose(tuple(pos), tuple(orn))

    def crate_pose(self) -> Pose:
        return self._body_pose(self.crate)

    def hole_pose(self) -> Pose:
        """The target hole's true pose (it moves with the crate)."""
        return tf.compose(self.crate_pose(), self._hole_in_crate)

    def bottle_pose(self) -> Pose:
        """The bottle frame (centre of its bottom)."""
        return tf.compose(self._body_pose(self.bottle), self._com_to_bottom)

    @property
    def hole_in_crate(self) -> Pose:
        return self._hole_in_crate

    def marker_offsets(self) -> dict[str, tuple[str, Pose]]:
        """Each marker's mount: (parent body frame, pose in it). Marker frames follow ArUco:
        origin at the centre, x right, y up in the marker image, z out of the face."""
        cached: dict[str, tuple[str, Pose]] | None = getattr(self, "_marker_offsets", None)
        if cached is None:
            cached = self._marker_offsets = self._compute_marker_offsets()
        return cached

    def _compute_marker_offsets(self) -> dict[str, tuple[str, Pose]]:
        g = self.geom
        _, sy, sz = (v * MM for v in g.crate_size_mm)
        ledge_x = (g.hole_cols * g.hole_pitch_mm / 2 + g.crate_ledge_mm / 2) * MM
        face_minus_y = tf.quat_from_matrix(np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], float))
        mounts = {
            # on the gripper's -y face (towards the camera), at the grip point
            "m1": ("gripper", Pose((0.0, -0.0455, 0.0), face_minus_y)),
            # flat on the +x handle deck, facing up
            "m2": ("crate", Pose((ledge_x, -0.06, sz / 2 + 0.0005))),
            # on the -y side wall, facing the camera
            "m3": ("crate", Pose((0.12, -sy / 2 - 0.0005, -0.01), face_minus_y)),
        }
        return {role: mounts[role] for role in self.markers.ids}

    def ground_truth(self, gripper: Pose) -> dict[str, Pose]:
        """World poses of bottle, crate, hole, gripper and the three markers."""
        crate = self.crate_pose()
        out = {
            "bottle": self.bottle_pose(),
            "crate": crate,
            "hole": tf.compose(crate, self._hole_in_crate),
            "gripper": gripper,
        }
        for name, (parent, offset) in self.marker_offsets().items():
            out[f"marker_{name}"] = tf.compose(crate if parent == "crate" else gripper, offset)
        return out

    def ground_truth_series(
        self,
        crate_p: np.ndarray,
        crate_q: np.ndarray,
        bottle_com_p: np.ndarray,
        bottle_com_q: np.ndarray,
        gripper_p: np.ndarray,
        gripper_q: np.ndarray,
    ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """:meth:`ground_truth` for many samples at once, from the raw body poses (crate,
        bottle centre of mass) and the gripper poses (arrays (S, 3) and (S, 4)): frame name ->
        (positions (S, 3), quaternions (S, 4))."""
        (bottle,) = tf.compose_n(bottle_com_p, bottle_com_q, [self._com_to_bottom])
        offsets = self.marker_offsets()
        on_crate = ["hole"] + [n for n, (parent, _) in offsets.items() if parent == "crate"]
        on_gripper = [n for n, (parent, _) in offsets.items() if parent == "gripper"]
        crate_frames = tf.compose_n(
            crate_p, crate_q, [self._hole_in_crate] + [offsets[n][1] for n in on_crate[1:]]
        )
        gripper_frames = tf.compose_n(gripper_p, gripper_q, [offsets[n][1] for n in on_gripper])
        derived = dict(zip(on_crate + on_gripper, crate_frames + gripper_frames, strict=True))
        out: dict[str, tuple[np.ndarray, np.ndarray]] = {
            "bottle": (bottle[0], bottle_com_q),
            "crate": (crate_p, crate_q),
            "hole": derived["hole"],
            "gripper": (gripper_p, gripper_q),
        }
        out.update((f"marker_{name}", derived[name]) for name in offsets)
        return out

    # ------------------------------------------------------------------ camera

    @property
    def intrinsics(self) -> CameraIntrinsics:
        """The camera's pinhole model (:func:`~piflog.sim.camera.camera_intrinsics`)."""
        return camera_intrinsics(self.camera)

    def camera_pose(self) -> Pose:
        """world <- camera, OpenCV axes (x right, y down, z forward). The camera stands still
        (placed relative to the crate's rest pose)."""
        cached: Pose | None = getattr(self, "_camera_pose", None)
        if cached is None:
            cached = self._camera_pose = camera_pose(self.camera, self.crate_rest)
        return cached

    def render(self, gripper: Pose | None = None, *, time_ns: int = 0) -> tuple[np.ndarray, int]:
        """Render the camera (ER_TINY_RENDERER): a BGR uint8 array and the time it stands for.
        The gripper and markers are placed first (the gripper at ``gripper`` or where the
        drive holds it)."""
        cid = self.cid
        grip = gripper if gripper is not None else self.gripper_pose()
        truth = self.ground_truth(grip)
        for name, body in self.marker_bodies.items():
            pose = truth[f"marker_{name}"]
            p.resetBasePositionAndOrientation(
                body, pose.position_m, pose.quaternion_xyzw, physicsClientId=cid
            )
        p.resetBasePositionAndOrientation(
            self.gripper_body, grip.position_m, grip.quaternion_xyzw, physicsClientId=cid
        )
        return render_bgr(cid, self.camera, self.camera_pose()), time_ns

    # ------------------------------------------------------------------ the drive

    def hold(self, gripper: Pose, bottle_in_gripper: Pose) -> None:
        """Place the bottle in the gripper at ``gripper`` (free space only: this teleports) and
        make the drive hold it there."""
        bottom = tf.compose(tf.compose(gripper, self._gripper_to_bottom()), bottle_in_gripper)
        com = tf.compose(bottom, self._bottom_to_com)
        p.resetBasePositionAndOrientation(
            self.bottle, com.position_m, com.quaternion_xyzw, physicsClientId=self.cid
        )
        p.resetBaseVelocity(self.bottle, (0, 0, 0), (0, 0, 0), physicsClientId=self.cid)
        self._gripper = gripper
        self._bottle_in_gripper = bottle_in_gripper
        self.gripped = True

    def _gripper_to_bottom(self) -> Pose:
        return Pose((0.0, 0.0, -self.geom.grip_height_mm * MM))

    def set_gripper(self, gripper: Pose) -> None:
        """Record where the arm holds the gripper (the trial loop drives the set point)."""
        self._gripper = gripper

    def gripper_pose(self) -> Pose:
        """Where the arm holds the gripper now (the drive's set point)."""
        return getattr(self, "_gripper", Pose((0.0, 0.0, 1.0 + self.geom.grip_height_mm * MM)))

    def grip_target(
        self, gripper: Pose
    ) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
        """The set point of the bottle's grip point and orientation for a gripper pose."""
        bottom = tf.compose(tf.compose(gripper, self._gripper_to_bottom()), self._bottle_in_gripper)
        grip = tf.compose(bottom, Pose((0.0, 0.0, self.geom.grip_height_mm * MM)))
        return grip.position_m, grip.quaternion_xyzw

    def drive_step(
        self,
        grip_pos: Sequence[float],
        orn: Sequence[float],
        grip_vel: Sequence[float] = (0.0, 0.0, 0.0),
        omega: Sequence[float] = (0.0, 0.0, 0.0),
    ) -> bool:
        """Apply the drive's spring-damper force and torque for one step (then call
        ``stepSimulation``). Returns False once the grip is lost (the bottle deviated more
        than the slip limits): from then on the drive lets go."""
        if not self.gripped:
            return False
        cid, bottle = self.cid, self.bottle
        pos, q = p.getBasePositionAndOrientation(bottle, physicsClientId=cid)
        lin, ang = p.getBaseVelocity(bottle, physicsClientId=cid)
        # the bottle's centre of mass now, and the grip point's set point
        wrench = drive_wrench(
            self.drive,
            self.geom.bottle_mass_kg,
            self.grip_from_com_m,
            pos,
            q,
            lin,
            ang,
            grip_pos,
            orn,
            grip_vel,
            omega,
        )
        if wrench is None:
            self.gripped = False
            return False
        p.applyExternalForce(
            bottle, -1, wrench.force_n, wrench.point_m, p.WORLD_FRAME, physicsClientId=cid
        )
        p.applyExternalTorque(bottle, -1, wrench.torque_nm, p.WORLD_FRAME, physicsClientId=cid)
        return True

    def contact_sample(self) -> ContactSample:
        """Contact forces (N) on the bottle after the last step: the magnitude of the summed
        normal + friction force vectors against the target hole's deck piece, and against the
        rest of the crate and in total, from pybullet's contact reports."""
        hx = hy = hz = cx = cy = cz = 0.0
        for c in p.getContactPoints(self.bottle, self.crate, physicsClientId=self.cid):
            n, fn, f1, d1, f2, d2 = c[7], c[9], c[10], c[11], c[12], c[13]
            vx = n[0] * fn + d1[0] * f1 + d2[0] * f2
            vy = n[1] * fn + d1[1] * f1 + d2[1] * f2
            vz = n[2] * fn + d1[2] * f1 + d2[2] * f2
            if c[4] == HOLE_LINK:
                hx += vx
                hy += vy
                hz += vz
            else:
                cx += vx
                cy += vy
                cz += vz
        tx, ty, tz = hx + cx, hy + cy, hz + cz
        return ContactSample(
            math.sqrt(hx * hx + hy * hy + hz * hz),
            math.sqrt(cx * cx + cy * cy + cz * cz),
            math.sqrt(tx * tx + ty * ty + tz * tz),
        )

    def move_gripper(
        self,
        delta_position_m: Sequence[float],
        delta_rotation_xyzw: Sequence[float] = (0.0, 0.0, 0.0, 1.0),
        *,
        duration_s: float = 0.1,
    ) -> Pose:
        """One incremental arm step (for visual servoing): move the gripper by ``delta``
        (world-frame translation; rotation applied in the world frame about the gripper
        origin) in a straight line over ``duration_s``, simulating the drive. Returns the new
        gripper pose. Call :meth:`hold` first."""
        start = self.gripper_pose()
        dq = tuple(float(v) for v in delta_rotation_xyzw)
        end = Pose(
            tuple(float(a + b) for a, b in zip(start.position_m, delta_position_m, strict=True)),  # type: ignore[arg-type]
            tf.quat_mul(dq, start.quaternion_xyzw),
        )
        n = max(1, round(duration_s / self.drive.timestep_s))
        for i in range(1, n + 1):
            pose = tf.interpolate(start, end, i / n)
            self._gripper = pose
            pos, orn = self.grip_target(pose)
            self.drive_step(pos, orn)
            p.stepSimulation(physicsClientId=self.cid)
        return end
