"""Reference trajectories: values and derivatives are consistent."""
import numpy as np
import pytest

from drake_etnmpc.control.reference import make_reference
from drake_etnmpc.control.reference_source import ReferenceSource
from drake_etnmpc.config.params import ReferenceParams
from drake_etnmpc.diagram import initial_state


@pytest.mark.parametrize("kind", ["circle", "rectangle", "hover"])
def test_derivatives_are_consistent(kind):
    ref = make_reference(ReferenceParams(kind=kind, period=15.0))
    t = np.linspace(0.0, 15.0, 301)
    h = 1e-5
    s, sp, sm = ref.evaluate_many(t), ref.evaluate_many(t + h), ref.evaluate_many(t - h)
    for lower, upper in (("position", "velocity"), ("velocity", "acceleration"), ("acceleration", "jerk")):
        fd = (getattr(sp, lower) - getattr(sm, lower)) / (2 * h)
        assert np.allclose(fd, getattr(s, upper), atol=1e-5), (kind, upper)
    # periodic
    assert np.allclose(ref.evaluate(0.0).position, ref.evaluate(15.0).position, atol=1e-12)


def test_circle_geometry():
    ref = make_reference(ReferenceParams(kind="circle", radius=1.0, period=15.0, height=0.5))
    s = ref.evaluate_many(np.linspace(0, 15, 50))
    assert np.allclose(np.linalg.norm(s.position[:, :2], axis=1), 1.0)
    assert np.allclose(s.position[:, 2], 0.5)
    assert np.allclose(np.linalg.norm(s.velocity, axis=1), 2 * np.pi / 15.0)
    assert np.allclose(ref.evaluate(0.0).position, [1.0, 0.0, 0.5])
    assert np.allclose(s.quaternion, [1, 0, 0, 0])


def test_rectangle_follows_the_sides():
    ref = make_reference(ReferenceParams(kind="rectangle", size=(2.0, 1.0), period=20.0, center=(0.0, 0.0)))
    s = ref.evaluate_many(np.linspace(0, 20, 2000, endpoint=False))
    x, y = s.position[:, 0], s.position[:, 1]
    # Distance to the rectangle's boundary stays small; the corners are rounded.
    dist = np.minimum(np.abs(np.abs(x) - 1.0), np.abs(np.abs(y) - 0.5))
    assert dist.max() < 0.12
    assert np.abs(x).max() < 1.05 and np.abs(y).max() < 0.55
    assert np.abs(x).max() > 0.95 and np.abs(y).max() > 0.45


@pytest.mark.parametrize("kind", ["hover", "circle", "rectangle"])
def test_yaw_is_a_rotation_about_z(kind):
    """``[reference] yaw = 0.7``: the attitude at every time is the rotation by 0.7 rad about
    world z, as pydrake builds it (RotationMatrix.MakeZRotation and RollPitchYaw(0, 0, 0.7)),
    in the [w, x, y, z] order; the translation does not depend on the yaw, the body rates are 0."""
    from pydrake.math import RollPitchYaw, RotationMatrix

    from drake_etnmpc.core.rotations import quat_to_rot

    R = RotationMatrix.MakeZRotation(0.7)
    q = R.ToQuaternion()
    expect = np.array([q.w(), q.x(), q.y(), q.z()])
    if expect[0] < 0:
        expect = -expect
    np.testing.assert_allclose(RotationMatrix(RollPitchYaw(0.0, 0.0, 0.7)).matrix(), R.matrix(), atol=1e-15)
    ref = make_reference(ReferenceParams(kind=kind, yaw=0.7, period=15.0))
    level = make_reference(ReferenceParams(kind=kind, period=15.0))
    ts = np.linspace(0.0, 15.0, 31)
    s = ref.evaluate_many(ts)
    np.testing.assert_allclose(s.quaternion, np.broadcast_to(expect, (31, 4)), atol=1e-15)
    np.testing.assert_allclose(quat_to_rot(s.quaternion[0]), R.matrix(), atol=1e-15)
    np.testing.assert_array_equal(s.position, level.evaluate_many(ts).position)
    assert np.all(s.omega == 0.0) and np.all(s.alpha == 0.0)
    for t in (0.0, 3.3, 7.5):
        np.testing.assert_allclose(ref.evaluate(t).quaternion, expect, atol=1e-15)
        np.testing.assert_allclose(ref.state(t)[3:7], expect, atol=1e-15)


def test_yaw_from_a_scenario_turns_the_initial_state():
    """The scenario's ``[reference] yaw = 0.7`` turns the payload's initial attitude, and every
    quadrotor starts straight above its attachment point turned by 0.7 rad about z."""
    from pydrake.math import RotationMatrix

    from drake_etnmpc.config.loading import scenario_from_dict

    sc = scenario_from_dict({"reference": {"kind": "hover", "center": [1.0, 0.0], "yaw": 0.7}})
    x0 = initial_state(sc)
    R = RotationMatrix.MakeZRotation(0.7)
    np.testing.assert_allclose(x0[3:7], [np.cos(0.35), 0.0, 0.0, np.sin(0.35)], atol=1e-15)
    for i, (a, length) in enumerate(zip(sc.system.attachments, sc.system.cable_lengths)):
        np.testing.assert_allclose(x0[13 * (i + 1):13 * (i + 1) + 3], x0[:3] + R.multiply(a) + [0.0, 0.0, length],
                                   atol=1e-15)


@pytest.mark.parametrize("kind", ["circle", "rectangle", "hover"])
def test_reference_source_outputs_the_reference(kind):
    """ReferenceSource (built from the [reference] section alone): ``payload_reference`` is the
    reference's 13-vector and ``reference_acceleration`` its acceleration, at the context's time."""
    params = ReferenceParams(kind=kind, period=12.0, yaw=0.3, center=(0.2, -0.1))
    src = ReferenceSource(params)
    assert src.num_input_ports() == 0
    assert [(src.get_output_port(k).get_name(), src.get_output_port(k).size()) for k in range(2)] == [
        ("payload_reference", 13), ("reference_acceleration", 3)]
    ref = make_reference(params)
    ctx = src.CreateDefaultContext()
    for t in (0.0, 1.7, 9.25):
        ctx.SetTime(t)
        s = ref.evaluate_many([t])
        np.testing.assert_allclose(src.GetOutputPort("payload_reference").Eval(ctx), s.state()[0], atol=1e-14)
        np.testing.assert_allclose(src.GetOutputPort("reference_acceleration").Eval(ctx), s.acceleration[0],
                                   atol=1e-14)


@pytest.mark.parametrize("kind", ["circle", "rectangle", "hover"])
def test_one_time_reference_equals_batched(kind):
    ref = make_reference(ReferenceParams(kind=kind, period=15.0))
    fields = ("position", "velocity", "acceleration", "jerk", "quaternion", "omega", "alpha")
    for t in np.linspace(0.0, 20.0, 41):
        one, many = ref.evaluate(t), ref.evaluate_many([t])
        for f in fields:
            np.testing.assert_allclose(getattr(one, f), getattr(many, f)[0], atol=1e-14, rtol=0)
        np.testing.assert_allclose(ref.state(t), many.state()[0], atol=1e-14, rtol=0)
