"""The success checks cannot be fooled: each test performs a cheat and asserts that it fails.

Every cheat below *passed* the end-state-only checks this project had before (the old check
is evaluated alongside, so each test also shows the hole it closes). The cheats are played
by the demonstrator hand with a replaced script (deterministic and fast); the robot's own
limits play no part in them.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.tasks import TASKS
from services.sim import demos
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
    block = node.object_poses()[node.scene.roles["block"]]
    return tk.push_success(block[:3], node._goal)  # final position only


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
    assert node.history.max_can_tilt > tk.POUR_MIN_TILT
    assert node.spheres_poured().mean() < 0.2 and not node.success()


# --- the checks' logic on synthetic histories (sub-second) --------------------------------------

def _history(task: str, pts, ring=(0.2, 0.0)):
    path = tk.push_path(task, np.array([0.0, 0.0]), np.array(ring))
    h = tk.History(task, path, np.array(ring))
    for p in pts:
        h.observe(block_pos=np.array([p[0], p[1], 0.02 + (p[2] if len(p) > 2 else 0.0)]), block_h=0.04,
                  ring_pos=np.array([*ring, 0.01]), ring_up=np.array([0.0, 0.0, 1.0]))
    return h, path


@pytest.mark.unit
def test_history_straight_push_passes_and_deviations_fail() -> None:
    h, path = _history("push-straight", [(x, 0.0) for x in np.linspace(0, 0.105, 40)])
    assert tk.push_success(np.array([0.105, 0.0, 0.02]), path[-1], h)
    h, path = _history("push-straight", [(x, 0.04 * math.sin(math.pi * x / 0.105)) for x in np.linspace(0, 0.105, 40)])
    assert not tk.push_success(np.array([0.105, 0.0, 0.02]), path[-1], h)  # bowed 4 cm off the line
    h, path = _history("push-straight", [(x, 0.0, 0.02 if 0.03 < x < 0.08 else 0.0) for x in np.linspace(0, 0.105, 40)])
    assert not tk.push_success(np.array([0.105, 0.0, 0.02]), path[-1], h)  # lifted on the way
    tipped = np.array([1.0, 0.0, 0.0])
    h, path = _history("push-straight", [(x, 0.0) for x in np.linspace(0, 0.105, 40)])
    assert not tk.push_success(np.array([0.105, 0.0, 0.02]), path[-1], h, block_up=tipped)


@pytest.mark.unit
def test_history_turning_point_must_come_first() -> None:
    ring = (0.1, -0.2)
    o, k, g = tk.push_path("push-direction-change", np.zeros(2), np.array(ring))
    legs = [o + f * (k - o) for f in np.linspace(0, 1, 20)] + [k + f * (g - k) for f in np.linspace(0, 1, 20)]
    h, path = _history("push-direction-change", legs, ring)
    assert h.corners_passed and tk.push_success(np.array([*g, 0.02]), g, h)
    # Reach the goal first, then visit the corner and come back: the order is wrong.
    back = legs[:8] + [g] + [k] + [g]
    h, _ = _history("push-direction-change", back, ring)
    assert not h.corners_passed


@pytest.mark.unit
def test_history_ring_moved_or_tipped_fails_stack_and_push() -> None:
    h = tk.History("stack", None, np.array([0.1, 0.0]))
    h.observe(ring_pos=np.array([0.1, 0.0, 0.01]), ring_up=np.array([0.0, 0.0, 1.0]))
    assert h.ring_stayed
    h.observe(ring_pos=np.array([0.13, 0.0, 0.01]), ring_up=np.array([0.0, 0.0, 1.0]))  # dragged 3 cm
    assert not h.ring_stayed
    assert not tk.stack_success(np.array([0.13, 0.0, 0.04]), np.array([0, 0, 1.0]), 0.04, np.array([0.13, 0.0, 0.01]),
                                0.0, False, h.ring_stayed)
    h = tk.History("stack", None, np.array([0.1, 0.0]))
    h.observe(ring_up=np.array([0.0, math.sin(0.4), math.cos(0.4)]))
    assert not h.ring_stayed


@pytest.mark.unit
def test_pour_counts_only_spheres_out_of_the_can_at_rest() -> None:
    in_mug = np.array([1, 1, 1, 1, 0], bool)
    in_can = np.array([1, 1, 0, 0, 0], bool)
    speed = np.array([0.0, 0.0, 0.0, 0.3, 0.0])
    assert tk.poured(in_mug, in_can, speed).tolist() == [False, False, True, False, False]
    assert not tk.pour_success(np.ones(5, bool), max_can_tilt=0.2)  # never tilted
    assert tk.pour_success(np.ones(5, bool), max_can_tilt=2.0)


@pytest.mark.unit
@pytest.mark.slow
@pytest.mark.parametrize("task", list(TASKS))
def test_demonstration_moves_only_what_the_task_moves(node: SimNode, task: str) -> None:
    """Over seeds, a demonstration moves its task's objects and nothing else by more than 2 mm."""
    moved_by_task = {"pour": ("can",)}
    for seed in range(4):
        node.reset(task, seed, {"clutter": 2}, rig="demo")
        start = node.object_poses()
        while not node.done:
            node.demo_step()
        end = node.object_poses()
        assert node.success(), (task, seed)
        movers = {node.scene.roles[r] for r in moved_by_task.get(task, ("block",))}
        for name in start:
            if name in movers or name.startswith("sphere_"):
                continue
            d = float(np.linalg.norm(end[name][:2] - start[name][:2]))
            assert d < 0.002, f"{task} seed {seed}: the demonstration moved {name} by {1000 * d:.1f} mm"
