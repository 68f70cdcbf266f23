"""The command-line conventions: argument errors are one line, and train.py's help and its checks of the
smoothness flags follow the algorithm classes' constructors."""

from __future__ import annotations

import os
import subprocess
import sys
from dataclasses import fields as dataclass_fields

import pytest

import tasks
import train
from asap_robotics import cli
from asap_robotics.rl.config import ALGORITHMS, COMMAND_LINE_TERMS, METHODS, train_cfg

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_argument_errors_are_one_line_value_errors() -> None:
    parser = cli.ArgumentParser(prog="tool")
    parser.add_argument("--count", type=int)
    with pytest.raises(ValueError, match=r"^argument --count: invalid int value: 'x' \(see tool --help\)$"):
        parser.parse_args(["--count", "x"])


def test_which_algo_takes_which_flag_is_what_the_constructors_take() -> None:
    assert {name: train.algos_taking(name) for name in train.SMOOTHNESS_FLAGS} == {
        "lambda_s": ["asap", "caps"],
        "lambda_p": ["asap"],
        "lambda_t": ["asap", "caps", "gradcaps"],
        "temporal_form": ["asap", "gradcaps"],
    }
    assert tuple(train.SMOOTHNESS_FLAGS) == COMMAND_LINE_TERMS
    # The light terms dataclasses the configs and the command line read, against the algorithm classes:
    # the same names with the same defaults.
    loop_options = train.algorithm_defaults("ppo")
    for algo in ALGORITHMS:
        own = {k: v for k, v in train.algorithm_defaults(algo).items() if k not in loop_options}
        terms = {f.name: f.default for f in dataclass_fields(METHODS[algo].terms)}
        assert terms == own, algo


def test_a_smoothness_setting_a_method_lacks_fails_when_the_config_is_built() -> None:
    agent = tasks.get("reach").agent_config()
    agent.smoothness["asap"]["lamda_s"] = 0.5
    with pytest.raises(ValueError, match=r"ASAP has no setting 'lamda_s'; choose from: lambda_s, lambda_p"):
        train_cfg(agent, "ppo")  # every algo's settings are checked, not only the trained one's
    agent = tasks.get("reach").agent_config()
    with pytest.raises(ValueError, match="L2C2 has no setting 'lambda_s'"):
        train_cfg(agent, "l2c2", {"lambda_s": 0.5})
    agent.smoothness["gradcaps"] = {"temporal_form": "papper"}
    with pytest.raises(ValueError, match="unknown temporal_form 'papper'; choose one of: reference, paper"):
        train_cfg(agent, "gradcaps")


@pytest.mark.parametrize(
    ("script", "argvs", "said"),
    [
        (
            "train.py",
            [["--help"], ["--task", "juggle"], ["--num-envs", "many"], ["--lambda-s", "0.5"]],
            "error: --lambda-s is not used by algo ppo",
        ),
        ("train.py", [["--device", "tpu"]], "error: unknown --device 'tpu'; choose one of: auto, cpu, cuda"),
        ("play.py", [["compare", "A", "B", "--device", "cuda:x"]], "error: unknown --device 'cuda:x'"),
        (
            "play.py",
            [["--help"], ["compare", "--help"], ["release", "--help"], ["RUN", "--video", "x.txt"]],
            "error: --video x.txt: the file must end in one of",
        ),
    ],
)
def test_help_and_argument_errors_load_no_simulator_and_no_torch(
    script: str, argvs: list[list[str]], said: str
) -> None:
    """What makes ``--help`` and a bad argument answer in well under a second."""
    probe = (
        "import runpy, sys\n"
        f"for argv in {argvs!r}:\n"
        f"    sys.argv = [{script!r}, *argv]\n"
        "    try:\n"
        f"        runpy.run_path({script!r}, run_name='__main__')\n"
        "    except SystemExit as exit_:\n"
        "        assert exit_.code in (0, 2), exit_.code\n"
        "print(sorted(m for m in ('torch', 'warp', 'mujoco_warp', 'rsl_rl') if m in sys.modules))\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", probe], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip().splitlines()[-1] == "[]"
    assert said in result.stderr


def help_entries(text: str) -> dict[str, str]:
    """argparse's option help, flag -> its whole entry on one line."""
    entries: dict[str, str] = {}
    current = None
    for line in text.splitlines():
        if line.startswith("  -"):
            current = line.split()[0].rstrip(",")
            entries[current] = ""
        if current is not None:
            entries[current] += " " + " ".join(line.split())
    return entries


def test_help_names_the_algos_of_each_smoothness_flag(capsys) -> None:
    with pytest.raises(SystemExit) as exit_:
        train.parse_args(["--help"])
    assert exit_.value.code == 0
    entries = help_entries(capsys.readouterr().out)
    for name in train.SMOOTHNESS_FLAGS:
        assert f"; for {', '.join(train.algos_taking(name))}" in entries[train.flag(name)]
    assert "for asap, caps" in entries["--lambda-s"] and "for asap, gradcaps" in entries["--temporal-form"]


def test_a_task_whose_smoothness_settings_name_an_unknown_algo_fails_when_its_config_is_built() -> None:
    import dataclasses

    import tasks
    from asap_robotics.rl.config import train_cfg

    agent = tasks.get("reach").agent_config()
    typo = dataclasses.replace(agent, smoothness={**agent.smoothness, "assap": {"lambda_s": 1.0}})
    with pytest.raises(ValueError, match="smoothness settings for unknown algo 'assap'; choose one of: ppo"):
        train_cfg(typo, "asap")


def test_every_file_under_tasks_registers_the_task_of_its_name() -> None:
    files = sorted(
        name.removesuffix(".py")
        for name in os.listdir(os.path.join(ROOT, "tasks"))
        if name.endswith(".py") and not name.startswith("_")
    )
    assert tuple(files) == tasks.NAMES
    for name in files:
        task = tasks.get(name)
        assert task.name == name
        cfg = task.env_config(play=True)
        assert cfg.actions and cfg.rewards, name
        assert task.agent_config().max_iterations > 0, name
    assert [task.paper_order for task in tasks.in_paper_order()] == [0, 1, 2, 3]
    with pytest.raises(
        ValueError, match=r"^unknown task 'juggle'; choose one of: anymal_rough, lift, reach, repose$"
    ):
        tasks.get("juggle")
