"""What ``veg experiment table1`` runs: the paper's task variants (Table 1), the methods and
ablations beside VEG, the seeds, and where each run's files go. No processes here.

A run is (variant, method, seed): ``veg imitate`` on the variant's task and scene variation at that
seed (the 6 cm start perturbation of every object and the arm is the seed's, as in the paper's
section 4), with the method's flags. Seeds start at 301: none trains a shipped model (the hands
model's scene seeds are 1000-1335 and 3000-3047), none is a validation seed (2000-2005) and none
is ``bench/imitate.py``'s (101-103) or a test's.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from common.tasks import get_task

SEED0 = 301


@dataclass(frozen=True)
class Variant:
    """A row of the paper's Table 1: a task, and the scene variation it is run in."""

    name: str
    task: str
    variation: dict = field(default_factory=dict)
    paper: str = ""  # the paper's VEG result (real Baxter, 5 runs), as the paper states it
    paper_tcn: str = ""  # and its TCN baseline's


VARIANTS: tuple[Variant, ...] = (
    Variant("push-straight", "push-straight", {}, "5/5", "1/5"),  # the yellow octagon (the default block)
    Variant("push-straight-square", "push-straight", {"block": "square"}, "4/5", "0/5"),
    Variant("push-straight-grasped", "push-straight-grasped", {}, "solved", "failed"),
    Variant("push-direction-change", "push-direction-change", {}, "solved", "failed"),  # hand-edge weight 50: the task's own
    Variant("stack", "stack", {}, "4/5", "0/5"),
    Variant("stack-square", "stack", {"block": "square"}, "3/5", "0/5"),
    Variant("stack-simple", "stack-simple", {}, "5/5", "3/5"),
    Variant("pour", "pour", {}, "solved", "failed"),  # the can
    Variant("pour-tall-can", "pour", {"can": "tall_can"}, "solved", "failed"),
)
VARIANT = {v.name: v for v in VARIANTS}


@dataclass(frozen=True)
class Method:
    """VEG, or an ablation of it: the flags it adds to ``veg imitate``."""

    name: str
    flags: tuple[str, ...]
    about: str
    record_demo: bool = True  # the simulated hand's recording, parsed with learned perception (the oracle records its own)

    def applies(self, task: str) -> str | None:
        """Why this method is no ablation on ``task`` (None when it is)."""
        w = get_task(task).edge_weights
        if self.name == "no-points" and w.point == 0:
            return f"{task}'s point edges already weigh 0: the same run as veg"
        if self.name == "no-hand" and w.object == 0 and w.point == 0:
            return f"{task} has no edges but the hand's"
        return None


METHODS: tuple[Method, ...] = (
    Method("veg", (), "VEG: learned perception on both sides, PILQR"),
    Method("oracle", ("--perception", "groundtruth"), "a NAMED ORACLE: the simulator's ground truth in place of learned perception, both sides",
           record_demo=False),
    Method("no-points", ("--edge-weight", "point=0"), "VEG without point nodes (point edges weigh 0; no descriptors service)"),
    Method("no-hand", ("--edge-weight", "hand=0"), "VEG without the hand edges"),
    Method("fixed-anchor", ("--anchor", "fixed"), "VEG with one anchor for every frame (the object that travels farthest) "
                                                   "in place of motion saliency"),
    Method("lqr", ("--algorithm", "lqr"), "VEG's cost, LQR alone (no PI2)"),
    Method("pi2", ("--algorithm", "pi2"), "VEG's cost, PI2 alone (no LQR)"),
    Method("tcn", ("--cost", "tcn"), "the TCN baseline (services/tcn: a time-contrastive embedding trained on 5 + 5 simulated "
                                    "videos of the task, EfficientNet-Lite0 trunk in place of the paper's Inception), PILQR on its cost"),
)
METHOD = {m.name: m for m in METHODS}


@dataclass(frozen=True)
class Run:
    variant: Variant
    method: Method
    seed: int

    @property
    def name(self) -> str:
        return f"{self.variant.name}/{self.method.name}/seed{self.seed}"

    def folder(self, out: Path) -> Path:
        return out / "runs" / self.variant.name / self.method.name / f"seed{self.seed}"

    def imitate_argv(self, out: Path, cache: Path, extra: tuple[str, ...] = ()) -> list[str]:
        """``veg imitate``'s arguments for this run."""
        d = self.folder(out)
        argv = ["imitate", "--task", self.variant.task, "--seed", str(self.seed), "--variation", json.dumps(self.variant.variation),
                "--out", str(d / "imitate"), "--cache", str(cache), "--no-progress", *self.method.flags]
        if self.method.record_demo:
            argv.append("--record-demo")
        return argv + list(extra)


def parse_list(text: str, known: dict, what: str) -> list:
    """``a,b,c`` -> the named entries of ``known``, in the order given; ValueError naming an unknown one."""
    names = [x.strip() for x in text.split(",") if x.strip()]
    bad = [x for x in names if x not in known]
    if bad or not names:
        raise ValueError(f"--{what} {text!r}: {'unknown ' + ', '.join(bad) if bad else 'name at least one'}; expected some of "
                         f"{', '.join(known)}")
    return [known[x] for x in dict.fromkeys(names)]


def plan(variants: list[Variant], methods: list[Method], runs: int, seed0: int = SEED0) -> tuple[list[Run], list[tuple[Variant, Method, str]]]:
    """Every run, variant by variant, method by method, seed by seed; and the (variant, method) pairs
    left out, with why."""
    if not 1 <= runs <= 50:
        raise ValueError(f"--runs {runs}: 1 to 50")
    todo, skipped = [], []
    for v in variants:
        for m in methods:
            why = m.applies(v.task)
            if why:
                skipped.append((v, m, why))
                continue
            todo += [Run(v, m, seed0 + k) for k in range(runs)]
    return todo, skipped
