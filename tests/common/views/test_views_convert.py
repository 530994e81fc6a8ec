"""Foxglove views in a recording: every view channel decodes with the schema it registered (read as
a viewer reads it, tests/helpers/views.py), images match the msgpack frames, the scene matches
the graph's nodes step by step, and replay and ``veg info`` keep views apart from bus traffic."""

import json

import numpy as np
import pytest

from common.messages import (CameraCalibration, GraphState, Header, HandKeypoints, IterationReport, ObjectDetection, ObjectDetections,
                             RawImage, RGBDFrame, RobotState, encode)
from common.recording.info import info
from common.recording.sink import McapSink
from common.views.convert import NODE_RGB, TF_TOPIC, views_of
from services.recorder.config import ReplayConfig
from services.recorder.node import Player
from common.views.read import read_views

pytestmark = pytest.mark.unit

RIG = "robot-0"
RGBD = f"veg/{RIG}/camera/front/rgbd"
GRAPH = f"veg/{RIG}/graph/state"
W, H = 32, 24
POSE = np.array([[1.0, 0, 0, 0.1], [0, -1.0, 0, 0.2], [0, 0, -1.0, 0.9], [0, 0, 0, 1]])  # looking straight down


def frame(seq: int) -> RGBDFrame:
    rng = np.random.default_rng(seq)
    K = np.array([[30.0, 0, 16], [0, 30.0, 12], [0, 0, 1]])
    return RGBDFrame(header=Header(1_000 + seq, "front_optical", seq), color=RawImage.of(rng.integers(0, 255, (H, W, 3), dtype=np.uint8), "rgb8"),
                     depth=RawImage.of(rng.integers(300, 900, (H, W), dtype=np.uint16), "16UC1"),
                     calibration=CameraCalibration.pinhole(K, W, H, POSE))


def graph(step: int) -> GraphState:
    nodes = np.array([[0.1 * step, 0.0, 0.02], [0.3, 0.1, 0.01], [0.0, 0.0, 0.1], [0.02, 0.0, 0.1], [np.nan, np.nan, np.nan]])
    return GraphState(header=Header(1_000 + step, "front_optical", step), episode=1_000, step=step, valid=step != 2,
                      cost=float("nan") if step == 2 else 0.5 * step, cost_terms=np.array([0.1 * step, np.nan]), term_names=["object:ring-block", "hand:centre-block"],
                      node_names=["block", "ring", "left_tip", "right_tip", "centre"], node_kinds=["anchor", "object", "hand", "hand", "hand"],
                      nodes=nodes, edges=np.array([[0, 1], [0, 2], [0, 4]]))


def messages():
    out = []
    for s in range(3):
        out.append((RGBD, frame(s)))
        out.append((f"veg/{RIG}/sim/robot/state", RobotState(header=Header(1_000 + s, "table", s), t=s, ee_position=np.array([0.1, 0.0, 0.2 + s]),
                                                            ee_quaternion=np.array([1.0, 0, 0, 0]), gripper=0.04)))
        out.append((f"veg/{RIG}/objects/front/detections", ObjectDetections(header=Header(1_000 + s, "front_optical", s), camera="front",
                                                                           objects=[ObjectDetection(name="block", score=0.9, centroid=np.zeros(3), box=np.array([2.0, 3.0, 10.0, 12.0]))])))
        out.append((f"veg/{RIG}/hands/front/keypoints", HandKeypoints(header=Header(1_000 + s, "front_optical", s), camera="front", detected=True,
                                                                     keypoint_names=["wrist", "thumb_tip"], uv=np.array([[5.0, 6.0], [7.0, np.nan]]),
                                                                     confidence=np.ones(2), xyz=np.zeros((2, 3)), stale=np.zeros(2, np.uint8),
                                                                     aperture=0.05, grasp="open")))
        out.append((GRAPH, graph(s)))
    out.append((f"veg/{RIG}/controller/iteration", IterationReport(header=Header(2_000, "controller", 0), iteration=1, mean_cost=3.5, task="push-straight")))
    return out


def write(path, views: bool = True, metadata=None):
    """``messages()`` into ``path``, 0.1 s of log time apart, with their views or without."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with McapSink(path, metadata=metadata) as sink:
        for i, (key, msg) in enumerate(messages()):
            sink.write(key, encode(msg), type(msg).encoding(), 10_000 + i * 10**8)
            if views:
                sink.write_views(key, msg, 10_000 + i * 10**8)
    return path


@pytest.fixture
def recording(tmp_path):
    return write(tmp_path / "r.mcap")


def test_every_view_decodes_with_its_registered_schema_and_images_match_the_frames(recording):
    views = read_views(recording)
    frames = [m for k, m in messages() if k == RGBD]
    color, depth = views[f"/{RGBD}/color"], views[f"/{RGBD}/depth"]
    assert len(color) == len(depth) == len(frames) == 3
    for (_, c), (_, d), f in zip(color, depth, frames):
        assert (c.width, c.height, c.encoding, c.frame_id) == (W, H, "rgb8", f"{RIG}/front_optical")
        assert np.array_equal(np.frombuffer(c.data, np.uint8).reshape(H, W, 3), f.color.data)
        assert (d.encoding, d.step) == ("16UC1", 2 * W) and np.array_equal(np.frombuffer(d.data, np.uint16).reshape(H, W), f.depth.data)
        assert c.timestamp.seconds * 10**9 + c.timestamp.nanos == f.header.stamp_ns
    _, cal = views[f"/{RGBD}/calibration"][0]
    assert list(cal.K) == pytest.approx(frames[0].calibration.K.ravel().tolist()) and (cal.width, cal.height) == (W, H)
    tfs = [t for _, m in views[TF_TOPIC] for t in m.transforms]
    cam = [t for t in tfs if t.child_frame_id == f"{RIG}/front_optical"]
    assert len(cam) == 3 and cam[0].parent_frame_id == f"{RIG}/table"
    assert [cam[0].translation.x, cam[0].translation.y, cam[0].translation.z] == pytest.approx([0.1, 0.2, 0.9])
    q = cam[0].rotation  # a 180 degree turn about x: camera z points down at the table
    assert abs(q.x) == pytest.approx(1.0) and q.w == pytest.approx(0.0, abs=1e-9)
    grip = [t for t in tfs if t.child_frame_id == f"{RIG}/gripper"]
    assert [g.translation.z for g in grip] == pytest.approx([0.2, 1.2, 2.2])
    plot = views[f"/veg/{RIG}/sim/robot/state/plot"]
    assert plot[0][1] == {"t": 0, "gripper": 0.04, "ee": {"x": 0.1, "y": 0.0, "z": 0.2}}
    _, boxes = views[f"/veg/{RIG}/objects/front/detections/annotations"][0]
    assert [(p.x, p.y) for p in boxes.points[0].points] == [(2, 3), (10, 3), (10, 12), (2, 12)] and boxes.texts[0].text.startswith("block 0.90")
    _, hand = views[f"/veg/{RIG}/hands/front/keypoints/annotations"][0]
    assert [(p.x, p.y) for p in hand.points[0].points] == [(5, 6)]  # the NaN keypoint is not drawn
    assert "open" in hand.texts[0].text
    assert views[f"/veg/{RIG}/controller/iteration/plot"][0][1] == {"iteration": 1, "mean_cost": 3.5, "task": "push-straight"}


def test_the_scene_equals_the_graphs_nodes_and_edges_step_by_step(recording):
    views = read_views(recording)
    scenes, costs = views[f"/{GRAPH}/scene"], views[f"/{GRAPH}/cost"]
    assert len(scenes) == len(costs) == 3
    for step, ((_, scene), (_, cost)) in enumerate(zip(scenes, costs)):
        g = graph(step)
        (entity,) = scene.entities
        assert entity.frame_id == f"{RIG}/table" and entity.timestamp.nanos == g.header.stamp_ns
        here = [i for i in range(len(g.nodes)) if np.all(np.isfinite(g.nodes[i]))]  # the missing node is not drawn
        got = [[s.pose.position.x, s.pose.position.y, s.pose.position.z] for s in entity.spheres]
        assert np.allclose(got, g.nodes[here])
        colours = [(s.color.r, s.color.g, s.color.b) for s in entity.spheres]
        assert colours == [pytest.approx(NODE_RGB[g.node_kinds[i]]) for i in here]
        assert sorted(t.text for t in entity.texts) == ["block", "ring"]
        (lines,) = entity.lines
        seg = np.array([[p.x, p.y, p.z] for p in lines.points]).reshape(-1, 2, 3)
        want = [[g.nodes[a], g.nodes[b]] for a, b in g.edges if a in here and b in here]  # the edge to the missing node is not drawn
        assert np.allclose(seg, want)
        assert cost["step"] == step and cost["valid"] == (step != 2)
        assert cost["cost"] == (None if step == 2 else pytest.approx(0.5 * step))  # JSON has no NaN: null
        assert cost["terms"] == {"object:ring-block": pytest.approx(0.1 * step), "hand:centre-block": None}


def test_views_are_not_bus_traffic_for_replay_or_info(recording):
    player = Player(ReplayConfig(file=str(recording), fast=True, wait_s=0))
    assert all(not k.startswith("/") for k in player.keys())
    sent = []
    player.run(lambda key, payload, enc: sent.append(key))
    assert len(sent) == len(messages()) and not any(k.startswith("/") for k in sent)
    inf = info(recording)
    assert inf.messages == len(messages()) and inf.views > 0 and inf.gaps == 0


def test_a_message_without_views_gets_none_and_a_bad_graph_is_refused_by_its_check():
    assert views_of("veg/robot/sim/robot/action", __import__("common.messages", fromlist=["Action"]).Action()) == []
    bad = graph(0)
    bad.node_kinds = ["anchor"]
    with pytest.raises(ValueError, match="node names"):
        bad.validate()


def test_veg_export_foxglove_adds_views_to_a_recording_without_them(tmp_path, veg):
    src = write(tmp_path / "plain.mcap", views=False, metadata={"veg.run": {"task": "push-straight"}})
    assert info(src).views == 0
    out = tmp_path / "fox.mcap"
    run = veg("export", "foxglove", str(src), str(out))
    assert run.returncode == 0, run.stderr
    assert f"{len(messages())} messages" in run.stdout
    assert read_views(out).keys() == read_views(write(tmp_path / "direct.mcap")).keys()
    inf = info(out)
    assert inf.messages == len(messages()) and inf.metadata["veg.run"] == {"task": "push-straight"}
    again = veg("export", "foxglove", str(src), str(out))
    assert again.returncode == 2 and "exists" in again.stderr  # refused before any work, the export kept
    assert info(out).views == inf.views
    not_mcap = tmp_path / "x.png"
    not_mcap.write_bytes(b"\x89PNG....")
    bad = veg("export", "foxglove", str(not_mcap), str(tmp_path / "y.mcap"))
    assert bad.returncode == 2 and "not an MCAP recording" in bad.stderr and not (tmp_path / "y.mcap").exists()
    assert json.loads(veg("info", "--json", str(out)).stdout)["views"] == inf.views


def test_compressed_colour_views_decode_to_the_frame_and_are_smaller(tmp_path):
    import cv2

    path = tmp_path / "c.mcap"
    with McapSink(path) as sink:
        for i, (key, msg) in enumerate(messages()):
            sink.write(key, encode(msg), type(msg).encoding(), 10_000 + i)
            sink.write_views(key, msg, 10_000 + i, images="png")
    views = read_views(path)
    frames = [m for k, m in messages() if k == RGBD]
    for (_, c), f in zip(views[f"/{RGBD}/color"], frames):
        assert c.format == "png" and c.frame_id == f"{RIG}/front_optical"
        assert np.array_equal(cv2.imdecode(np.frombuffer(c.data, np.uint8), cv2.IMREAD_COLOR)[..., ::-1], f.color.data)  # lossless
    _, d = views[f"/{RGBD}/depth"][0]
    assert d.encoding == "16UC1"  # depth stays exact
    with pytest.raises(ValueError, match="images 'gif'"):
        views_of(RGBD, frames[0], images="gif")
    # a rendered-looking 320x240 scene (smooth table, one block): both compressed forms are far smaller
    yy, xx = np.mgrid[0:240, 0:320]
    img = np.stack([100 + xx // 8, 120 + yy // 8, np.full_like(xx, 90)], -1).astype(np.uint8)
    img[100:140, 150:190] = (200, 40, 40)
    big = RGBDFrame(header=Header(1, "front_optical", 0), color=RawImage.of(img, "rgb8"),
                    depth=RawImage.of(np.full((240, 320), 700, np.uint16), "16UC1"),
                    calibration=CameraCalibration.pinhole(np.array([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]]), 320, 240, POSE))
    raw = len(views_of(RGBD, big)[0].data)
    assert raw > img.nbytes
    for fmt in ("png", "jpeg"):
        assert len(views_of(RGBD, big, images=fmt)[0].data) < raw / 4, fmt


def test_an_objects_mask_is_drawn_as_its_outline_filled(tmp_path):
    from common.views.convert import mask_outlines

    mask = np.zeros((24, 32), np.uint8)
    mask[5:15, 8:20] = 1  # a 12 x 10 rectangle
    mask[20:22, 0:1] = 1  # a speck of 2 px: left out
    (outline,) = mask_outlines(mask)
    assert sorted(map(tuple, outline.tolist())) == [(8, 5), (8, 14), (19, 5), (19, 14)]
    assert mask_outlines(None) == [] and mask_outlines(np.zeros((4, 4), np.uint8)) == []
    det = ObjectDetections(header=Header(1_000, "front_optical", 0), camera="front",
                           objects=[ObjectDetection(name="block", score=0.9, centroid=np.zeros(3), box=np.array([8.0, 5.0, 20.0, 15.0]), mask=mask)])
    key = f"veg/{RIG}/objects/front/detections"
    path = tmp_path / "m.mcap"
    with McapSink(path) as sink:
        sink.write(key, encode(det), ObjectDetections.encoding(), 10_000)
        sink.write_views(key, det, 10_000)
    ((_, ann),) = read_views(path)[f"/{key}/annotations"]
    filled = [p for p in ann.points if p.fill_color.a > 0]
    assert len(ann.points) == 2 and len(filled) == 1 and len(filled[0].points) == 4  # the box, and the mask's outline
