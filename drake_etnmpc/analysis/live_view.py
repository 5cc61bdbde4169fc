"""The live Meshcat view of a running simulation (``drake-etnmpc simulate --meshcat``).

:class:`LiveView` is called by the simulator's monitor after every integration step and draws
the team (:class:`~drake_etnmpc.analysis.team_scene.TeamScene`) from the plant's output ports
every ``1/rate_hz`` s of simulated time; it only reads the context, as a publish would. The
camera frames the reference path with the team around it (the quadrotors' offsets from the
payload at the start), from a little farther than the replay's: the team passes nearer the camera.
"""
from __future__ import annotations

import numpy as np

from drake_etnmpc.analysis.team_scene import TeamScene
from drake_etnmpc.config.scenario import Scenario
from drake_etnmpc.control.reference import make_reference

__all__ = ["LiveView", "LIVE_VIEW_RATE_HZ"]

#: Frames per simulated second of the live view.
LIVE_VIEW_RATE_HZ = 30.0


class LiveView:
    """Draws the team of a ``build_diagram`` diagram in ``meshcat`` while it is simulated."""

    def __init__(self, meshcat, diagram, scenario: Scenario, duration: float, *, rate_hz: float = LIVE_VIEW_RATE_HZ):
        """Args:
            meshcat: the ``pydrake.geometry.Meshcat`` to draw in.
            diagram: the diagram being simulated (its ``plant`` subsystem is read).
            scenario: the scenario it was built from (geometry, reference, obstacles).
            duration: the run's simulated time (s): the stretch of reference drawn and framed.
            rate_hz: frames per simulated second.
        """
        t = np.linspace(0.0, duration, max(2, int(np.ceil(duration * 20)) + 1))
        self.reference = make_reference(scenario.reference).evaluate_many(t).state()[:, :3]
        self.scene = TeamScene(meshcat, scenario, self.reference)
        self.plant = diagram.GetSubsystemByName("plant")
        self.payload_port = self.plant.GetOutputPort("payload_state")
        self.quad_ports = [self.plant.GetOutputPort(f"quad_{i}_state") for i in range(scenario.n_quads)]
        self.period = 1.0 / rate_hz
        self.next_time = 0.0
        self.frames = 0

    def __call__(self, root_context) -> None:
        """Draw the team at the context's state when a frame is due (the first call always draws)."""
        t = root_context.get_time()
        if self.frames and t < self.next_time - 1e-12:
            return
        context = self.plant.GetMyContextFromRoot(root_context)
        x = self.payload_port.Eval(context)
        quads = np.array([port.Eval(context) for port in self.quad_ports])
        if not self.frames:  # frame the reference with the team around it
            offsets = np.vstack([np.zeros(3), quads[:, :3] - x[:3]])
            self.scene.frame((self.reference[:, None, :] + offsets[None]).reshape(-1, 3), margin=1.3)
        self.scene.draw(x, quads)
        self.frames += 1
        self.next_time = t + self.period
