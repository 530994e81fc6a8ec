"""The imitation loop's settings are in sight: every one is a flag of ``veg imitate`` whose printed default
is the push tasks', a task's departures are named in ``common.tasks`` and printed too, and the run records
every one of them (``summary.json``'s ``settings``)."""

import re
from dataclasses import asdict, fields

import pytest

from common.tasks import TASKS
from services.controller.__main__ import add_run_arguments, run_config
from services.controller.config import ImitationSettings
from services.controller.run_config import RunConfig
from common.service import service_parser

pytestmark = pytest.mark.unit


def _help() -> str:
    parser = service_parser("imitate", "test")
    add_run_arguments(parser, skip=("rigs",))
    return parser.format_help()


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _options(help_text: str) -> dict[str, str]:
    """The options section of a help text: each flag's entry (flag line and its wrapped help), joined."""
    out, flag = {}, None
    for line in help_text[help_text.index("ImitationSettings:"):].splitlines():
        m = re.match(r"^  (--[a-z-]+)", line)
        if m:
            flag = m.group(1)
            out[flag] = line
        elif flag and line.startswith("   "):
            out[flag] += " " + line.strip()
        else:
            flag = None
    return out


def test_imitate_help_lists_every_loop_setting_with_the_push_tasks_default():
    options = _options(_help())
    push = ImitationSettings.for_task("push-straight")
    for f in fields(ImitationSettings):
        entry = options.get(_flag(f.name))
        assert entry, f"{f.name} is no flag of veg imitate"
        value = getattr(push, f.name)
        m = re.search(r"\(default: ([^)]*)\)", entry)
        assert m and m.group(1) == str(value), (f.name, entry, value)


def test_a_tasks_departures_are_named_in_the_task_table_and_printed():
    text = " ".join(_help().split())
    for name, task in TASKS.items():
        settings = ImitationSettings.for_task(name)
        for k, v in task.imitation.items():
            assert getattr(settings, k) == v
            assert f"{name}: " in text and f"{k} {v}" in text
    assert TASKS["stack"].imitation == {"init_var_scale": 1.0, "select": "objects", "path": "hand"}
    assert not TASKS["push-straight"].imitation  # the defaults are the push tasks'
    assert RunConfig(task="stack").imitation == ImitationSettings.for_task("stack")


def test_flags_win_over_the_tasks_defaults():
    parser = service_parser("imitate", "test")
    add_run_arguments(parser, skip=("rigs",))
    config = run_config(parser.parse_args(["--task", "stack", "--select", "objects", "--iterations", "3"]))
    assert config.imitation.select == "objects" and config.imitation.iterations == 3
    assert config.imitation.init_var_scale == 1.0  # stack's, not given
    config = run_config(parser.parse_args(["--task", "push-straight"]))
    assert config.imitation == ImitationSettings()


def test_bad_settings_are_refused_naming_the_field():
    for bad, field in ((dict(iterations=0), "iterations"), (dict(select="best"), "select"), (dict(final_weight=0.0), "final_weight"),
                       (dict(dynamics_actions="x"), "dynamics_actions"), (dict(mean_tries=0), "mean_tries")):
        with pytest.raises(ValueError, match=field):
            ImitationSettings(**bad)


def test_the_summary_records_every_setting():
    s = ImitationSettings.for_task("stack")
    assert set(asdict(s)) == {f.name for f in fields(ImitationSettings)}


def test_pour_starts_tilting_as_the_hand_turned_and_the_other_tasks_do_not():
    """``tilt`` 'warm': pour's initial policy tilts as the demonstrator's hand turned about x, within the
    tilt limit; 'clone' (the default) fixes it there; 'learn' and every other task start from zero."""
    from types import SimpleNamespace

    import numpy as np

    from common.tasks import get_task
    from services.controller.imitation import action_override, initial_actions

    task = get_task("pour")
    T = task.episode_length
    angle = np.clip(np.arange(T) - 8, 0, 8) * 0.3  # faster than the arm may tilt: 0.3 > max_rotation
    c, s = np.cos(angle), np.sin(angle)
    base = np.array([[-0.04, 0.0, 0.03], [-0.04, 0.01, -0.02], [-0.08, 0.03, 0.1]])
    hand = np.stack([base @ np.array([[1, 0, 0], [0, ci, -si], [0, si, ci]]).T for ci, si in zip(c, s)])
    demo = SimpleNamespace(task="pour", plan=SimpleNamespace(hand=hand))
    assert ImitationSettings.for_task("pour").tilt == "clone"
    warm = initial_actions(ImitationSettings.for_task("pour", tilt="warm"), demo)
    assert np.isnan(warm[:, :3]).all()
    np.testing.assert_allclose(warm[8:16, 3], task.max_rotation)  # clipped to the limit
    assert np.abs(warm[:8, 3]).max() < 1e-9 and action_override(ImitationSettings.for_task("pour", tilt="warm"), demo) is None
    clone = ImitationSettings.for_task("pour")
    np.testing.assert_array_equal(action_override(clone, demo), warm)
    assert initial_actions(clone, demo) is None
    assert initial_actions(ImitationSettings.for_task("pour", tilt="learn"), demo) is None
    assert initial_actions(ImitationSettings.for_task("stack"), SimpleNamespace(task="stack", plan=demo.plan, timing=None, registration=None)) is None
    with pytest.raises(ValueError, match="tilt"):
        ImitationSettings(tilt="spin")


def test_the_hand_path_start_moves_the_gripper_to_the_hand_or_along_it_when_holding():
    """``path`` 'hand': the initial mean moves take the gripper from its grip point at reset to the
    demonstrator's grip point (placed in the robot scene by the retiming's anchor) and along it; when
    the gripper and the hand both start at an object (held from reset) only the hand's moves."""
    from types import SimpleNamespace

    import numpy as np

    from services.controller.imitation import hand_path, initial_actions

    T = 30  # push-straight's episode
    hand = np.zeros((T, 3, 3))
    pinch = np.stack([np.linspace(0.0, 0.1, T), np.zeros(T), np.full(T, 0.03)], 1)  # the hand moves 10 cm along x
    hand[:, 0], hand[:, 1], hand[:, 2] = pinch + [0, -0.01, 0], pinch + [0, 0.01, 0], pinch + [-0.05, 0, 0.05]
    objects = np.tile(np.array([[0.2, 0.0, 0.03]]), (T, 1, 1))  # demo frame: the block 20 cm ahead
    plan = SimpleNamespace(names=("block",), objects=objects, hand=hand)
    reg = {"robot_start": {"block": [0.3, 0.1, 0.03]}}  # the robot's block: the demo's shifted by (0.1, 0.1, 0)
    timing = {"by": "block", "grip_start": [0.0, 0.0, 0.1], "speed_m": 0.024}
    demo = SimpleNamespace(task="push-straight", plan=plan, registration=reg, timing=timing)
    moves = hand_path(demo)
    assert moves.shape == (T, 4) and np.isnan(moves[:, 3]).all() and np.abs(moves[:, :3]).max() <= 0.024 + 1e-12
    np.testing.assert_allclose(np.array(timing["grip_start"]) + moves[:, :3].sum(0), pinch[-1] + [0.1, 0.1, 0.0], atol=1e-9)
    held = SimpleNamespace(task="push-straight", plan=SimpleNamespace(names=("block",), objects=np.tile(np.array([[0.0, 0.0, 0.03]]), (T, 1, 1)),
                           hand=hand), registration={"robot_start": {"block": [0.0, 0.0, 0.03]}},
                           timing={"by": "block", "grip_start": [0.0, 0.0, 0.06], "speed_m": 0.024})
    np.testing.assert_allclose(hand_path(held)[:-1, :3], np.diff(pinch, axis=0), atol=1e-12)  # holding: only the moves
    assert initial_actions(ImitationSettings(), demo) is None  # 'hold', the default
    assert ImitationSettings.for_task("stack-simple").path == "hand" and ImitationSettings.for_task("stack").path == "hand"
    np.testing.assert_array_equal(initial_actions(ImitationSettings(path="hand"), demo), moves)
    assert hand_path(SimpleNamespace(task="push-straight", plan=plan, registration=reg, timing=None)) is None
    with pytest.raises(ValueError, match="path"):
        ImitationSettings(path="fly")
