"""The speed switches are one object: what train.py's flags set, what a resume keeps, what a comparison
ignores, each read from its fields."""

from __future__ import annotations

import inspect
from dataclasses import fields

import train
from asap_robotics.rl.smooth_ppo import SmoothPPO
from asap_robotics.speed import UPDATE_SPEED_SETTINGS, SpeedSwitches


def test_a_resume_keeps_the_recorded_switches_where_no_flag_is_given() -> None:
    recorded = SpeedSwitches.from_record({"step_graph": False, "compile_step": True, "task": "reach"})
    assert recorded == SpeedSwitches(step_graph=False, compile_step=True, capture_update=None)
    given = SpeedSwitches(compile_step=False, capture_update=True)
    assert given.over(recorded) == SpeedSwitches(step_graph=False, compile_step=False, capture_update=True)
    assert SpeedSwitches().over(recorded) == recorded


def test_every_switch_is_a_train_py_flag_and_every_update_switch_an_algorithm_argument() -> None:
    args = train.parse_args(["--no-step-graph", "--compile-step", "--capture-update"])
    assert SpeedSwitches.from_args(args) == SpeedSwitches(False, True, True)
    for switch in fields(SpeedSwitches):
        assert "--" + switch.name.replace("_", "-") in train.MAY_CHANGE_ON_RESUME
    taken = inspect.signature(SmoothPPO.__init__).parameters
    assert set(taken) >= UPDATE_SPEED_SETTINGS, UPDATE_SPEED_SETTINGS - set(taken)
