"""Stopping the processes a bench or test started: SIGTERM to all, then wait, then SIGKILL the rest."""

from __future__ import annotations

import subprocess


def stop_all(procs: list[subprocess.Popen], timeout: float = 20.0) -> None:
    for p in procs:
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=timeout)
