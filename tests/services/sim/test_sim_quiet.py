"""services/sim/quiet.py: no third-party banner in a command's output."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[3]


@pytest.mark.unit
def test_a_sim_node_prints_no_pybullet_banner_and_errors_still_show():
    code = ("import sys; sys.path.insert(0, %r)\n"
            "from services.sim.node import SimNode\n"
            "n = SimNode(); n.reset('push-straight', 0); n.close(); print('done')\n"
            "print('own error text', file=sys.stderr)\n" % str(ROOT))
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "done" and r.stderr.strip() == "own error text", (r.stdout, r.stderr)


@pytest.mark.unit
def test_the_streams_come_back_after_an_exception():
    code = ("import sys; sys.path.insert(0, %r)\n"
            "from services.sim.quiet import c_output_to_devnull\n"
            "try:\n    with c_output_to_devnull():\n        print('hidden'); raise RuntimeError('boom')\n"
            "except RuntimeError:\n    pass\nprint('back')\n" % str(ROOT))
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.stdout == "back\n", r.stdout
