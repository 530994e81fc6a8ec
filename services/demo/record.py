"""``veg demo record``: render a demonstration by the simulated hand and record it.

    veg demo record --task push-straight --out demo.mcap --preview demo.png
    veg demo record --task pour --seed 3 --set clutter=4 --set can=tall_can --out pour.mcap
    veg demo record --task stack --fps 25 --out stack.mcap     # a video at the paper's camera rate

Runs as separate processes on the bus: a simulator on the ``demo`` rig and a recorder of
``veg/demo/**``; this process drives the demonstration step by step over RPC. The
recording holds the camera frames with their calibration, which is all that perception
may use. Simulator ground truth (object poses, hand keypoints) goes on
``veg/demo/sim/groundtruth/scene``, named as such in the file's metadata, for evaluation
only (``--no-ground-truth`` leaves it out).
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path

from common import keys
from common.bus import RECOVERY_PERIOD_S, Bus, BusConfig, BusError
from common.config import parse
from common.launcher import build_children, launched
from common.liveliness import ServicesAbsent
from common.messages import Empty, EpisodeStatus, ResetRequest
from common.preview import contact_sheet, read_frames
from common.procedures import SIM
from common.recording.info import info
from common.service import setup_logging
from common.tasks import TASKS, get_task
from services.sim.api import SceneConfig, SimServiceConfig, parse_overrides

RIG = "demo"
LINGER_S = 1.5 * RECOVERY_PERIOD_S  # after the last step, before the sim and the recorder are stopped
LOSSES = 4  # exit status: the demonstration succeeded but the recording lacks messages the simulator published
# The simulator waits for the recorder's subscription before its first message on each key, and
# publishes with Zenoh's blocking congestion control: a droppable put was dropped whenever no send
# batch came free within Zenoh's deadline (1 ms, 50 ms for a fragmented 0.4 MB frame), which CPU
# load made happen to the first frame, before the recorder had any sample to count a gap from.
SIM_RECORDING_FLAGS = ["--block-streams"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="veg demo", description="Demonstrations by the simulated human hand.")
    sub = parser.add_subparsers(dest="action", required=True)
    rec = sub.add_parser("record", help="render a demonstration and record it to MCAP", description=__doc__.split("\n\n")[0])
    rec.add_argument("--task", required=True, choices=list(TASKS))
    rec.add_argument("--out", required=True, help="MCAP file to write")
    rec.add_argument("--seed", type=int, default=0, help="scene seed (start perturbation, clutter)")
    rec.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="scene variation, e.g. clutter=3, block=square, demo_camera.eye=0.4,0.1,0.4")
    rec.add_argument("--variation", type=json.loads, default=None, metavar="JSON", help="scene variation as a JSON object (--set entries win)")
    rec.add_argument("--preview", default=None, metavar="PNG", help="write a contact sheet (first, middle, last frame)")
    rec.add_argument("--cameras", default="front,side", help="cameras to record (comma-separated)")
    rec.add_argument("--fps", type=float, default=0.0, help="camera rate: also render within each 0.4 s step (the paper's camera: 25); "
                     "0 (default): one frame per step. Step-aligned frames are those stamped reset + k * 0.4 s")
    rec.add_argument("--no-ground-truth", action="store_true", help="leave simulator ground truth out of the recording")
    rec.add_argument("--sim-args", default="", help="extra flags for the simulator, e.g. \"--width 640 --height 480\"")
    rec.add_argument("--timeout", type=float, default=120.0, help="seconds to wait for the services")
    BusConfig.add_arguments(rec)
    sub.add_parser("parse", add_help=False, help="parse a recorded demonstration into its demonstration graph (veg demo parse --help)")
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["parse"]:  # services/demo/parse.py, under `veg demo`
        from services.demo.parse import main as parse_main

        return parse_main(argv[1:])
    parser = build_parser()

    def check(a) -> tuple[dict, Path, list[str]]:  # everything rejected before any process starts
        variation = dict(a.variation or {})
        variation.update(parse_overrides(a.set))
        SceneConfig.from_dict(variation)
        out = Path(a.out)
        if out.suffix != ".mcap":
            raise ValueError(f"--out {out}: the recording's name must end in .mcap")
        out.parent.mkdir(parents=True, exist_ok=True)
        cameras = [c.strip() for c in a.cameras.split(",") if c.strip()]
        try:
            SimServiceConfig(rig=RIG, cameras=tuple(cameras), fps=a.fps)  # the simulator's own checks (fps, camera names)
        except ValueError as e:
            raise ValueError(f"{e} (from --fps {a.fps:g} --cameras {a.cameras})") from None
        return variation, out, cameras

    args, (variation, out, cameras) = parse(parser, argv, check)
    setup_logging(None)
    meta = json.dumps({"task": args.task, "seed": args.seed, "variation": variation, "rig": RIG, "fps": args.fps, "step_s": get_task(args.task).dt,
                       "ground_truth_keys": [] if args.no_ground_truth else [keys.sim_ground_truth(RIG)],
                       "ground_truth_use": "evaluation only: never an input to perception"})
    sim_flags = ["--cameras", *cameras, "--fps", str(args.fps)] + SIM_RECORDING_FLAGS + ["--wait-subscribers-s", str(min(args.timeout, 600.0))] + (["--no-ground-truth"] if args.no_ground_truth else []) + shlex.split(args.sim_args)
    recorder_flags = ["--out", str(out), "--rigs", RIG, "--metadata", meta, "--from-start"]  # up before the sim publishes: seq 0 is due first
    children = build_children([f"sim@{RIG}", f"recorder@{RIG}"], {f"sim@{RIG}": sim_flags, f"recorder@{RIG}": recorder_flags}, args.bus_config)
    with Bus(args.bus_config) as bus:  # before any work: another demonstration on this bus would be recorded into this one's file
        bus.wait_peers(3.0, settle=1.0)
        taken = [t for t in bus.alive() if t.rig == RIG]
    if taken:
        print(f"veg demo record: this bus already has services on the {RIG} rig: "
              f"{', '.join(f'{t.service} ({t.instance})' for t in taken)}. Another veg demo record (a veg imitate recording its "
              "demonstration)? Its frames would be recorded into this file: wait for it, or give this one a bus of its own "
              "(VEG_BUS_PORT=N)", file=sys.stderr)
        return 2
    with launched(children, join_s=60, max_restarts=0, out=sys.stderr) as launcher:
        try:
            with Bus(args.bus_config) as bus:
                status = drive(bus, args.task, args.seed, variation, args.timeout, launcher.failure)
                # The recorder's next recovery query (common.bus.RECOVERY_PERIOD_S) fetches a last frame
                # dropped on the way from the sim's history while the sim is still up.
                time.sleep(LINGER_S)
        except (BusError, ServicesAbsent) as e:
            print(f"veg demo: {e}", file=sys.stderr)
            return 1
    frames, skipped = read_frames(out, keys.camera_rgbd(RIG, cameras[0]))
    print(f"{args.task}: {status.t} steps, demonstration {'succeeded' if status.success else 'FAILED its success check (' + '; '.join(status.failed) + ')'}; "
          f"{len(frames)} frames of camera {cameras[0]!r} in {out}" + (f" ({skipped} undecodable skipped)" if skipped else ""))
    lost = losses(out, status.published)
    for line in lost:
        print(f"LOST: {line}")
    if not lost:
        print(f"recorded every message the simulator published ({sum(status.published.values())} on {len(status.published)} keys)")
    if args.preview and frames:
        print(f"preview: {contact_sheet(frames, args.preview)}")
    return 3 if not status.success else LOSSES if lost else 0


def losses(out: Path, published: dict[str, int]) -> list[str]:
    """What the recording ``out`` lacks of what the simulator ``published`` (key -> count), one line
    per key, with the recorder's own counts; [] when it holds all of it. The recorder counts what it
    dropped and what the bus saw missing; this check also catches what neither saw (a first or last
    message lost on the way)."""
    rec = info(out)
    counts = {c.key: c.count for c in rec.channels}
    stats = rec.parts[-1].metadata.get("veg.recorder.stats", {}) if rec.parts else {}
    said = ", ".join(f"{k} {stats[k]}" for k in ("dropped", "missed", "gaps") if stats.get(k, "0") != "0")
    lines = []
    for key, n in sorted(published.items()):
        got = counts.get(key, 0)
        if got != n:
            lines.append(f"{key}: {got} of {n} published messages in {out}" + (f" (the recorder counted: {said})" if said else ""))
    if not rec.complete:
        lines.append(f"{out} was cut off (no summary)")
    return lines


def drive(bus: Bus, task: str, seed: int, variation: dict, timeout: float, failed=lambda: None) -> EpisodeStatus:
    bus.wait_alive([(RIG, "sim"), (RIG, "recorder")], timeout, failed=failed)
    bus.call_procedure(RIG, SIM.reset, ResetRequest(task=task, seed=seed, variation=variation), timeout=timeout)
    while True:
        status = bus.call_procedure(RIG, SIM.status, Empty(), timeout=timeout)
        if status.done:
            return status
        bus.call_procedure(RIG, SIM.demo_step, Empty(), timeout=timeout)


if __name__ == "__main__":
    sys.exit(main())
