"""The judged mean execution under faults: redone on the next live worker, waiting out a pause longer
than a lease, on record in the fault log; a fault that outlasts the wait stops the run."""

import numpy as np
import pytest

from services.controller.config import ControllerConfig, ImitationSettings
from services.controller.faults import FaultLog
from services.controller.imitation import execute_mean
from services.controller.node import initial_policy
from services.controller.rollout import InvalidStep
from services.controller.toy import PointMassEnv
from tests.helpers.clock import Clock

pytestmark = pytest.mark.unit


class Paused(PointMassEnv):
    """A worker whose graph state is invalid (a perception service paused) until the clock passes ``until``."""

    def __init__(self, rig, clock, until=float("inf"), available=True):
        super().__init__(2)
        self.rig, self.clock, self.until, self._available, self.tries = rig, clock, until, available, 0

    @property
    def available(self):
        return self._available

    def reset(self, seed):
        self.tries += 1
        self.clock.t += 1.0  # a try costs the graph timeout before it is known invalid
        if self.clock() < self.until:
            raise InvalidStep(self.rig, "step 0: graph state invalid, missing: objects (test)")
        return super().reset(seed)


def policy():
    return initial_policy(ControllerConfig(rollouts=2, episode_length=6, init_var=(0.1, 0.1), iterations=1), np.zeros(4))


def settings(**kw):
    return ImitationSettings.for_task("push-straight", **kw)


def test_a_worker_paused_is_passed_over_for_the_next_live_one_and_the_redo_is_on_record():
    clock, faults = Clock(), FaultLog()
    a, b = Paused("robot-0", clock), Paused("robot-1", clock, until=0.0)
    env, X, U = execute_mean([a, b], policy(), None, settings(), 3, faults, clock, clock.sleep)
    assert env is b and X.shape == (6, 4) and a.tries == 1 and b.tries == 1
    (row,) = faults.rows()
    assert (row["kind"], row["rig"], row["iteration"], row["attempt"]) == ("mean_execution_redone", "robot-0", 0, 1) and "objects" in row["why"]


def test_a_pause_longer_than_a_lease_on_every_worker_is_waited_out():
    clock, faults = Clock(), FaultLog()
    envs = [Paused("robot-0", clock, until=12.0), Paused("robot-1", clock, until=12.0)]  # a 12 s SIGSTOP: longer than the 10 s lease
    env, _, _ = execute_mean(envs, policy(), None, settings(mean_tries=3, mean_wait_s=30.0), 1, faults, clock, clock.sleep)
    assert clock() >= 12.0 and faults.counts() == {"mean_execution_redone": len(faults.rows())} and len(faults.rows()) >= 3
    assert {r["rig"] for r in faults.rows()} == {"robot-0", "robot-1"}  # it went round the workers
    assert sum(e.tries for e in envs) == len(faults.rows()) + 1


def test_a_fault_that_outlasts_the_wait_stops_the_run_after_both_limits():
    clock, faults = Clock(), FaultLog()
    envs = [Paused("robot-0", clock), Paused("robot-1", clock)]
    with pytest.raises(InvalidStep):
        execute_mean(envs, policy(), None, settings(mean_tries=3, mean_wait_s=20.0), 2, faults, clock, clock.sleep)
    assert clock() >= 20.0 and len(faults.rows()) >= 3
    # the old rule: three tries on one worker, a few seconds in all (the run aborted after ~7 s of a 12 s pause)
    clock2 = Clock()
    with pytest.raises(InvalidStep):
        execute_mean([Paused("robot-0", clock2)], policy(), None, settings(mean_tries=3, mean_wait_s=0.0), 2, None, clock2, clock2.sleep)
    assert clock2() < 7.0


def test_unavailable_workers_are_skipped_and_unknown_fault_kinds_refused():
    clock = Clock()
    a, b = Paused("robot-0", clock, until=0.0, available=False), Paused("robot-1", clock, until=0.0)
    env, _, _ = execute_mean([a, b], policy(), None, settings(), 0, None, clock, clock.sleep)
    assert env is b and a.tries == 0
    with pytest.raises(ValueError, match="fault kind"):
        FaultLog().add("oops", "robot-0")
    with pytest.raises(ValueError, match="mean_wait_s"):
        settings(mean_wait_s=-1.0)
