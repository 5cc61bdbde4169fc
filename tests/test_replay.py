"""The Meshcat HTML replay renders in headless Chromium (a non-blank picture with the payload in it)."""
import shutil
import subprocess

import numpy as np
import pytest

from drake_etnmpc import load_scenario
from drake_etnmpc.reference import make_reference
from drake_etnmpc.replay import save_replay_html
from drake_etnmpc.results import SimulationResult

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


def synthetic_result():
    """The team translated rigidly along the reference (geometry only; no physics needed here)."""
    sc = load_scenario("paper-circle")
    t = np.linspace(0.0, 2.0, 201)
    ref = make_reference(sc.reference).evaluate_many(t).state()
    x0 = sc.initial_state().reshape(1 + sc.n_quads, 13)
    quads = np.repeat(x0[None, 1:], t.size, axis=0)
    quads[:, :, :3] += ref[:, None, :3] - x0[0, :3]
    return SimulationResult(sc, {}, dict(t=t, payload_state=ref, payload_reference=ref, quad_state=quads))


def screenshot(html, png, tmp_path):
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader",
           "--use-angle=swiftshader", "--disable-quic", "--no-first-run", "--disable-background-networking",
           "--disable-component-update", "--disable-sync", f"--user-data-dir={tmp_path / 'chromium'}",
           "--window-size=800,600", "--virtual-time-budget=8000", f"--screenshot={png}", html.as_uri()]
    subprocess.run(cmd, capture_output=True, timeout=120)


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
    screenshot(html, png, tmp_path)
    assert png.is_file(), "chromium wrote no screenshot"
    img = np.asarray(Image.open(png).convert("RGB")).astype(float)
    assert img.shape[0] >= 500 and img.shape[1] >= 700
    assert img.std() > 10.0, "blank screenshot"
    # The payload box is drawn orange (0.85, 0.55, 0.2): some pixels must carry that colour.
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    orange = (r > 150) & (g > 70) & (g < 190) & (b < 110) & (r - b > 80)
    assert orange.sum() > 50, f"payload not visible ({orange.sum()} orange pixels)"
