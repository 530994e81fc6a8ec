"""``veg imitate --cost tcn`` on the controller's side: the paper's TCN cost, the state PILQR sees,
the workers it starts and what it refuses before any work."""

import numpy as np
import pytest

from common.robot_features import ROBOT_DIM
from services.controller.run_config import TCN_DIM, RunConfig, WorkersConfig, worker_specs
from services.controller.tcn import BETA, GAMMA, ProjectedEnv, keep_indices, tcn_cost

pytestmark = pytest.mark.unit


def test_the_tcn_cost_is_the_papers_on_the_embedding():
    T = 3
    w = np.random.default_rng(0).normal(size=(T, TCN_DIM))
    X = np.zeros((T, ROBOT_DIM + TCN_DIM))
    X[:, ROBOT_DIM:] = w
    X[1, ROBOT_DIM] += 0.5
    c = tcn_cost(w, action_weight=0.0).eval(X, np.zeros((T, 4)))
    at = BETA * np.sqrt(GAMMA)
    assert np.allclose(c.l, [at, 0.25 + BETA * np.sqrt(GAMMA + 0.25), at])  # alpha |d|^2 + beta sqrt(gamma + |d|^2), alpha 1
    assert np.allclose(c.lx[1, ROBOT_DIM], 2 * 0.5 + BETA * 0.5 / np.sqrt(GAMMA + 0.25)) and np.allclose(c.lx[:, :ROBOT_DIM], 0)


def test_pilqr_sees_the_robot_and_the_embedding_and_the_report_the_whole_state():
    class Env:
        rig, last_state = "robot-0", None

        def reset(self, seed):
            return np.arange(40.0)

        def step(self, u):
            self.last_state = np.arange(40.0) + 1
            return self.last_state

    keep = keep_indices(40 - TCN_DIM)
    env = ProjectedEnv(Env(), keep)
    assert np.array_equal(env.reset(0), np.r_[np.arange(ROBOT_DIM), np.arange(8, 40)]) and env.rig == "robot-0"
    assert env.step(np.zeros(4)).shape == (ROBOT_DIM + TCN_DIM,) and env.last_state.shape == (40,)


def test_the_workers_of_a_tcn_run_and_its_refusals():
    config = RunConfig(task="push-straight", cost="tcn", demo="d.npz", tcn_model="m.pt", objects_model="o.pt", rigs=("robot-0",))
    specs, extra = worker_specs(config, WorkersConfig(workers=1))
    assert specs == ["sim@robot-0", "objects@robot-0", "tcn@robot-0", "graph@robot-0"]
    assert extra["tcn@robot-0"] == ["--model", "m.pt", "--camera", "front"] and extra["graph@robot-0"][-2:] == ["--embedding", str(TCN_DIM)]
    with pytest.raises(ValueError, match="learned perception"):
        RunConfig(cost="tcn", perception="groundtruth")
    from services.controller.prepare import check_run

    with pytest.raises(ValueError, match="cost tcn: the TCN baseline embeds the demonstration's frames"):
        check_run(RunConfig(task="push-straight", cost="tcn", demo="d.npz", objects_model="o.pt", rigs=("robot-0",)))


def test_tcns_gripper_on_the_stacking_tasks_is_explored_from_where_it_is_at_reset():
    """No gripper schedule from VEG's parse: TCN's gripper command starts as the gripper is at reset and is explored
    (the appendix's gains give it no variance, and a gripper never explored never lets go)."""
    from services.controller.config import ImitationSettings
    from services.controller.tcn import GRIPPER_VAR, gripper_at_reset, tcn_gripper, tcn_settings

    for task in ("stack", "stack-simple", "push-straight", "pour"):
        ccfg = tcn_settings(ImitationSettings.for_task(task)).controller_config(task, 1, workers=2)
        got = tcn_gripper(ccfg, task)
        if task.startswith("stack"):
            assert ccfg.init_var[3] == 0.0 and got.init_var[3] == GRIPPER_VAR and got.init_var[:3] == ccfg.init_var[:3]
        else:
            assert got == ccfg and gripper_at_reset(task, np.zeros(13)) is None
    x0 = np.zeros(13 + 32)
    x0[12] = 0.08  # open at reset (stack)
    start = gripper_at_reset("stack", x0)
    assert start.shape == (30, 4) and np.all(start[:, 3] == 1.0) and np.isnan(start[:, :3]).all()
    x0[12] = 0.054  # closed on the octagon (stack-simple)
    assert np.all(gripper_at_reset("stack-simple", x0)[:, 3] == 0.0)
