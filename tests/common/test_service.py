"""common/service.py in one process: flags, malloc tuning, and the runtime's life cycle
(signals set stop, the liveliness token declared once, handlers restored, setup errors status 2)."""

import logging
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from common import keys, service
from common.bus import Bus, BusConfig
from tests.conftest import free_port, wait_for


class FakeLibc:
    def __init__(self, calls: list):
        self.calls = calls

    def mallopt(self, param: int, value: int) -> int:
        self.calls.append((param, value))
        return 1


@pytest.mark.unit
def test_tune_malloc_sets_both_thresholds_unless_switched_off(monkeypatch):
    calls: list = []
    monkeypatch.setattr(service.ctypes, "CDLL", lambda name: (calls.append(name), FakeLibc(calls))[1])
    monkeypatch.delenv("VEG_MALLOC_TUNING", raising=False)
    assert service.tune_malloc() is True
    assert calls == ["libc.so.6", (-3, 32 << 20), (-1, 128 << 20)]  # M_MMAP_THRESHOLD 32 MiB, M_TRIM_THRESHOLD 128 MiB
    calls.clear()
    monkeypatch.setenv("VEG_MALLOC_TUNING", "0")
    assert service.tune_malloc() is False and calls == []  # libc not even opened


@pytest.mark.unit
def test_tune_malloc_without_glibc_is_a_quiet_no(monkeypatch):
    def no_libc(name):
        raise OSError(f"{name}: cannot open shared object file")

    monkeypatch.delenv("VEG_MALLOC_TUNING", raising=False)
    monkeypatch.setattr(service.ctypes, "CDLL", no_libc)
    assert service.tune_malloc() is False
    monkeypatch.setattr(service.ctypes, "CDLL", lambda name: object())  # a libc without mallopt (musl)
    assert service.tune_malloc() is False


@pytest.mark.unit
def test_tune_malloc_on_this_glibc(monkeypatch):
    monkeypatch.delenv("VEG_MALLOC_TUNING", raising=False)
    assert service.tune_malloc() is True  # the real mallopt: the test machines run glibc


@pytest.mark.unit
def test_service_flags_are_checked_before_work(monkeypatch, capsys):
    monkeypatch.delenv("VEG_RIG", raising=False)
    parser = service.service_parser("x", "a test service")
    args = service.parse_service_args(parser, ["--rig", "demo", "--instance", "i-1", "--bus-port", "7601"])
    assert (args.rig, args.instance, args.bus_config.port) == ("demo", "i-1", 7601)
    assert service.parse_service_args(parser, []).rig == "robot"
    for argv, text in ((["--rig", "Robot"], "bad rig"), (["--instance", "a/b"], "instance"), (["--connect", "127.0.0.1:7447"], "bad endpoint")):
        with pytest.raises(SystemExit) as e:
            service.parse_service_args(parser, argv)
        assert e.value.code == 2
        err = capsys.readouterr().err
        assert "usage: veg x" in err and text in err, (argv, err)
    monkeypatch.setenv("VEG_RIG", "demo")
    assert service.parse_service_args(service.service_parser("x", ""), []).rig == "demo"


@pytest.mark.unit
def test_default_instance_is_a_valid_key_chunk_with_the_pid(monkeypatch):
    monkeypatch.setattr(service.socket, "gethostname", lambda: "My Host.example.org")
    name = service.default_instance()
    assert name == f"my-host-{os.getpid()}" and keys.alive("robot", "sim", name)
    monkeypatch.setattr(service.socket, "gethostname", lambda: "..")
    assert service.default_instance() == f"host-{os.getpid()}"


@pytest.mark.process
def test_runtime_signals_stop_ready_declares_once_and_exit_restores(bus_port, caplog, monkeypatch):
    monkeypatch.setenv("VEG_MALLOC_TUNING", "0")
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    seen: list[tuple[str, bool]] = []
    with Bus(BusConfig(port=bus_port)) as watcher, caplog.at_level(logging.INFO, logger="veg.x"):
        service.watch_alive(watcher, lambda t, alive: seen.append((t.instance, alive)), rig="robot")
        rt = service.ServiceRuntime("x", "robot", BusConfig(port=bus_port), instance="i-1")
        assert rt.instance == "i-1" and not rt.stop.is_set()
        declared = []
        real_declare = rt.bus.declare_alive
        monkeypatch.setattr(rt.bus, "declare_alive", lambda *a: (declared.append(a), real_declare(*a))[1])
        with rt:
            assert signal.getsignal(signal.SIGINT) == rt._on_signal and signal.getsignal(signal.SIGTERM) == rt._on_signal
            assert watcher.alive("robot") == []  # not alive until ready
            rt.ready()
            rt.ready()
            assert wait_for(lambda: [t.instance for t in watcher.alive("robot")] == ["i-1"])
            assert caplog.text.count("up: rig=robot instance=i-1") == 1 and declared == [("robot", "x", "i-1")]
            os.kill(os.getpid(), signal.SIGTERM)
            assert wait_for(rt.stop.is_set, timeout=5) and "SIGTERM: stopping" in caplog.text
            rt.wait()  # returns at once: stop is set; ready() again declares nothing more
            assert len(declared) == 1
        assert {s: signal.getsignal(s) for s in before} == before
        assert wait_for(lambda: watcher.alive("robot") == [])  # the token went with the session
        assert wait_for(lambda: seen == [("i-1", True), ("i-1", False)]), seen
        assert caplog.text.count("up: rig=robot") == 1 and caplog.text.rstrip().endswith("down")


@pytest.mark.process
def test_runtime_sigint_stops_wait_and_stats_are_logged(bus_port, caplog, monkeypatch):
    monkeypatch.setenv("VEG_MALLOC_TUNING", "0")
    with caplog.at_level(logging.INFO, logger="veg.y"), service.ServiceRuntime("y", "demo", BusConfig(port=bus_port)) as rt:
        threading.Timer(0.45, os.kill, (os.getpid(), signal.SIGINT)).start()
        rt.wait(stats_every=0.1, stats=lambda: {"frames": 3})
        assert rt.stop.is_set() and "SIGINT: stopping" in caplog.text
        assert "{'frames': 3}" in caplog.text  # stats every 0.1 s while waiting
        assert f"-{os.getpid()}" in rt.instance and "up: rig=demo" in caplog.text


@pytest.mark.process
def test_runtime_off_the_main_thread_leaves_signals_alone(bus_port, monkeypatch):
    monkeypatch.setenv("VEG_MALLOC_TUNING", "0")
    before = signal.getsignal(signal.SIGINT)
    got = {}

    def run():
        with service.ServiceRuntime("z", "robot", BusConfig(port=bus_port)) as rt:
            got["handler"] = signal.getsignal(signal.SIGINT)
            got["open"] = rt.bus.session is not None

    t = threading.Thread(target=run)
    t.start()
    t.join(timeout=30)
    assert got == {"handler": before, "open": True}


@pytest.mark.process
def test_runtime_that_cannot_open_its_bus_exits_2_naming_it_and_restores_signals(monkeypatch, capsys):
    monkeypatch.setenv("VEG_MALLOC_TUNING", "0")
    nobody = f"tcp/127.0.0.1:{free_port()}"
    before = signal.getsignal(signal.SIGTERM)
    rt = service.ServiceRuntime("x", "robot", BusConfig(mode="client", connect=(nobody,), router_wait_s=0))
    with pytest.raises(SystemExit) as e:
        rt.__enter__()
    assert e.value.code == 2 and signal.getsignal(signal.SIGTERM) == before
    assert f"veg x: error: no Zenoh router answers at {nobody}" in capsys.readouterr().err


@pytest.mark.unit
def test_sigusr1_prints_every_threads_stack_and_the_process_goes_on(tmp_path):
    """`kill -USR1 <pid>`: where a stuck process waits (found the stall in `veg demo`'s RPC)."""
    script = tmp_path / "wait.py"
    script.write_text(
        "import os, signal, sys, threading, time\n"
        f"sys.path.insert(0, {str(Path(__file__).resolve().parents[2])!r})\n"
        "from common.service import stacks_on_usr1\n"
        "assert stacks_on_usr1()\n"
        "def parked():\n    time.sleep(30)\n"
        "threading.Thread(target=parked, name='parked', daemon=True).start()\n"
        "os.kill(os.getpid(), signal.SIGUSR1)\n"
        "time.sleep(0.2)\nprint('still running', flush=True)\n")
    r = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "still running" in r.stdout, r.stderr
    assert "in parked" in r.stderr and "Current thread" in r.stderr, r.stderr


@pytest.mark.unit
def test_sigusr1_is_left_alone_where_stderr_is_no_file(monkeypatch):
    import io

    from common.service import stacks_on_usr1

    monkeypatch.setattr(sys, "stderr", io.StringIO())
    assert stacks_on_usr1() is False


@pytest.mark.unit
def test_a_thread_that_dies_takes_the_service_down_loudly(bus_port, caplog, monkeypatch):
    monkeypatch.setenv("VEG_BUS_PORT", str(bus_port))
    calls = []

    def tick():
        calls.append(1)
        if len(calls) == 3:
            raise ValueError("gripper pose: need finite")

    with caplog.at_level(logging.ERROR, logger="veg.test"):
        with service.ServiceRuntime("test", "robot", BusConfig(port=bus_port)) as rt:
            t = rt.every(0.01, tick, "ticker")
            assert wait_for(rt.stop.is_set, timeout=10)
            t.join(timeout=5)
    assert rt.failed and len(calls) == 3
    assert any("ticker failed: stopping the service" in r.getMessage() for r in caplog.records)
