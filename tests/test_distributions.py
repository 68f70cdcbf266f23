"""The action distribution the runner config names: rsl-rl's Gaussian, sampled without a host sync."""

from __future__ import annotations

import torch
from rsl_rl.modules import GaussianDistribution

import tasks
from asap_robotics.rl.config import ALGORITHMS, train_cfg
from asap_robotics.rl.distributions import SyncFreeGaussianDistribution


def test_samples_are_rsl_rl_s_for_the_same_seed() -> None:
    ours, theirs = SyncFreeGaussianDistribution(7, init_std=0.8), GaussianDistribution(7, init_std=0.8)
    with torch.no_grad():
        ours.std_param.mul_(torch.linspace(0.5, 1.5, 7))
        theirs.std_param.copy_(ours.std_param)
    mean = torch.randn(64, 7, requires_grad=True)
    ours.update(mean)
    theirs.update(mean)
    torch.manual_seed(3)
    expected = theirs.sample()
    torch.manual_seed(3)
    sample = ours.sample()
    assert torch.equal(sample, expected)
    assert not sample.requires_grad
    assert torch.equal(ours.log_prob(sample), theirs.log_prob(sample))


def test_runner_config_names_it_for_every_algo() -> None:
    for algo in ALGORITHMS:
        cfg = train_cfg(tasks.get("reach").agent_config(), algo)
        assert cfg["actor"]["distribution_cfg"]["class_name"].endswith(":SyncFreeGaussianDistribution")
