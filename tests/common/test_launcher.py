"""The launcher's restart policy: crashes are counted in a window, delays are configurable."""

import io
import sys
import threading
import time

import pytest

from common import launcher
from tests.conftest import wait_for


def _crashy(tmp_path, runs: int, alive_s: float) -> launcher.Child:
    """A service that stays up ``alive_s`` then crashes (status 3), ``runs`` times, then stays up."""
    marker = tmp_path / "runs"
    code = (f"import pathlib,sys,time; p=pathlib.Path({str(marker)!r}); n=int(p.read_text() if p.exists() else 0)+1; "
            f"p.write_text(str(n)); print('run', n, flush=True); time.sleep({alive_s}); sys.exit(3) if n<={runs} else time.sleep(60)")
    return launcher.Child("crashy", [sys.executable, "-c", code], {})


def _run(up: launcher.Launcher) -> threading.Thread:
    t = threading.Thread(target=up.run, daemon=True)
    t.start()
    return t


@pytest.mark.process
def test_crashes_spread_over_time_are_restarted_forever(tmp_path):
    # Seen: after the sixth crash over any span of time, `veg up` stopped everything.
    out = io.StringIO()
    # Each run stays up twice the window: no two crashes fall within one window. 4 crashes are
    # more than max_restarts + 1 = 3, where counting every crash (the defect) gives up.
    up = launcher.Launcher([_crashy(tmp_path, runs=4, alive_s=0.2)], max_restarts=2, out=out, restart_window_s=0.1, restart_delay_s=0.01)
    t = _run(up)
    assert wait_for(lambda: "crashy | run 5" in out.getvalue(), timeout=40), out.getvalue()
    up.stop.set()
    t.join(timeout=30)
    text = out.getvalue()
    assert text.count("crashed (status 3)") == 4 and up.failed is None
    assert "restart in 0.01 s (1/2 within 0.1 s, 4 in all)" in text  # the delay starts afresh each time
    assert "(2/2 within" not in text  # never two crashes in one window


@pytest.mark.process
def test_a_burst_of_crashes_within_the_window_gives_up(tmp_path):
    out = io.StringIO()
    up = launcher.Launcher([_crashy(tmp_path, runs=50, alive_s=0.0)], max_restarts=3, out=out, restart_window_s=60, restart_delay_s=0.01)
    t0 = time.monotonic()
    assert up.run() == 1
    assert time.monotonic() - t0 < 20
    text = out.getvalue()
    assert text.count("crashed (status 3)") == 3 and "restart in 0.04 s (3/3 within 60 s" in text  # 0.01, 0.02, 0.04
    assert "crashy exited with status 3 after 3 restarts, 4 crashes within 60 s" in up.failed


@pytest.mark.process
def test_without_stop_all_the_others_go_on(tmp_path):
    out = io.StringIO()
    ok = launcher.Child("steady", [sys.executable, "-c", "import time; print('up', flush=True); time.sleep(60)"], {})
    up = launcher.Launcher([_crashy(tmp_path, runs=50, alive_s=0.0), ok], max_restarts=0, out=out, stop_all_on_failure=False)
    t = _run(up)
    assert wait_for(lambda: "crashy" in up.gave_up, timeout=20)
    time.sleep(0.3)
    assert not up.stop.is_set() and ok.proc.poll() is None and up.failed is None
    up.stop.set()
    t.join(timeout=30)


@pytest.mark.unit
def test_bad_restart_settings_fail_before_work(veg):
    with pytest.raises(ValueError, match="restart window"):
        launcher.Launcher([], restart_window_s=0)
    r = veg("up", "recorder", "--restart-window", "0")
    assert r.returncode == 2 and "restart window" in r.stderr
    r = veg("up", "recorder", "--restart-delay", "-1")
    assert r.returncode == 2 and "delay -1 s (>= 0" in r.stderr


@pytest.mark.unit
def test_up_help_is_plain_text(veg):
    r = veg("up", "--help")
    assert r.returncode == 0 and "``" not in r.stdout and "--restart-window" in r.stdout


@pytest.mark.process
def test_log_dir_keeps_one_file_per_service_and_veg_logs_shows_it(tmp_path, veg):
    logs = tmp_path / "logs"
    code = "print('hello from a', flush=True); print('second line', flush=True)"
    kids = [launcher.Child("a", [sys.executable, "-c", code], {}), launcher.Child("sim@demo", [sys.executable, "-c", "print('b says hi')"], {})]
    up = launcher.Launcher(kids, restart=False, out=io.StringIO(), log_dir=str(logs))
    assert up.run() == 0
    assert (logs / "a.log").read_text() == "hello from a\nsecond line\n"
    assert (logs / "sim@demo.log").read_text() == "b says hi\n" and "started a (pid" in (logs / "up.log").read_text()
    r = veg("logs", "a", "--log-dir", str(logs), "-n", "1")
    assert r.returncode == 0 and r.stdout == "second line\n"
    r = veg("logs", "objects", "--log-dir", str(logs))
    assert r.returncode == 2 and "no log of 'objects'" in r.stderr and "a, sim@demo, up" in r.stderr
