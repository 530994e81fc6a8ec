"""Before ``veg imitate`` learns: the rules between its flags, and the demonstration it imitates.

:func:`check_run` refuses a run whose flags cannot work together (exit 2, before any process starts).
:func:`prepare_demo` writes the run's demonstration, registered onto its robot scene, to
``<out>/imitation_demo.npz``:

* ground-truth perception (a NAMED ORACLE) without ``--demo``: the simulated hand's demonstration
  recorded and registered from ground truth (``oracle.record_groundtruth``);
* learned perception, a recording (``--demo R.mcap``, or ``--record-demo``): the whole job
  (``recorded.py``): the run's detector trained on it, the recording parsed with it, then registered;
* learned perception: the ``--demo`` file (``veg demo parse``'s, or one ``veg imitate`` wrote) or, with
  ``--demo-groundtruth`` (opt-in), the simulated hand's demonstration from ground truth (the
  demonstration side only); without ``--objects-model`` the run's per-scene detector is trained first
  (``veg train objects --for-demo``, its own process); then the demonstration is registered onto the
  robot scene from what that model sees in the run's reset frame (``veg objects locate``, its own
  process), never from the simulator's poses.

The objects service is reached through its commands, as a user would, not through its modules.
"""

from __future__ import annotations

import json
import sys
import threading
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from common.gripper import demo_gripper_schedule, gripper_schedule, schedule_text
from common.tasks import ActionSpace, get_task
from services.controller.recorded import parse_recording, record_demonstration, veg_command
from services.controller.run_config import RunConfig


@dataclass(frozen=True)
class GripperPlan:
    """The gripper commands of a run: ``override`` ((T, 4), command in column 3; None: none fixed),
    ``source`` ("--gripper-schedule", "demonstration" or None: the task has no gripper action, or
    the stand-in cost without a flag leaves it to the policy) and the schedule ``text``."""

    override: np.ndarray | None
    source: str | None
    text: str = ""
    as_read: str = ""  # the demonstration's schedule before its changes waited for the gripper to arrive (``moved``)
    moved: tuple[tuple[int, int], ...] = ()


def resolve_gripper(config: "RunConfig") -> GripperPlan:
    """Which gripper schedule a run uses. ``--gripper-schedule`` wins when given. Otherwise a task
    with a gripper action (stack, stack-simple) on the graph cost takes the demonstration's
    open/close sequence (the paper's behavioural cloning of the gripper): the hands service's
    per-frame grasp states in the demonstration file's frames (``--demo``, from ``veg demo parse``;
    kept when ``veg imitate`` registers it), resampled to the episode (``common.gripper.episode_states``).
    A demonstration file that carries no gripper sequence - a plan only (ground truth), or frames whose
    hands service measured no thumb-index aperture in any frame - is a ValueError naming the file and the
    ``--gripper-schedule`` way out: no silent fallback to an open (or policy-driven) gripper."""
    from common.graph.demo import ImitationDemo  # scipy: only once the flags are parsed (veg imitate --bad-flag stays quick)
    from services.controller.imitation import on_arrival

    if config.gripper_schedule:
        return GripperPlan(gripper_schedule(config.gripper_schedule, config.task), "--gripper-schedule", config.gripper_schedule)
    if get_task(config.task).action_space is not ActionSpace.STACK or not config.graph_chain or not config.demo:
        return GripperPlan(None, None)
    demo = ImitationDemo.load(config.demo)
    dg = demo.frames
    if dg is None:
        raise ValueError(f"demo {config.demo}: task {config.task} takes its gripper schedule from the demonstration, and this "
                         "file holds no frames of it (a plan only: recorded from ground truth, or by an older veg imitate); use a "
                         "veg demo parse file, or name the schedule: --gripper-schedule open*N,closed*M,...")
    if not np.isfinite(dg.aperture).any():
        raise ValueError(f"demo {config.demo}: no gripper sequence: the hands service measured no thumb-index aperture in any of "
                         f"its {len(dg.stamps)} frames; name the schedule: --gripper-schedule open*N,closed*M,...")
    times = demo.timing["times"] if demo.timing else None  # a retimed plan: the schedule on its axis
    read, override = demo_gripper_schedule(dg.gripper_states(), config.task, dg.stamps, times)
    override, moved = on_arrival(demo, override)
    text = schedule_text(["open" if c > 0.5 else "closed" for c in override[:, 3]])
    return GripperPlan(override, "demonstration", text, read, tuple(moved))


def retime(demo, grip_start: np.ndarray, say=None):
    """``demo`` (registered) on the time axis the robot can follow from its grip point at reset
    (``ImitationDemo.retimed``), said when it changes."""
    if demo.timing is not None:  # a run's own imitation_demo.npz given again: its plan is on the arm's clock already
        if say:
            say(f"demonstration retimed already (reach {demo.timing['reach_steps']:g} steps): kept as it is")
        return demo
    out = demo.retimed(grip_start)
    if say and out.timing["changed"]:
        say(f"demonstration retimed to the robot: {out.timing['reach_steps']:g} steps to reach the hand's path from the arm's start "
            f"{np.round(grip_start, 3).tolist()}, the hand's fast moves slowed to {out.timing['speed_m'] * 100:.1f} cm per step"
            + (f" and its turns to {out.timing['turn_rad']:.2f} rad per step" if "turn_rad" in out.timing else ""))
    return out


def check_demo(config: RunConfig) -> None:
    """A task the graph can imitate (point edges: on learned perception, with descriptor images); a given
    demonstration file must load, be of the run's task and, for a task with a gripper action and no
    ``--gripper-schedule``, carry the gripper sequence (ValueError otherwise)."""
    from common.graph.demo import ImitationDemo  # scipy: only once the flags are parsed (veg imitate --bad-flag stays quick)

    point = get_task(config.task).edge_weights.point
    if config.graph_chain and point > 0 and (config.perception == "groundtruth" or config.demo_groundtruth):
        raise ValueError(f"task {config.task}: its point edges weigh {point}, and point nodes come from the descriptors service on "
                         "learned perception; ground truth has none: give --demo R.mcap or --record-demo")
    if config.graph_chain and point > 0 and Path(config.demo).suffix == ".npz":
        from common.graph.demo import ImitationDemo

        demo = ImitationDemo.load(config.demo)
        if demo.frames is None or "descriptors" not in demo.frames.views:
            raise ValueError(f"demo {config.demo}: task {config.task}'s point edges need the demonstration's descriptor images; "
                             "parse it with --descriptors-model M.pt, or give the recording (--demo R.mcap)")
        if not config.descriptors_model:
            raise ValueError(f"demo {config.demo}: a parsed demonstration of {config.task} needs the descriptor model it was parsed "
                             "with on the robot side too: --descriptors-model M.pt")
    if config.graph_chain and Path(config.demo).suffix == ".mcap":
        from common.recording.info import demonstration_run

        run = demonstration_run(config.demo)
        if run["task"] != config.task:
            raise ValueError(f"demo {config.demo}: a recording of {run['task']}, the run's task is {config.task}")
        if config.camera not in run["cameras"]:
            raise ValueError(f"demo {config.demo}: no frames of camera {config.camera!r} (it has {', '.join(run['cameras']) or 'none'}); "
                             "--camera names the one perception reads")
        return  # its gripper sequence is known once it is parsed
    if config.graph_chain and config.demo:
        demo = ImitationDemo.load(config.demo)
        if demo.task != config.task:
            raise ValueError(f"demo {config.demo}: a demonstration of {demo.task}, the run's task is {config.task}")
        resolve_gripper(config)


def check_run(config: RunConfig) -> None:
    """``veg imitate``'s rules between flags; ValueError / OSError naming the way out."""
    from services.controller.oracle import ROLES

    given = [f for f, on in (("--demo", bool(config.demo)), ("--record-demo", config.record_demo),
                             ("--demo-groundtruth", config.demo_groundtruth)) if on]
    if len(given) > 1:
        raise ValueError(f"{' and '.join(given)}: give one of them")
    if config.graph_chain and config.perception == "learned" and not given:
        raise ValueError("learned perception needs a demonstration: --demo R.mcap (a recording: veg demo record --task T --out R.mcap), "
                         "--record-demo (the simulated hand records one at the run's seed), --demo D.npz (veg demo parse) with "
                         "--objects-model; or --demo-groundtruth, the simulated hand's demonstration from ground truth (a NAMED ORACLE "
                         "for the demonstration side only)")
    if config.cost == "tcn" and not config.record_demo and Path(config.demo).suffix != ".mcap":
        raise ValueError("cost tcn: the TCN baseline embeds the demonstration's frames: give the recording (--demo R.mcap) or "
                         "--record-demo")
    if config.record_demo and (config.perception != "learned" or not config.graph_chain):
        raise ValueError("--record-demo: the recording is parsed with learned perception; --perception groundtruth records its own")
    if config.perception == "groundtruth" and Path(config.demo).suffix == ".mcap":
        raise ValueError(f"--demo {config.demo}: a recording is parsed with learned perception; --perception groundtruth takes a "
                         "demonstration file (veg demo parse R.mcap --perception groundtruth --out D.npz) or records its own")
    if config.graph_chain and config.perception == "learned" and Path(config.demo).suffix == ".npz" and not config.objects_model:
        raise ValueError("learned perception with --demo D.npz: name the objects service's model the file was parsed with "
                         "(--objects-model M.pt); or give the recording (--demo R.mcap) and the run trains its detector and parses it")
    if config.objects_model and not Path(config.objects_model).is_file():
        raise OSError(f"objects_model {config.objects_model}: no such file")
    if config.descriptors_model and not Path(config.descriptors_model).is_file():
        raise OSError(f"descriptors_model {config.descriptors_model}: no such file")
    check_demo(config)
    if config.graph_chain and not config.demo and not config.record_demo:
        if config.task not in ROLES:
            raise ValueError(f"task {config.task}: the ground-truth demonstration graph is recorded for {', '.join(ROLES)} "
                             "only; name one with --demo F.npz")
        if get_task(config.task).action_space is ActionSpace.STACK and not config.gripper_schedule:
            raise ValueError(f"task {config.task}: a ground-truth demonstration graph carries no gripper sequence; record one "
                             "(--record-demo), give one (--demo R.mcap), or name the schedule (--gripper-schedule open*N,closed*M,...)")


def _say(m: str) -> None:
    print(f"veg imitate: {m}", file=sys.stderr)


def prepare_demo(config: RunConfig, stop: threading.Event | None = None, echo=None) -> tuple[RunConfig, dict[str, float]]:
    """The run's demonstration in ``<out>/imitation_demo.npz`` and the config that names it (and the
    detector trained for it), with the seconds each stage took. ``stop`` set: the running stage's
    process is stopped and KeyboardInterrupt raised."""
    from common.graph.demo import ImitationDemo  # scipy: only once the flags are parsed (veg imitate --bad-flag stays quick)

    from services.controller.oracle import OracleRun, record_groundtruth

    t0 = time.perf_counter()
    path = Path(config.out_dir) / "imitation_demo.npz"
    if config.perception == "groundtruth":
        if config.demo:
            return config, {}
        _say(f"recording the demonstration of {config.task} with ground-truth perception (named oracle) in demonstration scene "
             f"{OracleRun.demo_seed} (the harness's; the robot's scene is seed {config.seed}) -> {path}")
        record_groundtruth(config.task, config.seed, log=_say).save(path)
        return replace(config, demo=str(path)), {"demo": time.perf_counter() - t0}
    stages: dict[str, float] = {}
    demo_variation = None
    if config.record_demo:
        config = replace(config, demo=str(record_demonstration(config, _say, stop, echo)))
        stages["record_demo"] = time.perf_counter() - t0
    recording = config.demo if Path(config.demo).suffix == ".mcap" else ""
    if Path(config.demo).suffix == ".mcap":
        check_demo(config)
        # The detector is trained before the parse (which needs it) on the robot scene of the run's own variation: the cloned
        # gripper and start yaw the parse finds are applied at the robot's resets, the objects and the table are the same.
        config, parsed, more = parse_recording(config, config.variation, _say, stop, echo)
        stages.update(more)
        demo = ImitationDemo.load(parsed)
    elif config.demo:
        demo = ImitationDemo.load(config.demo)
        stages["demo"] = time.perf_counter() - t0
    else:
        _say(f"recording the demonstration of {config.task} with ground-truth perception (a NAMED ORACLE, the demonstration side "
             f"only; the robot side's perception is learned) in demonstration scene {OracleRun.demo_seed} (the robot's: seed {config.seed})")
        demo = record_groundtruth(config.task, config.seed, align=False)
        demo_variation = OracleRun(task=config.task, seed=config.seed).demo_variation
        stages["demo"] = time.perf_counter() - t0
    robot_variation = demo.robot_variation(config.variation)
    if not config.objects_model:  # the per-scene detector, trained here (checked at the flags: only without --demo)
        t1 = time.perf_counter()
        model = Path(config.out_dir) / "objects.pt"
        raw = demo.save(Path(config.out_dir) / "demo_unregistered.npz")
        _say(f"no --objects-model: training the objects detector of this run's scenes (background subtraction of the "
             f"demonstration's and the robot's scenes, as veg train objects --sim) -> {model}")
        got = veg_command("train", "objects", "--for-demo", str(raw), "--demo-variation", json.dumps(demo_variation or {}),
                          "--robot-seed", str(config.seed), "--robot-variation", json.dumps(robot_variation), "--camera", config.camera,
                          "--out", str(model), *(["--steps", str(config.objects_steps)] if config.objects_steps else []), stop=stop,
                          echo=echo)
        _say(f"objects detector {', '.join(got.get('names', []))}: {got.get('steps')} steps in {got.get('seconds', 0):.0f} s -> {model}")
        config = replace(config, objects_model=str(model))
        stages["objects_train"] = time.perf_counter() - t1
    t1 = time.perf_counter()
    got = veg_command("objects", "locate", "--model", config.objects_model, "--task", config.task, "--seed", str(config.seed),
                      "--variation", json.dumps(robot_variation), "--camera", config.camera, stop=stop)
    start = {n: np.asarray(v, float) for n, v in got["start"].items()}
    demo, turned = demo.registered(start, "learned")
    _say(f"demonstration ({demo.perception} perception) turned by {np.degrees(turned):.1f} deg onto the robot scene as the objects "
         f"model {config.objects_model} sees it at reset ({', '.join(f'{n} {np.round(v, 3).tolist()}' for n, v in start.items())}) -> {path}")
    demo = retime(demo, np.asarray(got["grip"], float), _say)
    if config.edge_weight:  # an ablation
        _say(f"edge weights in this run: {asdict(config.edge_weights())} (the task's: {asdict(demo.weights)}; --edge-weight, an ablation)")
        demo = replace(demo, weights=config.edge_weights())
    demo.save(path)
    stages["register"] = time.perf_counter() - t1
    config = replace(config, demo=str(path))
    if config.cost == "tcn":  # the baseline's embedding of this task and scene, and the demonstration's per step
        from services.controller.tcn import make_targets, train_tcn

        t1 = time.perf_counter()
        if not config.tcn_model:
            config = replace(config, tcn_model=str(train_tcn(config, _say, stop, echo)))
        stages["tcn_train"] = time.perf_counter() - t1
        t1 = time.perf_counter()
        make_targets(config, recording, demo.T, _say, stop)
        stages["tcn_targets"] = time.perf_counter() - t1
    return config, stages
