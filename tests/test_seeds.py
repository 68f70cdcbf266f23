"""benchmarks/seeds.py end to end on the CPU: runs side by side, the archive, and resuming on a bare root."""

from __future__ import annotations

import importlib.util
import json
import os
import sys
import tarfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def launcher():
    spec = importlib.util.spec_from_file_location("seeds", ROOT / "benchmarks" / "seeds.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["seeds"] = module  # its dataclasses look their module up
    spec.loader.exec_module(module)  # type: ignore[union-attr]
    return module


@pytest.mark.slow
def test_runs_side_by_side_travel_as_an_archive_and_resume_from_it(tmp_path: Path) -> None:
    seeds = launcher()
    common = ["--algos", "ppo", "l2c2", "--seeds", "1", "--num-envs", "8", "--device", "cpu"]
    first_root, archive = tmp_path / "machine_a", tmp_path / "out" / "runs.tar.gz"
    argv = [*common, "--max-iterations", "1", "--root", str(first_root), "--archive-out", str(archive)]
    assert seeds.main(argv) == 0
    status = json.loads((first_root / "status.json").read_text())
    assert {name: row["state"] for name, row in status["runs"].items()} == {
        "ppo_s1": "done",
        "l2c2_s1": "done",
    }
    with tarfile.open(archive) as tar:
        names = set(tar.getnames())
    for run in ("ppo_s1", "l2c2_s1"):
        for name in ("model_0.pt", "config.json", "metrics.json", "train.log"):
            assert f"{run}/{name}" in names
    assert "status.json" in names

    # A bare machine: the runs come from the archive and go on from their checkpoints.
    second_root = tmp_path / "machine_b"
    argv = [*common, "--max-iterations", "2", "--root", str(second_root), "--archive-in", str(archive)]
    assert seeds.main(argv) == 0
    for run in ("ppo_s1", "l2c2_s1"):
        log = (second_root / run / "train.log").read_text()
        assert f"resumed from {second_root / run / 'model_0.pt'} at iteration 1" in log
        metrics = json.loads((second_root / run / "metrics.json").read_text())
        assert metrics["iterations_done"] == 2
        assert [h["iteration"] for h in metrics["history"]] == [1, 2]
    # Called again, nothing is left to train and nothing is started.
    assert seeds.main([*common, "--max-iterations", "2", "--root", str(second_root)]) == 0
    assert not os.path.exists(second_root / "ppo_s1" / "model_2.pt")


def write_run(folder: Path, checkpoint: str, content: bytes) -> None:
    folder.mkdir(parents=True)
    (folder / checkpoint).write_bytes(content)
    (folder / "metrics.json").write_text(json.dumps({"iterations_done": 2, "training": content.decode()}))


def test_a_finished_chunk_trained_again_replaces_the_earlier_training_at_the_same_iteration(
    tmp_path: Path,
) -> None:
    """A chunk trained again reaches the same model_N.pt as the runs its root still holds: finishing it
    (replace) must land the archive's runs and move the earlier ones aside, not keep them because they got
    as far; a resuming launcher (no replace) keeps a run it already has, and an identical copy is kept."""
    seeds = launcher()
    trained, root = tmp_path / "trained", tmp_path / "root"
    write_run(trained / "ppo_s7", "model_1.pt", b"second training")
    (trained / "status.json").write_text("{}")
    archive = str(tmp_path / "chunk.tar.gz")
    seeds.pack(str(trained), [seeds.Run("ppo", 7, str(trained / "ppo_s7"))], archive)

    write_run(root / "ppo_s7", "model_1.pt", b"first training")
    seeds.unpack(archive, str(root))
    assert (root / "ppo_s7" / "model_1.pt").read_bytes() == b"first training"

    seeds.unpack(archive, str(root), replace=True)
    assert (root / "ppo_s7" / "model_1.pt").read_bytes() == b"second training"
    assert json.loads((root / "ppo_s7" / "metrics.json").read_text())["training"] == "second training"
    (superseded,) = root.glob("superseded_*")
    assert (superseded / "ppo_s7" / "model_1.pt").read_bytes() == b"first training"

    seeds.unpack(archive, str(root), replace=True)  # the archive's own runs: nothing moves
    assert (root / "ppo_s7" / "model_1.pt").read_bytes() == b"second training"
    assert sorted(p.name for p in root.iterdir()) == ["ppo_s7", superseded.name]
    assert os.listdir(superseded) == ["ppo_s7"]
