"""A lost simulator worker: its rollout is redone by the others, its calls end at once, bad states are named."""

import threading
import time

import numpy as np
import pytest

from common.messages import RobotState
from services.controller.node import EnvLost, collect_rollouts, initial_policy
from services.controller.rollout import BadState, SimWorker, WorkerPresence
from services.controller.toy import PointMassEnv
from services.controller.config import ControllerConfig

pytestmark = pytest.mark.unit


class Slow(PointMassEnv):
    """A point mass whose steps take a while, so that parallel workers interleave as real ones do."""

    def __init__(self):
        super().__init__(2)

    def step(self, u):
        time.sleep(0.002)
        return super().step(u)


class Dying(Slow):
    """Dies (EnvLost) at step ``at`` of its ``nth`` rollout; unavailable from then until ``back_after`` s later."""

    def __init__(self, nth: int, at: int, back_after: float | None = None):
        super().__init__()
        self.nth, self.at, self.back_after = nth, at, back_after
        self.resets, self.steps_in, self.died_at = 0, 0, None

    @property
    def available(self):
        if self.died_at is None:
            return True
        return self.back_after is not None and time.monotonic() - self.died_at > self.back_after

    def reset(self, seed):
        self.resets += 1
        self.steps_in = 0
        if self.died_at is not None and self.available:
            self.nth = 0  # came back: healthy from now on
        return super().reset(seed)

    def step(self, u):
        self.steps_in += 1
        if self.resets == self.nth and self.steps_in == self.at:
            self.died_at = time.monotonic()
            raise EnvLost("robot-1", "lost during step (test)")
        return super().step(u)


def _policy():
    return initial_policy(ControllerConfig(rollouts=6, episode_length=10, init_var=(0.5, 0.5), iterations=1), np.zeros(4))


def test_a_lost_worker_s_rollout_is_redone_by_the_others():
    pol = _policy()
    want = collect_rollouts([PointMassEnv(2), PointMassEnv(2)], pol, 6, np.random.default_rng(3))
    dying = Dying(nth=2, at=4)
    got = collect_rollouts([Slow(), dying], pol, 6, np.random.default_rng(3))
    np.testing.assert_array_equal(got.X, want.X)  # every rollout complete, the same as without the loss
    np.testing.assert_array_equal(got.U, want.U)
    assert dying.resets == 2  # it took no further rollout after it died


def test_the_only_worker_lost_then_restarted_goes_on():
    pol = _policy()
    want = collect_rollouts([PointMassEnv(2)], pol, 4, np.random.default_rng(5))
    got = collect_rollouts([Dying(nth=1, at=3, back_after=0.3)], pol, 4, np.random.default_rng(5))
    np.testing.assert_array_equal(got.X, want.X)


def test_the_only_worker_lost_for_good_ends_with_its_name():
    with pytest.raises(EnvLost, match="robot-1 lost, and no worker came back within 0.3 s"):
        collect_rollouts([Dying(nth=1, at=3)], _policy(), 4, np.random.default_rng(5), lost_wait_s=0.3)


def test_a_call_to_a_lost_worker_ends_within_a_poll_not_its_timeout():
    presence = WorkerPresence(["robot-1"])
    presence.update("robot-1", "host-1", True)
    release = threading.Event()

    def hanging_call(key, request, reply_cls, timeout):
        release.wait(timeout)
        return RobotState(joint_positions=np.zeros(7))

    worker = SimWorker(hanging_call, "robot-1", timeout=60.0, presence=presence)
    threading.Timer(0.2, presence.update, ("robot-1", "host-1", False)).start()
    t0 = time.monotonic()
    with pytest.raises(EnvLost, match="robot-1 lost during step"):
        worker.step(np.zeros(4))
    assert time.monotonic() - t0 < 0.5
    release.set()
    assert not worker.available and presence.event_dicts()[-1]["event"] == "lost"
    with pytest.raises(EnvLost, match="robot-1 is not up"):
        worker.reset("push-straight", 0, {})
    presence.update("robot-1", "host-2", True)  # restarted: a new instance
    assert worker.available and worker.reset("push-straight", 0, {}).t == 0


def test_non_finite_states_are_named_where_they_enter():
    def nan_call(key, request, reply_cls, timeout):
        return RobotState(joint_positions=np.zeros(7), ee_position=np.array([0.1, np.nan, 0.2]))

    with pytest.raises(BadState, match=r"simulator robot-3 \(reset\) answered a non-finite state .*ee_position"):
        SimWorker(nan_call, "robot-3", timeout=1.0).reset("push-straight", 0, {})


def test_a_worker_not_seen_yet_is_waited_for_but_a_lost_one_is_not():
    """The presence watch may see a worker's token after the liveliness query that found it: the
    first call waits for that first sight; a worker that was up and went is lost at once."""
    import threading
    import time

    from services.controller.rollout import WorkerPresence

    p = WorkerPresence(["robot-0"])
    threading.Timer(0.2, p.update, args=("robot-0", "a", True)).start()
    t0 = time.monotonic()
    assert p.wait_up("robot-0", 2.0) and time.monotonic() - t0 < 1.5
    p.update("robot-0", "a", False)
    t0 = time.monotonic()
    assert not p.wait_up("robot-0", 2.0) and time.monotonic() - t0 < 0.5
