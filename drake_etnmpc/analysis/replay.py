"""A 3-D replay of a run as a standalone HTML file (Drake's Meshcat recording).

The team is drawn by :class:`~drake_etnmpc.analysis.team_scene.TeamScene`, one frame per
``1/fps`` s of the trajectory, with the camera framed on every position the team takes. The
recording is published into the Meshcat scene and saved with ``Meshcat.StaticHtml()``, so the
file opens in any browser without a server.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from drake_etnmpc.analysis.team_scene import TeamScene, new_meshcat

__all__ = ["save_replay_html", "team_points"]


def team_points(trajectory: dict) -> np.ndarray:
    """Every payload and quadrotor position of ``trajectory`` (m), as (K, 3): what the camera frames."""
    x, quads = trajectory["payload_state"], trajectory["quad_state"]
    return np.concatenate([x[:, :3], quads[..., :3].reshape(-1, 3)]) if len(x) else np.zeros((0, 3))


def save_replay_html(result, path, *, fps: float = 25.0, meshcat=None) -> Path:
    """Record ``result``'s trajectory in Meshcat and write the standalone HTML to ``path``.

    Args:
        result: a :class:`~drake_etnmpc.analysis.results.SimulationResult`.
        path: the ``.html`` file to write.
        fps: frames per second of the recording.
        meshcat: a ``pydrake.geometry.Meshcat`` to use (default: a new one on localhost); the
            recording stays published in it.
    Returns:
        The path written.
    """
    tr = result.trajectory
    t = tr["t"]
    if meshcat is None:
        meshcat = new_meshcat()
    scene = TeamScene(meshcat, result.scenario, tr["payload_reference"][:, :3])
    points = team_points(tr)
    if len(points):
        scene.frame(points)
    frames = np.arange(0.0, t[-1] + 1e-9, 1.0 / fps) if t.size else np.zeros(0)
    idx = np.searchsorted(t, frames).clip(0, max(t.size - 1, 0))
    x, quads = tr["payload_state"], tr["quad_state"]
    meshcat.StartRecording(frames_per_second=fps, set_visualizations_while_recording=False)
    for tf, k in zip(frames, idx):
        scene.draw(x[k], quads[k], time=tf)
    meshcat.StopRecording()
    meshcat.PublishRecording()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(meshcat.StaticHtml())
    return out
