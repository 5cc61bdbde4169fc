"""The cable plant alone over longer runs (DESIGN.md section 2): a tumbling payload through many
slack/taut events (cables at length, jerks only take energy out), and agreement with a pydrake
MultibodyPlant built with distance constraints for N = 3, 4, 6. The plant's derivatives, events
and short runs are in tests/unit/test_cable_plant.py.
"""
from __future__ import annotations

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import LeafSystem

from drake_etnmpc.plant.geometry import cable_geometry, hover_commands, hover_state, team_energy
from drake_etnmpc.plant.simulator import configure_simulator
from drake_etnmpc.core.rotations import quat_to_rot
from drake_etnmpc.config.loading import load_scenario
from tests.plant_rigs import driven_plant, fixed_plant


def test_tumbling_payload_runs_through_many_slack_taut_events():
    system = load_scenario("paper-circle").system
    U = hover_commands(system)
    plant, ctx = fixed_plant(system, U)
    x0 = hover_state(system, (0.0, 0.0, 1.0))
    x0[10:13] = [6.0, 4.0, 0.0]  # the payload tumbles: cables jerk taut and go slack in turn
    ctx.SetContinuousState(x0)
    sim = Simulator(plant, ctx)
    configure_simulator(sim)

    def energy(x):  # kinetic + gravity − work of the constant (vertical) thrusts
        return team_energy(system, x) - U[:, 0] @ x[13:].reshape(-1, 13)[:, 2]

    E0 = energy(x0)
    worst = {"err": 0.0, "E": -np.inf}

    def monitor(c):
        taut = plant.cable_taut_flags(c)
        x = c.get_continuous_state_vector().CopyToVector()
        if taut.any():
            worst["err"] = max(worst["err"], np.abs(cable_geometry(system, x).length_error[taut]).max())
        worst["E"] = max(worst["E"], energy(x) - E0)

    sim.set_monitor(monitor)
    sim.AdvanceTo(0.75)
    assert ctx.get_time() == pytest.approx(0.75)
    assert plant.impulse_count(ctx) >= 50
    assert worst["err"] <= 1e-4
    assert worst["E"] <= 1e-5  # jerks only take energy out
    x = ctx.get_continuous_state_vector().CopyToVector()
    assert energy(x) < E0 - 0.01



def _manoeuvre(system, t):
    U = hover_commands(system)
    if 0.2 <= t < 0.4:
        U[:, 0] += np.resize([0.6, 0.6, 0.2, 0.2], system.n_quads)
        U[:, 1] += 2e-3
        U[:, 2] += 1e-3
    elif 0.4 <= t < 0.6:
        U[:, 0] += np.resize([0.1, 0.4, 0.4, 0.1], system.n_quads)
        U[:, 1] -= 2e-3
        U[:, 2] -= 1e-3
    return U



def _simulate_multibody(system, x0, duration, dt):
    """Payload and quadrotors as free bodies of a discrete (SAP) MultibodyPlant, cables as distance constraints.

    Thrust and moments are applied per step as ExternallyAppliedSpatialForce from each quadrotor's pose.
    """
    from pydrake.common.eigen_geometry import Quaternion
    from pydrake.math import RigidTransform
    from pydrake.multibody.math import SpatialForce, SpatialVelocity
    from pydrake.multibody.plant import DiscreteContactApproximation, ExternallyAppliedSpatialForce, MultibodyPlant
    from pydrake.multibody.tree import RotationalInertia, SpatialInertia

    mbp = MultibodyPlant(time_step=dt)
    mbp.set_discrete_contact_approximation(DiscreteContactApproximation.kSap)

    def inertia(m, J):
        return SpatialInertia.MakeFromCentralInertia(
            m, np.zeros(3), RotationalInertia(J[0, 0], J[1, 1], J[2, 2], J[0, 1], J[0, 2], J[1, 2]))

    payload = mbp.AddRigidBody("payload", inertia(system.payload_mass, system.payload_inertia))
    quads = [mbp.AddRigidBody(f"quad_{i}", inertia(system.quad_mass, system.quad_inertia))
             for i in range(system.n_quads)]
    for i, body in enumerate(quads):
        mbp.AddDistanceConstraint(payload, system.attachments[i], body, np.zeros(3), float(system.cable_lengths[i]))
    mbp.mutable_gravity_field().set_gravity_vector([0.0, 0.0, -system.gravity])
    mbp.Finalize()
    sim = Simulator(mbp)
    ctx = sim.get_mutable_context()
    for k, body in enumerate([payload] + quads):
        s = x0[13 * k:13 * k + 13]
        q = s[3:7] / np.linalg.norm(s[3:7])
        mbp.SetFreeBodyPose(ctx, body, RigidTransform(Quaternion(q), s[0:3]))
        mbp.SetFreeBodySpatialVelocity(ctx, body, SpatialVelocity(quat_to_rot(q) @ s[10:13], s[7:10]))
    port = mbp.get_applied_spatial_force_input_port()
    steps = int(round(duration / dt))
    positions = []
    for k in range(steps + 1):
        positions.append(mbp.EvalBodyPoseInWorld(ctx, payload).translation().copy())
        if k == steps:
            break
        U = _manoeuvre(system, k * dt)
        forces = []
        for i, body in enumerate(quads):
            R = mbp.EvalBodyPoseInWorld(ctx, body).rotation().matrix()
            F = ExternallyAppliedSpatialForce()
            F.body_index = body.index()
            F.p_BoBq_B = np.zeros(3)
            F.F_Bq_W = SpatialForce(R @ U[i, 1:], R[:, 2] * np.clip(U[i, 0], system.thrust_min, system.thrust_max))
            forces.append(F)
        port.FixValue(ctx, forces)
        sim.AdvanceTo((k + 1) * dt)
    return np.arange(steps + 1) * dt, np.array(positions)



class _ManoeuvreCommands(LeafSystem):
    def __init__(self, system):
        super().__init__()
        for i in range(system.n_quads):
            self.DeclareVectorOutputPort(
                f"command_{i}", 4, lambda c, o, i=i: o.SetFromVector(_manoeuvre(system, c.get_time())[i]))



@pytest.mark.parametrize("team", ["paper-circle", "triangle-3", "hexagon-6"])
def test_agrees_with_multibody_plant_with_distance_constraints(team):
    system = load_scenario(team).system
    x0 = hover_state(system, (0.0, 0.0, 0.5))
    # The MBP (SAP, discrete) is first order in its step, so it runs at two steps and the
    # Richardson extrapolation 2 p(dt/2) - p(dt) removes its leading error.
    ts, p_coarse = _simulate_multibody(system, x0, 1.0, 1e-3)
    _, p_fine = _simulate_multibody(system, x0, 1.0, 5e-4)
    p_fine = p_fine[::2]
    diagram, plant = driven_plant(system, _ManoeuvreCommands(system))
    sim = Simulator(diagram)
    root = sim.get_mutable_context()
    plant.GetMyMutableContextFromRoot(root).SetContinuousState(x0)
    configure_simulator(sim, accuracy=1e-6)
    p_ours, t_min = [], np.inf
    for t in ts:
        sim.AdvanceTo(t)
        c = plant.GetMyContextFromRoot(root)
        p_ours.append(plant.GetOutputPort("payload_state").Eval(c)[:3].copy())
        t_min = min(t_min, plant.GetOutputPort("cable_tensions").Eval(c).min())
    p_ours = np.array(p_ours)
    assert t_min > 0.1  # bilateral MBP constraints are only comparable while every cable pulls
    assert np.abs(p_ours - p_ours[0]).max() > 0.2  # a real manoeuvre
    d_coarse, d_fine = np.abs(p_ours - p_coarse).max(), np.abs(p_ours - p_fine).max()
    # Measured (N = 4 / 3 / 6): 2.33e-4 / 2.70e-4 / 2.67e-4 m at 1e-3 s and 1.17e-4 / 1.35e-4 /
    # 1.34e-4 m at 5e-4 s: halving the MBP's step halves the difference, so it is the MBP's
    # step error ...
    assert d_fine < 2.5e-4 and d_coarse / d_fine == pytest.approx(2.0, rel=0.05), (d_coarse, d_fine)
    # ... and with that error extrapolated away the two models agree to 1.2e-7 / 1.2e-7 /
    # 1.4e-7 m over a 0.27 m manoeuvre: an error of our own above 1e-6 m fails.
    assert np.abs(p_ours - (2.0 * p_fine - p_coarse)).max() < 1e-6
