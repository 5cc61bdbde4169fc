"""The Meshcat HTML replay renders in headless Chromium (a non-blank picture with the payload in it)."""
import numpy as np
import pytest
from tests.chromium import CHROMIUM, screenshot

from drake_etnmpc import load_scenario
from drake_etnmpc.control.reference import make_reference
from drake_etnmpc.analysis.replay import save_replay_html
from drake_etnmpc.analysis.results import SimulationResult
from drake_etnmpc.diagram import initial_state

def synthetic_result():
    """The team translated rigidly along the reference (geometry only; no physics needed here)."""
    sc = load_scenario("paper-circle")
    t = np.linspace(0.0, 2.0, 201)
    ref = make_reference(sc.reference).evaluate_many(t).state()
    x0 = initial_state(sc).reshape(1 + sc.n_quads, 13)
    quads = np.repeat(x0[None, 1:], t.size, axis=0)
    quads[:, :, :3] += ref[:, None, :3] - x0[0, :3]
    return SimulationResult(sc, {}, dict(t=t, payload_state=ref, payload_reference=ref, quad_state=quads))


def test_replay_html_is_standalone(tmp_path):
    html = save_replay_html(synthetic_result(), tmp_path / "replay.html")
    text = html.read_text()
    assert html.stat().st_size > 100_000
    assert "<html" in text.lower() and "animation" in text.lower()
    # Standalone: the scene is embedded, no websocket back to a live server is needed.
    assert "ws://" not in text or "base64" in text.lower()


@pytest.mark.skipif(CHROMIUM is None, reason="no Chromium installed (.ci/run installs Debian's chromium)")
def test_replay_renders_in_headless_chromium(tmp_path):
    from PIL import Image

    html = save_replay_html(synthetic_result(), tmp_path / "replay.html")
    png = tmp_path / "shot.png"
    log = screenshot(html.as_uri(), png, tmp_path)
    assert png.is_file(), f"chromium wrote no screenshot; its log ends with:\n{log}"
    img = np.asarray(Image.open(png).convert("RGB")).astype(float)
    assert img.shape[0] >= 500 and img.shape[1] >= 700
    assert img.std() > 10.0, "blank screenshot"
    # The payload box is drawn orange (0.85, 0.55, 0.2): some pixels must carry that colour.
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    orange = (r > 150) & (g > 70) & (g < 190) & (b < 110) & (r - b > 80)
    assert orange.sum() > 50, f"payload not visible ({orange.sum()} orange pixels)"
