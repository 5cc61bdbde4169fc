"""Headless Chromium for the tests that look at a page (the replay's HTML, the live Meshcat view)."""
import contextlib
import os
import shutil
import signal
import subprocess
import time

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


def screenshot(url, png, tmp_path, *, attempts=3, wait_s=60.0, budget_ms=8000, live_ms=None):
    """Headless Chromium's screenshot of ``url`` into ``png``; returns the tail of Chromium's log.

    A page is given ``budget_ms`` of virtual time (``--virtual-time-budget``), a live page
    (``live_ms``: a websocket keeps it busy) that many milliseconds of real time (``--timeout``).
    On the live Meshcat page the virtual-time budget took 45-90 s of real time and often
    never ended (3 attempts, 270 s); 3000 ms of real time draws the team in about 4 s.

    Chromium sometimes writes the screenshot and then does not exit (CI once waited 120 s on such a
    process; a page kept open by a live websocket never lets it end). So the picture is taken as
    soon as the file is written and its size has stopped changing, the browser's whole process
    group is then killed, and a browser that wrote nothing within ``wait_s`` is started again (at
    most ``attempts`` times). What the page renders is judged by the test, not here.
    """
    log = tmp_path / "chromium.log"
    for attempt in range(attempts):
        cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader",
               "--use-angle=swiftshader", "--disable-quic", "--no-first-run", "--disable-background-networking",
               "--disable-component-update", "--disable-sync", "--disable-dev-shm-usage",
               f"--user-data-dir={tmp_path / f'chromium{attempt}'}",
               "--window-size=800,600",
               f"--timeout={live_ms}" if live_ms is not None else f"--virtual-time-budget={budget_ms}",
               f"--screenshot={png}", url]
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


def orange_pixels(png) -> int:
    """How many pixels of ``png`` carry the payload box's orange (0.85, 0.55, 0.2)."""
    import numpy as np
    from PIL import Image

    img = np.asarray(Image.open(png).convert("RGB")).astype(float)
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return int(((r > 150) & (g > 70) & (g < 190) & (b < 110) & (r - b > 80)).sum())
