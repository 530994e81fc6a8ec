"""Pictures of the graph: ``veg cost-curves`` (the paper's Figure 3) and ``veg overlay``.

    veg demo parse stack.mcap --out stack.npz --perception groundtruth
    veg cost-curves --demo-graph stack.npz --out cost_curves.png
    veg overlay stack.mcap --demo-graph stack.npz --out overlay.png

``veg cost-curves``: Eq. 1 per step (exact norm, ``node.step_cost``) of several robot executions
against one demonstration, one curve each. The executions are the stacking task's scripted
ground-truth executions (``tools.scripted.scripted_stack``, the ones ``bench/graph.py`` scores):
``correct``, ``wrong`` (the ring instead of the block), ``halfway`` (stops mid-carry),
``cluttered`` (correct among 3 distractors), ``held``; each labelled with the simulator's success
check. Robot-side nodes come from the simulator's ground truth (a **named oracle**) and the
gripper nodes by forward kinematics. Steps where the demonstrator's hand is closed are shaded.

``veg overlay``: a PNG contact sheet, one row per chosen step: the demonstration's frame with its
graph's nodes and attended edges drawn (projected with the frame's calibration), beside the
robot's frame at the same step of one scripted execution with the robot graph's nodes and the
same edges. Nodes: the anchor red, other objects green, the hand / gripper nodes blue; edges
yellow. OpenCV draws, matplotlib plots.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from common.preview import write_image
from tools import scripted as gt
from common.graph.attention import DemoPlan, active_blocks, demo_frame
from common.graph.demo import ImitationDemo
from common.graph.demo_graph import DemoGraph
from common.graph.drawing import attended_edges, draw_graph
from common.graph.nodes import DEMO_HAND, ROBOT_HAND, GraphFrame, GraphLayout, step_cost

TASK = "stack"  # the scripted executions are the stacking task's
CURVE_VARIANTS = ("correct", "wrong", "halfway", "cluttered")


@dataclass
class Execution:
    variant: str
    seed: int
    success: bool
    frames: list[GraphFrame]  # robot graph per state (reset + every step)
    images: list[np.ndarray | None] | None = None  # (H, W, 3) RGB per state where rendered (None elsewhere)
    calibration: list[tuple[np.ndarray, np.ndarray]] | None = None  # (K, T_table_camera) per image
    per_step: np.ndarray | None = None


class _Rendering:
    """A SimNode seen through ``scripted_stack``: renders ``camera`` at the states in ``at``
    (0: the reset, k: after step k); the other states get no image (None)."""

    def __init__(self, node, camera: str, at: set[int]) -> None:
        self._node, self._camera, self._at = node, camera, set(at)
        self.images: list[np.ndarray | None] = []
        self.calibration: list[tuple[np.ndarray, np.ndarray] | None] = []

    def __getattr__(self, name):
        return getattr(self._node, name)

    def _grab(self) -> None:
        if len(self.images) in self._at:
            f = self._node.render(self._camera)
            self.images.append(f.rgb)
            self.calibration.append((f.K, f.T_table_camera))
        else:
            self.images.append(None)
            self.calibration.append(None)

    def reset(self, *a, **kw):
        s = self._node.reset(*a, **kw)
        self.images, self.calibration = [], []
        self._grab()
        return s

    def step(self, *a, **kw):
        s = self._node.step(*a, **kw)
        self._grab()
        return s


def frames_of(path: str) -> DemoGraph:
    """The demonstration frame by frame from a demonstration file (``veg demo parse``'s); ValueError when it holds none."""
    frames = ImitationDemo.load(path).frames
    if frames is None:
        raise ValueError(f"{path}: a plan only, no frames of the demonstration (write one with veg demo parse)")
    return frames


def check_demo(g: DemoGraph) -> None:
    if g.meta.get("task") != TASK:
        raise ValueError(f"demonstration of {g.meta.get('task')!r}: the scripted executions are of {TASK!r} "
                         "(record one with veg demo record --task stack)")


def executions(g: DemoGraph, variants, seed: int, camera: str | None = None, render: set[int] = frozenset()
               ) -> tuple[DemoPlan, GraphLayout, list[Execution]]:
    """Run the scripted executions (robot scene ``seed``) and cost each step against ``g``; with
    ``camera``, the robot's frames of the states in ``render`` too."""
    from common.tasks import get_task
    from services.sim.api import SimNode

    check_demo(g)
    weights, cfg = get_task(TASK).edge_weights, g.config
    out = []
    with SimNode() as node:
        node.reset(TASK, seed)
        seen = set(node.object_poses())
        if not set(g.names) & seen:  # e.g. a learned detector's own names (obj0, ...) against the simulator's
            raise ValueError(f"the demonstration's objects ({', '.join(g.names)}) are none of the robot scene's "
                             f"({', '.join(sorted(seen))}): no node corresponds")
        for v in variants:
            n = _Rendering(node, camera, render) if camera else node
            frames, ok = gt.scripted_stack(n, seed, v)
            out.append(Execution(v, seed, ok, frames, n.images if camera else None, n.calibration if camera else None))
    p = g.plan(len(out[0].frames), cfg)
    lay = g.layout(p)
    for e in out:
        c = [step_cost(demo_frame(p, t), e.frames[t], lay, active_blocks(lay, p.anchors[t]), weights, cfg)
             for t in range(len(e.frames))]
        e.per_step = np.array([x.value for x in c])  # NaN: an invalid step, drawn as a gap
    return p, lay, out


# --------------------------------------------------------------------------- cost curves


def cost_curves(g: DemoGraph, runs: list[Execution], path: str | Path, size: tuple[int, int] = (900, 500),
                closed: np.ndarray | None = None) -> Path:
    """Write the per-step cost of ``runs`` as a PNG of ``size`` (width, height) pixels."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    w, h = size
    fig, ax = plt.subplots(figsize=(w / 100, h / 100), dpi=100)
    try:
        if closed is not None:
            for t in np.flatnonzero(closed):
                ax.axvspan(t - 0.5, t + 0.5, color="0.92", lw=0)
        for r in runs:
            ax.plot(np.arange(len(r.per_step)), r.per_step, marker="o", ms=3,
                    label=f"{r.variant} (seed {r.seed}, {'succeeds' if r.success else 'fails'}), mean {np.nanmean(r.per_step):.3f}")
        ax.set_xlabel("step")
        ax.set_ylabel("cost (Eq. 1)")
        src = Path(str(g.meta.get("source", "?"))).name
        ax.set_title(f"{g.meta.get('task')} demonstration ({src}, perception={g.meta.get('perception')}) vs robot executions"
                     + ("; grey: hand closed" if closed is not None else ""), fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=100)
    finally:
        plt.close(fig)
    return path


# --------------------------------------------------------------------------- overlay


def demo_images(path: str | Path, camera: str) -> tuple[list[np.ndarray], list[tuple[np.ndarray, np.ndarray]], np.ndarray]:
    """The first episode's step-aligned frames of ``camera`` in a demonstration recording: RGB,
    (K, pose), stamps in seconds from the reset."""
    from services.demo.node import open_recording, step_frames

    rec = open_recording(path)
    if camera not in rec.camera_keys:
        raise ValueError(f"--camera {camera!r}: {path} has camera(s) {', '.join(rec.camera_keys) or 'none'}")
    fr = step_frames(rec, camera)
    return ([f.color.data for f in fr], [(f.calibration.K, f.calibration.pose) for f in fr],
            np.array([(f.header.stamp_ns - rec.reset_ns) / 1e9 for f in fr]))


def overlay(g: DemoGraph, demo: tuple, run: Execution, p: DemoPlan, lay: GraphLayout, steps: list[int],
            path: str | Path) -> Path:
    """Write the contact sheet: one row per step of ``steps``, demonstration | robot."""
    import cv2

    imgs, cal, stamps = demo
    span = p.objects.shape[0]
    q = g.stamps[0] + np.arange(span) / max(span - 1, 1) * (g.stamps[-1] - g.stamps[0])
    rows = []
    for k in steps:
        i = int(np.argmin(np.abs(stamps - q[k])))  # the demonstration frame nearest plan step k
        j = int(np.argmin(np.abs(g.stamps - stamps[i])))  # ... and its row in the graph file
        row = p.anchors[k]
        dn = {n: g.tracks[j, m] for m, n in enumerate(g.names)} | {n: g.hand[j, m] for m, n in enumerate(DEMO_HAND)}
        kinds = {n: ("anchor" if row[m] else "object") for m, n in enumerate(g.names)} | {n: "hand" for n in DEMO_HAND + ROBOT_HAND}
        demo_hand = ("thumb_tip", "index_tip", "wrist")
        left = draw_graph(imgs[i], *cal[i], {n: x for n, x in dn.items() if np.all(np.isfinite(x))}, kinds,
                          attended_edges(lay, row, demo_hand), f"demo t={stamps[i]:.1f}s  anchor {', '.join(n for n, a in zip(p.names, row) if a)}",
                          legend=k == steps[0])
        rf = run.frames[k]
        rn = {n: o.centroid for n, o in rf.objects.items()} | dict(rf.hand)
        kinds |= {n: "object" for n in rf.objects if n not in kinds}
        cost = run.per_step[k] if run.per_step is not None else np.nan
        right = draw_graph(run.images[k], *run.calibration[k], rn, kinds, attended_edges(lay, row, ROBOT_HAND),
                           f"robot {run.variant} step {k}  cost {cost:.3f}")
        if right.shape != left.shape:
            right = cv2.resize(right, (left.shape[1], left.shape[0]))
        rows.append(np.concatenate([left, right], axis=1))
    return write_image(path, np.concatenate(rows, axis=0))


# --------------------------------------------------------------------------- CLI


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected WIDTHxHEIGHT pixels, e.g. 900x500") from None
    if not (100 <= w <= 4000 and 100 <= h <= 4000):
        raise argparse.ArgumentTypeError(f"{text!r}: width and height must be 100..4000 pixels")
    return w, h


def _variants(text: str) -> tuple[str, ...]:
    v = tuple(x.strip() for x in text.split(",") if x.strip())
    bad = [x for x in v if x not in gt.STACK_VARIANTS]
    if not v or bad:
        raise argparse.ArgumentTypeError(f"{text!r}: variants are {', '.join(gt.STACK_VARIANTS)} (comma-separated)")
    return v


def _png(path: str) -> Path:
    p = Path(path)
    if p.suffix.lower() != ".png":
        raise ValueError(f"--out {p}: the picture's name must end in .png")
    p.parent.mkdir(parents=True, exist_ok=True)
    return p


def cost_curves_main(argv: list[str] | None = None) -> int:
    from common.config import parse

    ap = argparse.ArgumentParser(prog="veg cost-curves", description="Per-step graph cost of several scripted robot executions "
                                 "against one demonstration, as a PNG (the paper's Figure 3).")
    ap.add_argument("--demo-graph", required=True, help="the demonstration graph (veg demo parse) of a stacking demonstration")
    ap.add_argument("--out", required=True, help="PNG to write")
    ap.add_argument("--seed", type=int, default=1, help="robot scene seed of the executions")
    ap.add_argument("--variants", type=_variants, default=CURVE_VARIANTS, help=f"executions, of {', '.join(gt.STACK_VARIANTS)} "
                    f"(default {','.join(CURVE_VARIANTS)})")
    ap.add_argument("--size", type=_size, default=(900, 500), help="WIDTHxHEIGHT pixels (default 900x500)")

    def check(a):
        out = _png(a.out)
        g = frames_of(a.demo_graph)
        check_demo(g)
        return out, g

    args, (out, g) = parse(ap, argv, check)
    try:
        _, _, runs = executions(g, args.variants, args.seed)
    except ValueError as e:
        print(f"veg cost-curves: {e}", file=sys.stderr)
        return 1
    cost_curves(g, runs, out, args.size, g.gripper)
    for r in runs:
        print(f"  {r.variant:9s} seed {r.seed} success={str(r.success):5s} mean cost {np.nanmean(r.per_step):.4f} final {r.per_step[-1]:.4f}")
    print(f"{out}: {len(runs)} executions, {args.size[0]}x{args.size[1]} px")
    return 0


def overlay_main(argv: list[str] | None = None) -> int:
    from common.config import parse

    ap = argparse.ArgumentParser(prog="veg overlay", description="Nodes and attended edges of the demonstration graph on its "
                                 "frames, beside a scripted robot execution's, as a PNG contact sheet.")
    ap.add_argument("recording", help="the demonstration's MCAP recording (its frames)")
    ap.add_argument("--demo-graph", required=True, help="its demonstration graph (veg demo parse)")
    ap.add_argument("--out", required=True, help="PNG to write")
    ap.add_argument("--camera", default="front", help="camera of both sides")
    ap.add_argument("--variant", default="correct", choices=gt.STACK_VARIANTS, help="the robot execution")
    ap.add_argument("--seed", type=int, default=1, help="robot scene seed")
    ap.add_argument("--steps", default="", help="steps shown, comma-separated (default: 4 spread over the episode)")

    def check(a):
        out = _png(a.out)
        g = frames_of(a.demo_graph)
        check_demo(g)
        demo = demo_images(a.recording, a.camera)
        if len(demo[0]) < 2:
            raise ValueError(f"{a.recording}: {len(demo[0])} frame(s) of camera {a.camera!r}")
        from common.tasks import get_task

        n = get_task(TASK).episode_length + 1  # states: the reset and every step
        steps = sorted({0, n // 3, (2 * n) // 3, n - 1})
        if a.steps:
            try:
                steps = [int(x) for x in a.steps.split(",")]
            except ValueError:
                raise ValueError(f"--steps {a.steps!r}: expected integers, comma-separated") from None
            bad = [k for k in steps if not 0 <= k < n]
            if bad:
                raise ValueError(f"--steps {bad}: an execution of {TASK} has states 0..{n - 1}")
        return out, g, demo, steps

    args, (out, g, demo, steps) = parse(ap, argv, check)
    try:
        p, lay, runs = executions(g, [args.variant], args.seed, camera=args.camera, render=set(steps))
    except ValueError as e:
        print(f"veg overlay: {e}", file=sys.stderr)
        return 1
    overlay(g, demo, runs[0], p, lay, steps, out)
    print(f"{out}: steps {', '.join(map(str, steps))} of {args.variant} (seed {args.seed}, success={runs[0].success}) beside the demonstration")
    return 0
