"""No side effects at import: importing a common module (or a light service module) changes no
process-wide state and pulls in nothing heavy; the service runtime tunes malloc at start-up."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from common import service
from common.bus import BusConfig

ROOT = Path(__file__).resolve().parents[2]
COMMON = sorted(".".join(p.relative_to(ROOT).with_suffix("").parts) for p in (ROOT / "common").rglob("*.py") if p.stem != "__init__")
LIGHT = ["services.controller.config", "services.controller.run_config", "services.sim.config", "services.camera.config", "services.recorder.config",
         "services.recorder.node", "services.controller.plot", "services.controller.dynamics"]
HEAVY = ["matplotlib", "sklearn", "torch", "pybullet", "cv2"]

# Runs in a fresh interpreter: spies on ctypes (the only way to reach mallopt from Python), then
# imports the modules and reports every process-wide change it can see.
PROBE = r"""
import ctypes, json, logging, os, signal, sys, warnings
opened = []
class SpyCDLL(ctypes.CDLL):
    def __init__(self, name, *a, **kw):
        opened.append(str(name))
        super().__init__(name, *a, **kw)
    def __getattr__(self, name):
        opened.append(name)
        return super().__getattr__(name)
ctypes.CDLL = SpyCDLL
import numpy  # numpy adds its own warning filters when imported: not ours to judge
import scipy.signal  # so does scipy (the graph model, common/graph, smooths tracks with it)
before = dict(
    signals={s.name: repr(signal.getsignal(s)) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGCHLD)},
    root=(logging.root.level, len(logging.root.handlers)), env=dict(os.environ), filters=len(warnings.filters),
    switch=sys.getswitchinterval(), recursion=sys.getrecursionlimit(),
)
import importlib
for name in sys.argv[1:]:
    importlib.import_module(name)
after = dict(
    signals={s.name: repr(signal.getsignal(s)) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGCHLD)},
    root=(logging.root.level, len(logging.root.handlers)), env=dict(os.environ), filters=len(warnings.filters),
    switch=sys.getswitchinterval(), recursion=sys.getrecursionlimit(),
)
changed = sorted(k for k in before if before[k] != after[k])
print(json.dumps({"ctypes": opened, "changed": changed, "modules": sorted(m.split(".")[0] for m in sys.modules)}))
"""


def probe(*modules: str, env: dict | None = None) -> dict:
    out = subprocess.run([sys.executable, "-c", PROBE, *modules], capture_output=True, text=True, cwd=ROOT, timeout=120,
                         env={**os.environ, "PYTHONPATH": str(ROOT), **(env or {})})
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.process
def test_importing_every_common_module_changes_no_process_state():
    assert "common.bus" in COMMON and "common.codec" in COMMON and "common.fields" in COMMON and "common.recording.sink" in COMMON
    got = probe(*COMMON, *LIGHT)
    assert got["ctypes"] == [], "an import loaded a C library by ctypes (malloc tuning belongs to the service runtime)"
    assert got["changed"] == []
    assert not set(HEAVY) & set(got["modules"]), f"heavy modules imported: {set(HEAVY) & set(got['modules'])}"


@pytest.mark.process
def test_the_probe_sees_malloc_tuning_at_import():
    # The mutation: a module that tunes malloc when imported (as common/bus.py did) is caught.
    got = probe("common.service", "tests.helpers.tunes_at_import")
    assert "mallopt" in got["ctypes"]


@pytest.mark.unit
def test_package_inits_are_empty():
    inits = sorted((ROOT / "services").glob("*/__init__.py")) + sorted((ROOT / "common").glob("*/__init__.py"))
    assert ROOT / "common" / "recording" / "__init__.py" in inits
    for init in inits + [ROOT / "common" / "__init__.py", ROOT / "services" / "__init__.py"]:
        assert init.read_text().strip() == "", f"{init.relative_to(ROOT)} is not empty"


@pytest.mark.process
def test_controller_settings_import_only_numpy_beside_the_standard_library():
    """``veg imitate --bad-flag`` is refused in well under a second because the controller's settings pull in
    nothing heavy: what made it slow (1.2 s) was scipy, matplotlib and the graph. A condition, not a timing:
    every module the import loads is the standard library's, numpy's or the project's light ones."""
    code = ("import json, sys, services.controller.config, services.controller.run_config; "
            "print(json.dumps(sorted({m.split('.')[0] for m in sys.modules})))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120,
                         env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert out.returncode == 0, out.stderr
    modules = set(json.loads(out.stdout.strip().splitlines()[-1]))
    third = {m for m in modules if m not in sys.stdlib_module_names and not m.startswith("_")} - {"common", "services", "numpy"}
    assert third == set(), f"the controller's settings import {sorted(third)}"


class FakeLibc:
    def __init__(self, calls: list):
        self.calls = calls

    def mallopt(self, param: int, value: int) -> int:
        self.calls.append((param, value))
        return 1


@pytest.mark.unit
@pytest.mark.parametrize("setting,tuned", [("1", True), ("0", False)])
def test_the_service_runtime_tunes_malloc_at_start_up(monkeypatch, setting, tuned):
    calls: list = []
    monkeypatch.setattr(service.ctypes, "CDLL", lambda name: FakeLibc(calls))
    monkeypatch.setenv("VEG_MALLOC_TUNING", setting)
    service.ServiceRuntime("x", "robot", BusConfig(port=7999))
    assert calls == ([(-3, 32 << 20), (-1, 128 << 20)] if tuned else [])
