"""Shared fixtures: every test gets its own loopback bus port, so tests never hear each other."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from common.bus import Bus, BusConfig
from common.bus_config import free_port  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"


@pytest.fixture
def bus_port(monkeypatch: pytest.MonkeyPatch) -> int:
    port = free_port()
    monkeypatch.setenv("VEG_BUS_PORT", str(port))
    monkeypatch.setenv("VEG_BUS_MODE", "peer")
    return port


@pytest.fixture
def bus(bus_port: int) -> Iterator[Bus]:
    with Bus(BusConfig(port=bus_port)) as b:
        yield b


class Procs:
    """Child processes of a test; all are killed at the end."""

    def __init__(self, port: int):
        self.port = port
        self.procs: list[subprocess.Popen] = []

    def env(self) -> dict[str, str]:
        return {**os.environ, "VEG_BUS_PORT": str(self.port), "VEG_BUS_MODE": "peer", "PYTHONUNBUFFERED": "1"}

    def start(self, *args: str, **kw) -> subprocess.Popen:
        p = subprocess.Popen([sys.executable, *args], env=self.env(), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, **kw)
        self.procs.append(p)
        return p

    def veg(self, *args: str, **kw) -> subprocess.Popen:
        return self.start("-m", "common.cli", *args, **kw)

    def run_veg(self, *args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "common.cli", *args], env=self.env(), cwd=ROOT, capture_output=True, text=True, timeout=timeout)

    def close(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.kill()
            p.wait(timeout=10)
            if p.stdout:
                p.stdout.close()


@pytest.fixture
def procs(bus_port: int) -> Iterator[Procs]:
    p = Procs(bus_port)
    yield p
    p.close()


class Veg:
    """``veg`` run in this process (``common.cli.main(argv)``): for flags and help, where the test
    is about what a command says and its exit status, not about processes (a subprocess costs a
    second of imports each). ``SystemExit`` (argparse's status 2, ``--help``'s 0) is caught and
    returned as the status; any other exception propagates, as a traceback would."""

    def __init__(self, capsys: pytest.CaptureFixture[str]):
        self.capsys = capsys

    def __call__(self, *argv: str) -> subprocess.CompletedProcess:
        from common import cli

        self.capsys.readouterr()
        try:
            code = cli.main(list(argv))
        except SystemExit as e:
            code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
        out, err = self.capsys.readouterr()
        return subprocess.CompletedProcess(["veg", *argv], code, out, err)


@pytest.fixture
def veg(capsys: pytest.CaptureFixture[str], bus_port: int) -> Veg:
    return Veg(capsys)


def wait_for(cond: Callable[[], bool], timeout: float = 10.0, every: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(every)
    return cond()


LAYERS = ("unit", "process", "train")
UNMARKED = pytest.StashKey[list[str]]()


@pytest.hookimpl(tryfirst=True)  # before -m deselects: tests/test_markers.py sees every collected test
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Note each collected test whose markers break pyproject.toml's rule: none of the layers,
    ``unit`` beside another layer, or ``slow`` on a test that is not ``unit``."""
    bad = []
    for item in items:
        names = {m.name for m in item.iter_markers()}
        layers = sorted(names & set(LAYERS))
        if not layers or ("unit" in layers and len(layers) > 1) or ("slow" in names and "unit" not in layers):
            bad.append(f"{item.nodeid}: {layers + (['slow'] if 'slow' in names else []) or 'no layer marker'}")
    config.stash[UNMARKED] = bad
