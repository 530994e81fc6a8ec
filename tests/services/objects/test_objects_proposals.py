"""Background subtraction on rendered scenes: every object found, named and matched across scenes.

The simulator's segmentation is evaluation truth here, never an input of the proposals.
"""

import numpy as np
import pytest

from common.messages import CameraCalibration, Header, RawImage, RGBDFrame
from services.objects import proposals as pr
from services.objects.config import ProposalConfig
from services.objects.geometry import centroid, surface_offsets
from services.objects.simscenes import task_objects, training_pair
from services.sim.node import SimNode


@pytest.fixture(scope="module")
def stack_scenes():
    with SimNode() as node:
        out = [training_pair(node, "stack", 0, rig) for rig in ("demo", "robot")]
        names = task_objects(node)
    return out, names


def _iou(a, b):
    return (a & b).sum() / max((a | b).sum(), 1)


@pytest.mark.unit
@pytest.mark.slow
def test_background_subtraction_finds_each_object_of_a_rendered_scene(stack_scenes):
    scenes, names = stack_scenes
    for full, empty, _bare, truth in scenes:
        props = pr.propose(full, empty)
        assert len(props) == len(names)  # the hand / robot is in both frames: not an object
        for n in names:
            assert max(_iou(truth.mask(n), p.mask) for p in props) > 0.95, n
        # the same frame against itself: nothing
        assert pr.propose(full, full) == []


@pytest.mark.unit
@pytest.mark.slow
def test_objects_are_named_and_matched_across_demo_and_robot_scenes(stack_scenes):
    (demo, _, _, dt), (robot, _, _, rt) = [(s[0], s[1], s[2], s[3]) for s in stack_scenes[0]]
    d_props = pr.name_proposals(pr.propose(demo, stack_scenes[0][0][1]), ("left", "right"))
    r_props = pr.match(d_props, pr.propose(robot, stack_scenes[0][1][1]), ProposalConfig().max_match_distance)
    assert [p.name for p in d_props] == ["left", "right"]
    assert sorted(p.name for p in r_props) == ["left", "right"]
    which = lambda truth, p: max(truth.bodies, key=lambda n: (truth.mask(n) & p.mask).sum())  # noqa: E731
    for p in d_props:
        q = next(q for q in r_props if q.name == p.name)
        assert which(dt, p) == which(rt, q)  # one name, the same simulated object on both sides
    # swapping the robot scene's histograms swaps the names: the match is by appearance
    a, b = pr.propose(robot, stack_scenes[0][1][1])
    a.histogram, b.histogram = b.histogram, a.histogram
    swapped = {q.name: q for q in pr.match(d_props, [a, b], 1.0)}
    for p in r_props:
        assert not np.array_equal(swapped[p.name].mask, p.mask)


@pytest.mark.unit
@pytest.mark.slow
def test_centroids_from_median_depth_with_the_surface_offset(stack_scenes):
    scenes, names = stack_scenes
    named = []
    for full, empty, _bare, truth in scenes:
        props = pr.propose(full, empty)
        for p in props:
            p.name = max(truth.bodies, key=lambda n: (truth.mask(n) & p.mask).sum())
        named.append((full, props, truth))
    offsets = surface_offsets([(f, p) for f, p, _ in named], names)
    for full, props, truth in named:
        c = full.calibration
        for p in props:
            raw = centroid(p.mask, full.depth_m(), c.K, c.pose)
            fixed = centroid(p.mask, full.depth_m(), c.K, c.pose, offsets[p.name])
            assert np.linalg.norm(fixed - truth.centres[p.name]) < 0.006
            assert np.linalg.norm(raw - truth.centres[p.name]) > np.linalg.norm(fixed - truth.centres[p.name])
        # invalid depth (0) inside the mask is ignored; all invalid: no centroid
        d = full.depth_m().copy()
        d[props[0].mask] = 0
        assert centroid(props[0].mask, d, c.K, c.pose) is None


def _flat(color, depth_mm):
    h, w = depth_mm.shape
    K = np.array([[100.0, 0, w / 2], [0, 100.0, h / 2], [0, 0, 1]])
    return RGBDFrame(header=Header(), color=RawImage.of(color, "rgb8"), depth=RawImage.of(depth_mm, "16UC1"),
                     calibration=CameraCalibration.pinhole(K, w, h))


@pytest.mark.unit
def test_touching_objects_come_out_as_one_proposal_and_small_holes_are_filled():
    empty = _flat(np.full((60, 80, 3), 128, np.uint8), np.full((60, 80), 1000, np.uint16))
    c, d = empty.color.data.copy(), empty.depth.data.copy()
    c[10:30, 10:30] = (250, 200, 0)
    c[10:30, 30:50] = (120, 40, 160)  # touches the first
    c[40:55, 60:75] = (20, 150, 40)
    c[45:48, 65:68] = 128  # a small background-coloured hole, flat depth: filled
    d[10:30, 10:50] = 960
    props = pr.propose(_flat(c, d), empty, ProposalConfig(min_area=20))
    assert len(props) == 2
    # (the 3x3 opening rounds off the four corners of each square)
    assert 796 <= props[0].area <= 800 and 221 <= props[1].area <= 225 and props[1].mask[45:48, 65:68].all()
    # depth alone finds an object of the table's colour
    c2, d2 = empty.color.data.copy(), empty.depth.data.copy()
    d2[20:40, 20:40] = 980
    (p,) = pr.propose(_flat(c2, d2), empty, ProposalConfig(min_area=20))
    assert 396 <= p.area <= 400 and p.box.tolist() == [20, 20, 39, 39]
    # invalid depth (0) in the frame is no change
    d3 = empty.depth.data.copy()
    d3[:10] = 0
    assert pr.propose(_flat(empty.color.data.copy(), d3), empty) == []


@pytest.mark.unit
@pytest.mark.slow
def test_without_an_empty_picture_the_table_plane_gives_the_foreground():
    from services.objects.plane import plane_foreground

    h, w = 120, 160
    K = np.array([[120.0, 0, w / 2], [0, 120.0, h / 2], [0, 0, 1]])
    vs, us = np.mgrid[0:h, 0:w].astype(float)
    # a table plane tilted towards the camera: depth grows towards the top of the image
    depth = 1.0 + 0.004 * (h - vs)
    box = (slice(50, 70), slice(60, 90))
    depth[box] -= 0.05  # a 5 cm object standing on it
    depth[5:10, 5:10] = 0  # no reading
    color = np.full((h, w, 3), 150, np.uint8)
    color[box] = (200, 40, 40)
    frame = _flat(color, (depth * 1000).astype(np.uint16))
    frame.calibration.K = K
    fg, background = plane_foreground(frame)
    assert fg[box].mean() > 0.9 and fg.sum() < 1.1 * 600
    assert np.abs(background[box].astype(int) - 150).max() < 40  # the object inpainted away


@pytest.mark.unit
def test_grabcut_refinement_trims_a_loose_proposal_to_the_object():
    rng = np.random.default_rng(0)
    rgb = rng.integers(100, 140, size=(60, 80, 3)).astype(np.uint8)
    rgb[20:40, 30:50] = (230, 200, 20)
    loose = np.zeros((60, 80), bool)
    loose[16:44, 26:54] = True  # 4 px of table around the object
    out = pr.grabcut(rgb, loose)
    obj = np.zeros_like(loose)
    obj[20:40, 30:50] = True
    assert (out & obj).sum() / (out | obj).sum() > 0.9 > (loose & obj).sum() / (loose | obj).sum()
