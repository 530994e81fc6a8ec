"""services/sim/quiet.py: no third-party banner in a command's output."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[3]


def _python(body: str) -> subprocess.CompletedProcess:
    code = f"import sys; sys.path.insert(0, {str(ROOT)!r})\n" + body
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)


@pytest.mark.unit
def test_a_sim_node_prints_no_pybullet_banner_and_errors_still_show():
    r = _python("from services.sim.node import SimNode\n"
                "n = SimNode(); n.reset('push-straight', 0); n.close(); print('done')\n"
                "print('own error text', file=sys.stderr)\n")
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "done" and r.stderr.strip() == "own error text", (r.stdout, r.stderr)


@pytest.mark.unit
def test_the_streams_come_back_after_an_exception():
    r = _python("from services.sim.quiet import c_output_to_devnull\n"
                "try:\n    with c_output_to_devnull():\n        print('hidden'); raise RuntimeError('boom')\n"
                "except RuntimeError:\n    pass\nprint('back')\n")
    assert r.stdout == "back\n", r.stdout
