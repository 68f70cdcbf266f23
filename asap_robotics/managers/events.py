"""Events: what is done to the worlds at start-up, when their episodes start, and at random intervals."""

from __future__ import annotations

from typing import Any

import torch

from asap_robotics.config import EventTerm
from asap_robotics.env_view import EnvView
from asap_robotics.managers.binding import bind
from asap_robotics.mdp.term import Term


class EventManager:
    """The event terms of an env; interval events keep a waiting time per world."""

    def __init__(
        self, env: EnvView, events: dict[str, EventTerm], num_envs: int, stateful: list[Term]
    ) -> None:
        self._env = env
        self._events = events
        self._terms: dict[str, Any] = {
            name: bind(env, e.func, e.params, stateful) for name, e in events.items()
        }
        # Interval events: each world waits U(range) seconds between firings.
        self._intervals: dict[str, tuple[float, float]] = {}
        for name, event in events.items():
            if event.mode == "interval":
                if event.interval_range_s is None:
                    raise ValueError(f"interval event {name!r} needs interval_range_s")
                self._intervals[name] = event.interval_range_s
        self.time_left = {name: torch.zeros(num_envs, device=env.device) for name in self._intervals}
        """Per interval event, each world's seconds until it fires."""

    @property
    def model_fields(self) -> list[str]:
        """The MuJoCo-Warp model fields the events write per world."""
        return [f for event in self._events.values() for f in event.model_fields]

    def startup(self, mask: torch.Tensor) -> bool:
        """Run the start-up events where ``mask``; True if any wrote model fields (whose derived constants
        the simulation must then recompute)."""
        for name, event in self._events.items():
            if event.mode == "startup":
                self._terms[name](self._env, mask)
        return any(event.mode == "startup" and event.model_fields for event in self._events.values())

    def reset(self, mask: torch.Tensor) -> None:
        """Run the reset events where ``mask`` (new episodes start there)."""
        for name, event in self._events.items():
            if event.mode == "reset":
                self._terms[name](self._env, mask)

    def apply_intervals(self, dt: float) -> None:
        """Advance the waiting times by ``dt``; fire each interval event where its time ran out."""
        for name in self._intervals:
            left = self.time_left[name]
            left -= dt
            fire = left <= 0.0
            self._terms[name](self._env, fire)
            self.restart(name, fire)

    def restart_intervals(self, mask: torch.Tensor) -> None:
        """New waiting times for every interval event where ``mask``."""
        for name in self._intervals:
            self.restart(name, mask)

    def restart(self, name: str, mask: torch.Tensor) -> None:
        """Draw a new waiting time for the interval event ``name`` in the worlds where ``mask``."""
        low, high = self._intervals[name]
        left = self.time_left[name]
        left.copy_(torch.where(mask, torch.rand_like(left) * (high - low) + low, left))
