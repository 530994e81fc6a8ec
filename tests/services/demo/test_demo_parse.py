"""``veg demo parse``: a recorded demonstration -> its demonstration graph (anchors, gripper sequence)."""

import json
from pathlib import Path

import numpy as np
import pytest

from common import keys
from common.messages import GroundTruth, decode
from common.graph.demo import ImitationDemo
from common.recording.reader import read
from common.recording.sink import McapSink
from tests.helpers.demo_recording import stack_recording  # noqa: F401 - the session fixture

pytestmark = [pytest.mark.unit, pytest.mark.slow]


def _truth(path):
    gts = [decode(r.payload, GroundTruth) for r in read(path, topics=[keys.sim_ground_truth("demo")])]
    moved = {n: np.linalg.norm(gts[-1].object_poses[i, :3] - gts[0].object_poses[i, :3]) for i, n in enumerate(gts[0].object_names)}
    return gts, moved


def test_groundtruth_parse_anchors_the_moving_object_and_clones_the_grasp_steps(veg, stack_recording, tmp_path):
    out = tmp_path / "g.npz"
    r = veg("demo", "parse", str(stack_recording), "--out", str(out), "--perception", "groundtruth")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout.strip().splitlines()[-1])["perception"] == "groundtruth"
    g = ImitationDemo.load(out).frames
    gts, moved = _truth(stack_recording)
    mover = max(moved, key=moved.get)  # the block the hand carried onto the ring
    assert moved[mover] > 0.05 and mover == "yellow_octagon"
    assert len(g.stamps) == len(gts) == 31
    assert all(row == [mover] for row in g.anchor_names())  # the ring never moves: never an anchor
    assert g.meta["perception"] == "groundtruth" and g.meta["task"] == "stack" and g.meta["source"] == str(stack_recording)
    # the hand closes at frame 6 (aperture 9 -> 7 cm) and opens at 25, as the simulated hand's script does
    assert g.events == ((6, "grasp"), (25, "release"))
    assert np.flatnonzero(g.gripper).tolist() == list(range(6, 25))
    held = [t for t, m in enumerate(gts) if m.grasped]
    assert held and g.gripper[held].all()  # every frame where the sim says the block is held is a closed one
    # nodes: the ground truth's own positions (window 3 at 0.4 s per frame: the filter is the identity)
    np.testing.assert_allclose(g.tracks[:, g.names.index(mover)], [m.object_poses[m.object_names.index(mover), :3] for m in gts], atol=1e-9)
    assert np.isfinite(g.hand).all()


def test_a_recording_without_ground_truth_is_refused_before_any_work(veg, stack_recording, tmp_path):
    bare = tmp_path / "bare.mcap"
    with McapSink(bare) as sink:  # the same recording with its ground-truth channel left out
        for rec in read(stack_recording):
            if rec.key != keys.sim_ground_truth("demo"):
                sink.write(rec.key, rec.payload, rec.encoding, rec.log_time_ns)
    r = veg("demo", "parse", str(bare), "--out", str(tmp_path / "g.npz"), "--perception", "groundtruth")
    assert r.returncode == 2 and "no ground truth" in r.stderr
    assert not (tmp_path / "g.npz").exists()


def test_bad_arguments_exit_2_naming_the_problem(veg, stack_recording, tmp_path):
    out = str(tmp_path / "g.npz")
    model = tmp_path / "m.pt"
    model.write_bytes(b"")  # a file: the camera is what is wrong below
    cases = [
        (["demo", "parse", str(tmp_path / "absent.mcap"), "--out", out, "--perception", "groundtruth"], "no such recording"),
        (["demo", "parse", str(stack_recording), "--out", str(tmp_path / "g.json"), "--perception", "groundtruth"], ".npz"),
        (["demo", "parse", str(stack_recording), "--out", out, "--perception", "magic"], "--perception"),
        (["demo", "parse", str(stack_recording), "--out", out, "--motion-threshold", "-1", "--perception", "groundtruth"], "motion_threshold"),
        (["demo", "parse", str(stack_recording), "--out", out], "--objects-model"),  # learned perception needs its models
        (["demo", "parse", str(stack_recording), "--out", out, "--camera", "top", "--objects-model", str(model),
          "--descriptors-model", str(model)], "--camera 'top'"),
        (["demo", "parse", str(stack_recording), "--out", out, "--objects-model", str(tmp_path / "none.pt"),
          "--descriptors-model", str(tmp_path / "none.pt")], "no such model file"),
    ]
    for argv, words in cases:
        r = veg(*argv)
        assert r.returncode == 2 and words in r.stderr, (argv, r.returncode, r.stderr)
    assert not (tmp_path / "g.npz").exists()


def test_a_demonstration_where_nothing_moves_enough_is_an_error_not_an_empty_graph(veg, stack_recording, tmp_path):
    r = veg("demo", "parse", str(stack_recording), "--out", str(tmp_path / "g.npz"), "--perception", "groundtruth",
            "--motion-threshold", "5")
    assert r.returncode == 1 and "no anchor" in r.stderr
    assert not (tmp_path / "g.npz").exists()


def test_learned_results_assemble_into_the_graph_with_a_missing_frame_left_out(stack_recording):
    """The learned path after the bus: each frame's ObjectDetections, HandKeypoints and DescriptorImage
    (here filled from the recording's ground truth, the frames' own calibration) -> the graph."""
    from common.messages import DescriptorImage, HandKeypoints, ObjectDetection, ObjectDetections
    from services.demo.node import assemble, open_recording, step_frames

    rec = open_recording(stack_recording)
    frames = step_frames(rec, "front")
    gts, moved = _truth(stack_recording)
    assert [f.header.stamp_ns for f in frames] == [m.header.stamp_ns for m in gts]
    results = []
    for t, (f, m) in enumerate(zip(frames, gts)):
        h, w = f.color.height, f.color.width
        mask = np.zeros((h, w), np.uint8)
        mask[10:20, 10:20] = 1
        dets = ObjectDetections(camera="front", objects=[ObjectDetection(name=n, score=0.9, centroid=p[:3], mask=mask)
                                                         for n, p in zip(m.object_names, m.object_poses)])
        kp = dict(zip(m.keypoint_names, m.keypoints))
        hands = HandKeypoints(camera="front", detected=True, keypoint_names=["wrist", "thumb_tip", "index_tip"],
                              xyz=np.array([kp["wrist"], kp["thumb_tip"], kp["index_tip"]]), aperture=m.aperture,
                              grasp="closed" if 8 <= t < 27 else "open")  # the live service's own: dwell - 1 frames late
        desc = DescriptorImage(data=np.full((h, w, 3), t, np.float16), calibration=f.calibration)
        results.append({"objects": dets, "hands": hands, "descriptors": desc})
    del results[10]["objects"]  # the detector's result of frame 10 never came
    g = assemble(rec, "front", {"objects": "o.pt"}, frames, results)
    j = g.names.index("yellow_octagon")
    assert all(row == ["yellow_octagon"] for row in g.anchor_names())
    # the sequence from the service's per-frame apertures, offline: dated at the onsets (the true
    # grasp at 6, release at 25), not when the live service knew them
    assert g.events == ((6, "grasp"), (25, "release"))
    assert not g.gripper[5] and g.gripper[6] and g.gripper[24] and not g.gripper[25]
    assert g.meta["perception"] == "learned" and g.meta["missing_frames"] == [10]
    assert np.isnan(g.objects[10]).all() and np.isfinite(g.tracks[10, j]).all()  # left out, bridged only in the smoothed track
    assert g.views["descriptors"].shape == (31, 240, 320, 3) and g.views["descriptors"][5, 0, 0, 0] == 5
    assert g.views["masks"].shape == (31, 2, 240, 320) and g.views["masks"][3, j, 15, 15] and not g.views["masks"][10].any()
    assert g.views["K"].shape == (31, 3, 3) and g.views["depth"].shape == (31, 240, 320)


@pytest.mark.unit
@pytest.mark.slow
def test_veg_demo_parse_uses_the_shipped_hands_model_and_trains_nothing(stack_recording, tmp_path, monkeypatch):
    """Seen: no hands model in a clone, so the parse started veg train hands (over 16 minutes). The hands
    service's default is the model shipped with the package; the parse names none and trains none."""
    from services.demo import parse

    monkeypatch.chdir(tmp_path)
    for f in ("objects.pt", "descriptors.pt"):
        Path(f).write_bytes(b"stand-in")  # the check wants the files; the services are never started here
    asked = []

    class Stop(RuntimeError):
        pass

    def parse_learned(rec, camera, models, *a, **k):
        asked.append(dict(models))
        raise Stop("stop before the services")

    monkeypatch.setattr(parse, "parse_learned", parse_learned)
    argv = [str(stack_recording), "--out", "g.npz", "--objects-model", "objects.pt", "--descriptors-model", "descriptors.pt"]
    assert parse.main(argv) == 1
    assert asked == [{"objects": "objects.pt", "hands": "", "descriptors": "descriptors.pt"}]  # "": the service's own
    with pytest.raises(SystemExit) as e:  # a named file that is not there is a bad argument
        parse.main(argv + ["--hands-model", "elsewhere.pt"])
    assert e.value.code == 2 and len(asked) == 1


@pytest.mark.unit
@pytest.mark.slow
def test_a_task_without_point_edges_parses_with_no_descriptors_service(stack_recording, tmp_path, monkeypatch):
    """Seen: the parse required a descriptors model that push and stack never use (their point edges weigh
    0), so a newcomer trained descriptors first. Without one no descriptors service runs, and the graph
    is built from objects and hands alone."""
    from services.demo import parse
    from services.demo.node import services_for

    assert services_for({"objects": "o.pt", "hands": ""}) == ("objects", "hands")
    assert services_for({"objects": "o.pt", "descriptors": "d.pt"}) == ("objects", "hands", "descriptors")
    monkeypatch.chdir(tmp_path)
    Path("objects.pt").write_bytes(b"stand-in")
    asked = []

    def parse_learned(rec, camera, models, *a, **k):
        asked.append(dict(models))
        raise RuntimeError("stop before the services")

    monkeypatch.setattr(parse, "parse_learned", parse_learned)
    assert parse.main([str(stack_recording), "--out", "g.npz", "--objects-model", "objects.pt"]) == 1
    assert asked == [{"objects": "objects.pt", "hands": "", "descriptors": ""}]

