"""Grasp and release from the thumb-index distance, with hysteresis; the demo's gripper schedule.

The hand is *closed* once the aperture falls below ``close_below`` and *open* again once it
rises above ``open_above`` (``close_below`` < ``open_above``): an aperture wobbling inside the
band changes nothing. A change of state is an event: ``grasp`` (open -> closed) or ``release``.
The first measurement sets the initial state (closed if below the band's middle), no event.

For the controller (the paper's behavioural cloning of the gripper): the demonstration's
per-step states become a ``--gripper-schedule`` text (``open*5,closed*17,open*8``) and the
override array of :func:`services.controller.rollout.gripper_schedule`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

OPEN, CLOSED = "open", "closed"


@dataclass
class Hysteresis:
    close_below: float = 0.079
    open_above: float = 0.084
    state: str | None = None

    def __post_init__(self) -> None:
        if not 0 < self.close_below < self.open_above:
            raise ValueError(f"grasp thresholds: need 0 < close_below ({self.close_below}) < open_above ({self.open_above})")

    def update(self, aperture: float | None) -> str | None:
        """Feed one aperture (None/NaN: unknown, state kept); returns 'grasp', 'release' or None."""
        if aperture is None or not np.isfinite(aperture):
            return None
        if self.state is None:
            self.state = CLOSED if aperture < (self.close_below + self.open_above) / 2 else OPEN
            return None
        if self.state == OPEN and aperture < self.close_below:
            self.state = CLOSED
            return "grasp"
        if self.state == CLOSED and aperture > self.open_above:
            self.state = OPEN
            return "release"
        return None


def grasp_events(apertures, close_below: float = 0.079, open_above: float = 0.084) -> tuple[list[str], list[tuple[int, str]]]:
    """Per-step states and the (step, event) list of a sequence of apertures."""
    h = Hysteresis(close_below, open_above)
    states, events = [], []
    for t, a in enumerate(np.asarray(apertures, float)):
        ev = h.update(a)
        if ev:
            events.append((t, ev))
        states.append(h.state or OPEN)
    return states, events


def event_step_error(found: list[tuple[int, str]], truth: list[tuple[int, str]], miss: int) -> float:
    """Mean |step difference| of events paired in order; a missing or extra event costs ``miss``."""
    errs = [abs(a[0] - b[0]) if a[1] == b[1] else miss for a, b in zip(found, truth)]
    errs += [miss] * abs(len(found) - len(truth))
    return float(np.mean(errs)) if errs else 0.0


def schedule_text(states: list[str]) -> str:
    """['open', 'open', 'closed'] -> 'open*2,closed*1' (run-length, the controller's format)."""
    parts: list[str] = []
    for s in states:
        if parts and parts[-1][0] == s:
            parts[-1][1] += 1
        else:
            parts.append([s, 1])
    return ",".join(f"{s}*{n}" for s, n in parts)


def demo_gripper_schedule(states: list[str], task: str) -> tuple[str, np.ndarray]:
    """A demonstration's per-frame states (T + 1 frames: t = 0..T) -> the controller's schedule.

    The action of step k moves the world from frame k to frame k + 1, so its gripper command is
    the state the demonstration shows at frame k + 1. Returns the schedule text and the
    (T, 4) override of :func:`services.controller.rollout.gripper_schedule`.
    """
    from common.tasks import get_task
    from services.controller.rollout import gripper_schedule

    n = get_task(task).episode_length
    if len(states) != n + 1:
        raise ValueError(f"demonstration of {task} has {len(states)} frames, expected {n + 1} (t = 0..{n})")
    text = schedule_text(list(states[1:]))
    return text, gripper_schedule(text, task)
