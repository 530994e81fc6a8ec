"""The stacking tasks' gripper from the demonstration (the paper's behavioural cloning of the
gripper): the default schedule is the demonstration's open/close sequence resampled to the
episode; ``--gripper-schedule`` overrides it; a demonstration without one is refused by name."""

from __future__ import annotations

import numpy as np
import pytest

from services.controller.prepare import resolve_gripper
from services.controller.run_config import RunConfig
from services.controller.node import rollout
from services.controller.policy import LinearGaussianPolicy
from common.graph import demo_graph as dg
from common.graph.config import GraphConfig
from common.graph.demo import ImitationDemo

pytestmark = pytest.mark.unit


def parsed_demo(path, task="stack", aperture=None, frames=31, step_s=0.4):
    """A veg demo parse file of ``task``: object "a" moves; the hand closed from 2.4 s to 10 s
    (frames 6..24 of 31 at 0.4 s)."""
    stamps = np.arange(frames) * step_s
    objects = np.tile([[0.0, 0.0, 0.02], [0.2, 0.0, 0.01]], (frames, 1, 1))
    objects[:, 0, 0] += np.clip((stamps - 2.4) / 4.8, 0, 1) * 0.2
    hand = np.stack([objects[:, 0] + [-0.03, -0.01, 0], objects[:, 0] + [-0.03, 0.01, 0], objects[:, 0] + [-0.03, 0, 0.09]], axis=1)
    closed = (stamps >= 2.4 - 1e-9) & (stamps < 10.0 - 1e-9)
    ap = np.where(closed, 0.07, 0.09) if aperture is None else aperture
    events = [(6, "grasp"), (25, "release")]
    g = dg.build(("a", "b"), stamps, objects, np.zeros((frames, 2), bool), hand, ap, closed, events,
                    {"perception": "learned", "task": task, "source": "x.mcap"}, GraphConfig())
    return ImitationDemo.from_frames(g).save(path)


class Recorder:
    """A rollout env that keeps the commands it is sent."""

    def __init__(self, dx: int = 3):
        self.dx, self.sent = dx, []

    def reset(self, seed):
        return np.zeros(self.dx)

    def step(self, u):
        self.sent.append(np.array(u))
        return np.zeros(self.dx)


def commands(override: np.ndarray) -> np.ndarray:
    """The gripper command the controller sends per step under ``override`` (policy: gripper 0.5)."""
    T = override.shape[0]
    pol = LinearGaussianPolicy.from_cov(np.zeros((T, 4, 3)), np.tile([0.0, 0.0, 0.0, 0.5], (T, 1)), np.tile(np.eye(4) * 1e-6, (T, 1, 1)))
    env = Recorder()
    _, U, _ = rollout(env, pol, 0, np.zeros((T, 4)), override)
    assert np.allclose(np.stack(env.sent), U)  # what the simulator got
    return U[:, 3]


def test_the_controller_commands_the_demonstrations_gripper_by_default(tmp_path):
    demo = parsed_demo(tmp_path / "stack.npz")
    plan = resolve_gripper(RunConfig(task="stack", demo=str(demo)))
    assert plan.source == "demonstration"
    # closed in frames 6..24 of 31; the plan puts step k at frame k * 30 / 29 and action k takes
    # step k + 1's state: actions 5 (frame 6.2) .. 22 (frame 23.8 -> 24) closed
    assert plan.text == "open*5,closed*18,open*7"
    u = commands(plan.override)
    assert u[:5].tolist() == [1.0] * 5 and u[5:23].tolist() == [0.0] * 18 and u[23:].tolist() == [1.0] * 7
    # the same demonstration recorded at twice the rate gives the same commands (resampled by time)
    fine = parsed_demo(tmp_path / "fine.npz", frames=61, step_s=0.2)
    assert resolve_gripper(RunConfig(task="stack", demo=str(fine))).text == plan.text


def test_the_flag_overrides_the_demonstration(tmp_path):
    demo = parsed_demo(tmp_path / "stack.npz")
    plan = resolve_gripper(RunConfig(task="stack", demo=str(demo), gripper_schedule="open*10,closed*20"))
    assert plan.source == "--gripper-schedule" and plan.text == "open*10,closed*20"
    u = commands(plan.override)
    assert u[:10].tolist() == [1.0] * 10 and u[10:].tolist() == [0.0] * 20


def test_a_demonstration_without_a_gripper_sequence_is_refused_by_name(tmp_path, veg):
    never = parsed_demo(tmp_path / "blind.npz", aperture=np.full(31, np.nan))  # the hands service measured nothing
    with pytest.raises(ValueError, match="no gripper sequence.*no thumb-index aperture.*--gripper-schedule"):
        resolve_gripper(RunConfig(task="stack", demo=str(never)))
    # the flag is the way out
    assert resolve_gripper(RunConfig(task="stack", demo=str(never), gripper_schedule="open*30")).source == "--gripper-schedule"
    # before any work, exit 2, naming the file
    r = veg("controller", "--task", "stack", "--demo", str(never))
    assert r.returncode == 2 and "blind.npz" in r.stderr and "no gripper sequence" in r.stderr
    # a plan only (what the ground-truth recording writes) holds no frames, so no gripper sequence
    from dataclasses import replace

    d = ImitationDemo.load(parsed_demo(tmp_path / "p.npz"))
    other = replace(d, frames=None).save(tmp_path / "plan-only.npz")
    with pytest.raises(ValueError, match="holds no frames of it"):
        resolve_gripper(RunConfig(task="stack", demo=str(other)))
    # registered onto a robot scene and saved (what veg imitate runs on), the frames and their sequence stay
    turned, _ = d.registered({n: d.plan.objects[0, i] + [0.01, 0.0, 0.0] for i, n in enumerate(d.plan.names)}, "learned")
    assert resolve_gripper(RunConfig(task="stack", demo=str(turned.save(tmp_path / "registered.npz")))).source == "demonstration"


def test_tasks_without_a_gripper_action_get_no_schedule(tmp_path):
    demo = parsed_demo(tmp_path / "push.npz", task="push-straight")
    plan = resolve_gripper(RunConfig(task="push-straight", demo=str(demo)))
    assert plan.override is None and plan.source is None
    assert resolve_gripper(RunConfig(task="stack", cost="stand-in")).source is None  # no demonstration: the policy's


def test_the_final_object_error_of_a_demo_whose_anchor_is_not_its_first_object(tmp_path):
    # stack's parsed objects are sorted (purple_ring, yellow_octagon) and the anchor is the second:
    # the last step's anchor was looked up by its object index in the layout's anchor list
    # (one entry) - an IndexError that ended every stack run on the graph cost at its first execution
    from dataclasses import replace

    from common.graph.cloning import final_object_error
    from common.graph.demo import ImitationDemo
    from common.robot_features import ROBOT_DIM

    d = ImitationDemo.load(parsed_demo(tmp_path / "stack.npz"))
    assert d.plan.anchors[-1].tolist() == [True, False] and d.layout.anchors == ("a",)
    # swap the names' order: the anchor ("a") is now the second object
    plan = replace(d.plan, names=d.plan.names[::-1], objects=d.plan.objects[:, ::-1], anchors=d.plan.anchors[:, ::-1])
    x = np.zeros(ROBOT_DIM + d.layout.dim)
    assert np.isfinite(final_object_error(d.layout, plan, x))
