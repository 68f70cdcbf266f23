"""Termination terms: ``func(env, **params) -> (num_envs,) bool``."""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch

from asap_robotics.sensors import ContactSensor

if TYPE_CHECKING:
    from asap_robotics.env_view import EnvView

__all__ = [
    "entity_away_from",
    "illegal_contact",
    "max_consecutive_success",
    "root_height_below_minimum",
    "time_out",
]


def time_out(env: EnvView) -> torch.Tensor:
    """The episode reached its maximum length (a truncation: mark the term ``time_out=True``)."""
    return env.episode_length_buf >= env.max_episode_length


def root_height_below_minimum(env: EnvView, minimum_height: float, entity: str = "robot") -> torch.Tensor:
    """The entity's root body fell below ``minimum_height`` (world z): e.g. a cube dropped off the table."""
    return env.entities[entity].root_pos_w[:, 2] < minimum_height


def entity_away_from(
    env: EnvView, threshold: float, entity: str = "object", anchor: str = "robot"
) -> torch.Tensor:
    """``entity``'s root is farther than ``threshold`` (m) from ``anchor``'s root (a cube off the hand)."""
    return (env.entities[entity].root_pos_w - env.entities[anchor].root_pos_w).norm(dim=-1) > threshold


def max_consecutive_success(env: EnvView, command: str, num_success: int) -> torch.Tensor:
    """The command's goal was reached ``num_success`` times in this episode."""
    return env.commands[command].metrics["consecutive_success"] >= num_success


def illegal_contact(env: EnvView, sensor: str, threshold: float) -> torch.Tensor:
    """Any of the sensor's bodies (e.g. the base) presses on something with more than ``threshold`` N."""
    return (env.sensor(sensor, ContactSensor).force.norm(dim=-1) > threshold).any(-1)
