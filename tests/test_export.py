"""Exported policies (ONNX through onnxruntime, TorchScript) act as the torch actor: normalizer in, no
predictor head, any batch size."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import onnx
import onnxruntime
import pytest
import torch
from rsl_rl.models import MLPModel
from tensordict import TensorDict

import play
import tasks
import train
from asap_robotics.evaluate import load_policy
from asap_robotics.export import export_policy
from asap_robotics.rl.config import train_cfg
from asap_robotics.rl.runner import Runner

# policy.pt is TorchScript on purpose (what deployment code loads); torch 2.13 deprecates its loader.
pytestmark = pytest.mark.filterwarnings("ignore:`torch.jit.load` is deprecated:DeprecationWarning")


def actor_input(actor: MLPModel, env_obs: TensorDict, flat: torch.Tensor) -> TensorDict:
    """``flat`` (batch, obs_dim) split into the actor's observation groups, in the actor's order."""
    sizes = [env_obs[group].shape[-1] for group in actor.obs_groups]
    return TensorDict(
        dict(zip(actor.obs_groups, flat.split(sizes, dim=-1), strict=True)), batch_size=[len(flat)]
    )


def assert_files_act_like(actor: MLPModel, env_obs: TensorDict, onnx_path: str, jit_path: str) -> None:
    """The ONNX and TorchScript files give the actor's deterministic action on random observations."""
    generator = torch.Generator().manual_seed(0)
    for batch in (1, 13):
        obs = 3.0 + 4.0 * torch.randn(batch, actor.obs_dim, generator=generator)
        with torch.no_grad():
            expected = actor(actor_input(actor, env_obs, obs))
        (from_onnx,) = onnxruntime.InferenceSession(onnx_path).run(None, {"obs": obs.numpy()})
        np.testing.assert_allclose(from_onnx, expected.numpy(), rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(torch.jit.load(jit_path)(obs), expected)


def assert_no_predictor(onnx_path: str, jit_path: str) -> None:
    assert not [i.name for i in onnx.load(onnx_path).graph.initializer if "predictor" in i.name]
    assert not [name for name in torch.jit.load(jit_path).state_dict() if "predictor" in name]


def test_export_carries_the_observation_normalizer_and_not_the_predictor(tmp_path: Path) -> None:
    env = tasks.make_env("reach", num_envs=8, device="cpu")
    cfg = train_cfg(tasks.get("reach").agent_config(), "asap")
    cfg["actor"]["obs_normalization"] = True
    cfg["task"] = "reach"
    actor = Runner(env, cfg, device="cpu").alg.get_policy()
    # Statistics far from mean 0, std 1, so that a missing normalizer changes the actions.
    generator = torch.Generator().manual_seed(1)
    for _ in range(3):
        actor.update_normalization(
            actor_input(actor, env.obs, 3.0 + 4.0 * torch.randn(64, actor.obs_dim, generator=generator))
        )
    actor.eval()
    onnx_path, jit_path = export_policy(actor, str(tmp_path))
    assert_files_act_like(actor, env.obs, onnx_path, jit_path)
    assert_no_predictor(onnx_path, jit_path)
    obs = torch.randn(5, actor.obs_dim, generator=generator)
    with torch.no_grad():
        without_normalizer = actor.mlp(obs)  # the Gaussian's mean is the MLP's output
        assert not torch.allclose(without_normalizer, actor(actor_input(actor, env.obs, obs)), atol=1e-3)


@pytest.fixture(scope="module")
def asap_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    run = tmp_path_factory.mktemp("runs") / "asap"
    args = ["--algo", "asap", "--num-envs", "8", "--max-iterations", "1", "--device", "cpu"]
    assert train.main([*args, "--run-dir", str(run)]) == 0
    return run


def test_play_export_writes_onnx_and_torchscript_beside_the_checkpoint(asap_run: Path, capsys) -> None:
    assert play.main([str(asap_run), "--export", "--device", "cpu"]) == 0
    assert f"wrote {asap_run / 'policy.onnx'} and {asap_run / 'policy.pt'}" in capsys.readouterr().out
    assert not (asap_run / "videos").exists()  # --export alone writes only the two files
    assert not [f for f in os.listdir(asap_run) if f.endswith(".tmp") or ".tmp." in f]
    policy = load_policy(str(asap_run), device="cpu")
    onnx_path, jit_path = str(asap_run / "policy.onnx"), str(asap_run / "policy.pt")
    assert_files_act_like(policy.actor, policy.env.obs, onnx_path, jit_path)
    assert_no_predictor(onnx_path, jit_path)
