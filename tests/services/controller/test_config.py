import numpy as np
import pytest

from common.tasks import TASKS
from services.controller.config import ControllerConfig, PI2Config, PriorConfig

pytestmark = pytest.mark.unit


@pytest.mark.parametrize("name", list(TASKS))
def test_for_task_reads_the_task_settings(name):
    task = TASKS[name]
    cfg = ControllerConfig.for_task(name)
    assert cfg.task == name
    assert cfg.rollouts == task.rollouts_per_update
    assert cfg.episode_length == task.episode_length
    assert cfg.init_var == task.exploration_var()
    assert np.all(np.asarray(cfg.init_var) <= np.asarray(task.controller_gains))
    std = np.sqrt(cfg.init_var)
    assert np.all(2 * std[:3] <= task.max_translation + 1e-12)  # ~95 % of first actions inside the clamp
    assert np.all(cfg.policy_init_var() > 0)
    assert cfg.kl_bounds().shape == (task.episode_length,)


def test_for_task_overrides_and_unknowns():
    cfg = ControllerConfig.for_task("pour", algorithm="lqr", seed=3)
    assert (cfg.algorithm, cfg.seed, cfg.episode_length, cfg.rollouts) == ("lqr", 3, 20, 10)
    with pytest.raises(ValueError, match="unknown ControllerConfig field"):
        ControllerConfig.for_task("pour", kl_stepp=1.0)
    with pytest.raises(ValueError, match="unknown task"):
        ControllerConfig.for_task("juggle")


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(algorithm="ilqg"), "algorithm"),
        (dict(rollouts=1), "rollouts"),
        (dict(iterations=-1), "iterations"),
        (dict(episode_length=1.5), "episode_length"),
        (dict(kl_step=0.0), "kl_step"),
        (dict(kl_step_final=-1.0), "kl_step_final"),
        (dict(min_step_mult=10.0, max_step_mult=0.01), "min_step_mult"),
        (dict(min_mult=6.0), "min_mult"),
        (dict(init_var=(0.1, -0.1)), "init_var"),
        (dict(init_var=()), "init_var"),
        (dict(min_eta=1e17), "min_eta"),
        (dict(kl_tolerance=1.5), "kl_tolerance"),
        (dict(res_ratio_inc=0.5, res_ratio_dec=0.2), "res_ratio_inc"),
        (dict(prior="big"), "prior"),
        (dict(kl_mode="sum"), "kl_mode"),
        (dict(step_rule="adaptive"), "step_rule"),
        (dict(pi2_cost="half"), "pi2_cost"),
        (dict(min_step_mult_final=-1.0), "min_step_mult_final"),
        (dict(min_step_mult_final=6.0), "min_step_mult"),
    ],
)
def test_validation_names_the_bad_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        ControllerConfig(**kwargs)


def test_swapped_step_mults_are_called_out():
    with pytest.raises(ValueError, match="swapped"):
        ControllerConfig(min_step_mult=10.0, max_step_mult=0.01)


@pytest.mark.parametrize(
    "cls, kwargs, field",
    [
        (PriorConfig, dict(max_clusters=1), "prior.max_clusters"),
        (PriorConfig, dict(min_samples_per_cluster=0), "prior.min_samples_per_cluster"),
        (PriorConfig, dict(strength=-1.0), "prior.strength"),
        (PI2Config, dict(kl_threshold=0.0), "pi2.kl_threshold"),
        (PI2Config, dict(min_temperature=-1.0), "pi2.min_temperature"),
        (PI2Config, dict(covariance_damping=float("nan")), "pi2.covariance_damping"),
    ],
)
def test_nested_validation(cls, kwargs, field):
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        cls(**kwargs)


def test_step_mult_schedules_are_gps_pilqr_over_the_horizon():
    lo, hi = ControllerConfig(episode_length=11).step_mult_bounds()
    np.testing.assert_allclose(lo, np.linspace(0.01, 0.5, 11))
    np.testing.assert_allclose(hi, np.linspace(10.0, 5.0, 11))
    lo, hi = ControllerConfig(episode_length=5, min_step_mult_final=None, max_step_mult_final=None).step_mult_bounds()
    np.testing.assert_allclose(lo, 0.01)
    np.testing.assert_allclose(hi, 10.0)


def test_exploration_starts_inside_the_simulators_action_limits():
    """The appendix's XYZ variance 0.001 (3.2 cm std) exceeds the 3 cm clamp: capped at (3 cm / 2)²."""
    push = TASKS["push-straight"]
    assert push.controller_gains[0] == 0.001 and np.sqrt(push.controller_gains[0]) > push.max_translation
    assert push.exploration_var()[:3] == pytest.approx(((push.max_translation / 2) ** 2,) * 3)
    assert push.exploration_var()[3] == pytest.approx(min(0.02, (push.max_rotation / 2) ** 2))
    rng = np.random.default_rng(0)
    draws = rng.standard_normal((20000, 3)) * np.sqrt(push.exploration_var()[:3])
    assert np.mean(np.abs(draws) > push.max_translation) < 0.06
    assert TASKS["stack"].exploration_var()[3] == 0.0  # the stack gripper is not explored
