"""The Meshcat HTML replay renders in headless Chromium (a non-blank picture with the payload in it)."""
import contextlib
import os
import shutil
import signal
import subprocess
import time

import numpy as np
import pytest

from drake_etnmpc import load_scenario
from drake_etnmpc.control.reference import make_reference
from drake_etnmpc.analysis.replay import save_replay_html
from drake_etnmpc.analysis.results import SimulationResult
from drake_etnmpc.diagram import initial_state

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


def synthetic_result():
    """The team translated rigidly along the reference (geometry only; no physics needed here)."""
    sc = load_scenario("paper-circle")
    t = np.linspace(0.0, 2.0, 201)
    ref = make_reference(sc.reference).evaluate_many(t).state()
    x0 = initial_state(sc).reshape(1 + sc.n_quads, 13)
    quads = np.repeat(x0[None, 1:], t.size, axis=0)
    quads[:, :, :3] += ref[:, None, :3] - x0[0, :3]
    return SimulationResult(sc, {}, dict(t=t, payload_state=ref, payload_reference=ref, quad_state=quads))


def screenshot(html, png, tmp_path, *, attempts=3, wait_s=60.0):
    """Headless Chromium's screenshot of ``html`` into ``png``; returns the tail of Chromium's log.

    Chromium sometimes writes the screenshot and then does not exit (CI once waited 120 s on such a
    process). So the picture is taken as soon as the file is written and its size has stopped
    changing, the browser's whole process group is then killed, and a browser that wrote nothing
    within ``wait_s`` is started again (at most ``attempts`` times). What the page renders is judged
    by the test, not here.
    """
    log = tmp_path / "chromium.log"
    for attempt in range(attempts):
        cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader",
               "--use-angle=swiftshader", "--disable-quic", "--no-first-run", "--disable-background-networking",
               "--disable-component-update", "--disable-sync", "--disable-dev-shm-usage",
               f"--user-data-dir={tmp_path / f'chromium{attempt}'}",
               "--window-size=800,600", "--virtual-time-budget=8000", f"--screenshot={png}", html.as_uri()]
        with open(log, "ab") as err:
            proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err, start_new_session=True)
        deadline, size = time.monotonic() + wait_s, -1
        try:
            while time.monotonic() < deadline:
                exited = proc.poll() is not None
                now = png.stat().st_size if png.is_file() else -1
                if now > 0 and (exited or now == size):
                    break
                if exited:
                    break
                size = now
                time.sleep(0.5)
        finally:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        if png.is_file() and png.stat().st_size > 0:
            break
    return log.read_text(errors="replace")[-2000:] if log.is_file() else ""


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
    log = screenshot(html, png, tmp_path)
    assert png.is_file(), f"chromium wrote no screenshot; its log ends with:\n{log}"
    img = np.asarray(Image.open(png).convert("RGB")).astype(float)
    assert img.shape[0] >= 500 and img.shape[1] >= 700
    assert img.std() > 10.0, "blank screenshot"
    # The payload box is drawn orange (0.85, 0.55, 0.2): some pixels must carry that colour.
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    orange = (r > 150) & (g > 70) & (g < 190) & (b < 110) & (r - b > 80)
    assert orange.sum() > 50, f"payload not visible ({orange.sum()} orange pixels)"
