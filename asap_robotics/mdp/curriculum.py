"""Curriculum terms: ``func(env, **params)``, evaluated once per env step."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from asap_robotics.env_view import EnvView

import torch

__all__ = ["modify_reward_weight", "terrain_levels_vel"]


def modify_reward_weight(env: EnvView, term: str, weight: float, num_steps: int) -> None:
    """Switch a reward term's weight to ``weight`` once the env has taken more than ``num_steps`` steps.

    The weight is a function of the step counter alone, so a resumed run lands on the same weights.
    """
    if env.common_step_counter > num_steps:
        env.reward_weights[term] = weight
    else:
        env.reward_weights[term] = env.initial_reward_weights[term]


def terrain_levels_vel(env: EnvView, done: torch.Tensor, command: str, entity: str = "robot") -> None:
    """Isaac Lab's ``terrain_levels_vel`` (an ``"episode_end"`` term): where ``done``, promote the envs
    whose robot walked farther than half a tile from its env origin, demote those that walked less than half
    their commanded distance (|cmd_xy| × the episode length), before the reset moves the robot
    (:class:`~asap_robotics.terrain.TerrainCurriculum`). Envs placed on chosen tiles
    (``Env.start_on_sub_terrain``) stay there."""
    levels = env.terrain_levels
    if levels is None or not env.terrain_curriculum_active:
        return
    walked = (env.entities[entity].root_pos_w[:, :2] - env.env_origins[:, :2]).norm(dim=-1)
    commanded = env.commands[command].command[:, :2].norm(dim=-1) * env.max_episode_length_s
    levels.update(walked, commanded, done)
