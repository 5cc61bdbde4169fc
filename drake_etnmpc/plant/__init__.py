"""The cable-suspended payload plant (DESIGN.md section 2), its compiled kernel and helpers.

``CableSuspendedPayloadPlant`` and ``configure_simulator`` are public names (DESIGN.md section 5).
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
from drake_etnmpc.plant.cable_plant import (  # noqa: F401
    CableGeometry,
    cable_geometry,
    solve_lcp,
    team_momentum,
    team_energy,
    hover_commands,
    hover_state,
    configure_simulator,
    CableSuspendedPayloadPlant,
    PayloadWrenchPlant,
)

__all__ = ["RIGID_BODY_STATE_SIZE", "P_SLICE", "Q_SLICE", "V_SLICE", "W_SLICE", "PAYLOAD_SLICE", "body_slice", "quad_slice", "split_state", "plant_state_size", "CableGeometry", "cable_geometry", "solve_lcp", "team_momentum", "team_energy", "hover_commands", "hover_state", "configure_simulator", "CableSuspendedPayloadPlant", "PayloadWrenchPlant"]
