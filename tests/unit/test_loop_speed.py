"""The closed loop's second speed pass (docs/speed.md, "Second pass: the closed loop"): each
shortcut computes exactly what the longer path computed, checked against that path."""
from __future__ import annotations

import numpy as np

from drake_etnmpc.config.loading import load_scenario
from drake_etnmpc.core.rotations import quat_from_axis_angle, quat_to_rot
from drake_etnmpc.plant import kernel
from drake_etnmpc.plant.geometry import hover_commands, hover_state
from tests.plant_rigs import fixed_plant


def _swinging_states(system, count, seed=3):
    """Seeded states with the cables near their lengths (some slack, some stretched)."""
    rng = np.random.default_rng(seed)
    n = system.n_quads
    for _ in range(count):
        x = hover_state(system, (0.1, -0.2, 0.5))
        S = x.reshape(-1, 13)
        # Quaternions a little off unit length, as the integrator leaves them.
        S[:, 3:7] = quat_from_axis_angle(rng.normal(size=(1 + n, 3)) * 0.3) * (1.0 + rng.normal(size=(1 + n, 1)) * 1e-6)
        S[:, 7:13] = rng.normal(size=(1 + n, 6)) * 0.5
        RL = quat_to_rot(S[0, 3:7] / np.linalg.norm(S[0, 3:7]))
        dirs = np.array([0, 0, 1.0]) + 0.3 * rng.normal(size=(n, 3))
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        lengths = system.cable_lengths + rng.uniform(-3e-5, 3e-5, n)
        S[1:, 0:3] = S[0, 0:3] + system.attachments @ RL.T + dirs * lengths[:, None]
        yield x, rng


def test_state_mode_margin_is_the_margin_of_the_length_errors():
    """One kernel call for the witness: bit for bit mode_margin(length_errors(x)), and the numpy
    form (compiled=False) to rounding, for taut and slack flags."""
    system = load_scenario("paper-circle").system
    n = system.n_quads
    r, l, tol = np.asarray(system.attachments, float), np.asarray(system.cable_lengths, float), 1e-5
    for x, rng in _swinging_states(system, 40):
        flags = np.concatenate([rng.integers(0, 2, size=n).astype(float), [2.0, 1.0]])
        err = np.empty(n)
        kernel.length_errors(x, r, l, err)
        got = kernel.state_mode_margin(x, r, l, flags, tol)
        assert got == kernel.mode_margin(err, flags, tol)
        ref = float(np.min(np.where(flags[:n] > 0.5, err + tol, -err)))
        assert got == ref


def test_plant_witness_value_compiled_and_numpy_agree():
    """The witness the simulator evaluates, through the plant's context: compiled against the
    numpy plant (compiled=False)."""
    system = load_scenario("paper-circle").system
    plant, ctx = fixed_plant(system, hover_commands(system))
    ref_plant, ref_ctx = fixed_plant(system, hover_commands(system), compiled=False)
    for x, rng in _swinging_states(system, 10, seed=8):
        flags = np.concatenate([rng.integers(0, 2, size=system.n_quads).astype(float), np.zeros(8)])
        for p, c in ((plant, ctx), (ref_plant, ref_ctx)):
            c.SetContinuousState(x)
            c.SetDiscreteState(flags)
        assert abs(plant._mode_margin(ctx) - ref_plant._mode_margin(ref_ctx)) <= 1e-15


def test_plant_derivative_and_tensions_are_the_dynamics_of_the_context():
    """Without a cache entry of its own the plant's derivative and cable_tensions output are
    still _dynamics of the context's state, commands and flags, bit for bit."""
    system = load_scenario("paper-circle").system
    n = system.n_quads
    rng = np.random.default_rng(4)
    U = hover_commands(system) + rng.normal(size=(n, 4)) * [0.5, 1e-3, 1e-3, 1e-3]
    plant, ctx = fixed_plant(system, U)
    for x, _ in _swinging_states(system, 6, seed=11):
        ctx.SetContinuousState(x)
        want = plant._dynamics(x, U, np.zeros(6), np.ones(n, dtype=bool))
        assert np.array_equal(plant.EvalTimeDerivatives(ctx).CopyToVector(), want[0])
        assert np.array_equal(plant.GetOutputPort("cable_tensions").Eval(ctx), want[1])


def test_state_outputs_normalised_bit_for_bit_as_numpy():
    """The plant's payload_state and quad_i_state: the compiled normalisation gives the numpy
    form's values bit for bit (the closed loop's results stay bitwise), on 200 bodies with
    quaternions off unit length by up to 1e-3 and on the swinging states."""
    system = load_scenario("paper-circle").system
    n = system.n_quads
    plant, ctx = fixed_plant(system, hover_commands(system))
    ref_plant, ref_ctx = fixed_plant(system, hover_commands(system), compiled=False)
    rng = np.random.default_rng(21)
    states = [x for x, _ in _swinging_states(system, 20, seed=2)]
    for _ in range(40):
        x = rng.normal(size=13 * (1 + n))
        S = x.reshape(-1, 13)
        S[:, 3:7] = quat_from_axis_angle(rng.normal(size=(1 + n, 3))) * (1.0 + rng.normal(size=(1 + n, 1)) * 1e-3)
        states.append(x)
    for x in states:
        ctx.SetContinuousState(x)
        ref_ctx.SetContinuousState(x)
        got = [plant.GetOutputPort("payload_state").Eval(ctx)]
        want = [ref_plant.GetOutputPort("payload_state").Eval(ref_ctx)]
        for i in range(n):
            got.append(plant.GetOutputPort(f"quad_{i}_state").Eval(ctx))
            want.append(ref_plant.GetOutputPort(f"quad_{i}_state").Eval(ref_ctx))
        assert np.array_equal(np.array(got), np.array(want))
        assert np.allclose(np.linalg.norm(np.array(got)[:, 3:7], axis=1), 1.0, rtol=0, atol=1e-15)


def test_plant_inputs_read_once_and_follow_their_changes():
    """The plant's inputs cache (commands, disturbance, taut flags): a new command, disturbance
    or flag reaches the next derivative (no stale value), and the applied_commands output
    saturates a copy, leaving the cached commands as they came."""
    system = load_scenario("paper-circle").system
    n = system.n_quads
    U = hover_commands(system)
    plant, ctx = fixed_plant(system, U)
    x = next(_swinging_states(system, 1, seed=5))[0]
    ctx.SetContinuousState(x)
    taut = np.ones(n, dtype=bool)
    first = plant.EvalTimeDerivatives(ctx).CopyToVector()
    assert np.array_equal(first, plant._dynamics(x, U, np.zeros(6), taut)[0])
    U2 = U.copy()
    U2[1] = [2.0 * system.thrust_max, 0.01, -0.02, 0.0]  # saturated thrust
    plant.command_ports[1].FixValue(ctx, U2[1])
    assert np.array_equal(plant.EvalTimeDerivatives(ctx).CopyToVector(), plant._dynamics(x, U2, np.zeros(6), taut)[0])
    applied = plant.GetOutputPort("applied_commands").Eval(ctx).reshape(n, 4)
    assert applied[1, 0] == system.thrust_max and np.array_equal(applied[:, 1:], U2[:, 1:])
    assert np.array_equal(plant._read(ctx)[1], U2)  # the cached commands, unsaturated
    w = np.array([0.3, -0.2, 0.1, 0.01, 0.0, -0.01])
    plant.disturbance_port.FixValue(ctx, w)
    assert np.array_equal(plant.EvalTimeDerivatives(ctx).CopyToVector(), plant._dynamics(x, U2, w, taut)[0])
    flags = np.r_[np.zeros(1), np.ones(n - 1), np.zeros(8)]  # flags, the two event counts, the impulse
    ctx.SetDiscreteState(flags)
    assert np.array_equal(plant.EvalTimeDerivatives(ctx).CopyToVector(), plant._dynamics(x, U2, w, flags[:n] > 0.5)[0])
