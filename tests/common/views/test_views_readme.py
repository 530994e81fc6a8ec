"""The README's "Looking at a run" lines, run as written in a folder holding the files they name."""

import asyncio
import json
import re
import shlex
import signal
import subprocess
import sys
import time

import pytest

from common.recording.info import info
from tests.common.views.test_views_convert import write
from tests.helpers.ws import connect
from tests.conftest import ROOT, free_port



def lines() -> list[list[str]]:
    text = (ROOT / "README.md").read_text()
    block = re.search(r"### Looking at a run \(Foxglove\).*?```sh\n(.*?)```", text, re.S).group(1)
    return [shlex.split(line.split("  #")[0].strip())[1:] for line in block.splitlines() if line.startswith("veg ")]


async def advertised(port: int, timeout: float = 30.0) -> set[str]:
    deadline = time.monotonic() + timeout
    ws = await connect(port, timeout)
    topics: set[str] = set()
    async with ws:
        while time.monotonic() < deadline and "/veg/robot-0/graph/state/scene" not in topics:
            m = await asyncio.wait_for(ws.recv(), max(deadline - time.monotonic(), 0.1))
            if isinstance(m, str) and json.loads(m).get("op") == "advertise":
                topics |= {c["topic"] for c in json.loads(m)["channels"]}
    return topics


@pytest.mark.process
def test_the_readme_lines_of_looking_at_a_run_work_as_written(procs, tmp_path):
    cmds = {c[1] if c[0] == "export" else c[0]: c for c in lines()}
    assert set(cmds) == {"layout", "foxglove", "view", "still"}, cmds
    write(tmp_path / "out" / "old.mcap", views=False)
    write(tmp_path / "out" / "imitate-push-straight" / "final_rollouts.mcap", views=True)

    def run(args, **kw):
        return subprocess.run([sys.executable, "-m", "common.cli", *args], cwd=tmp_path, env={**procs.env(), "PYTHONPATH": str(ROOT)},
                              capture_output=True, text=True, timeout=120, **kw)

    r = run(cmds["layout"])
    assert r.returncode == 0, r.stderr
    layout = json.loads((tmp_path / "out" / "veg-layout.json").read_text())
    assert layout["content"]["type"] == "split" and "/veg/robot-0/graph/state/scene" in json.dumps(layout)
    r = run(cmds["foxglove"])
    assert r.returncode == 0, r.stderr
    assert info(tmp_path / "out" / "old-views.mcap").views > 0 and info(tmp_path / "out" / "old.mcap").views == 0
    r = run(cmds["still"])
    assert r.returncode == 0, r.stderr
    png = (tmp_path / "out" / "still.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000
    port = free_port()
    view = subprocess.Popen([sys.executable, "-m", "common.cli", *cmds["view"], "--port", str(port)], cwd=tmp_path,
                            env={**procs.env(), "PYTHONPATH": str(ROOT)}, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    procs.procs.append(view)
    topics = asyncio.run(advertised(port))
    assert {"/veg/robot-0/graph/state/scene", "/veg/robot-0/camera/front/rgbd/color", "/tf"} <= topics, topics
    view.send_signal(signal.SIGINT)
    out, _ = view.communicate(timeout=30)
    assert view.returncode == 0 and "serving Foxglove views" in out, out


@pytest.mark.unit
def test_the_layout_in_docs_is_the_one_the_code_builds():
    from common.views.layout import layout_json

    assert json.loads((ROOT / "docs" / "foxglove" / "veg-layout.json").read_text()) == json.loads(layout_json("robot-0"))
