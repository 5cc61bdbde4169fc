"""A 3-D replay of a run as a standalone HTML file (Drake's Meshcat recording).

The payload is drawn as its box, each quadrotor as a flat box with four rotor
discs, each cable as a thin cylinder of the cable's length from the quadrotor
towards its attachment point (a slack cable is drawn straight, pointing at its
attachment point), and the reference path as a polyline. The recording is
published into the Meshcat scene and saved with ``Meshcat.StaticHtml()``, so the
file opens in any browser without a server.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from drake_etnmpc.core.rotations import quat_to_rot

__all__ = ["save_replay_html"]


def _align_z(n: np.ndarray) -> np.ndarray:
    """A rotation matrix whose z column is the unit vector ``n``."""
    z = n / np.linalg.norm(n)
    a = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(a, z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def save_replay_html(result, path, *, fps: float = 25.0, meshcat=None) -> Path:
    """Record ``result``'s trajectory in Meshcat and write the standalone HTML to ``path``.

    Args:
        result: a :class:`~drake_etnmpc.analysis.results.SimulationResult`.
        path: the ``.html`` file to write.
        fps: frames per second of the recording.
        meshcat: a ``pydrake.geometry.Meshcat`` to use (default: a new one on localhost).
    Returns:
        The path written.
    """
    from pydrake.geometry import Box, Cylinder, Meshcat, Rgba
    from pydrake.math import RigidTransform, RotationMatrix

    sc = result.scenario
    sys = sc.system
    tr = result.trajectory
    t = tr["t"]
    if meshcat is None:
        import logging

        drake_log = logging.getLogger("drake")
        previous = drake_log.level
        drake_log.setLevel(logging.WARNING)  # no "Meshcat listening ..." line on stderr
        try:
            meshcat = Meshcat()
        finally:
            drake_log.setLevel(previous)
    meshcat.Delete()
    meshcat.SetObject("payload", Box(*sys.payload_box), Rgba(0.85, 0.55, 0.2, 1.0))
    n = sys.n_quads
    for i in range(n):
        meshcat.SetObject(f"quad_{i}/body", Box(0.18, 0.18, 0.03), Rgba(0.2, 0.2, 0.25, 1.0))
        for k, (sx, sy) in enumerate(((1, 1), (-1, 1), (-1, -1), (1, -1))):
            meshcat.SetObject(f"quad_{i}/rotor_{k}", Cylinder(0.05, 0.01), Rgba(0.3, 0.6, 0.9, 0.8))
            meshcat.SetTransform(f"quad_{i}/rotor_{k}", RigidTransform([0.09 * sx, 0.09 * sy, 0.02]))
        meshcat.SetObject(f"cable_{i}", Cylinder(0.004, float(sys.cable_lengths[i])), Rgba(0.1, 0.1, 0.1, 1.0))
    ref = tr["payload_reference"][:, :3]
    if ref.size:
        c = 0.5 * (ref.min(axis=0) + ref.max(axis=0))
        span = max(float(np.ptp(ref[:, 0])), float(np.ptp(ref[:, 1])), 1.0)
        meshcat.SetCameraPose(c + np.array([1.6, -1.6, 1.4]) * span, c)
    meshcat.SetLine("reference", np.ascontiguousarray(ref.T), 2.0, Rgba(0.1, 0.6, 0.1, 1.0))
    for j, o in enumerate(sc.obstacles):
        if o.kind == "cylinder":
            from pydrake.geometry import Cylinder as Cyl

            meshcat.SetObject(f"obstacle_{j}", Cyl(o.radius, 3.0), Rgba(0.8, 0.1, 0.1, 0.5))
            meshcat.SetTransform(f"obstacle_{j}", RigidTransform([o.center[0], o.center[1], 1.5]))
        else:
            from pydrake.geometry import Sphere

            meshcat.SetObject(f"obstacle_{j}", Sphere(o.radius), Rgba(0.8, 0.1, 0.1, 0.5))
            meshcat.SetTransform(f"obstacle_{j}", RigidTransform(list(o.center)))

    frames = np.arange(0.0, t[-1] + 1e-9, 1.0 / fps) if t.size else np.zeros(0)
    idx = np.searchsorted(t, frames).clip(0, max(t.size - 1, 0))
    x = tr["payload_state"]
    quads = tr["quad_state"]
    meshcat.StartRecording(frames_per_second=fps, set_visualizations_while_recording=False)
    for tf, k in zip(frames, idx):
        RL = quat_to_rot(x[k, 3:7])
        meshcat.SetTransform("payload", RigidTransform(RotationMatrix(RL), x[k, :3]), tf)
        a = x[k, :3] + sys.attachments @ RL.T
        for i in range(n):
            p = quads[k, i, :3]
            Rq = quat_to_rot(quads[k, i, 3:7])
            meshcat.SetTransform(f"quad_{i}", RigidTransform(RotationMatrix(Rq), p), tf)
            d = p - a[i]
            nrm = d / max(np.linalg.norm(d), 1e-9)
            mid = p - 0.5 * sys.cable_lengths[i] * nrm
            meshcat.SetTransform(f"cable_{i}", RigidTransform(RotationMatrix(_align_z(nrm)), mid), tf)
    meshcat.StopRecording()
    meshcat.PublishRecording()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(meshcat.StaticHtml())
    return out
