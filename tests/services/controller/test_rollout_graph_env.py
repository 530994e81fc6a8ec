"""GraphEnv without a bus: the state of step t is the graph state matched by (episode, step)."""

import logging
import threading

import numpy as np
import pytest

from common.messages import GraphState, Header, RobotState
from services.controller.errors import EnvLost
from services.controller.rollout import GraphEnv, GraphStates, InvalidStep, StageTimes


class FakeSim:
    """Replies like the simulator; ``publish`` is what the graph service would do with each reply."""

    def __init__(self, publish):
        self.publish, self.t, self.reset_stamp = publish, 0, 0

    def _reply(self):
        return RobotState(header=Header(self.reset_stamp + self.t * 400, "table", self.t), t=self.t)

    def reset(self, task, seed, variation):
        self.t, self.reset_stamp = 0, self.reset_stamp + 10**9
        r = self._reply()
        self.publish(r, self.reset_stamp)
        return r

    def step(self, u):
        self.t += 1
        r = self._reply()
        self.publish(r, self.reset_stamp)
        return r


def _state(episode, step, value, valid=True, missing=()):
    return GraphState(episode=episode, step=step, state=np.full(3, float(value)), valid=valid, missing=list(missing))


@pytest.mark.unit
def test_the_state_of_the_right_episode_and_step_is_returned():
    states = GraphStates()

    def graph(reply, episode):  # a stale state of the previous episode, same step, comes first
        states.on_state(_state(episode - 10**9, reply.t, -1.0))
        threading.Timer(0.05, states.on_state, args=(_state(episode, reply.t, 100 * (episode // 10**9) + reply.t),)).start()

    env = GraphEnv(FakeSim(graph), states, "robot", "push-straight", 0, {}, 3, 2.0, StageTimes())
    assert env.reset(0)[0] == 100.0 and env.step(np.zeros(4))[0] == 101.0
    assert env.reset(0)[0] == 200.0 and env.step(np.zeros(4))[0] == 201.0  # the second episode's
    s = env.times.summary()
    assert s["chain_ms"]["n"] == 4 and s["graph_wait_ms"]["median"] >= 40  # it waited for the right one


@pytest.mark.unit
def test_a_missing_or_invalid_graph_state_is_an_invalid_step_named(caplog):
    states = GraphStates()
    env = GraphEnv(FakeSim(lambda r, e: None), states, "robot-3", "push-straight", 0, {}, 3, 0.2,
                   state_key="veg/robot-3/graph/state")
    with caplog.at_level(logging.WARNING, logger="veg.controller"), pytest.raises(InvalidStep, match="no graph state on veg/robot-3/graph/state within 0.2 s"):
        env.reset(0)
    assert isinstance(InvalidStep("robot-3", "x"), EnvLost)  # collect_rollouts redoes the rollout
    assert any("veg graph --rig robot-3" in r.getMessage() for r in caplog.records)
    bad = GraphEnv(FakeSim(lambda r, e: states.on_state(_state(e, r.t, 0.0, valid=False, missing=["objects"]))), states,
                   "robot-3", "push-straight", 0, {}, 3, 0.5)
    with pytest.raises(InvalidStep, match="step 0: graph state invalid, missing: objects"):
        bad.reset(0)
    wrong = GraphEnv(FakeSim(lambda r, e: states.on_state(_state(e, r.t, 0.0))), states, "robot-3", "push-straight", 0, {}, 5, 0.5)
    with pytest.raises(ValueError, match="has 3 entries, the demonstration's layout 5"):
        wrong.reset(0)


@pytest.mark.unit
def test_a_graph_service_reading_other_perception_is_refused():
    states = GraphStates()

    def graph(r, e):
        g = _state(e, r.t, 0.0)
        g.perception = "learned"
        states.on_state(g)

    env = GraphEnv(FakeSim(graph), states, "robot", "push-straight", 0, {}, 3, 0.5, perception="groundtruth")
    with pytest.raises(ValueError, match="reads learned perception, the run is of groundtruth perception"):
        env.reset(0)


@pytest.mark.unit
@pytest.mark.slow
def test_the_run_starts_once_each_rigs_chain_gives_a_state():
    """A run's first reset may find a chain not through yet (a subscription still reaching its
    publisher, a fresh detector's slow first frame: seen as a run dying at its first step): it is
    reset again, up to 3 times, then the step's InvalidStep stands."""
    from services.controller.app import _chain_ready

    states, served = GraphStates(), []

    def graph(reply, episode):  # the first two resets' states never come
        served.append(episode)
        if len(served) > 2:
            states.on_state(_state(episode, reply.t, 1.0))

    env = GraphEnv(FakeSim(graph), states, "robot", "push-straight", 0, {}, 3, 0.1, StageTimes())
    _chain_ready([env], logging.getLogger("test"))
    assert len(served) == 3
    dead = GraphEnv(FakeSim(lambda r, e: None), GraphStates(), "robot-1", "push-straight", 0, {}, 3, 0.1, StageTimes())
    with pytest.raises(InvalidStep, match="no graph state"):
        _chain_ready([dead], logging.getLogger("test"))
