"""The team drawn in Meshcat: one scene, one function that draws a frame, used by the live view
(``simulate --meshcat``) and by the recorded replay (``replay.html``).

The payload is drawn as its box, each quadrotor as a flat box with four rotor discs, each cable
as a thin cylinder of the cable's length from the quadrotor towards its attachment point (a
slack cable is drawn straight, pointing at its attachment point), the reference path as a
polyline and the obstacles as translucent red cylinders or spheres. The plant has no SceneGraph,
so Drake's ``MeshcatVisualizer`` does not apply; the scene sets Meshcat's objects and transforms
itself (``pydrake.geometry.Meshcat``).
"""
from __future__ import annotations

import logging

import numpy as np

from drake_etnmpc.config.params import SystemParams
from drake_etnmpc.config.scenario import Scenario
from drake_etnmpc.core.rotations import quat_to_rot

__all__ = ["TeamScene", "new_meshcat", "camera_pose", "CAMERA_FOV_DEG"]

#: Meshcat's default vertical field of view (degrees), which the camera framing assumes.
CAMERA_FOV_DEG = 75.0
#: Camera direction from the target: from the front right, above (x forward, y left, z up).
_VIEW_DIRECTION = np.array([1.0, -1.2, 0.8]) / np.linalg.norm([1.0, -1.2, 0.8])
#: The camera is never nearer its target than this (m): a still team is framed with some room.
_MIN_DISTANCE_M = 2.0


def new_meshcat(port: int | None = None):
    """A ``pydrake.geometry.Meshcat`` server on localhost, without Drake's "listening" log line."""
    from pydrake.geometry import Meshcat, MeshcatParams

    drake_log = logging.getLogger("drake")
    previous = drake_log.level
    drake_log.setLevel(logging.WARNING)
    try:
        return Meshcat(MeshcatParams(host="localhost", port=port))
    finally:
        drake_log.setLevel(previous)


def _align_z(n: np.ndarray) -> np.ndarray:
    """A rotation matrix whose z column is the unit vector ``n``."""
    z = n / np.linalg.norm(n)
    a = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(a, z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def camera_pose(points: np.ndarray, *, margin: float = 1.05) -> tuple[np.ndarray, np.ndarray]:
    """Camera position and target (m, world) that frame ``points`` (K, 3).

    The target is the centre of their bounding box; the camera looks at it from
    :data:`_VIEW_DIRECTION`, at ``margin`` times the least distance that puts every point inside
    the vertical field of view (the horizontal one is wider), and at least
    :data:`_MIN_DISTANCE_M`. A point ``u`` from the target, ``s = u·dir`` towards the camera and
    ``r`` off the view axis, is in view from distance ``d`` when ``r ≤ (d − s) tan(fov/2)``.
    """
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    target = 0.5 * (p.min(axis=0) + p.max(axis=0))
    u = p - target
    along = u @ _VIEW_DIRECTION
    off = np.linalg.norm(u - along[:, None] * _VIEW_DIRECTION, axis=1)
    need = float(np.max(along + off / np.tan(np.radians(CAMERA_FOV_DEG) / 2)))
    distance = max(margin * need, _MIN_DISTANCE_M)
    return target + distance * _VIEW_DIRECTION, target


class TeamScene:
    """The team's objects in a Meshcat scene, and :meth:`draw`, which moves them to one state."""

    def __init__(self, meshcat, scenario: Scenario, reference_path: np.ndarray | None = None):
        """Clear ``meshcat`` and set the team's objects (of ``scenario.system``), the obstacles and,
        when given, the reference path (K, 3)."""
        from pydrake.geometry import Box, Cylinder, Rgba, Sphere
        from pydrake.math import RigidTransform

        self.meshcat = meshcat
        self.system: SystemParams = scenario.system
        sys = self.system
        meshcat.Delete()
        meshcat.SetObject("payload", Box(*sys.payload_box), Rgba(0.85, 0.55, 0.2, 1.0))
        for i in range(sys.n_quads):
            meshcat.SetObject(f"quad_{i}/body", Box(0.18, 0.18, 0.03), Rgba(0.2, 0.2, 0.25, 1.0))
            for k, (sx, sy) in enumerate(((1, 1), (-1, 1), (-1, -1), (1, -1))):
                meshcat.SetObject(f"quad_{i}/rotor_{k}", Cylinder(0.05, 0.01), Rgba(0.3, 0.6, 0.9, 0.8))
                meshcat.SetTransform(f"quad_{i}/rotor_{k}", RigidTransform([0.09 * sx, 0.09 * sy, 0.02]))
            meshcat.SetObject(f"cable_{i}", Cylinder(0.004, float(sys.cable_lengths[i])), Rgba(0.1, 0.1, 0.1, 1.0))
        if reference_path is not None and len(reference_path):
            meshcat.SetLine("reference", np.ascontiguousarray(np.asarray(reference_path, float).T), 2.0,
                            Rgba(0.1, 0.6, 0.1, 1.0))
        for j, o in enumerate(scenario.obstacles):
            if o.kind == "cylinder":
                meshcat.SetObject(f"obstacle_{j}", Cylinder(o.radius, 3.0), Rgba(0.8, 0.1, 0.1, 0.5))
                meshcat.SetTransform(f"obstacle_{j}", RigidTransform([o.center[0], o.center[1], 1.5]))
            else:
                meshcat.SetObject(f"obstacle_{j}", Sphere(o.radius), Rgba(0.8, 0.1, 0.1, 0.5))
                meshcat.SetTransform(f"obstacle_{j}", RigidTransform(list(o.center)))

    def frame(self, points: np.ndarray, *, margin: float = 1.05) -> None:
        """Point the camera at ``points`` (K, 3), e.g. every position the team takes (see
        :func:`camera_pose` for ``margin``)."""
        position, target = camera_pose(points, margin=margin)
        self.meshcat.SetCameraPose(position, target)

    def draw(self, payload_state: np.ndarray, quad_states: np.ndarray, time: float | None = None) -> None:
        """Move the payload, quadrotors and cables to ``payload_state`` (13) and ``quad_states``
        (N, 13); with ``time``, as a frame of the recording under way at that time (s)."""
        from pydrake.math import RigidTransform, RotationMatrix

        sys = self.system
        at = {} if time is None else {"time_in_recording": float(time)}
        RL = quat_to_rot(payload_state[3:7])
        self.meshcat.SetTransform("payload", RigidTransform(RotationMatrix(RL), payload_state[:3]), **at)
        a = payload_state[:3] + sys.attachments @ RL.T
        for i in range(sys.n_quads):
            p = quad_states[i, :3]
            Rq = quat_to_rot(quad_states[i, 3:7])
            self.meshcat.SetTransform(f"quad_{i}", RigidTransform(RotationMatrix(Rq), p), **at)
            d = p - a[i]
            n = d / max(np.linalg.norm(d), 1e-9)
            mid = p - 0.5 * sys.cable_lengths[i] * n
            self.meshcat.SetTransform(f"cable_{i}", RigidTransform(RotationMatrix(_align_z(n)), mid), **at)
