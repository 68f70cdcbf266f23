"""The runner's logger keeps rsl-rl's episode statistics without reading device data every step."""

from __future__ import annotations

import torch
from rsl_rl.utils.logger import Logger

from asap_robotics.rl.runner import RECENT_EPISODES, ProgressLogger


def make(cls: type[Logger], tmp_path, num_envs: int) -> Logger:
    logger = cls(
        log_dir=str(tmp_path / cls.__name__),
        cfg={"algorithm": {}, "num_steps_per_env": 1},
        env_cfg={},
        num_envs=num_envs,
        is_distributed=False,
        gpu_world_size=1,
        gpu_global_rank=0,
        device="cpu",
    )
    logger.init_logging_writer()
    return logger


def test_recent_episodes_match_rsl_rl_logger(tmp_path) -> None:
    num_envs = 3 * RECENT_EPISODES
    ours, theirs = make(ProgressLogger, tmp_path, num_envs), make(Logger, tmp_path, num_envs)
    generator = torch.Generator().manual_seed(0)
    seen = []
    for step in range(40):
        rewards = torch.randn(num_envs, generator=generator)
        if step == 25:  # more episodes than the buffer holds end together
            dones = torch.ones(num_envs)
        else:
            dones = (torch.rand(num_envs, generator=generator) < 0.05).float()
        for logger in (ours, theirs):
            logger.process_env_step(rewards, dones, {})
        if step in (0, 3, 24, 25, 39):  # before the buffer is full, at the wrap, after it
            ours._gather_recent_episodes()
            assert sorted(ours.rewbuffer) == sorted(theirs.rewbuffer)
            assert sorted(ours.lenbuffer) == sorted(theirs.lenbuffer)
            seen.append(len(theirs.rewbuffer))
    assert seen[0] < RECENT_EPISODES and seen[-1] == RECENT_EPISODES
    assert torch.equal(ours.cur_reward_sum, theirs.cur_reward_sum)
    assert torch.equal(ours.cur_episode_length, theirs.cur_episode_length)
