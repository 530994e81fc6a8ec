"""The graph's cost on its own: milliseconds per graph step (and, with the simulator, Figure 3 as a number).

1. ``step_ms``: one episode of T=30 steps against a demonstration of 3 objects + hand
   (60 frames at 10 Hz) — attention and resampling once per demonstration, then per step the
   gripper nodes by forward kinematics, 20 point nodes sampled / matched (320x240x4
   descriptor images) / lifted / made rigidly consistent, the state vector; then the smoothed cost with its gradient and
   Gauss-Newton Hessian over the episode (``GraphCost.eval``). Total / T, median over repeats.
   Perception itself (detectors, descriptor network) is not in this figure.
2. Figure 3 as a number, ``--perception groundtruth`` (the simulator's ground truth, a NAMED
   ORACLE: object centres from the simulator, hand keypoints from the simulated hand; the
   gripper nodes by forward kinematics as always). One stacking demonstration (demo rig,
   seed 0) against robot executions in the simulator on other scene seeds, driven by a
   scripted closed-loop stack on the demonstration's timing (also ground truth): ``correct``,
   ``wrong`` (the same motions on the ring instead of the block), ``halfway`` (stops mid-carry,
   block held in the air), ``cluttered`` (correct, 3 distractors the demonstration never had),
   ``held`` (correct up to the release, then holds still instead of retreating). Whether an
   execution is correct is the simulator's own success check at the end, not its name.
   Per execution the mean over steps of Eq. 1 (exact norm); ``auroc``: how well that mean
   separates correct from incorrect executions (sklearn); ``auroc_steps``: the same with every
   step pooled (steps before an execution goes wrong are identical to correct ones, so this
   one cannot reach 1); ``clutter_delta`` = mean(cluttered) - mean(correct),
   ``wrong_delta`` = mean(wrong) - mean(correct). ``--perception none`` skips this part.

3. ``chain_ms``, the per-step chain over REAL PROCESSES, side by side: the oracle (rig ``robot``:
   ``veg sim --perception groundtruth`` + ``veg graph --perception groundtruth``, a NAMED ORACLE) and
   learned perception (rig ``robot-1``: ``veg sim`` with ``--perception none``, frames only, +
   ``veg objects`` with a push-straight U-Net (``--objects-model``, else trained for the run) + ``veg
   graph --perception learned``; its demonstration is the simulated hand's ground truth (named
   oracle, the demonstration side only), registered onto the robot scene from the objects model's
   view of the reset frame). The controller's ``GraphEnv`` in this process; steps alternate
   between the two step by step with the same actions, so both see the same load. Per step (``ChainProbe``):
   ``physics``, ``render``, ``perception`` (of it ``infer``, the objects service's own figure),
   ``graph`` (of it ``graph_ms``), ``receipt``; ``sim`` is request -> the simulator's reply,
   ``chain_ms`` request -> state in hand, medians over ``--chain-steps`` steps per perception. The
   1-minute load average at the start and end and the ratio learned / oracle are printed beside them.

Ends with one JSON line: step_ms, step_ms_max, auroc, auroc_steps, clutter_delta, wrong_delta,
chain_ms (the learned chain's; the oracle's where ``--objects-model ''``), chain_perception, chain_ms_oracle,
chain_ratio, chain_stage_ms (per perception, per stage medians), chain_load_avg, perception.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from common.messages import RobotState
from common.tasks import get_task
from services.controller.rollout import ROBOT_DIM
from common.graph.attention import plan
from common.graph.config import GraphConfig
from common.graph.points import PointSettings
from services.controller import oracle
from tools import scripted as gt
from common.graph.cost import GraphCost
from common.graph.nodes import GraphFrame, GraphLayout, ObjectNode
from common.graph.points import matched_points
from common.graph.state import full_state, point_features, robot_frame

T = 30
QUICK_TRAIN_STEPS = 100  # --quick's objects model (batch 8): both push-straight objects found (40 steps miss one)
NAMES = ("block", "ring", "cup")
H, W, D = 240, 320, 4

POINTS = PointSettings()  # the point nodes timed per step (the graph service has none on the bus yet)


def synthetic_demo(rng: np.random.Generator):
    n = 60
    stamps = np.arange(n) * 0.1
    tracks = np.tile([[-0.1, 0.05, 0.02], [0.1, -0.05, 0.01], [0.0, 0.2, 0.05]], (n, 1, 1))
    tracks[:, 0, :2] += np.clip((np.arange(n) - 20) / 20, 0, 1)[:, None] * [0.2, -0.1]
    tracks += 0.001 * rng.standard_normal(tracks.shape)
    grip = tracks[:, 0] + [-0.04, 0.0, 0.0]
    hand = np.stack([grip + [0, -0.02, 0], grip + [0, 0.02, 0], grip + [0, 0, 0.09]], axis=1)
    return stamps, tracks, hand


def images(rng: np.random.Generator, r0: int, c0: int):
    desc = rng.standard_normal((H, W, D)).astype(np.float32)
    mask = np.zeros((H, W), bool)
    mask[r0:r0 + 40, c0:c0 + 40] = True
    depth = np.full((H, W), 0.8)
    return desc, mask, depth


def one_episode(rng: np.random.Generator, cfg: GraphConfig, demo, views) -> float:
    """Seconds for attention + T graph steps + the cost's derivatives of one episode."""
    stamps, tracks, hand = demo
    K = np.array([[300.0, 0, W / 2], [0, 300.0, H / 2], [0, 0, 1]])
    t0 = time.perf_counter()
    p = plan(NAMES, tracks, hand, stamps, T, cfg)
    lay = GraphLayout(NAMES, p.anchor_order(), cfg.wrist_edge, ROBOT_DIM)
    cost = GraphCost(lay, p, get_task("pour").edge_weights, cfg)
    X = np.zeros((T, ROBOT_DIM + lay.dim))
    (dd, md, zd), (dr, mr, zr) = views
    for t in range(T):
        msg = RobotState(t=t, joint_positions=np.zeros(7), ee_position=p.objects[t, 0] + [-0.04, 0, 0.01],
                         ee_quaternion=np.array([1.0, 0.0, 0.0, 0.0]), gripper=0.04)
        objs = [ObjectNode(n, p.objects[t, j] + 0.01) for j, n in enumerate(NAMES)]
        robot = robot_frame(objs, msg)
        demo_objs = {n: ObjectNode(n, p.objects[t, j]) for j, n in enumerate(NAMES)}
        Pd, Pi = matched_points(dd, md, zd, K, None, dr, mr, zr, K, None, POINTS.n_points, rng, POINTS.match_max_distance,
                                POINTS.rigid_threshold)
        a = lay.anchors[0]
        demo_f = GraphFrame("demo", demo_objs, points={a: Pd})
        robot_f = GraphFrame("robot", robot.objects, robot.hand, points={a: Pi})
        X[t] = full_state(np.zeros(ROBOT_DIM), robot_f, lay, point_features(demo_f, robot_f, lay))
    c = cost.eval(X, np.zeros((T, 4)))
    assert c.valid.all()
    return time.perf_counter() - t0


# --- 2. executions in the simulator, ground-truth perception (named oracle) -----------------------
def stack_demo(node, seed: int):
    from services.sim.node import run_demonstration

    frames = [node.ground_truth() for _ in run_demonstration(node, "stack", seed)]
    return oracle.demo_tracks(frames, ("block", "ring"), get_task("stack").dt)


def figure3(seeds: list[int], cfg: GraphConfig) -> dict:
    from sklearn.metrics import roc_auc_score

    from common.graph.attention import active_blocks, demo_frame
    from common.graph.nodes import step_cost
    from services.sim.node import SimNode

    t0 = time.perf_counter()
    weights = get_task("stack").edge_weights
    with SimNode() as node:
        names, tracks, hand, stamps = stack_demo(node, 0)
        p = plan(names, tracks, hand, stamps, len(stamps), cfg)
        lay = GraphLayout(names, p.anchor_order(), cfg.wrist_edge)
        demo = [demo_frame(p, t) for t in range(len(stamps))]
        active = [active_blocks(lay, row) for row in p.anchors]
        runs = []
        for seed in seeds:
            for kind in gt.STACK_VARIANTS:
                frames, ok = gt.scripted_stack(node, seed, kind)
                c = [step_cost(demo[t], frames[t], lay, active[t], weights, cfg) for t in range(len(frames))]
                if not all(x.valid for x in c):
                    raise RuntimeError(f"{kind} seed {seed}: invalid steps {[t for t, x in enumerate(c) if not x.valid]}")
                runs.append({"kind": kind, "seed": seed, "success": ok, "per_step": np.array([x.value for x in c])})
    print(f"stacking: 1 demonstration (seed 0, anchors {', '.join(p.anchor_order())}) vs {len(runs)} executions, "
          f"perception=groundtruth (named oracle), {time.perf_counter() - t0:.1f} s")
    for r in runs:
        print(f"  {r['kind']:9s} seed {r['seed']}  success={str(r['success']):5s}  mean cost {r['per_step'].mean():.4f}"
              f"  final {r['per_step'][-1]:.4f}")
    y = np.array([not r["success"] for r in runs])
    score = np.array([r["per_step"].mean() for r in runs])
    mean = {k: float(np.mean([r["per_step"].mean() for r in runs if r["kind"] == k])) for k in gt.STACK_VARIANTS}
    out = {"auroc": None, "auroc_steps": None}
    if y.any() and not y.all():
        out["auroc"] = float(roc_auc_score(y, score))
        ys = np.concatenate([np.full(len(r["per_step"]), not r["success"]) for r in runs])
        out["auroc_steps"] = float(roc_auc_score(ys, np.concatenate([r["per_step"] for r in runs])))
    else:
        print("  all executions have the same outcome: no AUROC")
    out["clutter_delta"] = mean["cluttered"] - mean["correct"]
    out["wrong_delta"] = mean["wrong"] - mean["correct"]
    out["mean_cost"] = {k: round(v, 4) for k, v in mean.items()}
    return out


class ChainProbe:
    """When each piece of a step reached this process (wall-clock ns, by the step's stamp): the robot
    state, the simulator's ground-truth scene message (published right after the step's camera frame:
    the frame itself is not subscribed here, as a 380 kB frame per step to one more subscriber costs
    the chain ~10 ms, measured), the object nodes and the graph state. Stages per step, from the
    request: ``physics`` (request -> robot state: the simulator's physics and publishing), ``render``
    (robot state -> scene message: render, encoding and publishing of the frame), ``perception``
    (-> object nodes: the objects service's decoding, inference (``infer``, its own figure) and
    publishing; for the oracle the ground-truth detections, published with the frame), ``graph``
    (object nodes -> graph state: the join and the graph's computation, ``graph_ms``), ``receipt``
    (graph state -> state in hand in the controller's GraphEnv, after the simulator's reply)."""

    def __init__(self, bus, rig: str, objects_key: str):
        from common import keys

        self.at: dict[str, dict[int, int]] = {k: {} for k in ("robot", "frame", "objects", "graph")}
        streams = {"robot": keys.sim_robot_state(rig), "frame": keys.sim_ground_truth(rig), "objects": objects_key,
                   "graph": keys.graph_state(rig)}
        for name, key in streams.items():
            bus.subscribe(key, None, lambda smp, name=name: self._on(name, smp), mode="reliable", history=False, capacity=256)

    def _on(self, name: str, smp) -> None:
        from common.recording.header import read_stamp_ns

        self.at[name].setdefault(read_stamp_ns(smp.payload), smp.recv_ns)


class TimedClient:
    """A SimClient noting, per step, when the request went and the reply came, and its stamp."""

    def __init__(self, worker):
        self.worker, self.calls = worker, []

    def _timed(self, fn, *a):
        t0 = time.time_ns()
        msg = fn(*a)
        self.calls.append((t0, time.time_ns(), msg.header.stamp_ns))
        return msg

    def reset(self, *a):
        return self._timed(self.worker.reset, *a)

    def step(self, u):
        return self._timed(self.worker.step, u)


def chain(n_steps: int, objects_model: str = "") -> dict:
    """The per-step chain over real processes, side by side: the oracle (rig ``robot``: sim with
    ``--perception groundtruth`` + graph) and, with ``objects_model``, learned perception (rig
    ``robot-1``: sim with ``--perception none`` + ``veg objects`` + graph); steps alternate between
    the two (the same actions), so both see the same load. Returns per perception chain_ms and stage medians."""
    import os
    import socket
    import subprocess
    import sys
    import tempfile
    from pathlib import Path

    from common import keys
    from common.bus import Bus, BusConfig
    from common.messages import GraphState
    from services.controller.rollout import GraphEnv, GraphStates, InvalidStep, SimWorker, StageTimes
    from services.controller.oracle import record_groundtruth
    from services.objects.locate import perceived_start

    t0 = time.perf_counter()
    with socket.socket() as sk:
        sk.bind(("127.0.0.1", 0))
        port = sk.getsockname()[1]
    tmp = Path(tempfile.mkdtemp(prefix="veg-bench-graph-"))
    demo_gt = record_groundtruth("push-straight", 0)  # registered by ground truth (named oracle)
    runs = {"groundtruth": ("robot", demo_gt, demo_gt.save(tmp / "demo_groundtruth.npz"))}
    if objects_model:
        raw = record_groundtruth("push-straight", 0, align=False)  # the demonstration side: ground truth (named oracle)
        start, _ = perceived_start(objects_model, "push-straight", 0, raw.robot_variation())
        demo_l, _ = raw.registered(start, "learned")  # registered from the objects model's view of the robot scene
        runs["learned"] = ("robot-1", demo_l, demo_l.save(tmp / "demo_learned.npz"))
    env = {**os.environ, "VEG_BUS_PORT": str(port), "VEG_BUS_MODE": "peer", "VEG_LOG": "WARNING",
           "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    cmds = []
    for perception, (rig, _, path) in runs.items():
        sim_p = "groundtruth" if perception == "groundtruth" else "none"
        cmds.append(["sim", "--rig", rig, "--perception", sim_p])
        if perception == "learned":
            cmds.append(["objects", "--rig", rig, "--model", objects_model])
        cmds.append(["graph", "--rig", rig, "--demo", str(path), "--perception", perception])
    children = [subprocess.Popen([sys.executable, "-m", "common.cli", *c], env=env, stdout=subprocess.DEVNULL) for c in cmds]
    out: dict = {}
    try:
        with Bus(BusConfig(port=port)) as bus:
            setups = {}
            for perception, (rig, demo, _) in runs.items():
                states = GraphStates()
                bus.subscribe(keys.graph_state(rig), GraphState, states.on_state, mode="reliable", history=False)
                okey = keys.groundtruth_objects(rig, "front") if perception == "groundtruth" else keys.objects_detections(rig, "front")
                probe = ChainProbe(bus, rig, okey)
                client = TimedClient(SimWorker(bus.call, rig, 60.0))
                ge = GraphEnv(client, states, rig, "push-straight", 0, demo.robot_variation(), demo.dim, 10.0, StageTimes(),
                              state_key=keys.graph_state(rig), perception=perception)
                setups[perception] = (ge, client, probe)
            bus.wait_alive([(rig, s) for rig, *_ in runs.values() for s in ("sim", "graph")]
                           + ([(runs["learned"][0], "objects")] if "learned" in runs else []), 120)
            load = {"start": round(os.getloadavg()[0], 2)}
            rng = np.random.default_rng(0)
            done, invalid = 0, dict.fromkeys(runs, 0)
            per_ep = demo_gt.T - 1
            while done < n_steps:
                k = min(per_ep, n_steps - done)
                actions = [np.r_[rng.uniform(-0.01, 0.01, 3), 0.0] for _ in range(k)]
                live = dict(setups)  # step by step in turn, the same actions on both: both see the same load
                for i in range(k + 1):
                    for name, (ge, _client, _) in list(live.items()):
                        try:
                            ge.reset(0) if i == 0 else ge.step(actions[i - 1])
                        except InvalidStep as e:  # that episode is over for this perception; the other goes on
                            invalid[name] += 1
                            live.pop(name)
                            print(f"  {name}: {e}")
                done += k
            load["end"] = round(os.getloadavg()[0], 2)
            time.sleep(0.3)  # the probes' last samples
            for name, (ge, client, probe) in setups.items():
                ms = ge.times.summary()
                st = {"physics": [], "render": [], "perception": [], "graph": [], "receipt": []}
                states_in_hand = ge.times.per_step["chain_ms"]
                for (t_req, t_rep, stamp), chain_ms in zip(client.calls, states_in_hand):
                    a = probe.at
                    if not all(stamp in a[k] for k in a):
                        continue
                    st["physics"].append(a["robot"][stamp] - t_req)
                    framed = min(a["frame"][stamp], a["objects"][stamp])  # the oracle's detections go out before the scene message
                    st["render"].append(framed - a["robot"][stamp])
                    st["perception"].append(a["objects"][stamp] - framed)
                    st["graph"].append(a["graph"][stamp] - a["objects"][stamp])
                    st["receipt"].append(t_req + 1e6 * chain_ms - max(a["graph"][stamp], t_rep))
                stage = {k: round(float(np.median(v)) / 1e6, 2) for k, v in st.items() if v}
                stage.update({k.removesuffix("_ms"): v["median"] for k, v in ms.items() if k != "chain_ms"})
                out[name] = {"chain_ms": ms["chain_ms"]["median"], "chain_p90_ms": ms["chain_ms"]["p90"], "n": ms["chain_ms"]["n"],
                             "stage_ms": stage, "invalid_episodes": invalid[name]}
            out["load_avg"] = load
    finally:
        for c in children:
            c.terminate()
        for c in children:
            c.wait(timeout=30)
    print(f"per-step chain over real processes, side by side (steps alternating; {time.perf_counter() - t0:.1f} s with start-up, "
          f"1-min load average {out['load_avg']['start']} -> {out['load_avg']['end']}):")
    for name in runs:
        r = out[name]
        what = ("sim --perception groundtruth + graph (NAMED ORACLE)" if name == "groundtruth" else
                "sim --perception none + objects (learned U-Net) + graph; demonstration: ground truth (named oracle), "
                "registered from the objects model's view")
        print(f"  {name:11s} ({what}): chain_ms median {r['chain_ms']:.1f} (p90 {r['chain_p90_ms']:.1f}) over {r['n']} states, "
              f"{r['invalid_episodes']} invalid episodes")
        print("      stages (median ms): " + ", ".join(f"{k} {v:.1f}" for k, v in r["stage_ms"].items()))
    if "learned" in out:
        out["ratio"] = round(out["learned"]["chain_ms"] / out["groundtruth"]["chain_ms"], 3)
        print(f"  learned / oracle chain_ms: {out['ratio']:.2f}")
    return out


def train_objects(quick: bool):
    """The push-straight objects model, trained for this run (the trainer's recipe; --quick: fewer steps)."""
    import tempfile
    from pathlib import Path

    from services.objects.config import TrainConfig
    from services.objects.fitting import train_and_save
    from services.objects.frames import sim_scenes

    t0 = time.perf_counter()
    cfg = TrainConfig(out=str(Path(tempfile.mkdtemp(prefix="veg-bench-objects-")) / "push-straight.pt"),
                      names=("purple_ring", "yellow_octagon"), progress=False, **({"steps": QUICK_TRAIN_STEPS, "batch": 8} if quick else {}))
    path, stats, _ = train_and_save(sim_scenes("push-straight"), cfg)
    print(f"objects model for the learned chain: {stats.steps} steps in {stats.seconds:.1f} s ({time.perf_counter() - t0:.1f} s with the "
          f"scenes), {path}")
    return path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats (< 30 s)")
    ap.add_argument("--repeats", type=int, default=None, help="episodes timed (default 20, --quick 5)")
    ap.add_argument("--perception", choices=("groundtruth", "none"), default="groundtruth",
                    help="perception for the simulated executions: groundtruth (named oracle) or none (skip)")
    ap.add_argument("--seeds", type=int, default=None, help="robot scene seeds for the executions (default 4, --quick 2)")
    ap.add_argument("--no-wrist-edge", action="store_true", help="leave out the wrist <-> gripper centre edge")
    ap.add_argument("--chain-steps", type=int, default=None, help="steps of the per-step chain over real processes (default 60, --quick 10; 0: skip)")
    ap.add_argument("--objects-model", default=None, help="the learned chain's objects model (veg train objects --sim push-straight --names "
                    "purple_ring yellow_octagon); default: trained for this run (~30-60 s; --quick: a short training); '': oracle chain only")
    args = ap.parse_args()
    reps = args.repeats or (5 if args.quick else 20)
    n_seeds = args.seeds or (2 if args.quick else 4)
    if reps < 1:
        ap.error("--repeats must be at least 1")
    if n_seeds < 1:
        ap.error("--seeds must be at least 1")
    chain_steps = args.chain_steps if args.chain_steps is not None else (10 if args.quick else 60)
    if chain_steps < 0:
        ap.error("--chain-steps must not be negative")
    rng = np.random.default_rng(0)
    cfg = GraphConfig(wrist_edge=not args.no_wrist_edge)
    demo = synthetic_demo(rng)
    views = (images(rng, 100, 140), images(rng, 80, 160))
    one_episode(rng, cfg, demo, views)  # warm-up
    secs = [one_episode(rng, cfg, demo, views) for _ in range(reps)]
    step_ms = 1e3 * np.array(secs) / T
    print(f"graph step ({len(NAMES)} objects + hand + {POINTS.n_points} points, T={T}, descriptors {W}x{H}x{D}): "
          f"median {np.median(step_ms):.2f} ms, max {step_ms.max():.2f} ms over {reps} episodes")
    fig = {"auroc": None, "auroc_steps": None, "clutter_delta": None, "wrong_delta": None}
    if args.perception == "groundtruth":
        fig = figure3(list(range(1, n_seeds + 1)), cfg)
        if fig["auroc"] is not None:
            print(f"AUROC {fig['auroc']:.3f} (per execution), {fig['auroc_steps']:.3f} (steps pooled); "
                  f"clutter - correct {fig['clutter_delta']:+.4f}, wrong - correct {fig['wrong_delta']:+.4f}")
    ch: dict = {"chain_ms": None, "chain_perception": None, "chain_stage_ms": None}
    if args.perception == "groundtruth" and chain_steps:
        model = args.objects_model
        if model is None:  # train the push-straight objects model for this run (veg train objects --sim push-straight)
            model = str(train_objects(args.quick))
        r = chain(chain_steps, model or "")
        main_p = "learned" if "learned" in r else "groundtruth"  # the target is the learned chain's
        ch = {"chain_ms": r[main_p]["chain_ms"], "chain_perception": main_p, "chain_ms_oracle": r["groundtruth"]["chain_ms"],
              "chain_ratio": r.get("ratio"), "chain_stage_ms": {k: r[k]["stage_ms"] for k in ("learned", "groundtruth") if k in r},
              "chain_load_avg": r["load_avg"]}
    rnd = {k: (round(v, 4) if isinstance(v, float) else v) for k, v in fig.items()}
    print(json.dumps({
        "step_ms": round(float(np.median(step_ms)), 3),
        "step_ms_max": round(float(step_ms.max()), 3),
        **rnd,
        **ch,
        "perception": None if args.perception == "none" else args.perception,
        "wrist_edge": cfg.wrist_edge,
        "repeats": reps,
        "seeds": n_seeds if args.perception != "none" else 0,
    }))


if __name__ == "__main__":
    main()
