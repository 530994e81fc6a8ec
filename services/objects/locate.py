"""Where the objects model sees the task's objects at a robot scene's reset: the perceived start
positions the demonstration is registered onto (``ImitationDemo.registered``).

The graph compares anchor-relative offsets in the table frame, and a robot scene does not lay its
objects out as the demonstration did, so before the cost the demonstration is turned about the
vertical onto the robot scene's start arrangement (``attention.register_plan``; README,
"Registration"). The oracle path takes that arrangement from the simulator's ground truth
(``services.controller.oracle.record_groundtruth``, a NAMED ORACLE). With learned perception it is what the objects
model sees in the robot scene's reset frame: :func:`perceived_start` resets the scene of the run
(the same task, scene seed and variation as its rollouts) in an in-process PyBullet world, renders
the run's camera once and runs the objects service's own node (``ObjectsNode``, the same model
file the run's objects services load) on that frame. Only perception at t = 0 is used: no goal,
no success check, no simulator pose.

"""

from __future__ import annotations

import numpy as np


def perceived_start(objects_model: str, task: str, scene_seed: int, variation: dict | None = None,
                    camera: str = "front") -> dict[str, np.ndarray]:
    """{object name: centroid (table frame)} that the objects model finds in the robot scene's reset
    frame (``scene_seed``, ``variation``: the run's). Objects it misses are absent. ValueError when
    the model's names are not the task's objects (say which)."""
    from services.objects.node import ObjectsNode
    from services.sim.api import SceneConfig, SimNode, frame_message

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
