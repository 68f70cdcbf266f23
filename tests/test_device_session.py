"""The GPU session's profiles: every step names a script that exists, and a profile runs its steps in turn
within its budget, each with the staged wheels on its path, logging into the output folder."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))

import device_session  # noqa: E402


def test_every_profile_step_runs_a_script_of_the_checkout() -> None:
    for name, steps in device_session.PROFILES.items():
        for step in steps:
            scripts = [part for part in step.command if part.endswith(".py")]
            for script in scripts:
                assert (ROOT / script).is_file(), f"{name}/{step.name}: no {script}"
            assert 0 < step.share <= 1.0


def test_a_profile_runs_its_steps_in_turn_within_the_budget(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    python = sys.executable
    steps = (
        device_session.Step("path", (python, "-c", "import os; print(os.environ['PYTHONPATH'])"), 0.5),
        device_session.Step("fails", (python, "-c", "import sys; print('{budget}'); sys.exit(3)"), 0.5),
        device_session.Step("slow", (python, "-c", "import time; time.sleep(60)"), 1.0),
    )
    monkeypatch.setitem(device_session.PROFILES, "test", steps)
    code = device_session.run_profile("test", budget_s=14.0, out=str(tmp_path))
    assert code == 3  # the first failing step's exit code
    assert (tmp_path / "test_path.log").read_text().startswith(device_session.WHEELS + os.pathsep)
    assert int((tmp_path / "test_fails.log").read_text().split()[0]) >= 1  # its budget, filled in
    # The last step had what was left of the 14 s and was stopped there.
    assert (tmp_path / "test_slow.log").exists()
