"""One table of procedures per service, used by both sides: keys, types, once-only flags and
declared errors that reach the caller as their own class (not as a type-name string)."""

import threading

import numpy as np
import pytest

from common.bus import Bus, BusConfig, RemoteError
from common.messages import Empty, EpisodeStatus, HandState, RenderRequest, ResetRequest, RobotState, StepRequest
from common.procedures import SIM, EpisodeOver, NoEpisode, Procedure, Procedures


@pytest.mark.unit
def test_the_sim_table_names_keys_types_and_once_only_procedures():
    assert SIM.step.key("robot-1") == "veg/robot-1/@rpc/sim/step"
    assert {p.name for p in SIM} == {"reset", "step", "demo_step", "render", "status"}
    assert {p.name for p in SIM if p.once} == {"reset", "step", "demo_step"}  # the state-changing ones
    assert SIM.reset.replies == (RobotState, HandState) and SIM.status.reply is EpisodeStatus
    with pytest.raises(TypeError, match="sim.step takes StepRequest, got Empty"):
        SIM.step.check_request(Empty())
    with pytest.raises(ValueError, match="bad procedure"):
        Procedures("sim", Bad=Procedure(Empty, Empty))


@pytest.mark.unit
def test_a_declared_remote_error_comes_back_as_its_class():
    e = SIM.render.remote(RemoteError("veg/robot/@rpc/sim/render", "NoEpisode", "reset first"))
    assert isinstance(e, NoEpisode) and isinstance(e, RemoteError) and e.kind == "NoEpisode" and "reset first" in str(e)
    other = RemoteError("veg/robot/@rpc/sim/render", "RuntimeError", "boom")
    assert SIM.render.remote(other) is other  # undeclared: stays a plain RemoteError
    assert not isinstance(SIM.status.remote(RemoteError("k", "NoEpisode", "x")), NoEpisode)  # status declares none


@pytest.mark.process
def test_serve_and_call_a_table_over_zenoh(bus: Bus):
    state = {"t": 0}
    lock = threading.Lock()

    class Service:  # one method per procedure, named as in the table
        def reset(self, req: ResetRequest):
            return HandState(t=0) if req.task == "demo" else RobotState(t=0, joint_positions=np.zeros(7))

        def step(self, req: StepRequest):
            with lock:
                state["t"] += 1
                if state["t"] > 2:
                    raise EpisodeOver("the episode is over after 2 steps: reset first")
                return RobotState(t=state["t"], joint_positions=np.zeros(7))

        def demo_step(self, _req: Empty):
            return EpisodeStatus()  # not the declared reply type

        def render(self, req: RenderRequest):
            raise NoEpisode("no episode yet: reset first")

        def status(self, _req: Empty):
            return EpisodeStatus(rig="robot")

    served = [bus.serve_procedure("robot", p, getattr(Service(), p.name)) for p in SIM]
    assert [s.once for s in served] == [p.once for p in SIM]
    with Bus(BusConfig.from_env()) as client:
        assert isinstance(client.call_procedure("robot", SIM.reset, ResetRequest(task="push-straight"), timeout=10), RobotState)
        assert isinstance(client.call_procedure("robot", SIM.reset, ResetRequest(task="demo"), timeout=10), HandState)  # either declared reply
        assert client.call_procedure("robot", SIM.step, StepRequest(u=np.zeros(4)), timeout=10).t == 1
        client.call_procedure("robot", SIM.step, StepRequest(u=np.zeros(4)), timeout=10)
        with pytest.raises(EpisodeOver, match="reset first"):
            client.call_procedure("robot", SIM.step, StepRequest(u=np.zeros(4)), timeout=10)
        with pytest.raises(NoEpisode):
            client.call_procedure("robot", SIM.render, RenderRequest(camera="front"), timeout=10)
        with pytest.raises(RemoteError, match="TypeError: sim.demo_step answers HandState, its handler returned EpisodeStatus"):
            client.call_procedure("robot", SIM.demo_step, Empty(), timeout=10)
        assert client.call_procedure("robot", SIM.status, Empty(), timeout=10).rig == "robot"
