"""Grasp and release from the thumb-index distance, with hysteresis; the demo's gripper schedule.

The hand is *closed* once the aperture stays below ``close_below`` for ``dwell`` consecutive
measurements and *open* again once it stays above ``open_above`` (``close_below`` <
``open_above``) as long: an aperture wobbling inside the band, or out of it for fewer than
``dwell`` measurements (the detector misreading a hand that hides its own thumb), changes
nothing. A change of state is an event: ``grasp`` (open -> closed) or ``release``; its *onset*
is the first measurement of the run that made it (offline, :func:`grasp_events` dates the event
there; live, the event is known ``dwell - 1`` measurements after its onset).
The start state, no event: with ``dwell`` 1, the first measurement's side of the band's middle;
otherwise *closed* only when the first ``dwell`` measurements are all below ``close_below``, else
*open* (a demonstrator's hand, like the gripper, starts open unless it clearly holds something).
An unknown aperture (None/NaN) changes no state and no run.

For the controller (the paper's behavioural cloning of the gripper): the demonstration's
per-frame states, resampled to the episode on the time axis of the demonstration's plan
(:func:`episode_states`), become a ``--gripper-schedule`` text (``open*5,closed*17,open*8``) and
the override array of :func:`gripper_schedule`; the controller uses
it by default for the tasks with a gripper action (``services.controller.prepare.resolve_gripper``).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from common.tasks import ActionSpace, get_task

OPEN, CLOSED = "open", "closed"
# The grasp band and dwell: thumb-index distances (m) and measurements in a row. The hands service's
# defaults (services/hands/config.py) and demonstration parsing both read them here.
CLOSE_BELOW = 0.079
OPEN_ABOVE = 0.084
DWELL = 3


@dataclass
class Hysteresis:
    close_below: float = 0.079
    open_above: float = 0.084
    dwell: int = 1
    state: str | None = None
    onset: int | None = None  # update index (0-based, unknown apertures counted) where the last event's run began

    def __post_init__(self) -> None:
        if not 0 < self.close_below < self.open_above:
            raise ValueError(f"grasp thresholds: need 0 < close_below ({self.close_below}) < open_above ({self.open_above})")
        if self.dwell < 1:
            raise ValueError(f"grasp dwell {self.dwell}: need at least 1 measurement")
        self._t = -1
        self._seen = 0  # known apertures so far
        self._below: list[int] = []  # update indices of the current run below close_below
        self._above: list[int] = []

    def update(self, aperture: float | None) -> str | None:
        """Feed one aperture (None/NaN: unknown, state kept); returns 'grasp', 'release' or None."""
        self._t += 1
        if aperture is None or not np.isfinite(aperture):
            return None
        self._seen += 1
        self._below = self._below + [self._t] if aperture < self.close_below else []
        self._above = self._above + [self._t] if aperture > self.open_above else []
        if self.state is None:
            if self.dwell == 1:
                self.state = CLOSED if aperture < (self.close_below + self.open_above) / 2 else OPEN
            elif self._seen == self.dwell:
                self.state = CLOSED if len(self._below) == self.dwell else OPEN
            return None
        if self.state == OPEN and len(self._below) >= self.dwell:
            self.state, self.onset = CLOSED, self._below[0]
            return "grasp"
        if self.state == CLOSED and len(self._above) >= self.dwell:
            self.state, self.onset = OPEN, self._above[0]
            return "release"
        return None


def grasp_events(apertures, close_below: float = CLOSE_BELOW, open_above: float = OPEN_ABOVE,
                 dwell: int = 1) -> tuple[list[str], list[tuple[int, str]]]:
    """Per-step states and the (step, event) list of a sequence of apertures, each event dated at
    its onset (the first step of the run that made it) and the states changed from there."""
    h = Hysteresis(close_below, open_above, dwell)
    states, events = [], []
    for t, a in enumerate(np.asarray(apertures, float)):
        before = h.state
        ev = h.update(a)
        states.append(h.state or OPEN)
        if before is None and h.state is not None:  # the start state holds from the start
            states = [h.state] * len(states)
        if ev:
            events.append((h.onset, ev))
            states[h.onset:] = [h.state] * (t + 1 - h.onset)
    if h.state is None and states:  # fewer known apertures than ``dwell``: the start rule on what there is
        known = np.asarray(apertures, float)
        known = known[np.isfinite(known)]
        start = CLOSED if known.size and (known < close_below).all() else OPEN
        states = [start] * len(states)
    return states, events


def measured_apertures(apertures, median: int = 3) -> np.ndarray:
    """A recorded demonstration's apertures for :func:`grasp_events`: a ``median``-step median over
    the *measured* apertures (it keeps a grasp's step sharp, which Savitzky-Golay would soften),
    then a gap *between* two measured frames interpolated linearly (the aperture there is
    bracketed by the readings either side), and nothing before the first or after the last
    measured frame (NaN: unknown to the hysteresis). An extrapolated value is no measurement:
    the last reading held to the end of the recording made a dwell out of too few (pour seed 1
    of the bench: 7.3 and 7.4 cm in the last two frames before the can hid the tips, the 7.4
    held to the end, "grasped" a hand that held the can throughout)."""
    from scipy.ndimage import median_filter

    a = np.asarray(apertures, float)
    out = np.full(a.shape, np.nan)
    good = np.flatnonzero(np.isfinite(a))
    if good.size:
        out[good] = median_filter(a[good], size=median, mode="nearest") if median > 1 else a[good]
        inside = np.arange(good[0], good[-1] + 1)
        out[inside] = np.interp(inside, good, out[good])
    return out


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


@dataclass(frozen=True)
class RelativeBand:
    """The grasp band of a recorded demonstration, set from its own apertures: the open level is the
    ``hi`` quantile of its measured apertures, the closed level the ``lo`` quantile; the hand closes
    below ``close_at`` and opens above ``open_at`` of the way from the closed to the open level. Used
    only when the two levels are ``min_range`` m or more apart and the open one reaches ``min_open`` (the
    demonstration opens and closes its hand); otherwise the absolute band decides (a hand pinched, or
    open, throughout: a pinched push reads 2-5 cm, drifting, and must not make events).

    Why: from a camera away from the default the network reads an open hand 0.5-1.5 cm short of its
    9 cm (and a closed one nearly right), so the absolute band (7.9 / 8.4 cm, just under the full
    opening) missed releases and saw grasps in open hands. A demonstration's own open and closed
    levels move together with that bias. The numbers were chosen on the validation demonstrations
    (scene seeds 2000-2005 of every task, each from the default camera and from one drawn over the
    viewpoint range: ``bench/hands.py --validate``), not on the bench's."""

    lo: float = 0.2
    hi: float = 0.9
    close_at: float = 0.4
    open_at: float = 0.55
    min_range: float = 0.012
    min_open: float = 0.07

    def band(self, apertures, close_below: float = CLOSE_BELOW, open_above: float = OPEN_ABOVE) -> tuple[float, float]:
        """(close_below, open_above) for these (measured) apertures."""
        a = np.asarray(apertures, float)
        a = a[np.isfinite(a)]
        if a.size < 2:
            return close_below, open_above
        lo, hi = np.quantile(a, [self.lo, self.hi])
        if hi - lo < self.min_range or hi < self.min_open:  # no open-and-close, or a hand pinched throughout (a push)
            return close_below, open_above
        return float(lo + self.close_at * (hi - lo)), float(lo + self.open_at * (hi - lo))


RELATIVE_BAND = RelativeBand()


def demo_states(apertures, close_below: float = CLOSE_BELOW, open_above: float = OPEN_ABOVE, dwell: int = DWELL,
                median: int = 3, relative: RelativeBand | None = RELATIVE_BAND) -> tuple[list[str], list[tuple[int, str]]]:
    """A recorded demonstration's per-frame apertures (NaN: not measured) -> its grasp states and
    events, offline: :func:`measured_apertures`, then :func:`grasp_events` with ``dwell`` (events
    dated at their onset, not ``dwell - 1`` frames later as the live service knows them), on the band
    that ``relative`` sets from the demonstration's own apertures (:class:`RelativeBand`; None: the
    absolute band ``close_below`` / ``open_above``). The start state of a demonstration whose hand
    never changes is the absolute band's."""
    a = measured_apertures(apertures, median)
    lo, hi = relative.band(a, close_below, open_above) if relative is not None else (close_below, open_above)
    return grasp_events(a, lo, hi, dwell)


def episode_states(states: list[str], stamps, T: int, times=None) -> list[str]:
    """A demonstration's per-frame states (at ``stamps``, s) -> the gripper command of each of an
    episode's ``T`` actions, on the time axis of the demonstration's plan (``attention.plan``:
    episode step k sits at demo time q_k = stamps[0] + k / (T - 1) * duration, what the cost
    compares step k with). Action k moves the world from step k to step k + 1, so it takes the
    state the demonstration shows at q_{k + 1} (the last action: at the last frame), read from
    the nearest frame (a tie: the later one, as the plan's anchors)."""
    stamps = np.asarray(stamps, float)
    if len(states) != len(stamps):
        raise ValueError(f"{len(states)} gripper states for {len(stamps)} stamps")
    if len(stamps) < 2 or not np.all(np.diff(stamps) > 0):
        raise ValueError(f"a gripper sequence needs at least 2 frames at increasing stamps, got {len(stamps)}")
    if T < 1:
        raise ValueError(f"episode length {T}: must be at least 1")
    if times is None:
        shown = np.arange(1, T + 1, dtype=float)
    else:
        times = np.asarray(times, float)
        if times.shape != (T,) or not np.all(np.isfinite(times)):
            raise ValueError(f"episode states: times must be ({T},) finite plan times, got {times.shape}")
        shown = np.append(times[1:], T - 1.0)
    q = stamps[0] + np.minimum(shown / max(T - 1, 1), 1.0) * (stamps[-1] - stamps[0])
    hi = np.clip(np.searchsorted(stamps, q, side="right"), 1, len(stamps) - 1)
    lo = hi - 1
    f = (q - stamps[lo]) / (stamps[hi] - stamps[lo])
    return [states[i] for i in np.where(f < 0.5, lo, hi)]


def demo_gripper_schedule(states: list[str], task: str, stamps=None, times=None) -> tuple[str, np.ndarray]:
    """A demonstration's per-frame states (at ``stamps``; None: evenly spaced frames) -> the
    controller's schedule for ``task``'s episode (:func:`episode_states`): the schedule text and
    the (T, 4) override of :func:`gripper_schedule`; ``times``: a retimed plan's (:func:`episode_states`).
    ValueError for a task without a gripper action."""
    settings = get_task(task)
    if settings.action_space != ActionSpace.STACK:
        raise ValueError(f"gripper schedule: task {task} has no gripper action ({settings.action_space.value})")
    stamps = np.arange(len(states), dtype=float) if stamps is None else stamps
    text = schedule_text(episode_states(list(states), stamps, settings.episode_length, times))
    return text, gripper_schedule(text, task)


# A change of the gripper command waits, at most ARRIVE_STEPS actions, until the grip point has come
# within ARRIVE_M of where it is lowest over the next ARRIVE_STEPS states: the place it closes (or opens) at.
ARRIVE_STEPS = 4
ARRIVE_M = 0.01


def wait_for_arrival(commands, positions, steps: int = ARRIVE_STEPS, within: float = ARRIVE_M) -> tuple[np.ndarray, list[tuple[int, int]]]:
    """A gripper schedule (``commands``: (T,) 1 open / 0 closed per action) with each change delayed
    until the grip point is where the change happens: ``positions`` (T + 1, 3) is where the grip point
    is at each state on the path the gripper follows (state 0 at reset, action k moves it from
    state k to k + 1). A change at action k is moved to the first action j >= k (at most ``steps``
    later) whose end state lies within ``within`` of the lowest point of states k + 1 .. k + steps.

    Why: a person's hand closes as soon as it is round the object, and the grasp read from it is
    dated at that onset (or a frame early where the aperture is read short), while the robot's
    grip point, speed-limited, comes down onto the object a step or two after the hand did; closed
    while still descending, the fingers land on the block's top and press it into the table
    (docs/measurements/imitation.md). Returns the schedule and the moves made, (from, to) per change."""
    cmd = np.asarray(commands, float).copy()
    pos = np.asarray(positions, float)
    T = len(cmd)
    if pos.shape != (T + 1, 3):
        raise ValueError(f"wait for arrival: positions must be ({T + 1}, 3) for {T} actions, got {pos.shape}")
    moved: list[tuple[int, int]] = []
    k = 1
    while k < T:
        if not (np.isfinite(cmd[k]) and np.isfinite(cmd[k - 1])) or cmd[k] == cmd[k - 1]:
            k += 1
            continue
        ahead = pos[k + 1:min(k + 1 + steps, T + 1)]
        ok = np.all(np.isfinite(ahead), axis=1)
        if not ok.any():
            k += 1
            continue
        low = ahead[ok][int(np.argmin(ahead[ok, 2]))]
        there = np.flatnonzero(ok & (np.linalg.norm(ahead - low, axis=1) <= within))
        j = k + int(there[0])
        new = cmd[k]
        end = k + 1
        while end < T and cmd[end] == new:
            end += 1
        j = min(j, end - 1)  # the new state keeps at least one action
        if j > k:
            cmd[k:j] = cmd[k - 1]
            moved.append((k, j))
        k = end
    return cmd, moved


_SCHEDULE = re.compile(r"^\s*(open|closed|[01](?:\.\d+)?)\s*\*\s*(\d+)\s*$")


def gripper_schedule(text: str, task: str) -> np.ndarray | None:
    """``"open*12,closed*18"`` -> a (T, 4) action override (NaN where the policy acts, the gripper
    command in column 3). None for an empty text. The sequence must cover the episode."""
    if not text:
        return None
    settings = get_task(task)
    if settings.action_space != ActionSpace.STACK:
        raise ValueError(f"gripper schedule: task {task} has no gripper action ({settings.action_space.value})")
    values: list[float] = []
    for part in text.split(","):
        m = _SCHEDULE.match(part)
        if not m:
            raise ValueError(f"gripper schedule part {part!r}: expected open*N, closed*N or VALUE*N")
        v = {"open": 1.0, "closed": 0.0}.get(m.group(1))
        values += [float(m.group(1)) if v is None else v] * int(m.group(2))
    if len(values) != settings.episode_length:
        raise ValueError(f"gripper schedule covers {len(values)} steps, task {task} has {settings.episode_length}")
    override = np.full((settings.episode_length, 4), np.nan)
    override[:, 3] = values
    return override
