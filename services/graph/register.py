"""Registration of the demonstration onto the robot scene from PERCEIVED start positions.

The graph compares anchor-relative offsets in the table frame, and a robot scene does not lay its
objects out as the demonstration did, so before the cost the demonstration is turned about the
vertical onto the robot scene's start arrangement (``attention.register_plan``; README,
"Registration"). The oracle path takes that arrangement from the simulator's ground truth
(``demo.record_groundtruth``, a NAMED ORACLE). With learned perception it is what the objects
model sees in the robot scene's reset frame: :func:`perceived_start` resets the scene of the run
(the same task, scene seed and variation as its rollouts) in an in-process PyBullet world, renders
the run's camera once and runs the objects service's own node (``ObjectsNode``, the same model
file the run's objects services load) on that frame. Only perception at t = 0 is used: no goal,
no success check, no simulator pose.

:func:`register` turns an :class:`~services.graph.demo.ImitationDemo` (its plan and its cloned
start yaw, as ``oracle_imitation.align_demo`` does) and notes how in :attr:`ImitationDemo.registration`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace

import numpy as np

from services.graph.attention import register_plan
from services.graph.demo import ImitationDemo


def register(demo: ImitationDemo, robot_start: Mapping[str, np.ndarray], by: str) -> tuple[ImitationDemo, float]:
    """``demo`` turned onto ``robot_start`` ({object name: table-frame position at reset}); ``by``
    names where those positions came from (``learned``, or ``groundtruth`` for the named oracle).
    Returns the registered demonstration and the turn (rad)."""
    shared = [n for n in demo.plan.names if n in robot_start and np.all(np.isfinite(robot_start[n]))]
    if len(shared) < 2:
        raise ValueError(f"registration: the robot scene's start shows {sorted(robot_start) or 'no object'}; "
                         f"it needs at least two of the demonstration's objects {list(demo.plan.names)}")
    plan, ang = register_plan(demo.plan, {n: np.asarray(robot_start[n], float) for n in shared})
    yaw = None if demo.yaw is None else float((demo.yaw + ang + np.pi / 2) % np.pi - np.pi / 2)
    note = {"by": by, "turn_deg": round(float(np.degrees(ang)), 3),
            "robot_start": {n: [round(float(v), 5) for v in np.asarray(robot_start[n], float)] for n in shared}}
    return replace(demo, plan=plan, yaw=yaw, registration=note), ang


def perceived_start(objects_model: str, task: str, scene_seed: int, variation: dict | None = None,
                    camera: str = "front") -> dict[str, np.ndarray]:
    """{object name: centroid (table frame)} that the objects model finds in the robot scene's reset
    frame (``scene_seed``, ``variation``: the run's). Objects it misses are absent. ValueError when
    the model's names are not the task's objects (say which)."""
    from services.objects.node import ObjectsNode
    from services.sim.config import SceneConfig
    from services.sim.node import SimNode
    from services.sim.service import frame_message

    node_o = ObjectsNode.from_file(objects_model, camera=camera)
    with SimNode() as sim:
        sim.reset(task, scene_seed, SceneConfig.from_dict(dict(variation or {})), rig="robot")
        objects = set(sim.scene.names)
        frame = frame_message(sim.render(camera), 0)
    unknown = [n for n in node_o.names if n not in objects]
    if unknown:
        raise ValueError(f"objects model {objects_model}: names {unknown} are not objects of task {task}'s robot scene "
                         f"({', '.join(sorted(objects))}); train it with --names of the demonstration's objects")
    return {o.name: np.asarray(o.centroid, float) for o in node_o.process(frame).objects if not o.stale}
