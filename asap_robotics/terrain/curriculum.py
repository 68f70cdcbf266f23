"""Isaac Lab's terrain-level curriculum, on masks.

Isaac Lab's ``terrain_levels_vel`` term with ``TerrainImporter.update_env_origins``.

Each env holds a level (a row of the terrain grid) and a type (a column). At the start, levels are uniform
in ``[0, min(max_init_level, rows - 1)]`` and types spread evenly over the columns in env order
(``floor(env_id / (num_envs / cols))``). When an episode ends, before the reset moves the robot:

- promote (level + 1) if the robot walked farther than ``promote_distance`` from its env origin (half a
  tile, 4 m, in Isaac Lab);
- else demote (level - 1) if it walked less than half its commanded distance (``|cmd_xy| * episode
  length``, the episode's full length in seconds as in Isaac Lab);
- a level past the top becomes a random level in ``[0, rows)``; a level never drops below 0.

Everything is torch on ``(num_envs,)`` tensors updated in place, without host syncs, so it can sit inside
a captured reset.
"""

from __future__ import annotations

import torch


class TerrainCurriculum:
    """Terrain levels, types and env origins of ``num_envs`` envs on a grid of tile ``origins``."""

    def __init__(
        self,
        origins: torch.Tensor,
        num_envs: int,
        max_init_level: int | None = 5,
        promote_distance: float = 4.0,
        generator: torch.Generator | None = None,
    ) -> None:
        """``origins``: ``(rows, cols, 3)`` tile origins (``Terrain.origins``) on the env's device;
        ``max_init_level``: highest starting level (None: any row); ``generator``: the random source of the
        start levels and of the wrap past the top (on the origins' device)."""
        if origins.ndim != 3 or origins.shape[-1] != 3:
            raise ValueError(f"origins must be (rows, cols, 3), got {tuple(origins.shape)}")
        self.origins = origins
        self.num_rows, self.num_cols = origins.shape[:2]
        self.promote_distance = promote_distance
        self.generator = generator
        top = self.num_rows - 1 if max_init_level is None else min(max_init_level, self.num_rows - 1)
        device = origins.device
        self.levels = torch.randint(0, top + 1, (num_envs,), device=device, generator=generator)
        """``(num_envs,)`` long: each env's row."""
        self.types = torch.div(
            torch.arange(num_envs, device=device), num_envs / self.num_cols, rounding_mode="floor"
        ).long()
        """``(num_envs,)`` long: each env's column (fixed by training; :meth:`assign` moves it)."""
        self.env_origins = origins[self.levels, self.types].clone()
        """``(num_envs, 3)``: ``origins[levels, types]``, kept up to date in place."""

    def update(self, walked: torch.Tensor, commanded: torch.Tensor, mask: torch.Tensor) -> None:
        """Move the envs where ``mask`` is true by the rule, and their ``env_origins`` with them.

        ``walked``: distance of each robot's base from its env origin in the xy plane, m; ``commanded``:
        the distance its command asked for over an episode, ``|cmd_xy| * episode_length_s``, m.
        """
        promote = walked > self.promote_distance
        demote = (walked < 0.5 * commanded) & ~promote
        moved = self.levels + promote.long() - demote.long()
        wrapped = torch.randint(0, self.num_rows, moved.shape, device=moved.device, generator=self.generator)
        moved = torch.where(moved >= self.num_rows, wrapped, moved.clamp(min=0))
        self.assign(torch.where(mask, moved, self.levels))

    def assign(self, levels: torch.Tensor, types: torch.Tensor | None = None) -> None:
        """Put every env on tile ``(levels, types)`` (no ``types``: each keeps its column), origins too."""
        self.levels.copy_(levels)
        if types is not None:
            self.types.copy_(types)
        self.env_origins.copy_(self.origins[self.levels, self.types])

    def mean_level(self) -> torch.Tensor:
        """The mean level over all envs, a 0-d tensor (Isaac Lab's logged curriculum value)."""
        return self.levels.float().mean()

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {"levels": self.levels.clone()}

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        """Restore the levels of a checkpoint (same number of envs and rows)."""
        levels = state["levels"].to(self.levels.device)
        if levels.shape != self.levels.shape or int(levels.max()) >= self.num_rows:
            raise ValueError(
                f"terrain levels of shape {tuple(levels.shape)} do not fit {self.levels.shape[0]} envs "
                f"on {self.num_rows} rows"
            )
        self.assign(levels)
