"""The campaign of GPU chunks: the committed plan, and one tiny chunk trained with 'next' and landed with
'finish' on the CPU (real train.py runs, real evaluation)."""

from __future__ import annotations

import json
import os
import sys
import tarfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))

import campaign  # noqa: E402

import tasks  # noqa: E402
from asap_robotics.rl.config import ALGORITHMS  # noqa: E402


def test_the_committed_plan_names_real_tasks_algos_and_sizes() -> None:
    plan = campaign.load_plan()
    assert plan["chunks"], "the plan lists no chunk"
    for chunk in plan["chunks"]:
        tasks.get(chunk["task"])
        assert set(chunk["algos"]) <= set(ALGORITHMS), chunk["name"]
        assert chunk["iterations"] > 0 and chunk["num_envs"] > 0 and chunk["seeds"]
        assert chunk["state"] != "done" or chunk.get("card"), f"{chunk['name']} is done on no card"
    # A blocked chunk says what it waits for.
    for chunk in plan["chunks"]:
        assert chunk["state"] != "blocked" or chunk.get("blocked_by"), chunk["name"]


def test_a_bad_plan_or_chunk_name_is_one_line(tmp_path: Path) -> None:
    path = tmp_path / "plan.json"
    chunk = {"name": "a", "task": "reach", "algos": ["ppo"], "seeds": [1], "iterations": 1, "num_envs": 8}
    path.write_text(json.dumps({"chunks": [{**chunk, "state": "todo"}, {**chunk, "state": "todo"}]}))
    with pytest.raises(ValueError, match="chunk names repeat"):
        campaign.load_plan(str(path))
    path.write_text(json.dumps({"chunks": [{**chunk, "state": "later"}]}))
    with pytest.raises(ValueError, match="state 'later'"):
        campaign.load_plan(str(path))
    path.write_text(json.dumps({"chunks": [{**chunk, "state": "done"}]}))
    with pytest.raises(ValueError, match="no chunk is left to train"):
        campaign.find_chunk(campaign.load_plan(str(path)), None)
    with pytest.raises(ValueError, match="unknown chunk 'b'; choose one of: a"):
        campaign.find_chunk(campaign.load_plan(str(path)), "b")


def two_tiny_chunks(tmp_path: Path) -> Path:
    """A plan of two todo chunks, "first" and "second", each one reach PPO run of 2 iterations at 8 envs."""
    chunks = [
        {"name": name, "task": "reach", "algos": ["ppo"], "seeds": [7], "iterations": 2, "num_envs": 8,
         "solo_gpu_s": 1, "state": "todo"}
        for name in ("first", "second")
    ]  # fmt: skip
    plan = tmp_path / "plan.json"
    plan.write_text(json.dumps({"chunks": chunks}))
    return plan


def test_next_starts_no_chunk_the_budget_left_cannot_hold(tmp_path: Path, capsys) -> None:
    plan = two_tiny_chunks(tmp_path)
    argv = ["--plan", str(plan), "next", "--chunk", "first", "second", "--budget-s", "60"]
    argv += ["--min-chunk-s", "120", "--out", str(tmp_path / "out"), "--root", str(tmp_path / "runs")]
    assert campaign.main(argv) == 0
    said = capsys.readouterr().out
    assert "chunk first: not started" in said and "chunk second: not started" in said
    assert not (tmp_path / "runs").exists()
    assert campaign.main([*argv[:4], "third"]) == 2  # an unknown chunk is refused before anything starts


@pytest.mark.slow
def test_a_chunk_trains_with_next_and_lands_with_finish(tmp_path: Path) -> None:
    chunk = {"name": "tiny", "task": "reach", "algos": ["ppo", "asap"], "seeds": [7], "iterations": 2}
    plan = tmp_path / "plan.json"
    plan.write_text(json.dumps({"chunks": [{**chunk, "num_envs": 8, "solo_gpu_s": 1, "state": "todo"}]}))
    out, root, results = tmp_path / "out", tmp_path / "runs", tmp_path / "results"
    argv = ["--plan", str(plan), "next", "--budget-s", "300", "--out", str(out), "--root", str(root)]
    assert campaign.main(argv) == 0
    assert (root / "tiny" / "ppo_s7" / "model_1.pt").is_file()
    report = json.loads((out / "tiny.json").read_text())
    assert report["finished"] and set(report["runs"]) == {"ppo_s7", "asap_s7"}
    assert all(run["overflowed_world_steps"] == 0 for run in report["runs"].values())

    argv = ["--plan", str(plan), "finish", "tiny", "--archive", str(out / "tiny.tar.gz")]
    argv += [
        "--report",
        str(out / "tiny.json"),
        "--results",
        str(results),
        "--root",
        str(tmp_path / "unpacked"),
    ]
    assert campaign.main([*argv, "--broad-episodes", "2", "--broad-envs", "2"]) == 0
    landed = results / "reach"
    for name in (
        "table.md",
        "compare.json",
        "broad.md",
        "broad.json",
        "delta_a_joint0.png",
        "campaign_tiny.json",
    ):
        assert (landed / name).stat().st_size > 0, name
    for run in ("ppo_s7", "asap_s7"):
        assert os.listdir(landed / run) and (landed / run / "model_1.pt").is_file()
    done = campaign.load_plan(str(plan))["chunks"][0]
    assert done["state"] == "done" and done["card"] == "cpu" and set(done["runs"]) == {"ppo_s7", "asap_s7"}
    # A second finish refuses nothing but finds no chunk left to train.
    with pytest.raises(ValueError, match="no chunk is left"):
        campaign.find_chunk(campaign.load_plan(str(plan)), None)


@pytest.mark.slow
def test_chunks_trained_together_each_land_their_own_archive_and_report(tmp_path: Path, capsys) -> None:
    """--together: one launcher per chunk at once, each chunk's lines marked with its name (both chunks
    have a run ppo_s7), each chunk's archive and report as a chunk trained alone writes them."""
    plan = two_tiny_chunks(tmp_path)
    out, root = tmp_path / "out", tmp_path / "runs"
    argv = ["--plan", str(plan), "next", "--chunk", "first", "second", "--together", "--budget-s", "300"]
    assert campaign.main([*argv, "--out", str(out), "--root", str(root)]) == 0
    said = capsys.readouterr().out
    for name in ("first", "second"):
        assert (root / name / "ppo_s7" / "model_1.pt").is_file()
        assert (out / f"{name}.tar.gz").is_file()
        report = json.loads((out / f"{name}.json").read_text())
        assert report["finished"] and report["trained_with"] == ["first", "second"]
        assert f"[{name}] ppo_s7: exited 0 at 2 of 2 iterations" in said


def test_a_runs_overflows_are_counted_per_kind_old_runs_as_their_sum(tmp_path: Path) -> None:
    from asap_robotics.sim import OVERFLOW_LOG_KEYS

    # The campaign's light copy of the prefix is the env's.
    assert OVERFLOW_LOG_KEYS and all(key.startswith(campaign.OVERFLOW_PREFIX) for key in OVERFLOW_LOG_KEYS)
    history = [
        {"iteration": 1, "Sim/overflows/contacts": 0, "Sim/overflows/epa_horizon": 2},
        {"iteration": 2, "Sim/overflows/contacts": 1, "Sim/overflows/epa_horizon": 3},
    ]
    (tmp_path / "metrics.json").write_text(json.dumps({"history": history}))
    found = campaign.overflow_and_progress(str(tmp_path))
    assert found["overflowed_world_steps"] == 6
    assert found["overflowed_world_steps_by_kind"] == {"contacts": 1, "epa_horizon": 5}
    (tmp_path / "metrics.json").write_text(json.dumps({"history": [{"Sim/contact_overflows": 4}] * 2}))
    assert campaign.overflow_and_progress(str(tmp_path))["overflowed_world_steps_by_kind"] == {
        "contact_overflows": 8
    }


def test_the_kernel_cache_goes_back_and_forth_between_leases(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A call points the compilers at its cache and packs what they wrote, Warp's and torch's apart; the next
    lease's call unpacks both into its empty cache, and a later call of the same lease keeps what it holds."""
    for variable in campaign.KERNEL_CACHE_DIRS:
        # Recorded, so that the test process's own value (or its absence) comes back after the test.
        monkeypatch.setenv(variable, "unset by the test")
    first, out = tmp_path / "lease1", tmp_path / "out"
    out.mkdir()
    campaign.use_kernel_cache(str(first), str(tmp_path / "nothing_carried.tar.gz"))
    assert os.environ["WARP_CACHE_PATH"] == str(first / "warp")
    (first / "warp" / "module.cubin").write_bytes(b"\x7fELF kernels")
    (first / "warp" / "module.cu").write_text("// what Warp compiled it from")
    (first / "inductor" / "graph.py").write_text("compiled")
    (first / "triton" / "kernel.cubin").write_bytes(b"triton")
    assert campaign.warp_module_census(str(first / "warp")) == (0, 1)
    warp_archive, torch_archive = map(Path, campaign.pack_kernel_cache(str(first), str(out)))
    assert (warp_archive.name, torch_archive.name) == ("kernels.tar.gz", "torch_kernels.tar.gz")
    assert not list(out.glob("*.tmp"))
    with tarfile.open(warp_archive) as tar:
        assert all(name.split("/")[0] == "warp" for name in tar.getnames())
    with tarfile.open(torch_archive) as tar:
        assert {"inductor/graph.py", "triton/kernel.cubin"} <= set(tar.getnames())
        assert not any(name.startswith("warp") for name in tar.getnames())

    second = tmp_path / "lease2"
    campaign.use_kernel_cache(str(second), str(warp_archive), str(torch_archive))
    assert (second / "warp" / "module.cubin").read_bytes() == b"\x7fELF kernels"
    assert (second / "inductor" / "graph.py").read_text() == "compiled"
    assert (second / "triton" / "kernel.cubin").read_bytes() == b"triton"
    # Warp's sources stay behind, so the next lease counts the module as carried in, not compiled there
    assert not (second / "warp" / "module.cu").exists()
    assert campaign.warp_module_census(str(second / "warp")) == (1, 0)
    assert os.environ["TORCHINDUCTOR_CACHE_DIR"] == str(second / "inductor")
    (second / "warp" / "module.cubin").write_bytes(b"newer")
    # the lease's next call: its cache is not empty
    campaign.use_kernel_cache(str(second), str(warp_archive), str(torch_archive))
    assert (second / "warp" / "module.cubin").read_bytes() == b"newer"


def test_a_torch_kernel_archive_past_what_comes_back_returns_in_parts(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A file over the device tool's size limit never reaches the next lease, so the torch caches' archive
    comes back cut into parts that the next lease joins again; where the parts would be more files than come
    back, it stays on the machine, and Warp's modules, which cost the minutes, still go in theirs."""
    for variable in campaign.KERNEL_CACHE_DIRS:
        monkeypatch.setenv(variable, "unset by the test")
    root, out = tmp_path / "cache", tmp_path / "out"
    for folder in campaign.KERNEL_CACHE_DIRS.values():
        (root / folder).mkdir(parents=True)
    (root / "warp" / "module.cubin").write_bytes(b"\x7fELF kernels")
    kernel = os.urandom(64 * 1024)  # does not compress
    (root / "triton" / "kernel.bin").write_bytes(kernel)
    out.mkdir()
    assert [Path(p).name for p in campaign.pack_kernel_cache(str(root), str(out), limit=1024 * 1024)] == [
        "kernels.tar.gz",
        "torch_kernels.tar.gz",
    ]

    written = campaign.pack_kernel_cache(str(root), str(out), limit=24 * 1024)
    names = [Path(p).name for p in written]
    assert names[0] == "kernels.tar.gz" and len(names) >= 4  # 64 KiB of noise, parts of 24 KiB
    assert names[1:] == [f"torch_kernels.tar.gz.{i}" for i in range(len(names) - 1)]
    assert all(os.path.getsize(p) <= 24 * 1024 for p in written[1:])
    assert not (out / "torch_kernels.tar.gz").exists() and not list(out.glob("*.tmp"))
    assert campaign.archive_parts(str(out / "torch_kernels.tar.gz")) == written[1:]
    lease2 = tmp_path / "lease2"
    campaign.use_kernel_cache(str(lease2), str(out / "kernels.tar.gz"), str(out / "torch_kernels.tar.gz"))
    assert (lease2 / "triton" / "kernel.bin").read_bytes() == kernel
    assert (lease2 / "warp" / "module.cubin").read_bytes() == b"\x7fELF kernels"
    # a lease that carried all but the last part compiles the torch kernels again, from an empty cache
    lease3 = tmp_path / "lease3"
    last_part = written[-1]
    os.rename(last_part, last_part + ".left_behind")
    campaign.use_kernel_cache(str(lease3), str(out / "kernels.tar.gz"), str(out / "torch_kernels.tar.gz"))
    assert (lease3 / "warp" / "module.cubin").read_bytes() == b"\x7fELF kernels"
    assert os.listdir(lease3 / "triton") == [] and not (tmp_path / "lease3.incoming").exists()
    os.rename(last_part + ".left_behind", last_part)

    # three more chunks' files in out: the parts would make it more than the tool brings back
    for name in ("a.tar.gz", "a.json", "b.tar.gz", "b.json", "c.tar.gz", "c.json"):
        (out / name).write_text("a chunk's file")
    written = campaign.pack_kernel_cache(str(root), str(out), limit=24 * 1024)
    assert [Path(p).name for p in written] == ["kernels.tar.gz"]
    assert not campaign.archive_parts(str(out / "torch_kernels.tar.gz")) and not list(out.glob("*.tmp"))
    with tarfile.open(written[0]) as tar:
        assert "warp/module.cubin" in tar.getnames()
