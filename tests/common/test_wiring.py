"""The wiring every command shares (common.config.parse, the registry, launched(), Bus.wait_alive):
bad input fails in the parse step with exit status 2 and a named message, before any work."""

import argparse
import subprocess
import sys
import threading
import time

import pytest

from common import registry
from common.bus import Bus, BusConfig
from common.config import add_dataclass_arguments, dataclass_from_args, parse
from common.errors import Stopped
from common.launcher import Child, launched
from common.liveliness import ServicesAbsent
from common.service import service_parser
from services.camera.config import CameraConfig


def _exit(parser, argv, build, capsys) -> str:
    with pytest.raises(SystemExit) as e:
        parse(parser, argv, build)
    assert e.value.code == 2
    return capsys.readouterr().err


@pytest.mark.unit
def test_parse_turns_config_file_and_flag_errors_into_exit_2(capsys, monkeypatch):
    monkeypatch.delenv("VEG_RIG", raising=False)
    parser = service_parser("camera", "test")
    add_dataclass_arguments(parser, CameraConfig)
    build = lambda a: dataclass_from_args(CameraConfig, a)  # noqa: E731
    assert "rate_hz 0.0: must be positive" in _exit(parser, ["--rate-hz", "0"], build, capsys)
    assert "bad rig 'Robot'" in _exit(parser, ["--rig", "Robot"], build, capsys)

    def opens(a):
        open("/nonexistent-folder/x.json")  # an OSError in the build step: named, exit 2

    assert "No such file or directory: '/nonexistent-folder/x.json'" in _exit(parser, [], opens, capsys)
    args, config = parse(parser, ["--camera", "side"], build)
    assert config.camera == "side" and args.rig == "robot" and not args.rig_given and isinstance(args.bus_config, BusConfig)
    monkeypatch.setenv("VEG_RIG", "demo")
    args, _ = parse(parser, [], build)
    assert args.rig == "demo" and not args.rig_given  # from the environment, not the command line
    assert parse(parser, ["--rig", "robot-2"], build)[0].rig_given


@pytest.mark.unit
def test_one_registry_for_the_cli_and_the_launcher():
    from common.cli import COMMANDS
    from common.launcher import PLANNED, SERVICES

    assert SERVICES == {s.name: s.module for s in registry.SERVICES if s.module}
    assert set(PLANNED) == set()  # every service is built
    assert SERVICES["graph"] == "services.graph"
    assert set(COMMANDS) == set(registry.TOOLS) | {c for s in registry.SERVICES for c in s.commands}
    assert COMMANDS["record"][0] == "services.recorder.__main__:record_main"


@pytest.mark.process
def test_launched_starts_children_and_stops_them_on_exit():
    child = Child("sleeper", [sys.executable, "-c", "import time; time.sleep(60)"], {})
    t0 = time.monotonic()
    with launched([child], out=open("/dev/null", "w")) as launcher:
        assert launcher.failure() is None
        deadline = time.monotonic() + 10
        while child.proc is None and time.monotonic() < deadline:
            time.sleep(0.01)
        proc = child.proc
        assert proc is not None and proc.poll() is None
    assert proc.poll() is not None and time.monotonic() - t0 < 10  # stopped by leaving the block


@pytest.mark.process
def test_wait_alive_waits_for_named_services_and_names_the_missing(bus: Bus):
    with pytest.raises(ServicesAbsent, match=r"sim@robot-1 did not come up within 0.3 s"):
        bus.wait_alive([("robot-1", "sim")], 0.3)
    with pytest.raises(ServicesAbsent, match="worker crashed"):
        bus.wait_alive([("robot-1", "sim")], 10, failed=lambda: "worker crashed")
    stop = threading.Event()
    stop.set()
    with pytest.raises(Stopped):
        bus.wait_alive([("robot-1", "sim")], 10, stop=stop)
    with Bus(BusConfig.from_env()) as other:
        threading.Timer(0.3, other.declare_alive, ("robot-1", "sim", "inst-1")).start()
        t0 = time.monotonic()
        bus.wait_alive([("robot-1", "sim")], 10)
        assert time.monotonic() - t0 < 5


@pytest.mark.process
@pytest.mark.parametrize("argv, problem", [
    (["record", "--out", "nofolder/a.mcap"], "folder nofolder does not exist"),
    (["record", "--out", "/proc/a.mcap"], "/proc/a.mcap"),  # the folder exists, the file cannot be made: still before work
    (["record", "--out", "a.mcap", "--compression", "bz2"], "invalid choice: 'bz2'"),
    (["replay", "missing.mcap"], "no such recording: missing.mcap"),
    (["imitate", "--task", "juggle"], "unknown task 'juggle'"),
    (["controller", "--rigs", "demo"], "'demo' is a demonstration rig"),
])
def test_commands_reject_bad_input_with_exit_2_and_a_named_message(argv, problem, tmp_path):
    r = subprocess.run([sys.executable, "-m", "common.cli", *argv], capture_output=True, text=True, timeout=60, cwd=tmp_path,
                       env={**__import__("os").environ, "PYTHONPATH": str(__import__("pathlib").Path(__file__).resolve().parents[2])})
    assert r.returncode == 2, r.stderr
    assert problem in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert not list(tmp_path.glob("*.mcap"))  # no work was done


@pytest.mark.unit
def test_parse_serves_any_parser():
    parser = argparse.ArgumentParser(prog="t")
    parser.add_argument("--n", type=int, default=1)
    args, n = parse(parser, ["--n", "3"], lambda a: a.n * 2)
    assert n == 6 and not hasattr(args, "rig")


@pytest.mark.unit
def test_rig_kinds_live_in_one_rule():
    from common import keys
    from services.sim.config import SimServiceConfig

    assert [keys.rig_kind(r) for r in ("demo", "robot", "robot-3", "demo-1")] == ["demo", "robot", "robot", "demo"]
    for bad in ("robots", "lab", "robot_1"):
        with pytest.raises(ValueError, match="a simulator rig is demo or robot"):
            keys.rig_kind(bad)
    with pytest.raises(ValueError, match="a simulator rig is demo or robot"):
        SimServiceConfig(rig="lab")
    with pytest.raises(ValueError, match="wait_subscribers_s -1"):
        SimServiceConfig(rig="demo", wait_subscribers_s=-1)
    assert SimServiceConfig(rig="robot-2").scene_rig == "robot"
