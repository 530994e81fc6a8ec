"""The veg command between real processes: list, liveliness, info, echo, launcher."""

import json
import signal
import subprocess
import sys
import time

import pytest

from common import keys
from common.messages import RGBDFrame
from common.cli import COMMANDS
from tests.conftest import ROOT, wait_for


def live(procs):
    r = procs.run_veg("list", "--json")
    assert r.returncode == 0, r.stderr
    return [(t["service"], t["instance"]) for t in json.loads(r.stdout)]


@pytest.mark.process
def test_killed_service_disappears_from_list(procs, bus, tmp_path):
    # Waits on the tokens from this process (a `veg list` process costs a second), then `veg list` says the same.
    def here():
        return [(t.service, t.instance) for t in bus.alive()]

    rec = procs.veg("record", "--out", str(tmp_path / "a.mcap"), "--instance", "rec-1")
    assert wait_for(lambda: ("recorder", "rec-1") in here(), timeout=30)
    assert ("recorder", "rec-1") in live(procs)
    rec.kill()
    rec.wait(timeout=10)
    assert wait_for(lambda: ("recorder", "rec-1") not in here(), timeout=30)
    assert ("recorder", "rec-1") not in live(procs)


@pytest.mark.process
def test_help_and_unknown_command(procs, veg):
    # One real process: the installed entry point prints the help and exits 0.
    r = procs.run_veg("--help")
    assert r.returncode == 0 and "record" in r.stdout and "replay" in r.stdout
    # Every command's own help, in this process (the same main, the same argv).
    r = veg("--help")
    assert r.returncode == 0 and all(f"  {cmd} " in r.stdout for cmd in COMMANDS)
    r = veg("fly")
    assert r.returncode == 2 and "unknown command 'fly'" in r.stderr
    for cmd in COMMANDS:
        argv = ("demo", "record", "--help") if cmd == "demo" else (cmd, "--help")
        r = veg(*argv)
        assert r.returncode == 0 and r.stdout.startswith("usage: veg ") and not r.stderr, cmd


@pytest.mark.process
def test_bad_bus_flags_fail_before_work(procs, veg):
    r = procs.run_veg("list", "--rig", "Robot")
    assert r.returncode == 2 and "bad rig" in r.stderr and "Traceback" not in r.stderr
    r = veg("list", "--connect", "127.0.0.1:7447")
    assert r.returncode == 2 and "bad endpoint" in r.stderr
    r = veg("list", "--rig", "Robot")
    assert r.returncode == 2 and "bad rig" in r.stderr


@pytest.mark.process
def test_info_and_echo(procs, bus, veg, tmp_path):
    key = keys.camera_rgbd("robot", "front")
    echo = procs.veg("echo", key, "-n", "3")
    # Echo is the only subscriber yet: a publisher here matches once echo's subscription is declared.
    assert bus.publisher(key, RGBDFrame).wait_matched(30), echo.poll()
    rec = procs.veg("record", "--out", str(tmp_path / "a.mcap"))
    # The publisher waits for a subscriber, and echo is one: wait until the recorder is up too.
    assert wait_for(lambda: any(t.service == "recorder" for t in bus.alive()), timeout=30)
    pub = procs.start("-m", "tests.helpers.publish_frames", key, "12")
    assert pub.wait(timeout=60) == 0
    out, _ = echo.communicate(timeout=30)
    assert out.count("veg.RGBDFrame") == 3 and "depth=<width=64 height=48 encoding='16UC1'" in out
    rec.send_signal(signal.SIGINT)
    rec.wait(timeout=30)
    r = veg("info", str(tmp_path / "a.mcap"), "--json")  # in this process: info reads a file
    info = json.loads(r.stdout)
    assert info["messages"] == 12 and info["channels"][0]["schema"] == "veg.RGBDFrame" and info["complete"]
    assert "veg.recorder" in info["metadata"]
    r = veg("info", str(tmp_path / "a.mcap"))
    assert "veg/robot/camera/front/rgbd" in r.stdout and "veg.RGBDFrame" in r.stdout


@pytest.mark.process
def test_up_prefixes_logs_restarts_crashes_and_stops_all(procs, tmp_path):
    marker = tmp_path / "runs"
    # A "service" that crashes on its first two runs: the launcher must restart it.
    crash = f"import pathlib,sys,time; p=pathlib.Path({str(marker)!r}); n=int(p.read_text() if p.exists() else 0)+1; p.write_text(str(n)); print('run', n, flush=True); sys.exit(3) if n<3 else time.sleep(60)"
    from common import launcher

    children = launcher.build_children(["recorder"], {"recorder": ["--out", str(tmp_path / "up.mcap")]}, launcher.BusConfig(port=procs.port))
    children.append(launcher.Child("crashy", [sys.executable, "-c", crash], procs.env()))
    import io

    out = io.StringIO()
    up = launcher.Launcher(children, max_restarts=5, out=out, restart_delay_s=0.01)  # the policy's delays: test_launcher.py
    import threading

    t = threading.Thread(target=up.run)
    t.start()
    assert wait_for(lambda: "crashy | run 3" in out.getvalue(), timeout=30)
    assert wait_for(lambda: "recorder | " in out.getvalue() and "veg.recorder: up" in out.getvalue(), timeout=30)
    up.stop.set()
    t.join(timeout=30)
    text = out.getvalue()
    assert text.count("crashed (status 3)") == 2
    assert "veg.recorder: down" in text
    assert all(c.proc.poll() is not None for c in children)


@pytest.mark.unit
def test_up_rejects_unknown_services(veg):
    r = veg("up", "teleporter")
    assert r.returncode == 2 and "unknown service 'teleporter'" in r.stderr


@pytest.mark.process
def test_up_stops_all_when_a_service_rejects_its_flags(procs):
    r = procs.run_veg("up", "recorder", "--args", "recorder=--compression brotli", timeout=60)
    assert r.returncode == 1 and "rejected its flags" in r.stdout


@pytest.mark.unit
def test_demo_help(veg):
    r = veg("demo", "record", "--help")
    assert r.returncode == 0 and "--preview" in r.stdout and "--task" in r.stdout


@pytest.mark.unit
def test_hz_says_a_stream_stopped_instead_of_its_last_rate():
    from common.cli import hz_line

    snap = [(10.0 + 0.1 * i, 1000) for i in range(11)]  # 10 Hz until t=11.0
    assert hz_line("k", snap, 11.05).startswith("k: 10.0 Hz")
    assert hz_line("k", snap, 11.5).startswith("k: 10.0 Hz")  # within 1 s: still running
    assert hz_line("k", snap, 12.5) == "k: no messages for 1.5 s (was 10.0 Hz): stopped"
    slow = [(10.0 + 2.0 * i, 10) for i in range(4)]  # 0.5 Hz: stopped only after 3 gaps (6 s)
    assert "Hz  " in hz_line("k", slow, 20.0) and hz_line("k", slow, 22.5).endswith("stopped")
    assert hz_line("k", [], 0.0) == "k: no messages"


@pytest.mark.process
def test_a_tool_exits_although_its_bus_never_closes():
    # `veg hz` / `veg echo` stopped by Ctrl-C must end: a close that hangs is given up after its timeout
    code = ("import time\nfrom common.cli import close_within\n"
            "class Stuck:\n    def close(self):\n        time.sleep(60)\n"
            "print('closing', flush=True)\nclose_within(Stuck(), 0.2)\nprint('not reached')\n")
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=30, cwd=ROOT)
    assert r.returncode == 0 and time.monotonic() - t0 < 20
    assert r.stdout == "closing\n" and "did not close within 0.2 s" in r.stderr
    assert 'in close' in r.stderr, r.stderr  # the stuck close's stack, to find where it hangs


@pytest.mark.unit
@pytest.mark.parametrize("command", ["echo", "hz"])
def test_a_bad_key_expression_is_exit_2_naming_it(veg, command):
    r = veg(command, "veg//robot", "-n", "1") if command == "echo" else veg(command, "veg//robot")
    assert r.returncode == 2 and "'veg//robot' is not a Zenoh key expression" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.unit
def test_info_on_a_file_that_is_not_mcap_says_so_and_fails(veg, tmp_path):
    png = tmp_path / "demo.png"
    png.write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 64)
    r = veg("info", str(png))
    assert r.returncode == 2 and "not an MCAP recording" in r.stderr and "CUT OFF" not in r.stdout


@pytest.mark.unit
def test_version_and_help_texts_render(veg):
    r = veg("--version")
    assert r.returncode == 0 and r.stdout.strip().startswith("veg ") and r.stdout.strip().split()[1][0].isdigit()
    r = veg("objects", "--help")  # a help text with "%" in it (seq % replicas) once printed argparse's internals
    assert r.returncode == 0 and "seq % replicas == replica" in r.stdout and "option_strings" not in r.stdout
