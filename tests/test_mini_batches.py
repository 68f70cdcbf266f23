"""The two mini-batch layouts of the update: which rows a mini-batch holds, and, for whole-trajectory
mini-batches, that reading s_{t-1} and s_{t-2} from the rows of the earlier steps gives every method the
losses and gradients of a separate forward over the stored neighbours, with fewer actor rows."""

from __future__ import annotations

from collections import Counter

import pytest
import torch
from test_asap import CountingEnv, collect, make_runner
from torch.utils._python_dispatch import TorchDispatchMode

from asap_robotics.rl.mini_batches import PackedRollout, mini_batch_rows


def test_trajectory_mini_batches_hold_whole_rollouts_of_disjoint_envs() -> None:
    steps, envs, mini_batches = 5, 10, 3
    rows = mini_batch_rows("trajectories", steps, envs, mini_batches, "cpu")
    assert rows.shape == (mini_batches, steps * 3)  # 3 envs each; the 10th sits this update out
    seen: set[int] = set()
    for mini_batch in rows:
        by_step = mini_batch.view(steps, 3)  # time-major: the rows of step 0, then of step 1, ...
        assert torch.equal(by_step // envs, torch.arange(steps).view(steps, 1).expand(steps, 3))
        env_ids = by_step % envs
        assert torch.equal(env_ids, env_ids[:1].expand(steps, 3))  # the same envs at every step
        seen_here = set(env_ids[0].tolist())
        assert len(seen_here) == 3 and not seen & seen_here
        seen |= seen_here


def test_transition_mini_batches_are_rsl_rls_draw() -> None:
    torch.manual_seed(3)
    rows = mini_batch_rows("transitions", 5, 10, 3, "cpu")
    torch.manual_seed(3)
    expected = torch.randperm(48)  # rsl-rl's mini_batch_generator: 3 mini-batches of 50 // 3 rows
    assert torch.equal(rows.flatten(), expected)


def test_too_few_envs_for_trajectory_mini_batches_is_one_line() -> None:
    with pytest.raises(
        ValueError, match=r"^mini_batch_layout 'trajectories' needs .*: 2 envs, 4 mini-batches"
    ):
        mini_batch_rows("trajectories", 5, 2, 4, "cpu")
    with pytest.raises(
        ValueError, match=r"^unknown mini_batch_layout 'episodes'; choose one of: transitions"
    ):
        make_runner("ppo", mini_batch_layout="episodes")


class CountedOps(TorchDispatchMode):
    """Counts the aten ops run inside it."""

    def __init__(self) -> None:
        super().__init__()
        self.counts: Counter[str] = Counter()

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        self.counts[str(func)] += 1
        return func(*args, **(kwargs or {}))


def test_a_packed_mini_batch_is_the_storage_indexed_field_by_field() -> None:
    """The packed rollout's one gather returns what rsl-rl's mini-batch generator indexes per field: the
    same values, shapes and dtypes (bool validity flags restored), a field float32 cannot hold exactly
    gathered on its own; it is one tensor, kept across updates of the same layout."""
    runner = make_runner("asap", CountingEnv(num_envs=6, max_episode_length=5))
    collect(runner, runner.cfg["num_steps_per_env"])
    storage = runner.alg.storage
    steps, envs = storage.num_transitions_per_env, storage.num_envs
    storage.observations["step_count"] = (
        torch.arange(steps * envs, dtype=torch.int64).view(steps, envs) * 999_999
    )
    packed = PackedRollout()
    packed.pack(storage)
    assert list(packed.loose) == ["observations/step_count"]
    rows = torch.tensor([0, 7, 7, 13, steps * envs - 1])
    batch = packed.gather(rows)

    flat = storage.observations.flatten(0, 1)
    assert set(batch.observations.keys()) == set(flat.keys()) and batch.observations.batch_size == (5,)
    for key, value in flat.items():
        expected = value[rows]
        assert batch.observations[key].dtype == expected.dtype, key
        assert torch.equal(batch.observations[key], expected), key
    assert batch.observations["valid@t-1"].dtype == torch.bool
    expected_fields = {
        "actions": storage.actions,
        "values": storage.values,
        "advantages": storage.advantages,
        "returns": storage.returns,
        "old_actions_log_prob": storage.actions_log_prob,
    }
    for name, field in expected_fields.items():
        assert torch.equal(getattr(batch, name), field.flatten(0, 1)[rows]), name
    assert len(batch.old_distribution_params) == len(storage.distribution_params) == 2
    for gathered, param in zip(batch.old_distribution_params, storage.distribution_params, strict=True):
        assert torch.equal(gathered, param.flatten(0, 1)[rows])

    signature, tensor = packed.signature, packed.packed
    storage.advantages = storage.advantages + 1.0  # rsl-rl's compute_returns rebinds them every update
    packed.pack(storage)
    assert packed.packed is tensor and packed.signature == signature
    assert torch.equal(packed.gather(rows).advantages, storage.advantages.flatten(0, 1)[rows])

    del storage.observations["step_count"]  # without it, a mini-batch is one gather, for all its fields
    packed.pack(storage)
    with CountedOps() as ops:
        packed.gather(rows)
    assert ops.counts["aten.index.Tensor"] == 1, ops.counts


def actor_rows_and_gradients(runner, batch) -> tuple[dict[str, float], dict[str, torch.Tensor], int]:
    """The mini-batch's logged losses, the actor's gradients of its loss, and the rows of its actor pass."""
    alg = runner.alg
    first_layer = alg.actor.mlp[0]
    rows: list[int] = []
    hook = first_layer.register_forward_hook(lambda module, inputs, output: rows.append(inputs[0].shape[0]))
    try:
        alg.actor.zero_grad()
        result = alg.mini_batch_loss(batch)
        result.loss.backward()
    finally:
        hook.remove()
    gradients = {name: p.grad.clone() for name, p in alg.actor.named_parameters() if p.grad is not None}
    logged = {name: float(value.detach()) for name, value in result.logged.items()}
    return logged, gradients, sum(rows)


@pytest.mark.parametrize("algo", ["asap", "gradcaps", "caps", "ppo"])
def test_trajectory_rows_give_the_losses_of_the_stored_neighbours(algo: str) -> None:
    """A whole-trajectory mini-batch (episodes end inside it; its first step's history comes from the
    rollout before) evaluated both ways: the history neighbours as rows shifted by their lag, and as a
    forward of their own over the stored copies (the "transitions" pass). Same losses and gradients."""
    runner = make_runner(
        algo, CountingEnv(num_envs=6, max_episode_length=5), mini_batch_layout="trajectories"
    )
    steps = runner.cfg["num_steps_per_env"]
    collect(runner, steps)
    runner.alg.storage.clear()
    collect(runner, steps)  # the second rollout: step 0 has valid neighbours from the first
    storage = runner.alg.storage
    torch.manual_seed(0)
    rows = mini_batch_rows("trajectories", steps, storage.num_envs, runner.alg.num_mini_batches, "cpu")
    packed = PackedRollout()
    packed.pack(storage)
    batch = packed.gather(rows[0])
    assert bool(batch.observations["valid@t-2"].any()) and not bool(batch.observations["valid@t-1"].all())

    torch.manual_seed(1)  # CAPS draws its perturbation
    shared_losses, shared_gradients, shared_rows = actor_rows_and_gradients(runner, batch)
    runner.alg.mini_batch_layout = "transitions"
    torch.manual_seed(1)
    stored_losses, stored_gradients, stored_rows = actor_rows_and_gradients(runner, batch)

    assert shared_losses.keys() == stored_losses.keys()
    for name, value in stored_losses.items():
        assert shared_losses[name] == pytest.approx(value, rel=1e-5, abs=1e-7), name
    for name, gradient in stored_gradients.items():
        assert torch.allclose(shared_gradients[name], gradient, rtol=1e-5, atol=1e-7), name
    envs = storage.num_envs // runner.alg.num_mini_batches
    depth = max(runner.alg.history_neighbours.values(), default=0)
    extra = {"caps": 1}.get(algo, 0)  # CAPS's perturbed copy of s_t
    assert shared_rows == (steps + depth) * envs + extra * steps * envs
    assert stored_rows == (1 + len(runner.alg.history_neighbours) + extra) * steps * envs


def test_a_trajectory_trained_policy_loads_into_a_single_env_for_evaluation() -> None:
    # play.py and compare build the algorithm on one env: fewer envs than mini-batches, never updated.
    runner = make_runner("asap", CountingEnv(num_envs=1), mini_batch_layout="trajectories")
    assert runner.alg.mini_batch_layout == "trajectories"
    with torch.inference_mode():
        assert runner.alg.get_policy()(runner.env.get_observations()).shape == (1, 2)
