"""The camera service: the real RGB-D folder with its intrinsics, and bad sources."""

import json
import shutil

import numpy as np
import pytest

from common import keys
from common.messages import RGBDFrame
from common.frame_sources import FolderSource, SourceError
from tests.conftest import SHARED, wait_for

TUM = SHARED / "data" / "real" / "rgbd" / "tum_via_open3d"
needs_tum = pytest.mark.skipif(not TUM.is_dir(), reason="the real RGB-D sample (../shared/data/real/rgbd) is not on this machine")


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


@needs_tum
def test_mismatched_sizes_are_named(tmp_path):
    shutil.copy(TUM / "TUM_color.png", tmp_path / "a_color.png")
    shutil.copy(TUM / "TUM_depth.png", tmp_path / "a_depth.png")
    meta = json.loads((TUM / "intrinsics.json").read_text())
    meta["width"] = 320
    (tmp_path / "intrinsics.json").write_text(json.dumps(meta))
    with pytest.raises(SourceError, match="intrinsics.json says 320x480"):
        FolderSource(tmp_path, "front")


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


def test_pacing_restarts_after_a_wait_instead_of_catching_up():
    # Seen: after waiting 40 s for the simulator, the camera "caught up" at 27 Hz instead of 10.
    import threading
    import time

    from services.camera.node import FrameSource, run

    class Stalling(FrameSource):
        def frames(self):
            yield "first"
            time.sleep(0.5)  # the simulator had no episode yet: 10 frames "owed" at 20 Hz, more than the 8 after it
            for i in range(8):
                yield i

    stamps = []
    n = run(Stalling(), lambda f: stamps.append(time.monotonic()), threading.Event(), rate_hz=20.0)
    assert n == 9
    gaps = np.diff(stamps[1:])  # after the wait
    # 20 Hz (50 ms), no burst of the 10 frames "owed" for the half second waited (the defect: all 8
    # at once). A frame late by less than a period keeps the schedule (the next gap is shorter by as
    # much: seen 65 ms then 35 ms under load), so the check is the rate, not the shortest gap.
    assert np.median(gaps) > 0.045 and stamps[-1] - stamps[1] > 7 * 0.05 - 0.01, gaps
    assert not any(a < 0.04 and b < 0.04 for a, b in zip(gaps, gaps[1:])), gaps  # never two short gaps in a row
