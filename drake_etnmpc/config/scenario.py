"""``Scenario``: every section of a scenario file as one frozen dataclass."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import tomli_w

from drake_etnmpc.config.params import (
    FAULT_SECTIONS, GRAVITY, CommParams, ControllerParams, DisturbanceParams, EstimatorParams, MassChangeParams,
    MismatchParams, NmpcParams, NoiseParams, ReferenceParams, SimulationParams, SolverFaultParams, SystemParams,
    ThrustLossParams, TriggerParams, WindParams,
)
from drake_etnmpc.core.plain import plain

__all__ = ["Scenario"]


@dataclass(frozen=True, eq=False)
class Scenario:
    name: str
    system: SystemParams
    reference: ReferenceParams = field(default_factory=ReferenceParams)
    nmpc: NmpcParams = field(default_factory=NmpcParams)
    trigger: TriggerParams = field(default_factory=TriggerParams)
    estimator: EstimatorParams = field(default_factory=EstimatorParams)
    controller: ControllerParams = field(default_factory=ControllerParams)
    obstacles: tuple = ()
    simulation: SimulationParams = field(default_factory=SimulationParams)
    disturbance: DisturbanceParams = field(default_factory=DisturbanceParams)
    wind: WindParams = field(default_factory=WindParams)
    mass_change: MassChangeParams = field(default_factory=MassChangeParams)
    thrust_loss: ThrustLossParams = field(default_factory=ThrustLossParams)
    noise: NoiseParams = field(default_factory=NoiseParams)
    comm: CommParams = field(default_factory=CommParams)
    solver_faults: SolverFaultParams = field(default_factory=SolverFaultParams)
    mismatch: MismatchParams = field(default_factory=MismatchParams)
    seed: int = 0
    description: str = ""
    raw: dict = field(default_factory=dict, repr=False)  # the validated TOML tree

    @property
    def n_quads(self) -> int:
        return self.system.n_quads

    def replace(self, **sections) -> "Scenario":
        """A copy with whole sections replaced (``scenario.replace(nmpc=...)``)."""
        return dataclasses.replace(self, **sections)

    @property
    def feedback_between_solves(self) -> bool:
        """Whether the NMPC's ancillary feedback runs between solves: ``[trigger] ancillary``, or
        the robust variant (under ``[comm]`` the corrections travel in the messages, under a delay
        as late as the plans; docs/robust.md, "Under ``[comm]``")."""
        return bool(self.trigger.ancillary or self.nmpc.robust)

    @property
    def plan_arrival_delay(self) -> float:
        """How late (s) a plan reaches the team in the NMPC's model: ``[comm] delay`` with the
        robust variant, which commits every channel of the stages before its plan arrives
        (docs/robust.md, "Under ``[comm]``"); 0 otherwise (the paper's scheme does not model it)."""
        return float(self.comm.delay) if self.nmpc.robust else 0.0

    def plant_system(self) -> SystemParams:
        """The physical team the plant simulates: ``system`` with ``[mismatch]`` applied.

        Equal to ``system`` without a mismatch. The controllers always use
        ``system`` (their model); ``[mass_change]`` acts later, inside the plant.
        """
        m = self.mismatch
        if not m.active:
            return self.system
        s = self.system
        att = s.attachments
        if len(m.attachment_offsets):
            att = att + np.asarray(m.attachment_offsets, dtype=float)
        k = float(m.payload_mass_factor)
        return dataclasses.replace(s, payload_mass=k * s.payload_mass, payload_inertia=k * s.payload_inertia,
                                   attachments=att)

    def active_faults(self) -> list[str]:
        """Names of the fault/uncertainty sections that change the run (``FAULT_SECTIONS`` order)."""
        return [k for k in FAULT_SECTIONS if getattr(self, k).active]

    def to_dict(self) -> dict:
        """The scenario as a TOML-shaped dict (every key explicit)."""
        s = self.system
        d: dict[str, Any] = {"name": self.name}
        if self.description:
            d["description"] = self.description
        if self.seed:
            d["seed"] = self.seed
        d["payload"] = {
            "mass": s.payload_mass,
            "inertia": np.diag(s.payload_inertia).tolist(),
            "box": s.payload_box.tolist(),
        }
        d["quadrotor"] = {
            "mass": s.quad_mass,
            "inertia": np.diag(s.quad_inertia).tolist(),
            "thrust_min": s.thrust_min,
            "thrust_max": s.thrust_max,
        }
        d["cables"] = {"attachments": s.attachments.tolist(), "lengths": s.cable_lengths.tolist()}
        for key in ("reference", "nmpc", "trigger", "estimator", "controller", "simulation", "disturbance"):
            d[key] = {k: plain(v) for k, v in dataclasses.asdict(getattr(self, key)).items()}
        for key in self.active_faults():  # fault sections only when they do something
            d[key] = {k: plain(v) for k, v in dataclasses.asdict(getattr(self, key)).items()}
            if key == "mismatch" and not len(self.mismatch.attachment_offsets):
                del d[key]["attachment_offsets"]
        if s.gravity != GRAVITY:
            d["physics"] = {"gravity": s.gravity}
        if self.obstacles:
            d["obstacles"] = [{k: plain(v) for k, v in dataclasses.asdict(o).items()} for o in self.obstacles]
        return d

    def to_toml(self) -> str:
        """TOML text that :func:`load_scenario` reads back to an equal scenario."""
        return tomli_w.dumps(plain(self.to_dict()))
