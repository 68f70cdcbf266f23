"""What the terms, sensors, commands and actions of a task read of the env they serve.

:class:`asap_robotics.env.Env` has all of it. The parts of a task are written against this view rather than
against ``Env`` itself, so that the env can import them without their modules importing it back.
"""

from __future__ import annotations

from typing import Any, Protocol, TypeVar

import torch

from asap_robotics.entity import Entity
from asap_robotics.sim import Simulation
from asap_robotics.terrain.curriculum import TerrainCurriculum

SensorT = TypeVar("SensorT")


class EnvView(Protocol):
    """The env's state and parts a term may read (and the few it may write: reward weights)."""

    device: str
    """The torch device of every tensor."""
    num_envs: int
    sim: Simulation
    """The batched MuJoCo-Warp worlds."""
    entities: dict[str, Entity]
    """The scene's named parts (``"robot"``, ``"object"``, ...)."""
    commands: dict[str, Any]
    """The command terms by name (:class:`asap_robotics.mdp.commands.Command`)."""
    action: torch.Tensor
    """(num_envs, num_actions) this step's policy output."""
    prev_action: torch.Tensor
    """(num_envs, num_actions) the previous step's."""
    reward_weights: dict[str, float]
    """The reward terms' current weights (a curriculum may change them)."""
    initial_reward_weights: dict[str, float]
    """The weights the task's config gives them."""
    episode_length_buf: torch.Tensor
    """(num_envs,) steps taken in each world's episode."""
    max_episode_length: int
    max_episode_length_s: float
    env_origins: torch.Tensor
    """(num_envs, 3) each env's origin in the world (a terrain tile's, else zeros)."""
    terrain_levels: TerrainCurriculum | None
    """The envs' terrain levels and types, on a task with a terrain."""
    terrain_curriculum_active: bool
    """Whether ending episodes move envs between terrain levels."""
    common_step_counter: int
    """Env steps taken since the env was built (or resumed)."""

    def sensor(self, name: str, kind: type[SensorT]) -> SensorT:
        """The sensor ``name``, which the caller needs to be a ``kind``."""
        ...
