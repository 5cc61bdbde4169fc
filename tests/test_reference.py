"""Reference trajectories: values and derivatives are consistent."""
import numpy as np
import pytest

from drake_etnmpc.reference import make_reference
from drake_etnmpc.scenario import ReferenceParams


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
