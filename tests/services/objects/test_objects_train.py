"""A tiny training run on a rendered scene, the model file, and the node's detections."""

import numpy as np
import pytest

from common.training import ModelFileError
from services.objects.config import TrainConfig
from common.graph.nodes import object_nodes
from services.objects.node import ObjectsNode
from services.objects.fitting import train_and_save
from services.objects.frames import sim_scenes
from services.objects.train import main


@pytest.fixture(scope="module")
def scenes():
    return sim_scenes("stack", 0)


@pytest.fixture(scope="module")
def tiny_model(scenes, tmp_path_factory):
    out = tmp_path_factory.mktemp("model") / "tiny.pt"
    path, stats, names = train_and_save(scenes, TrainConfig(out=str(out), steps=40, batch=4, width=4, input_scale=0.25, lr=1e-2, progress=False))
    return path, stats, names


@pytest.mark.train
def test_a_tiny_training_run_lowers_the_loss_and_saves_a_model_the_node_loads(tiny_model, scenes):
    path, stats, names = tiny_model
    first, last = stats.first_last(5)
    assert stats.steps == 40 and last < 0.8 * first
    assert names == ["obj0", "obj1"]
    node = ObjectsNode.from_file(path)
    assert node.names == names and set(node.offsets) == set(names) and all(0.0 < v < 0.05 for v in node.offsets.values())
    frame = scenes[0].frame
    frame.header.seq, frame.header.stamp_ns, frame.header.frame_id = 17, 123, "front"
    msg = node.process(frame)
    assert (msg.header.seq, msg.header.stamp_ns, msg.header.frame_id) == (17, 123, "front")
    for o in msg.objects:  # whatever the tiny model finds is well-formed and feeds the graph's object nodes
        assert np.all(np.isfinite(o.centroid)) and o.box.shape == (4,)
    graph = object_nodes(msg, masks=True)
    assert set(graph) == {o.name for o in msg.objects}


class _Fixed:
    """A detector that finds what it is told (for the node's bookkeeping)."""

    def __init__(self, names):
        self.names, self.next = names, []

    def detect(self, rgb):
        return self.next


@pytest.mark.unit
@pytest.mark.slow
def test_a_missed_object_keeps_its_last_location_flagged_stale(scenes):
    from services.objects.detector import Detection2D
    from services.objects.proposals import propose

    frame = scenes[0].frame
    props = propose(frame, scenes[0].empty)
    det = _Fixed(["a", "b"])
    node = ObjectsNode(det, {"depth_offset_m": {"a": 0.01, "b": 0.01}})
    det.next = [Detection2D(0, 0.9, props[0].mask, props[0].box.astype(float)), Detection2D(1, 0.8, props[1].mask, props[1].box.astype(float))]
    first = {o.name: o for o in node.process(frame).objects}
    assert not first["a"].stale and not first["b"].stale and first["a"].mask.sum() == props[0].area
    det.next = det.next[:1]
    second = {o.name: o for o in node.process(frame).objects}
    assert not second["a"].stale and second["b"].stale and second["b"].mask is None
    assert np.array_equal(second["b"].centroid, first["b"].centroid)
    assert object_nodes(node.process(frame))["b"].stale
    # a fresh node never saw b: absent, not stale at the origin
    fresh = ObjectsNode(det, {})
    assert [o.name for o in fresh.process(frame).objects] == ["a"]
    # replicas are the perception pipeline's: tests/common/test_perception.py::test_replicas_take_every_frame_exactly_once


@pytest.mark.train
def test_a_damaged_model_file_gives_a_clear_error(tiny_model, tmp_path):
    path, _, _ = tiny_model
    bad = tmp_path / "bad.pt"
    data = bytearray(path.read_bytes())
    bad.write_bytes(bytes(data[: len(data) - 200]))
    with pytest.raises(ModelFileError, match="bad.pt: not a readable model file"):
        ObjectsNode.from_file(bad)


@pytest.mark.unit
def test_train_cli_rejects_bad_arguments_before_work(capsys):
    for argv, text in ((["--sim", "fly"], "--sim 'fly'"), ([], "give either --scene"), (["--sim", "stack", "--steps", "0"], "at least 1"),
                       (["--scene", "a.mcap"], "OBJECTS EMPTY"), (["--scene", "nothere.mcap", "x.mcap"], "nothere.mcap: no such"),
                       (["--sim", "stack", "--names", "a", "a"], "duplicates"), (["--sim", "stack", "--detector", "maskrcnn"], "maskrcnn"),
                       (["--scene", "a.png", "plane:1,2,3"], "plane:X0,Y0,X1,Y1")):
        with pytest.raises(SystemExit) as e:
            main(argv)
        assert e.value.code == 2, argv
        assert text in capsys.readouterr().err, argv


@pytest.mark.train
def test_the_runs_detector_is_named_by_where_the_demonstration_has_its_objects(tmp_path):
    """veg imitate without --objects-model: the proposals of the demonstration's scene take the
    names of the demonstration graph's objects nearest them (not the list's order); a position
    with no object there is refused, naming it; the trained file carries those names."""
    import numpy as np

    from common import training
    from services.controller.oracle import record_groundtruth
    from services.objects import proposals as pr
    from services.objects.config import ProposalConfig, TrainConfig
    from services.objects.simscenes import training_pair
    from services.objects.for_demo import names_by_position, train_for_demonstration
    from services.sim.node import SimNode

    demo = record_groundtruth("push-straight", 0, align=False)
    start = {n: demo.plan.objects[0, i] for i, n in enumerate(demo.plan.names)}
    with SimNode() as node:
        full, empty, _, truth = training_pair(node, "push-straight", demo.seed, "demo")
    props = pr.propose(full, empty, ProposalConfig(), 0)
    names = names_by_position(props, full, start)
    assert sorted(names) == sorted(start)
    assert names_by_position(props, full, dict(reversed(list(start.items())))) == names  # the positions decide
    swapped = dict(zip(start, reversed(list(start.values()))))
    assert names_by_position(props, full, swapped) == tuple(reversed(names))
    far = {n: np.asarray(v) + [0.2, 0.0, 0.0] for n, v in start.items()}
    with pytest.raises(ValueError, match="no object found where the demonstration has"):
        names_by_position(props, full, far)
    path, _, trained = train_for_demonstration("push-straight", demo.seed, None, start, 0, demo.robot_variation(),
                                               TrainConfig(out=str(tmp_path / "m.pt"), steps=5, batch=4, progress=False))
    assert tuple(trained) == names and list(training.load_model(path).meta["names"]) == list(names)
