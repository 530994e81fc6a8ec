"""The camera service: the real RGB-D folder with its intrinsics, and bad sources."""

import json
import shutil
import time

import numpy as np
import pytest

from common import keys
from common.messages import RGBDFrame
from common.frame_sources import FolderSource, SourceError
from tests.conftest import SHARED, wait_for

TUM = SHARED / "data" / "real" / "rgbd" / "tum_via_open3d"
needs_tum = pytest.mark.skipif(not TUM.is_dir(), reason="the real RGB-D sample (../shared/data/real/rgbd) is not on this machine")


@pytest.mark.unit
@needs_tum
def test_folder_source_reads_the_real_frame_with_its_intrinsics():
    src = FolderSource(TUM, "front")
    (frame,) = list(src.frames())
    assert (frame.color.width, frame.color.height) == (640, 480)
    assert frame.calibration.K[0, 0] == 525.0 and frame.calibration.K[1, 2] == 239.5
    assert frame.depth_scale == pytest.approx(1 / 5000)
    d = frame.depth_m()
    valid = d[d > 0]
    assert 0.7 < valid.size / d.size < 0.9  # README: 19% of pixels have no reading
    assert 1.4 < float(np.median(valid)) < 3.5  # README: median 2.4 m


@pytest.mark.process
@needs_tum
def test_camera_service_publishes_the_real_folder(bus, procs):
    got = []
    bus.subscribe(keys.camera_rgbd("robot", "front"), RGBDFrame, got.append, mode="reliable")
    cam = procs.veg("camera", "--source", "folder", "--folder", str(TUM), "--loop", "--count", "3", "--rate-hz", "20")
    out, _ = cam.communicate(timeout=60)
    assert cam.returncode == 0, out
    assert wait_for(lambda: len(got) == 3)
    assert all(f.calibration.K[0, 0] == 525.0 and f.color.data.shape == (480, 640, 3) for f in got)
    assert [f.header.seq for f in got] == [0, 1, 2]


@pytest.mark.unit
def test_bad_folders_are_named(tmp_path, veg):
    with pytest.raises(SourceError, match="intrinsics.json"):
        FolderSource(tmp_path, "front")
    (tmp_path / "intrinsics.json").write_text(json.dumps({"width": 640, "height": 480, "fx": 1, "fy": 1, "cx": 0}))
    with pytest.raises(SourceError, match="missing cy"):
        FolderSource(tmp_path, "front")
    r = veg("camera", "--source", "folder", "--folder", str(tmp_path))
    assert r.returncode == 2 and "missing cy" in r.stderr
    r = veg("camera", "--source", "folder")
    assert r.returncode == 2 and "needs --folder" in r.stderr


@pytest.mark.unit
@needs_tum
def test_mismatched_sizes_are_named(tmp_path):
    shutil.copy(TUM / "TUM_color.png", tmp_path / "a_color.png")
    shutil.copy(TUM / "TUM_depth.png", tmp_path / "a_depth.png")
    meta = json.loads((TUM / "intrinsics.json").read_text())
    meta["width"] = 320
    (tmp_path / "intrinsics.json").write_text(json.dumps(meta))
    with pytest.raises(SourceError, match="intrinsics.json says 320x480"):
        FolderSource(tmp_path, "front")


@pytest.mark.unit
def test_sim_source_waits_for_an_episode_and_stops_on_request():
    import threading

    from common.bus import RemoteError
    from common.procedures import SIM
    from services.camera.node import SimSource

    calls = []
    stop = threading.Event()

    def render(camera):
        calls.append(camera)
        if len(calls) < 3:
            raise SIM.render.remote(RemoteError("veg/robot/@rpc/sim/render", "NoEpisode", "no episode yet: reset first"))
        if len(calls) == 5:
            stop.set()
        return f"frame-{len(calls)}"

    got = list(SimSource(render, "front", stop, retry_s=0.01).frames())
    assert got == ["frame-3", "frame-4", "frame-5"]

    def refuse(camera):
        raise SIM.render.remote(RemoteError("veg/robot/@rpc/sim/render", "ValueError", "unknown camera 'top'"))

    with pytest.raises(ValueError, match="unknown camera"):
        next(SimSource(refuse, "top").frames())


@pytest.mark.process
def test_camera_service_streams_from_the_simulator(bus, procs):
    import numpy as np

    from common.messages import ResetRequest, RobotState

    got = []
    bus.subscribe(keys.camera_rgbd("robot", "wrist"), RGBDFrame, got.append, mode="reliable")
    cam = procs.veg("camera", "--source", "sim", "--camera", "wrist", "--rate-hz", "20", "--count", "4")
    sim = procs.veg("sim", "--cameras", "front")  # the camera waits for the simulator's first episode
    bus.call(keys.rpc("robot", "sim", "reset"), ResetRequest(task="push-straight", seed=0), RobotState, timeout=60)
    out, _ = cam.communicate(timeout=60)
    assert cam.returncode == 0, out
    assert wait_for(lambda: len(got) == 4)
    assert not np.allclose(got[0].calibration.pose, np.eye(4))  # the wrist camera's pose in the table frame
    sim.terminate()
    sim.wait(timeout=30)


@pytest.mark.unit
def test_pacing_restarts_after_a_wait_instead_of_catching_up(monkeypatch):
    # Seen: after waiting 40 s for the simulator, the camera "caught up" at 27 Hz instead of 10.
    # Paced on a clock of this test's (it moves only when the source stalls or the pacing waits),
    # so the schedule is checked exactly, whatever the machine's load (the wall-clock version of
    # this test was flaky under load: a late wake-up shifts every gap after it).
    from types import SimpleNamespace

    from services.camera import node

    clock = SimpleNamespace(t=100.0)
    monkeypatch.setattr(node, "time", SimpleNamespace(monotonic=lambda: clock.t))

    class Stalling(node.FrameSource):
        def frames(self):
            yield "first"
            clock.t += 0.5  # the simulator had no episode yet: 10 frames "owed" at 20 Hz, more than the 8 after it
            for i in range(8):
                yield i
                if i == 3:
                    clock.t += 0.02  # late by less than a period: the schedule is kept

    class Stop:  # the run's stop event: never set; waiting on it passes the test's time
        def is_set(self):
            return False

        def wait(self, seconds):
            clock.t += seconds
            return False

    stamps = []
    n = node.run(Stalling(), lambda f: stamps.append(round(clock.t - 100.0, 9)), Stop(), rate_hz=20.0)
    assert n == 9
    # 20 Hz (50 ms) from the first frame after the wait, no burst of the 10 frames "owed" for the
    # half second waited (the defect: all 8 at once); the frame 20 ms late shortens the next gap only.
    assert stamps[:2] == [0.0, 0.55], stamps  # one period after the first, then the 0.5 s stall
    assert np.allclose(np.diff(stamps[1:]), [0.05, 0.05, 0.05, 0.07, 0.03, 0.05, 0.05], atol=1e-9), np.diff(stamps[1:])


@pytest.mark.unit
def test_a_camera_that_cannot_hold_its_rate_warns_once(monkeypatch, caplog):
    import logging
    import threading

    from services.camera import node as cn

    class Slow:
        paced = True

        def frames(self):
            while True:
                time.sleep(0.02)  # at most ~50 frames/s
                yield object()

    monkeypatch.setattr(cn, "RATE_WINDOW_S", 0.3)
    with caplog.at_level(logging.WARNING, logger="veg.camera"):
        cn.run(Slow(), lambda f: None, threading.Event(), rate_hz=500.0, count=40)
    slow = [r for r in caplog.records if "below the 500.0 asked" in r.getMessage()]
    assert len(slow) == 1
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="veg.camera"):
        cn.run(Slow(), lambda f: None, threading.Event(), rate_hz=2.0, count=3)  # holds 2 Hz: no warning
    assert not [r for r in caplog.records if "asked" in r.getMessage()]
