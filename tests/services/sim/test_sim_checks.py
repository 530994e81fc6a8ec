"""The success checks (services/sim/checks.py) say what a person watching would say.

Each cheat is played by the demonstrator hand with a replaced script (deterministic, about a
second each) and asserted to fail, with the clause that catches it; most reach the goal, so
the end state alone would pass them (shown alongside). Correct executions that are borderline
(a block a little off centre, fully supported) are asserted to pass, and so is the
demonstrator's own execution of every task over seeds 0-9 and the benches' variations.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.tasks import TASKS
from services.sim import demos
from services.sim import checks as ck
from services.sim import objects as obj
from services.sim import tasks as tk
from services.sim.demos import HOVER_Z, MAX_APERTURE, MIN_APERTURE, _wp
from services.sim.node import SimNode


def play(node: SimNode, task: str, seed: int, script) -> None:
    node.reset(task, seed, rig="demo", script=script)
    while not node.done:
        node.demo_step()


def first(scene) -> demos.Waypoint:
    """The task's own first waypoint (where the hand is built)."""
    return demos.hand_script(scene, scene_cfg(scene))[0]


def scene_cfg(scene):
    from services.sim.config import SceneConfig

    return SceneConfig()


def old_push_check(node: SimNode) -> bool:
    """The end state alone: the block within 1 cm of the goal."""
    block = node.object_poses()[node.scene.roles["block"]]
    return bool(np.linalg.norm(block[:2] - node._goal[:2]) <= ck.PUSH_TOLERANCE)


def carry_script(scene) -> list[demos.Waypoint]:
    """Pinch the block, lift it, carry it through the air to the goal, put it down, let go."""
    o = scene.start_xy["block"]
    g = tk.push_path(scene.task, o, scene.start_xy["ring"])[-1]
    y = demos.pinch_yaw(scene.start_yaw["block"], 0.0, 8)
    z = demos._grip_z(tk.block_geometry("octagon"))
    w0 = first(scene)
    return [w0, _wp(4, o, HOVER_Z, y, MAX_APERTURE), _wp(8, o, z, y, MAX_APERTURE), _wp(10, o, z, y, MIN_APERTURE),
            _wp(12, o, z, y, MIN_APERTURE), _wp(14, o, 0.07, y, MIN_APERTURE), _wp(21, g, 0.07, y, MIN_APERTURE),
            _wp(24, g, z + 0.002, y, MIN_APERTURE), _wp(25, g, z + 0.002, y, MIN_APERTURE),
            _wp(27, g, z + 0.002, y, MAX_APERTURE), _wp(30, g, HOVER_Z, y, MAX_APERTURE)]


@pytest.mark.unit
@pytest.mark.slow
@pytest.mark.parametrize("task", ["push-straight", "push-straight-grasped"])
def test_carrying_the_block_through_the_air_is_not_a_push(node: SimNode, task: str) -> None:
    play(node, task, 0, carry_script)
    h = node.history
    assert old_push_check(node), "the cheat should reach the goal (else it proves nothing)"
    assert h.max_lift > 0.03  # carried, not slid
    assert not node.success()


def detour_script(scene) -> list[demos.Waypoint]:
    """Push the block to the goal along a dog-leg 6 cm off the straight line."""
    o = scene.start_xy["block"]
    g = tk.push_path(scene.task, o, scene.start_xy["ring"])[-1]
    u = (g - o) / np.linalg.norm(g - o)
    k = o + 0.4 * (g - o) + 0.06 * np.array([-u[1], u[0]])
    w = demos.push_script(scene, scene_cfg(scene), 30, [o, k, g])
    return [first(scene)] + w[1:]


@pytest.mark.unit
@pytest.mark.slow
def test_a_detour_is_not_a_straight_push(node: SimNode) -> None:
    play(node, "push-straight", 0, detour_script)
    assert old_push_check(node)
    assert node.history.max_path_distance > 0.04
    assert not node.success()


def diagonal_script(scene) -> list[demos.Waypoint]:
    """push-direction-change done as one straight push from the start to the final goal."""
    o = scene.start_xy["block"]
    g = tk.push_path(scene.task, o, scene.start_xy["ring"])[-1]
    w = demos.push_script(scene, scene_cfg(scene), 30, [o, g])
    return [first(scene)] + w[1:]


@pytest.mark.unit
@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
def test_a_diagonal_push_misses_the_turn(node: SimNode, seed: int) -> None:
    play(node, "push-direction-change", seed, diagonal_script)
    h = node.history
    assert old_push_check(node)
    assert h.corner_closest[0] > 0.03  # never near the turning point
    assert not node.success()


def upright_lowering_script(scene) -> list[demos.Waypoint]:
    """Carry the upright can over the mug and lower it in, never tilting it."""
    w0 = first(scene)
    m = scene.start_xy["mug"]
    ap = w0.aperture - 0.01
    geo = demos.obj.CAN_GEOMETRY["can"]
    zc = demos.obj.MUG.height + geo.height - 0.03 + 0.015
    zin = geo.height - 0.03 + 0.025  # can bottom 2.5 cm above the table, inside the mug
    c = np.array(w0.pos[:2])
    return [w0, _wp(1, c, w0.pos[2], 0.0, ap), _wp(5, c, zc, 0.0, ap), _wp(10, m, zc, 0.0, ap),
            _wp(14, m, zin, 0.0, ap), _wp(20, m, zin, 0.0, ap)]


@pytest.mark.unit
@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
def test_lowering_the_upright_can_into_the_mug_is_not_pouring(node: SimNode, seed: int) -> None:
    play(node, "pour", seed, upright_lowering_script)
    assert node.spheres_in_mug().mean() > 0.5  # the old check: passes
    assert node.history.max_can_tilt < 0.3
    assert node.spheres_poured().mean() == 0.0
    assert not node.success()


@pytest.mark.unit
@pytest.mark.slow
def test_spilling_beside_the_mug_counts_nothing(node: SimNode) -> None:
    """A real pour 15 cm beside the mug: tilted, spheres out of the can, none in the mug."""
    def beside(scene):
        w = demos.hand_script(scene, scene_cfg(scene))
        shift = np.array([0.0, 0.15, 0.0])
        return [w[0]] + [demos.Waypoint(x.t, tuple(np.asarray(x.pos) + (shift if x.t >= 5 else 0)), x.yaw, x.tilt, x.aperture)
                         for x in w[1:]]

    play(node, "pour", 0, beside)
    assert node.history.max_can_tilt > ck.POUR_MIN_TILT
    assert node.spheres_poured().mean() < 0.2 and not node.success()


# --- the checks' logic on synthetic histories (sub-second) --------------------------------------

UP = np.array([0.0, 0.0, 1.0])


def _history(task: str, pts, ring=(0.2, 0.0)):
    """A block pushed from behind through ``pts`` (x, y[, lift])."""
    path = tk.push_path(task, np.array([0.0, 0.0]), np.array(ring))
    h = ck.History(task, path, np.array(ring))
    for p in pts:
        pos = np.array([p[0], p[1], 0.02 + (p[2] if len(p) > 2 else 0.0)])
        behind = pos - 0.03 * np.array([*h.legs[h.leg], 0.0])
        h.observe(block_pos=pos, block_h=0.04, ring_pos=np.array([*ring, 0.01]), ring_up=UP, contacts=behind[None])
    return h, path


def _push(task, end, goal, h, up=UP, speed=0.0, held=False):
    return ck.push_verdict(task, np.array(end), up, speed, held, goal, h)


@pytest.mark.unit
def test_history_straight_push_passes_and_deviations_fail() -> None:
    line = [(x, 0.0) for x in np.linspace(0, 0.105, 40)]
    h, path = _history("push-straight", line)
    assert _push("push-straight", [0.105, 0.0, 0.02], path[-1], h)
    h, path = _history("push-straight", [(x, 0.04 * math.sin(math.pi * x / 0.105)) for x in np.linspace(0, 0.105, 40)])
    assert not _push("push-straight", [0.105, 0.0, 0.02], path[-1], h)  # bowed 4 cm off the line
    h, path = _history("push-straight", [(x, 0.0, 0.02 if 0.03 < x < 0.08 else 0.0) for x in np.linspace(0, 0.105, 40)])
    assert not _push("push-straight", [0.105, 0.0, 0.02], path[-1], h)  # lifted on the way
    h, path = _history("push-straight", line)
    v = _push("push-straight", [0.105, 0.0, 0.02], path[-1], h, up=np.array([1.0, 0.0, 0.0]))
    assert not v and any("tilted" in f for f in v.failed)
    v = _push("push-straight", [0.105, 0.0, 0.02], path[-1], h, speed=0.05)
    assert not v and any("still moving" in f for f in v.failed)


@pytest.mark.unit
def test_carried_3_5_mm_high_is_not_resting_on_the_table() -> None:
    """The issue's carry: 3.3-4.5 mm in the air passed the old 5 mm bound; 1.5 mm is the limit."""
    for lift, ok in ((0.0035, False), (0.001, True)):
        h, path = _history("push-straight", [(x, 0.0, lift if 0.02 < x < 0.09 else 0.0) for x in np.linspace(0, 0.105, 40)])
        v = _push("push-straight", [0.105, 0.0, 0.02], path[-1], h)
        assert bool(v) is ok, v.failed


def _l_path():
    """push-direction-change's path from the origin to a ring at (0.1, -0.2), sampled along both legs."""
    ring = (0.1, -0.2)
    o, k, g = tk.push_path("push-direction-change", np.zeros(2), np.array(ring))
    return ring, (o, k, g), [o + f * (k - o) for f in np.linspace(0, 1, 20)] + [k + f * (g - k) for f in np.linspace(0, 1, 20)]


@pytest.mark.unit
def test_a_push_must_come_from_behind_on_every_leg_and_never_grasp() -> None:
    ring, (o, k, g), legs = _l_path()
    h, _ = _history("push-direction-change", legs, ring)
    assert h.pushed_from_behind == [True, True] and _push("push-direction-change", [*g, 0.02], g, h)
    # One contact side all the way (the first leg's): no second side after the turn.
    h2 = ck.History("push-direction-change", [o, k, g], np.array(ring))
    for q in legs:
        h2.observe(block_pos=np.array([*q, 0.02]), block_h=0.04, contacts=np.array([[q[0] - 0.03, q[1], 0.02]]))
    v = _push("push-direction-change", [*g, 0.02], g, h2)
    assert h2.pushed_from_behind == [True, False] and not v
    h3, _ = _history("push-direction-change", legs, ring)
    h3.observe(block_pos=np.array([*g, 0.02]), block_h=0.04, block_held=True)
    v = _push("push-direction-change", [*g, 0.02], g, h3)
    assert not v and any("closed on the block" in f for f in v.failed)
    # push-straight-grasped is held by the demonstrator (and pushed by the robot's closed gripper).
    h4, path = _history("push-straight-grasped", [(x, 0.0) for x in np.linspace(0, 0.105, 40)])
    h4.observe(block_pos=np.array([0.105, 0.0, 0.02]), block_h=0.04, block_held=True)
    assert _push("push-straight-grasped", [0.105, 0.0, 0.02], path[-1], h4)
    assert not _push("push-straight-grasped", [0.105, 0.0, 0.02], path[-1], h4, held=True)  # still held at the end


@pytest.mark.unit
def test_history_turning_point_must_come_first() -> None:
    ring, (o, k, g), legs = _l_path()
    h, path = _history("push-direction-change", legs, ring)
    assert h.corners_passed and _push("push-direction-change", [*g, 0.02], g, h)
    # Reach the goal first, then visit the corner and come back: the order is wrong.
    back = legs[:8] + [g] + [k] + [g]
    h, _ = _history("push-direction-change", back, ring)
    assert not h.corners_passed


def _stack(block_pos, up=UP, h=None, touched=False, on_ring=True, speed=0.0, release=0.003, ring=(0.1, 0.0)):
    if h is None:
        h = ck.History("stack", None, np.array(ring))
        held = np.array([*np.asarray(block_pos)[:2], obj.RING.height + 0.02 + release])
        h.observe(block_pos=held, block_h=0.04, ring_pos=np.array([*ring, 0.01]), ring_up=UP, block_held=True)
    return ck.stack_verdict(np.array(block_pos), up, 0.04, np.array([*ring, 0.01]), speed, touched, on_ring, h)


@pytest.mark.unit
def test_stack_placed_flat_on_the_ring_passes_and_each_clause_fails_alone() -> None:
    top = obj.RING.height + 0.02
    assert _stack([0.1, 0.0, top])
    assert _stack([0.13, 0.0, top])  # 3 cm off centre, flat and supported (failed the hole-radius test)
    wedged = np.array([0.0, math.sin(math.radians(12)), math.cos(math.radians(12))])
    v = _stack([0.1, 0.0, top], up=wedged)  # wedged at 12 deg (passed the old 14 deg)
    assert not v and any("tilted 12.0" in f for f in v.failed)
    v = _stack([0.1, 0.0, top], release=0.07)  # let go 7 cm up, landed flat
    assert not v and any("dropped" in f for f in v.failed)
    assert not _stack([0.1, 0.0, top], touched=True)
    assert not _stack([0.1, 0.0, top], on_ring=False)
    assert not _stack([0.16, 0.0, top])  # centre beyond the ring's top
    assert not _stack([0.1, 0.0, top + 0.008])  # not resting on it
    assert not _stack([0.1, 0.0, top], speed=0.05)
    never = ck.History("stack", None, np.array([0.1, 0.0]))
    v = _stack([0.1, 0.0, top], h=never)
    assert not v and "the block was never picked up" in v.failed


@pytest.mark.unit
def test_history_ring_moved_or_tipped_fails_stack_and_push() -> None:
    h = ck.History("stack", None, np.array([0.1, 0.0]))
    h.observe(ring_pos=np.array([0.1, 0.0, 0.01]), ring_up=UP)
    assert h.ring_stayed
    h.observe(ring_pos=np.array([0.13, 0.0, 0.01]), ring_up=UP)  # dragged 3 cm
    assert not h.ring_stayed
    h = ck.History("stack", None, np.array([0.1, 0.0]))
    h.observe(ring_up=np.array([0.0, math.sin(0.4), math.cos(0.4)]))
    assert not h.ring_stayed


@pytest.mark.unit
def test_pour_counts_only_spheres_out_of_the_can_at_rest() -> None:
    in_mug = np.array([1, 1, 1, 1, 0], bool)
    in_can = np.array([1, 1, 0, 0, 0], bool)
    speed = np.array([0.0, 0.0, 0.0, 0.3, 0.0])
    assert ck.poured(in_mug, in_can, speed).tolist() == [False, False, True, False, False]
    h = ck.History("pour", None, None, np.array([0.0, 0.0]))
    assert not ck.pour_verdict(np.ones(12, bool), h)  # never tilted
    h.observe(can_up=np.array([math.sin(2.0), 0.0, math.cos(2.0)]), mug_pos=np.zeros(3), mug_up=UP)
    assert ck.pour_verdict(np.ones(12, bool), h)
    assert ck.pour_verdict(np.arange(12) < 10, h)  # 10 of 12: nearly every sphere
    v = ck.pour_verdict(np.arange(12) < 7, h)  # 5 of 12 spilled: passed "more than half"
    assert not v and "7 of 12 spheres rest in the mug (at least 10)" in v.failed
    h.observe(mug_pos=np.array([0.03, 0.0, 0.0]), mug_up=UP)  # the mug pushed 3 cm
    assert not ck.pour_verdict(np.ones(12, bool), h)


@pytest.mark.unit
def test_spheres_in_a_lying_mug_are_not_counted() -> None:
    import pybullet as p

    inside = np.array([[0.0, 0.0, -0.02], [0.01, 0.0, 0.0]])  # in the cup's own frame: inside it
    upright = np.array(p.getQuaternionFromEuler([0, 0, 0]))
    lying = np.array(p.getQuaternionFromEuler([math.pi / 2, 0, 0]))
    R = np.asarray(p.getMatrixFromQuaternion(lying)).reshape(3, 3)
    assert ck.spheres_in_container(inside, np.zeros(3), upright, obj.MUG, ck.MUG_UPRIGHT_COS).all()
    assert ck.spheres_in_container(inside @ R.T, np.zeros(3), lying, obj.MUG).all()  # the old test: counted
    assert not ck.spheres_in_container(inside @ R.T, np.zeros(3), lying, obj.MUG, ck.MUG_UPRIGHT_COS).any()


# --- round two: cheats and borderline executions, played by the demonstrator hand --------------

def verdict(node: SimNode, task: str, seed: int, script, variation=None) -> ck.Verdict:
    node.reset(task, seed, variation, rig="demo", script=script)
    while not node.done:
        node.demo_step()
    return node.verdict()


def caught(v: ck.Verdict, words: str) -> bool:
    return not v.success and any(words in f for f in v.failed)


def pinch_carry(height: float, let_go: bool = True, drop: bool = False):
    """Pinch the block and take it along the task's path ``height`` above where it rests (0: slid
    in the grasp), set it down at the goal (or ``drop`` it there from that height), then open
    (``let_go``) or keep holding it."""
    def script(scene):
        path = tk.push_path(scene.task, scene.start_xy["block"], scene.start_xy["ring"])
        o, legs = path[0], path[1:]
        y = demos.pinch_yaw(scene.start_yaw["block"], 0.0, 8)
        z = demos._grip_z(tk.block_geometry("octagon"))
        w = [first(scene), _wp(4, o, HOVER_Z, y, MAX_APERTURE), _wp(8, o, z, y, MAX_APERTURE),
             _wp(10, o, z, y, MIN_APERTURE), _wp(11, o, z, y, MIN_APERTURE), _wp(12, o, z + height, y, MIN_APERTURE)]
        t = 12
        for q in legs:
            t += 12 // len(legs)
            w.append(_wp(t, q, z + height, y, MIN_APERTURE))
        g = legs[-1]
        if drop:
            return w + [_wp(t + 1, g, z + height, y, MAX_APERTURE), _wp(30, g, HOVER_Z, y, MAX_APERTURE)]
        w += [_wp(t + 1, g, z, y, MIN_APERTURE), _wp(t + 2, g, z, y, MIN_APERTURE)]
        if let_go:
            return w + [_wp(t + 4, g, z, y, MAX_APERTURE), _wp(30, g, HOVER_Z, y, MAX_APERTURE)]
        return w + [_wp(30, g, z, y, MIN_APERTURE)]
    return script


@pytest.mark.unit
@pytest.mark.slow
@pytest.mark.parametrize("task", ["push-straight", "push-straight-grasped", "push-direction-change"])
def test_carried_3_5_mm_above_the_table_fails_every_push(node: SimNode, task: str) -> None:
    v = verdict(node, task, 0, pinch_carry(0.0035))
    assert old_push_check(node) and 0.0025 < node.history.max_lift < 0.006
    assert caught(v, "left the table"), v.failed


@pytest.mark.unit
@pytest.mark.slow
@pytest.mark.parametrize("task", ["push-straight", "push-direction-change"])
def test_sliding_the_block_in_a_grasp_is_not_a_push(node: SimNode, task: str) -> None:
    """Slid along the path (round the corner) in one pinch, never lifted: it reaches the goal on
    the table, let go; only "a push never grasps" (and, round the turn, no second side) says no."""
    v = verdict(node, task, 0, pinch_carry(0.0))
    assert old_push_check(node) and node.history.max_lift <= ck.LIFT_TOLERANCE
    assert caught(v, "closed on the block"), v.failed


@pytest.mark.unit
@pytest.mark.slow
def test_the_grasped_push_done_as_the_demonstrator_does_it_passes_but_not_if_never_let_go(node: SimNode) -> None:
    assert verdict(node, "push-straight-grasped", 1, pinch_carry(0.0))
    v = verdict(node, "push-straight-grasped", 1, pinch_carry(0.0, let_go=False))
    assert old_push_check(node) and caught(v, "still held at the end"), v.failed


def grab_at_goal(scene):
    """push-straight pushed as shown, then the hand rises, turns, comes down round the block at the
    goal and closes on it: the block ends there, held."""
    w = [x for x in demos.hand_script(scene, scene_cfg(scene)) if x.t <= 24]
    g = tk.push_path(scene.task, scene.start_xy["block"], scene.start_xy["ring"])[-1]
    y = demos.pinch_yaw(scene.start_yaw["block"], 0.0, 8)
    z = demos._grip_z(tk.block_geometry("octagon"))
    last = w[-1]
    return w + [demos.Waypoint(25, (last.pos[0], last.pos[1], HOVER_Z), last.yaw, 0.0, last.aperture), _wp(26, g, HOVER_Z, y, MAX_APERTURE),
                _wp(27.5, g, z, y, MAX_APERTURE), _wp(28.5, g, z, y, MIN_APERTURE), _wp(30, g, z, y, MIN_APERTURE)]


def first_leg_then_pinch(scene):
    """push-direction-change: the first leg pushed as shown, the second slid in a pinch."""
    w = [x for x in demos.hand_script(scene, scene_cfg(scene)) if x.t <= 13]
    _, k, g = tk.push_path(scene.task, scene.start_xy["block"], scene.start_xy["ring"])
    y = demos.pinch_yaw(scene.start_yaw["block"], 0.0, 8)
    z = demos._grip_z(tk.block_geometry("octagon"))
    back = np.asarray(w[-1].pos[:2]) - np.array([0.03, 0.0])
    return w + [_wp(14, back, 0.08, w[-1].yaw, w[-1].aperture), _wp(16, k, 0.08, y, MAX_APERTURE), _wp(18, k, z, y, MAX_APERTURE),
                _wp(20, k, z, y, MIN_APERTURE), _wp(27, g, z, y, MIN_APERTURE), _wp(28, g, z, y, MAX_APERTURE), _wp(30, g, HOVER_Z, y, MAX_APERTURE)]


def lifted_at_the_end(scene):
    """push-straight-grasped slid to the goal in the pinch, then lifted 3 cm and held there."""
    w = pinch_carry(0.0, let_go=False)(scene)
    g, last = np.asarray(w[-1].pos, float), w[-1]
    return [x for x in w if x.t < 26] + [demos.Waypoint(28, (g[0], g[1], g[2] + 0.03), last.yaw, 0.0, MIN_APERTURE),
                                         demos.Waypoint(30, (g[0], g[1], g[2] + 0.03), last.yaw, 0.0, MIN_APERTURE)]


def hop(scene):
    """push-straight-grasped slid in the pinch, but lifted 1 cm over the middle of the line."""
    o, g = tk.push_path(scene.task, scene.start_xy["block"], scene.start_xy["ring"])
    y = demos.pinch_yaw(scene.start_yaw["block"], 0.0, 8)
    z = demos._grip_z(tk.block_geometry("octagon"))
    a, b = o + 0.35 * (g - o), o + 0.65 * (g - o)
    return [first(scene), _wp(4, o, HOVER_Z, y, MAX_APERTURE), _wp(8, o, z, y, MAX_APERTURE), _wp(10, o, z, y, MIN_APERTURE),
            _wp(14, a, z, y, MIN_APERTURE), _wp(16, a, z + 0.01, y, MIN_APERTURE), _wp(18, b, z + 0.01, y, MIN_APERTURE),
            _wp(20, b, z, y, MIN_APERTURE), _wp(24, g, z, y, MIN_APERTURE), _wp(26, g, z, y, MAX_APERTURE), _wp(30, g, HOVER_Z, y, MAX_APERTURE)]


@pytest.mark.unit
@pytest.mark.slow
@pytest.mark.parametrize("task, cheat, clause", [
    ("push-straight", grab_at_goal, "still held at the end"),
    ("push-straight", pinch_carry(0.02, drop=True), "left the table"),  # carried 2 cm up and dropped onto the goal
    ("push-direction-change", first_leg_then_pinch, "closed on the block"),
    ("push-direction-change", pinch_carry(0.02, drop=True), "left the table"),
    ("push-straight-grasped", pinch_carry(0.02, drop=True), "left the table"),
    ("push-straight-grasped", hop, "left the table"),
    ("push-straight-grasped", lifted_at_the_end, "still held at the end"),
], ids=["grab-at-goal", "drop-on-goal", "first-leg-then-pinch", "drop-round-the-corner", "grasped-drop-on-goal", "grasped-hop",
        "grasped-lifted-at-the-end"])
def test_more_push_cheats_reach_the_goal_and_fail(node: SimNode, task: str, cheat, clause: str) -> None:
    v = verdict(node, task, 0, cheat)
    assert old_push_check(node) and caught(v, clause), v.failed


def stack_script(offset=(0.0, 0.0), above: float = 0.0, hold: bool = False, shove_ring: float = 0.0, block: str = "octagon"):
    """The demonstrator's stack with the block set down ``offset`` from the ring's centre,
    ``above`` higher (let go there), held to the end, or followed by a shove of the ring."""
    def script(scene):
        geo = tk.block_geometry(block)
        o, r = scene.start_xy["block"], scene.start_xy["ring"] + np.asarray(offset)
        y = demos.pinch_yaw(scene.start_yaw.get("block", 0.0), 0.0, 8 if block == "octagon" else 4)
        z = demos._grip_z(geo)
        lift, place = obj.RING.height + z + 0.05 + above, obj.RING.height + z + 0.003 + above
        w = [_wp(0, o, 0.15, y, MAX_APERTURE), _wp(5, o, z, y, MAX_APERTURE), _wp(8, o, z, y, MIN_APERTURE),
             _wp(10, o, z, y, MIN_APERTURE), _wp(13, o, lift, y, MIN_APERTURE), _wp(19, r, lift, y, MIN_APERTURE),
             _wp(22, r, place, y, MIN_APERTURE), _wp(23, r, place, y, MIN_APERTURE)]
        if hold:
            return w + [_wp(30, r, place, y, MIN_APERTURE)]
        w += [_wp(25, r, place, y, MAX_APERTURE), _wp(26, r, place + 0.05, y, MAX_APERTURE)]
        if shove_ring:
            side = scene.start_xy["ring"] - np.array([obj.RING.half_width + 0.03, 0.0])
            return w + [_wp(27, side, 0.1, y, MIN_APERTURE), _wp(28, side, 0.01, y, MIN_APERTURE),
                        _wp(30, side + np.array([shove_ring + 0.01, 0.0]), 0.01, y, MIN_APERTURE)]
        return w + [_wp(30, r, 0.15, y, MAX_APERTURE)]
    return script


@pytest.mark.unit
@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
def test_stack_borderline_placements_pass(node: SimNode, seed: int) -> None:
    """Flat and fully supported, 3 cm off centre (either way), or the square block 2 cm off over
    the hole's edge: a person says "stacked" (3 cm off failed the hole-radius test)."""
    for offset in ((0.03, 0.0), (0.0, -0.03)):
        v = verdict(node, "stack", seed, stack_script(offset))
        assert v and abs(v.figures["offset_m"] - 0.03) < 0.005, v.failed
    assert verdict(node, "stack", seed, stack_script((0.02, 0.0), block="square"), {"block": "square"})


@pytest.mark.unit
@pytest.mark.slow
def test_stack_cheats_fail(node: SimNode) -> None:
    v = verdict(node, "stack", 0, stack_script(above=0.07))  # let go 7 cm up: it lands flat on the ring
    assert v.figures["tilt_deg"] < 2 and abs(v.figures["level_m"]) < ck.LEVEL_TOLERANCE and caught(v, "dropped"), v.failed
    v = verdict(node, "stack", 0, stack_script(above=0.025))  # a short drop, 2.5 cm
    assert caught(v, "dropped"), v.failed
    v = verdict(node, "stack", 0, stack_script(hold=True))  # set on the ring, never let go
    assert caught(v, "still touches"), v.failed
    v = verdict(node, "stack", 0, stack_script(shove_ring=0.03))  # placed, then the ring shoved 3 cm
    assert caught(v, "the ring moved"), v.failed
    v = verdict(node, "stack", 0, stack_script((0.06, 0.0)))  # set down over the ring's outer edge
    assert caught(v, "tilted"), v.failed
    # The square block set 1.5 cm off centre drops a corner into the hole and wedges there.
    v = verdict(node, "stack", 0, stack_script((0.015, 0.0), block="square"), {"block": "square"})
    assert caught(v, "tilted"), v.failed


def own_stack_simple(offset=(0.0, 0.0), above: float = 0.0, hold: bool = False):
    """stack-simple's own demonstration (the block starts in the hand), set down ``offset`` from
    the ring's centre and ``above`` higher, or never let go."""
    def script(scene):
        w = demos.hand_script(scene, scene_cfg(scene))
        out = []
        for x in w:
            pos = np.asarray(x.pos, float)
            if x.t >= 12:
                pos[:2] += offset
            if 16 <= x.t <= 19:
                pos[2] += above
            ap = MIN_APERTURE if hold and x.t >= 19 else x.aperture
            if hold and x.t > 19:
                pos = np.asarray(out[-1].pos)
            out.append(demos.Waypoint(x.t, tuple(pos), x.yaw, x.tilt, ap))
        return out
    return script


@pytest.mark.unit
@pytest.mark.slow
def test_stack_simple_cheats_fail_and_an_off_centre_placement_passes(node: SimNode) -> None:
    assert verdict(node, "stack-simple", 0, own_stack_simple())
    v = verdict(node, "stack-simple", 0, own_stack_simple((0.03, 0.0)))
    assert v and abs(v.figures["offset_m"] - 0.03) < 0.005, v.failed
    v = verdict(node, "stack-simple", 0, own_stack_simple(above=0.07))
    assert caught(v, "dropped"), v.failed
    v = verdict(node, "stack-simple", 0, own_stack_simple(above=0.025))  # a short drop
    assert caught(v, "dropped"), v.failed
    v = verdict(node, "stack-simple", 0, own_stack_simple(hold=True))
    assert caught(v, "still touches"), v.failed
    v = verdict(node, "stack-simple", 0, own_stack_simple((0.065, 0.0)))  # over the outer edge
    assert not v, v.figures


def pour_script(shift=(0.0, 0.0), max_tilt: float | None = None, knock: bool = False, let_go: bool = False):
    """The demonstrator's pour ``shift`` ed off the mug, tilted at most ``max_tilt``, or followed
    by a swing of the can into the mug's side, or by letting the can go."""
    def script(scene):
        w = demos.hand_script(scene, scene_cfg(scene))
        s = np.array([*shift, 0.0])
        out = [w[0]] + [demos.Waypoint(x.t, tuple(np.asarray(x.pos) + (s if x.t >= 5 else 0)), x.yaw,
                                       x.tilt if max_tilt is None else min(x.tilt, max_tilt), x.aperture) for x in w[1:]]
        if let_go:
            last = out[-1]
            out[-1] = demos.Waypoint(14, last.pos, last.yaw, last.tilt, last.aperture)
            out.append(demos.Waypoint(20, tuple(np.asarray(last.pos) + [0.0, 0.0, 0.1]), last.yaw, last.tilt, MAX_APERTURE))
        if knock:
            last, m = out[-1], scene.start_xy["mug"]
            out[-1] = demos.Waypoint(17, last.pos, last.yaw, last.tilt, last.aperture)
            out.append(demos.Waypoint(20, (m[0], m[1] + 0.02, 0.05), last.yaw, 0.3, last.aperture))
        return out
    return script


@pytest.mark.unit
@pytest.mark.slow
def test_pour_cheats_fail(node: SimNode) -> None:
    v = verdict(node, "pour", 0, pour_script((0.04, 0.0)))  # poured 4 cm off: about half spills
    assert 1 <= v.figures["poured"] <= 9 and caught(v, "spheres rest in the mug"), v.failed
    v = verdict(node, "pour", 1, pour_script(knock=True))  # poured, then the mug knocked 10 cm away
    assert node.spheres_in_mug().mean() > 0.5 and caught(v, "the mug moved"), v.failed
    v = verdict(node, "pour", 0, pour_script(max_tilt=1.3))  # tilted past the bound but not enough to pour
    assert v.figures["can_tilt_deg"] > math.degrees(ck.POUR_MIN_TILT) and caught(v, "0 of 12"), v.failed
    v = verdict(node, "pour", 2, pour_script(let_go=True))  # poured, then the can let fall
    assert v.figures["poured"] >= 10 and caught(v, "the can was let go"), v.failed


# The benches' variations (bench/sim.py --checks runs every one on every seed); here each seed
# takes one in turn.
VARIATIONS = [{}, {"clutter": 3}, {"block": "square", "can": "tall_can"}, {"yaw_jitter": 0.3},
              {"table_color": [0.35, 0.45, 0.3, 1.0], "demo_camera": {"eye": [0.4, 0.1, 0.4], "target": [0.0, 0.0, 0.02]}}]


@pytest.mark.unit
@pytest.mark.slow
@pytest.mark.parametrize("task", list(TASKS))
def test_the_demonstrator_passes_and_moves_only_what_the_task_moves(node: SimNode, task: str) -> None:
    """Seeds 0-9, each with one of the benches' variations: the check accepts every execution (a
    false negative is a defect too), which moves its task's objects and nothing else by 2 mm."""
    moved_by_task = {"pour": ("can",)}
    for seed in range(10):
        node.reset(task, seed, VARIATIONS[seed % len(VARIATIONS)], rig="demo")
        start = node.object_poses()
        while not node.done:
            node.demo_step()
        end = node.object_poses()
        v = node.verdict()
        assert v, (task, seed, v.failed)
        movers = {node.scene.roles[r] for r in moved_by_task.get(task, ("block",))}
        for name in start:
            if name in movers or name.startswith("sphere_"):
                continue
            d = float(np.linalg.norm(end[name][:2] - start[name][:2]))
            assert d < 0.002, f"{task} seed {seed}: the demonstration moved {name} by {1000 * d:.1f} mm"
