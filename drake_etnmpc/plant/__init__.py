"""The cable-suspended payload plant (DESIGN.md section 2), its compiled kernel and helpers.

``CableSuspendedPayloadPlant`` and ``configure_simulator`` are public names (DESIGN.md section 5).
Modules: ``cable_plant`` (the LeafSystem), ``kernel`` (its compiled derivative), ``batched``
(its constant-tensor algebra), ``geometry`` (cable geometry, the LCP, momentum, energy, hover),
``cable_wrench`` (``CableWrenchSensor``, the cables' wrench on the payload), ``payload_plant``
(``PayloadWrenchPlant``), ``simulator`` (``configure_simulator``).
"""
from drake_etnmpc.core.state import (  # noqa: F401
    RIGID_BODY_STATE_SIZE,
    P_SLICE,
    Q_SLICE,
    V_SLICE,
    W_SLICE,
    PAYLOAD_SLICE,
    body_slice,
    quad_slice,
    split_state,
    plant_state_size,
)
from drake_etnmpc.plant.geometry import (  # noqa: F401
    CableGeometry,
    cable_geometry,
    solve_lcp,
    team_momentum,
    team_energy,
    hover_commands,
    hover_state,
)
from drake_etnmpc.plant.simulator import configure_simulator  # noqa: F401
from drake_etnmpc.plant.cable_plant import CableSuspendedPayloadPlant  # noqa: F401
from drake_etnmpc.plant.payload_plant import PayloadWrenchPlant  # noqa: F401
from drake_etnmpc.plant.cable_wrench import CableWrenchSensor, cable_wrench  # noqa: F401

__all__ = ["RIGID_BODY_STATE_SIZE", "P_SLICE", "Q_SLICE", "V_SLICE", "W_SLICE", "PAYLOAD_SLICE", "body_slice",
           "quad_slice", "split_state", "plant_state_size", "CableGeometry", "cable_geometry", "solve_lcp",
           "team_momentum", "team_energy", "hover_commands", "hover_state", "configure_simulator",
           "CableSuspendedPayloadPlant", "PayloadWrenchPlant", "CableWrenchSensor", "cable_wrench"]
