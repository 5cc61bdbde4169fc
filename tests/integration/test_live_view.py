"""`simulate --meshcat`: while the run simulates, a Meshcat page on localhost shows the team (a
headless Chromium loads it and sees the orange payload), the URL is printed on stderr, and the
run is paced to real time. Also the camera framing shared with replay.html."""
import os
import re
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from tests.chromium import CHROMIUM, orange_pixels, screenshot
from tests.cli_main import run_main

from drake_etnmpc.analysis.team_scene import CAMERA_FOV_DEG, camera_pose


class Run:
    """``drake-etnmpc args`` in the background, its stderr collected as it comes."""

    def __init__(self, args):
        def child():  # SIGINT at its default, so that Python turns it into KeyboardInterrupt
            signal.signal(signal.SIGINT, signal.SIG_DFL)

        self.proc = subprocess.Popen([sys.executable, "-m", "drake_etnmpc", *args], stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, preexec_fn=child)
        self.err = bytearray()
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self):
        while chunk := os.read(self.proc.stderr.fileno(), 4096):
            self.err.extend(chunk)

    def text(self):
        return bytes(self.err).decode(errors="replace")

    def wait_for(self, pattern, limit_s=240.0):
        deadline = time.monotonic() + limit_s
        while time.monotonic() < deadline:
            m = re.search(pattern, self.text())
            if m:
                return m
            if self.proc.poll() is not None:
                break
            time.sleep(0.2)
        self.stop()
        pytest.fail(f"never saw {pattern!r} on stderr: {self.text()[-3000:]}")

    def simulated(self):
        found = re.findall(r"([0-9.]+)/600\.0 s", self.text())
        return float(found[-1]) if found else 0.0

    def stop(self):
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        try:
            rc = self.proc.wait(timeout=120)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            rc = self.proc.wait()
        self.reader.join(timeout=10)
        return rc


@pytest.mark.skipif(CHROMIUM is None, reason="no Chromium installed (.ci/run installs Debian's chromium)")
def test_meshcat_serves_the_running_simulation_on_localhost(tmp_path):
    from PIL import Image

    out = tmp_path / "o"
    run = Run(["simulate", "--controller", "geometric", "--duration", "600", "--meshcat", "--no-replay",
               "--out", str(out)])
    try:
        m = run.wait_for(r"drake-etnmpc simulate: Meshcat live view at (http://localhost:\d+) \(paced at 1x real time\)")
        url = m.group(1)
        run.wait_for(r"[1-9][0-9.]*/600\.0 s")  # simulating (and drawing) for a second at least
        wall0, sim0 = time.monotonic(), run.simulated()
        png = tmp_path / "live.png"
        # 3 s of real time draw the team on an idle machine; with the other core busy (the
        # suite's second worker) the page had drawn only Meshcat's triad by then (122 orange
        # pixels): look again, longer, before judging the picture.
        for live_ms in (3000, 8000, 20000):
            png.unlink(missing_ok=True)
            log = screenshot(url, png, tmp_path, wait_s=90.0, live_ms=live_ms)
            if png.is_file() and orange_pixels(png) > 1000:
                break
        wall, sim = time.monotonic() - wall0, run.simulated() - sim0
        assert run.proc.poll() is None, run.text()[-2000:]  # still running while the page was loaded
    finally:
        rc = run.stop()
    assert rc == 130, run.text()[-2000:]  # Ctrl-C: partial results written
    assert png.is_file(), f"chromium wrote no screenshot of {url}; its log ends with:\n{log}"
    img = np.asarray(Image.open(png).convert("RGB")).astype(float)
    assert img.std() > 10.0, "blank page"
    orange = orange_pixels(png)
    # Measured: 3300-4300 orange pixels with the payload; Meshcat's axes triad alone (the payload's
    # SetObject removed) has 61, which the old bound of 50 let through.
    assert orange > 1000, f"payload not drawn in the live view ({orange} orange pixels)"
    # paced at real time: never ahead of the wall clock (the progress bar lags by < 0.1 s + a refresh)
    assert sim <= wall + 0.5, (sim, wall)
    assert (out / "summary.json").is_file()


def test_realtime_needs_meshcat(tmp_path):
    rc, out, err = run_main("simulate", "--realtime", "2", "--out", str(tmp_path))  # through main, in this process
    assert rc == 2 and err.count("\n") == 1, err
    assert err.startswith("drake-etnmpc simulate: --realtime") and "--meshcat" in err


def test_help_names_meshcat_and_realtime():
    rc, out, err = run_main("simulate", "--help")
    assert rc == 0 and "--meshcat" in out and "--realtime RATE" in out


@pytest.mark.parametrize("points", [
    np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 1.0]]),
    np.array([[-1.3, -1.3, 0.3], [1.3, 1.3, 1.7], [0.0, 0.0, 1.0], [1.3, -1.3, 0.3], [-1.3, 1.3, 1.7]]),
    np.random.default_rng(0).uniform(-3.0, 3.0, size=(200, 3)),
])
def test_camera_frames_every_point_and_fills_the_view(points):
    """Every point lies inside the camera's vertical field of view, and without a margin the
    outermost one on its edge: the team fills the view instead of sitting small in a corner."""
    half = np.radians(CAMERA_FOV_DEG) / 2

    def angles(position, target):
        axis = (target - position) / np.linalg.norm(target - position)
        v = points - position
        return np.arccos(np.clip(v @ axis / np.linalg.norm(v, axis=1), -1.0, 1.0))

    position, target = camera_pose(points)
    np.testing.assert_allclose(target, 0.5 * (points.min(axis=0) + points.max(axis=0)))
    assert angles(position, target).max() < half
    position, target = camera_pose(points, margin=1.0)
    if np.linalg.norm(position - target) > 2.0 + 1e-9:  # not at the minimum distance
        assert angles(position, target).max() == pytest.approx(half, rel=1e-9)


def test_a_still_team_is_framed_from_the_minimum_distance():
    position, target = camera_pose(np.array([[1.0, 0.0, 0.5]]))
    assert np.linalg.norm(position - target) == pytest.approx(2.0, rel=1e-12)


def packed_transform(meshcat, path):
    """The 4x4 pose Meshcat holds for ``path`` (Drake's own test hook, msgpack column-major)."""
    import msgpack

    packed = meshcat._GetPackedTransform(path)
    assert packed, f"no transform set for {path}"
    return np.array(msgpack.unpackb(packed, raw=False)["matrix"]).reshape(4, 4).T


def test_live_view_draws_the_plants_state_30_times_a_simulated_second():
    """The live view as the simulator's monitor over 0.5 s of the geometric run: about 15 frames
    (30 Hz), and a frame puts the payload, every quadrotor and every cable where the plant's
    state says (a cable's cylinder centred half its length below its quadrotor, towards its
    attachment point)."""
    from drake_etnmpc import build_diagram, load_scenario, make_simulator
    from drake_etnmpc.analysis.live_view import LiveView
    from drake_etnmpc.analysis.team_scene import new_meshcat
    from drake_etnmpc.core.rotations import quat_to_rot

    sc = load_scenario("paper-circle")
    diagram = build_diagram(sc, "geometric")
    simulator = make_simulator(diagram, sc)
    meshcat = new_meshcat()
    view = LiveView(meshcat, diagram, sc, 0.5)
    simulator.set_monitor(view)
    simulator.AdvanceTo(0.5)
    assert 0.5 * 30 - 1 <= view.frames <= 0.5 * 30 + 1, view.frames
    view.next_time = -np.inf  # a frame now, at the final state
    view(simulator.get_context())
    plant = diagram.GetSubsystemByName("plant")
    pc = plant.GetMyContextFromRoot(simulator.get_context())
    x = plant.GetOutputPort("payload_state").Eval(pc)
    assert np.linalg.norm(x[:3]) > 0.5  # away from the origin, where an undrawn object sits
    X = packed_transform(meshcat, "payload")
    np.testing.assert_allclose(X[:3, 3], x[:3], atol=1e-12)
    np.testing.assert_allclose(X[:3, :3], quat_to_rot(x[3:7]), atol=1e-9)
    a = x[:3] + sc.system.attachments @ quat_to_rot(x[3:7]).T
    for i in range(sc.n_quads):
        q = plant.GetOutputPort(f"quad_{i}_state").Eval(pc)
        np.testing.assert_allclose(packed_transform(meshcat, f"quad_{i}")[:3, 3], q[:3], atol=1e-12)
        n = (q[:3] - a[i]) / np.linalg.norm(q[:3] - a[i])
        C = packed_transform(meshcat, f"cable_{i}")
        np.testing.assert_allclose(C[:3, 3], q[:3] - 0.5 * sc.system.cable_lengths[i] * n, atol=1e-12)
        np.testing.assert_allclose(C[:3, 2], n, atol=1e-9)  # the cylinder's axis along the cable
