"""The objects service as a real process on the bus: detections carry the source frame's header."""

import threading

import pytest

from common import keys
from common.messages import ObjectDetections
from common.training import save_model
from services.objects.config import UNetSettings
from services.objects.detector import UNet
from tests.conftest import wait_for


@pytest.fixture
def model(tmp_path):
    # untrained weights: what it detects does not matter here, only what it publishes
    return save_model(tmp_path / "m.pt", UNet(UNetSettings(n_objects=2, width=4, levels=2)), UNetSettings(n_objects=2, width=4, levels=2),
                      meta={"names": ["a", "b"], "depth_offset_m": {"a": 0.01, "b": 0.01}})


def _collect(bus):
    got, lock = [], threading.Lock()

    def on(msg: ObjectDetections):
        with lock:
            got.append(msg)

    bus.subscribe(keys.objects_detections("robot", "front"), ObjectDetections, on, mode="reliable")
    return got


def _live(bus, n):
    return lambda: sum(t.service == "objects" for t in bus.alive("robot", timeout=0.5)) >= n


@pytest.mark.process
def test_the_service_publishes_detections_with_the_source_frames_seq(procs, bus, model):
    got = _collect(bus)
    svc = procs.veg("objects", "--model", str(model), "--rig", "robot")
    assert wait_for(_live(bus, 1), timeout=60)
    pub = procs.start("-m", "tests.helpers.publish_frames", keys.camera_rgbd("robot", "front"), "30", "10")  # garbage before frame 10
    assert pub.wait(timeout=60) == 0
    assert wait_for(lambda: len(got) >= 1 and got[-1].header.seq == 29, timeout=30)  # latest only: the last frame always
    seqs = [m.header.seq for m in got]
    assert seqs == sorted(set(seqs)) and set(seqs) <= set(range(30))
    assert all(m.header.frame_id == "front" and m.camera == "front" and m.model == "m.pt" for m in got)
    assert svc.poll() is None  # the garbage payload was dropped, the service went on


@pytest.mark.process
def test_two_replicas_share_one_stream_each_frame_once(procs, bus, model):
    got = _collect(bus)
    for i in range(2):
        procs.veg("objects", "--model", str(model), "--rig", "robot", "--replicas", "2", "--replica", str(i))
    assert wait_for(_live(bus, 2), timeout=60)
    pub = procs.start("-m", "tests.helpers.publish_frames", keys.camera_rgbd("robot", "front"), "40")
    assert pub.wait(timeout=60) == 0
    assert wait_for(lambda: {38, 39} <= {m.header.seq for m in got}, timeout=30)  # each replica's last frame
    seqs = [m.header.seq for m in got]
    assert len(seqs) == len(set(seqs))  # no frame processed twice
    assert {s % 2 for s in seqs} == {0, 1}


@pytest.mark.process
def test_copies_started_alike_split_the_stream_by_membership_as_compose_scale_starts_them(procs, bus, model):
    """``docker compose up --scale objects=2`` starts two identical containers: with ``--replicas 0``
    each takes its index and the count from the live copies' liveliness tokens."""
    got = _collect(bus)
    copies = [procs.veg("objects", "--model", str(model), "--rig", "robot", "--replicas", "0") for _ in range(2)]
    assert wait_for(_live(bus, 2), timeout=60)
    lines: list[list[str]] = [[], []]
    for i, c in enumerate(copies):
        threading.Thread(target=lambda c=c, i=i: lines[i].extend(c.stdout), daemon=True).start()
    assert wait_for(lambda: all(any("of 2 (by membership" in x for x in ls) for ls in lines), timeout=30), lines
    pub = procs.start("-m", "tests.helpers.publish_frames", keys.camera_rgbd("robot", "front"), "40")
    assert pub.wait(timeout=60) == 0
    assert wait_for(lambda: {38, 39} <= {m.header.seq for m in got}, timeout=30)
    seqs = [m.header.seq for m in got]
    assert len(seqs) == len(set(seqs)) and {s % 2 for s in seqs} == {0, 1}  # each frame once, both copies at work
    said = sorted(next(x for x in ls if "by membership" in x and "of 2" in x).split("replica ")[1][:6] for ls in lines)
    assert said == ["0 of 2", "1 of 2"], said


@pytest.mark.unit
def test_membership_gives_each_live_copy_its_own_index_and_none_before_it_is_seen():
    from common.perception import Perception

    p = Perception()
    assert p.set_membership(["b", "c"], "a") is None and p.mine(7)  # not seen yet: takes every frame
    assert p.set_membership(["c", "a", "b"], "b") == (1, 3) and [s for s in range(6) if p.mine(s)] == [1, 4]
    assert p.set_membership(["a", "b", "c"], "b") is None  # no change
    assert p.set_membership(["b"], "b") == (0, 1)


@pytest.mark.process
def test_a_damaged_model_file_stops_the_service_with_a_clear_error(procs, model, tmp_path):
    bad = tmp_path / "cut.pt"
    bad.write_bytes(model.read_bytes()[:300])
    r = procs.run_veg("objects", "--model", str(bad))
    assert r.returncode == 2 and "cut.pt: not a readable model file" in r.stderr
    r = procs.run_veg("objects")
    assert r.returncode == 2 and "--model is required" in r.stderr


@pytest.mark.unit
def test_veg_up_names_replicas_and_numbers_them():
    from common import launcher

    children = launcher.build_children(["objects", "objects", "camera"], {"objects": ["--model", "m.pt"]}, launcher.BusConfig(port=1))
    reps = [c for c in children if c.name.startswith("objects")]
    assert [c.name for c in reps] == ["objects.0", "objects.1"]
    assert [(c.env["VEG_REPLICA"], c.env["VEG_REPLICAS"]) for c in reps] == [("0", "2"), ("1", "2")]
    assert all(c.argv[-2:] == ["--model", "m.pt"] for c in reps)
    with pytest.raises(ValueError, match="camera named twice"):
        launcher.build_children(["camera", "camera"], {}, launcher.BusConfig(port=1))


@pytest.mark.process
def test_help_of_the_objects_commands(procs):
    for argv in (("objects", "--help"), ("train", "objects", "--help"), ("train", "--help")):
        r = procs.run_veg(*argv)
        assert r.returncode == 0 and "usage: veg" in r.stdout, argv
    r = procs.run_veg("train", "graph")  # a service without a trainer (hands has one since issue 9)
    assert r.returncode == 2 and "unknown service 'graph'" in r.stderr


@pytest.mark.process
def test_training_takes_a_live_frame_off_the_bus(procs):
    from services.objects.frames import live_frame

    pub = procs.start("-m", "tests.helpers.publish_frames", keys.camera_rgbd("robot", "front"), "200")
    frame = live_frame("robot", "front", timeout=30)
    assert (frame.color.width, frame.color.height) == (64, 48)
    pub.kill()


@pytest.mark.unit
def test_the_service_draws_the_first_processed_frame_once_and_keeps_its_header(tmp_path):
    from common.messages import Header
    from services.objects.service import ObjectsService
    from tests.common.test_perception import sample

    class Node:  # no objects found: only the service layer is under test here
        def process(self, frame):
            return ObjectDetections(header=Header(0, "x", 0), camera="front", model="m", objects=[], infer_ms=1.0)

    snap = tmp_path / "snap" / "first.png"
    svc, out = ObjectsService(Node(), str(snap)), []
    svc.offer(sample(3))
    svc.step(out.append)
    assert snap.is_file() and svc.snapshot_written == str(snap)
    snap.unlink()
    svc.offer(sample(4))
    svc.step(out.append)
    assert not snap.exists()  # the first frame only
    assert [m.header.seq for m in out] == [3, 4] and out[0].header.frame_id == "front"


@pytest.mark.unit
def test_the_warm_up_detection_leaves_the_nodes_state_alone(model):
    from services.objects.node import ObjectsNode

    node = ObjectsNode.from_file(model)
    assert node.warm_up() > 0 and node.stats.frames == 0 and node.last == {} and node.stats.infer_ms == []
