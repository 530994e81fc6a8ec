"""Mutation check for PILQR's defining pieces (issue 13, item 11).

Each mutation removes one piece from a copy of ``services/controller`` (a text replacement
that must match exactly once) and runs the controller tests against the copy; the check
passes when every mutation makes at least one test fail. Run::

    PYTHONPATH=$PWD python -m tests.services.controller.mutations [NAME ...]
    # judge an older test suite (every file) against the same mutations:
    PYTHONPATH=$PWD python -m tests.services.controller.mutations --all-tests --tests /work/main/tests/services/controller

``test_mutations.py`` runs it in the suite. Prints, per mutation, the tests that caught it.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]
TESTS = Path(__file__).resolve().parent


@dataclass(frozen=True)
class Mutation:
    name: str
    file: str  # under services/controller
    old: str
    new: str
    tests: tuple[str, ...]  # test files (under tests/services/controller) expected to catch it


MUTATIONS: tuple[Mutation, ...] = (
    Mutation(
        "pi2_removed", "optimizer.py",
        'if cfg.pi2_cost == "none":',
        "if True:",
        ("test_optimizer_pieces.py",),
    ),
    Mutation(
        "pi2_on_full_cost", "optimizer.py",
        'residual if cfg.pi2_cost == "residual" else cs,',
        "cs,",
        ("test_optimizer_pieces.py",),
    ),
    Mutation(
        "step_mult_never_adapts", "optimizer.py",
        "self.step_mult = self._clip_mult(self.step_mult * factor)",
        "self.step_mult = self._clip_mult(self.step_mult)",
        ("test_optimizer_pieces.py",),
    ),
    Mutation(
        "temperatures_from_residual_only", "optimizer.py",
        "temps = np.maximum(",
        "temps = (lambda full, res: res)(",
        ("test_optimizer_pieces.py",),
    ),
    Mutation(
        "temperatures_from_full_only", "optimizer.py",
        "temps = np.maximum(",
        "temps = (lambda full, res: full)(",
        ("test_optimizer_pieces.py",),
    ),
    Mutation(
        "approximated_cost_ignores_noise", "lqr.py",
        "u = x @ policy.K[t].T + policy.k[t] + noise[:, t] @ policy.chol[t].T",
        "u = x @ policy.K[t].T + policy.k[t]",
        ("test_optimizer_pieces.py", "test_lqr.py"),
    ),
    Mutation(
        "prior_n0_dropped", "dynamics.py",
        "n0 = self.strength * (self.n_points - 2 - D) / self.n_points",
        "n0 = 0.0",
        ("test_dynamics.py",),
    ),
    Mutation(
        "damping_power_ignored", "pi2.py",
        "mult = np.maximum(mult, 1e-12) ** (1.0 / covariance_damping)",
        "mult = np.maximum(mult, 1e-12)",
        ("test_pi2.py",),
    ),
    Mutation(
        "pi2_weights_in_absolute_units", "pi2.py",
        "z = -normalized(ctg) / eta",
        "z = -(ctg - ctg.min(axis=0)) / eta",
        ("test_pi2.py",),
    ),
    Mutation(
        "exploration_floor_dropped", "optimizer.py",
        "return clamp_to_override(floor_variance(new, cfg.min_variance), self.override, cfg.min_variance), info",
        "return clamp_to_override(new, self.override, cfg.min_variance), info",
        ("test_optimizer.py",),
    ),
)


def _copy_tree(dst: Path, tests_dir: Path = TESTS) -> None:
    (dst / "services").mkdir()
    shutil.copy(ROOT / "services" / "__init__.py", dst / "services" / "__init__.py")
    shutil.copytree(ROOT / "services" / "controller", dst / "services" / "controller",
                    ignore=shutil.ignore_patterns("__pycache__"))
    os.symlink(ROOT / "common", dst / "common")
    tests = dst / "ctrl_tests"
    tests.mkdir()
    for f in tests_dir.glob("*.py"):
        if f.name.startswith(("test_", "conftest")) and f.name not in ("test_mutations.py", "test_app_imitate.py"):
            shutil.copy(f, tests / f.name)
    (dst / "pytest.ini").write_text("[pytest]\naddopts = -p no:cacheprovider\n")


def run(mutation: Mutation, tests_dir: Path = TESTS, all_tests: bool = False, first_only: bool = False) -> list[str]:
    """Failed test ids with ``mutation`` applied (empty: the mutation survived).

    ``tests_dir``: another copy of the controller tests (e.g. an older checkout's) to judge;
    ``all_tests``: run every test file there, not only the mutation's; ``first_only``: stop at
    the first failing test (pytest ``-x``): enough to know the mutation is caught, not by what all."""
    with tempfile.TemporaryDirectory(prefix=f"mut-{mutation.name}-") as tmp:
        dst = Path(tmp)
        _copy_tree(dst, tests_dir)
        src = dst / "services" / "controller" / mutation.file
        text = src.read_text()
        if text.count(mutation.old) != 1:
            raise RuntimeError(f"mutation {mutation.name}: {mutation.old!r} found {text.count(mutation.old)}x in {mutation.file}")
        src.write_text(text.replace(mutation.old, mutation.new))
        env = dict(os.environ, PYTHONPATH=str(dst), PYTHONDONTWRITEBYTECODE="1")
        files = ["ctrl_tests"] if all_tests else [f"ctrl_tests/{t}" for t in mutation.tests]
        p = subprocess.run(
            [sys.executable, "-m", "pytest", "-q", "-rf", "--no-header", "-p", "no:randomly", *(["-x"] if first_only else []), *files],
            cwd=dst, env=env, capture_output=True, text=True, timeout=300,
        )
        failed = [ln.split()[1] for ln in p.stdout.splitlines() if ln.startswith("FAILED ")]
        if p.returncode not in (0, 1):
            raise RuntimeError(f"mutation {mutation.name}: pytest exit {p.returncode}\n{p.stdout[-2000:]}{p.stderr[-2000:]}")
        return [f.removeprefix("ctrl_tests/") for f in failed]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*", help="mutations to run (default: all)")
    ap.add_argument("--tests", type=Path, default=TESTS, help="controller test folder to judge (default: this one)")
    ap.add_argument("--all-tests", action="store_true", help="run every test file, not only each mutation's")
    args = ap.parse_args(argv)
    if not args.tests.is_dir():
        print(f"--tests {args.tests}: not a folder", file=sys.stderr)
        return 2
    known = {m.name: m for m in MUTATIONS}
    bad = [n for n in args.names if n not in known]
    if bad:
        print(f"unknown mutation(s) {bad}; known: {sorted(known)}", file=sys.stderr)
        return 2
    caught: dict[str, list[str]] = {}
    for m in (known[n] for n in args.names) if args.names else MUTATIONS:
        caught[m.name] = run(m, args.tests, args.all_tests)
        print(f"{m.name:34s} {'caught by' if caught[m.name] else 'SURVIVED'} {', '.join(caught[m.name])}", flush=True)
    survived = [n for n, f in caught.items() if not f]
    print(json.dumps({"mutations": len(caught), "survived": survived}))
    return 1 if survived else 0


if __name__ == "__main__":
    sys.exit(main())
