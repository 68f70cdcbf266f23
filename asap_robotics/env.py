"""The env core: a batch of MuJoCo-Warp worlds driven through term pipelines, as an rsl-rl ``VecEnv``.

One env step, in order (Isaac Lab's manager-based RL env, which the tasks replicate):

1. actions: each action term turns its slice of the policy output into targets, then applies them;
2. physics: ``decimation`` substeps, replayed from one recorded graph;
3. bookkeeping: episode lengths, curriculum, worlds whose state turned non-finite, buffer overflows;
   then the sensors of the "after_physics" phase (contacts);
4. terminations, then rewards (Σ term · weight · dt);
5. reset of the worlds that are done (sim defaults, entity defaults, reset events, commands, actions,
   sensors);
6. commands advance their timers and resample; interval events fire; the sensors of the
   "before_observations" phase (the height scan) update;
7. observations: per group, each term computed -> noise -> clip -> scale, then concatenated.

Everything acts on boolean world masks rather than index lists, so no step needs the host to look at
device data. Terms are bound once when the env is built: a function term's parameters, and a class term
(:class:`~asap_robotics.mdp.term.Term`) is instantiated, resolving its names to indices there.
"""

from __future__ import annotations

import importlib.util
import math
import sys
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np
import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from asap_robotics.cli import first_line
from asap_robotics.config import EnvConfig
from asap_robotics.entity import Entity
from asap_robotics.heightfield_collision import HeightfieldCollision
from asap_robotics.managers import (
    ActionManager,
    CommandManager,
    CurriculumManager,
    EventManager,
    ObservationManager,
    RewardManager,
    TerminationManager,
)
from asap_robotics.mdp.term import Term
from asap_robotics.sim import BUFFER_OVERFLOWS, OVERFLOW_LOG_KEYS, Simulation, resolve_device
from asap_robotics.terrain import TerrainCurriculum, generate_terrain

if TYPE_CHECKING:
    from asap_robotics.sensors import Sensor
    from asap_robotics.terrain.window_refill import WindowRefill

SensorT = TypeVar("SensorT", bound="Sensor")


class Env(VecEnv):
    """A vectorized env of ``num_envs`` worlds built from an :class:`EnvConfig`."""

    def __init__(
        self,
        cfg: EnvConfig,
        num_envs: int,
        device: str = "auto",
        seed: int = 0,
        play: bool = False,
        observation_noise: bool | None = None,
        capture_step: bool | None = None,
        compile_step: bool | None = None,
        evaluation: bool = False,
    ) -> None:
        """Build the simulation and all terms, run start-up events and reset every world.

        Args:
            cfg: The task's env config.
            num_envs: Number of parallel worlds.
            device: ``"auto"``, ``"cpu"``, ``"cuda"`` or ``"cuda:N"``.
            seed: Seed of torch's generators, which every random term draws from.
            play: Evaluation mode (no observation noise unless ``observation_noise`` asks for it).
            observation_noise: Force the policy group's noise on or off; ``None`` means "not in play".
            capture_step: Record the whole env step (terms and physics) as one CUDA graph and replay it
                (CUDA only; on the CPU only the physics is replayed, from Warp's recording). ``None``
                means on for CUDA devices. The replay matches the eager step and, with the compiled step,
                is faster since the host's kernel launches no longer bound it: 3.41M against 2.87M env
                steps/s on reach at 4096 worlds on an H100 (``results/bench_reach_h100_4096.json``).
            evaluation: Freeze every curriculum at its start, as an evaluation wants: the curriculum terms do
                not run (the reward weights stay the config's, also after ``load_state_dict``) and episodes
                do not move envs between terrain levels.
            compile_step: Run the torch part of the step (actions, terms, resets, observations) through
                ``torch.compile``, which fuses its ~200 small kernels into a few; the Warp calls stay as
                they are. ``None`` means on for CUDA devices where Triton is installed. The first step
                compiles (tens of seconds).
        """
        if num_envs < 1:
            raise ValueError(f"num_envs must be at least 1, got {num_envs}")
        if "robot" not in cfg.entities:
            raise ValueError("an env config needs an entity named 'robot'")
        self.cfg = cfg
        self.play = play
        self.observation_noise = (not play) if observation_noise is None else observation_noise
        self.device = resolve_device(device)
        self.num_envs = num_envs
        self.reseed(seed)

        self.terrain = generate_terrain(cfg.terrain) if cfg.terrain is not None else None
        model = cfg.scene() if self.terrain is None else cfg.scene(self.terrain)
        cfg.sim.apply_to(model)
        randomized = [f for event in cfg.events.values() for f in event.model_fields]
        self.sim = Simulation(
            model,
            num_envs,
            self.device,
            substeps=cfg.sim.decimation,
            nconmax=cfg.sim.nconmax,
            njmax=cfg.sim.njmax,
            randomized_fields=randomized,
            collision_window=self._collision_window(model),
            hfield_collision=(
                HeightfieldCollision(cfg.sim.hfield_prisms_per_world)
                if cfg.sim.hfield_collision == "per_prism"
                else None
            ),
        )
        self.env_origins = torch.zeros(num_envs, 3, device=self.device)
        """World position of each env's origin: zeros, unless a terrain places the envs on its tiles."""
        self.terrain_levels: TerrainCurriculum | None = None
        if self.terrain is not None:
            origins = torch.as_tensor(self.terrain.origins, dtype=torch.float32, device=self.device)
            max_level = cfg.terrain_max_init_level if self.terrain.config.curriculum else None
            self.terrain_levels = TerrainCurriculum(origins, num_envs, max_init_level=max_level)
            # One tensor: the curriculum updates the origins in place, the entities read them.
            self.env_origins = self.terrain_levels.env_origins
        self.evaluation = evaluation
        self.terrain_curriculum_active = (
            self.terrain is not None and self.terrain.config.curriculum and not evaluation
        )
        """Whether ending episodes move envs between terrain levels (evaluation and tests freeze them)."""
        self.entities = {
            name: Entity(name, ecfg, self.sim, self.env_origins) for name, ecfg in cfg.entities.items()
        }
        self.robot = self.entities["robot"]

        self.step_dt = cfg.sim.dt * cfg.sim.decimation
        self.max_episode_length_s = cfg.episode_length_s
        self.max_episode_length = math.ceil(cfg.episode_length_s / self.step_dt)
        self.episode_length_buf = torch.zeros(num_envs, dtype=torch.long, device=self.device)
        self.common_step_counter = 0

        # The term pipelines. Class terms are built here, in this order, and reset with the episodes.
        self._stateful_terms: list[Term] = []
        self.action_manager = ActionManager(self, cfg.actions, num_envs, self.device)
        self.num_actions = self.action_manager.num_actions
        self.action = self.action_manager.action
        """(num_envs, num_actions) this step's policy output (the action manager's buffer)."""
        self.prev_action = self.action_manager.prev_action
        self.command_manager = CommandManager(self, cfg.commands)
        self.commands = self.command_manager.terms
        """The command terms by name (what terms read as ``env.commands[name]``)."""
        self.sensors = {name: scfg.build(self, name) for name, scfg in cfg.sensors.items()}
        self._sensors_after_physics = [s for s in self.sensors.values() if s.phase == "after_physics"]
        self._sensors_before_observations = [
            s for s in self.sensors.values() if s.phase == "before_observations"
        ]
        self.observation_manager = ObservationManager(
            self, cfg.observations, self.observation_noise, self._stateful_terms
        )
        self.reward_manager = RewardManager(self, cfg.rewards, self.step_dt, num_envs, self._stateful_terms)
        self.initial_reward_weights = self.reward_manager.initial_weights
        """The reward terms' weights as the task's config gives them."""
        self.reward_weights = self.reward_manager.weights
        """Their current weights, which a curriculum term may change."""
        self.termination_manager = TerminationManager(self, cfg.terminations, self._stateful_terms)
        self.event_manager = EventManager(self, cfg.events, num_envs, self._stateful_terms)
        self.curriculum_manager = CurriculumManager(self, cfg.curriculum, evaluation, self._stateful_terms)

        self.non_finite_resets = torch.zeros((), dtype=torch.long, device=self.device)
        """Worlds reset because their state blew up, since the env was built."""
        self._non_finite_resets_logged = torch.zeros_like(self.non_finite_resets)
        # Steps whose outputs held a NaN or inf, per observation group and for the reward: counted on the
        # device, so that training checks them once per iteration (check_outputs_finite) rather than
        # making the host wait for the GPU after every step, as rsl-rl's per-step check does.
        self._output_names = [*cfg.observations, "reward"]
        self._non_finite_output_steps = torch.zeros(
            len(self._output_names), dtype=torch.long, device=self.device
        )

        # World-steps in which a MuJoCo-Warp buffer overflowed, per kind of BUFFER_OVERFLOWS.
        self._overflow_bits = torch.tensor(
            [bits for bits, _ in BUFFER_OVERFLOWS.values()], dtype=torch.int32, device=self.device
        )
        self._overflow_steps = torch.zeros(len(BUFFER_OVERFLOWS), dtype=torch.long, device=self.device)
        self._overflow_steps_logged = torch.zeros_like(self._overflow_steps)
        self._overflow_steps_checked = torch.zeros_like(self._overflow_steps)

        all_worlds = torch.ones(num_envs, dtype=torch.bool, device=self.device)
        if self.event_manager.startup(all_worlds):
            self.sim.recompute_constants()
        self._start_every_episode()
        self._flush_log()  # the first reset ends no episode

        # The step reads its actions from, and writes its results to, buffers that keep their memory, so
        # that a recorded graph of the step can be replayed.
        self._actions_in = torch.zeros_like(self.action)
        self._reward = torch.zeros(num_envs, device=self.device)
        self._dones = torch.zeros(num_envs, dtype=torch.bool, device=self.device)
        self._time_outs = torch.zeros_like(self._dones)
        self.obs = self.observation_manager.compute(num_envs, self.device)
        # The step writes the observation buffers through this plain dict (torch.compile traces it;
        # a TensorDict it would not).
        self._obs_buffers = {name: self.obs[name] for name in cfg.observations}
        on_cuda = torch.device(self.device).type == "cuda"
        if capture_step is None:
            capture_step = on_cuda
        self.capture_step = capture_step and on_cuda
        self._step_graph: torch.cuda.CUDAGraph | None = None
        self._step_graph_key: tuple[float, ...] = ()
        # Warm-up: lazy initializations (and a compiled step's compilation) must not happen in a capture.
        self._eager_steps_before_capture = 2
        if compile_step is None:
            compile_step = on_cuda and importlib.util.find_spec("triton") is not None
        self.compile_step = compile_step
        self._run_step_core = (
            torch.compile(self._step_core, dynamic=False) if compile_step else self._step_core
        )

    def _collision_window(self, model: Any) -> WindowRefill | None:
        """The terrain's collision window around the robot's floating root, if the terrain has one."""
        if self.terrain is None or self.terrain.config.collision_window is None:
            return None
        free_joint = self.cfg.entities["robot"].free_joint
        if free_joint is None:
            raise ValueError(
                "a terrain's collision window follows the robot's floating root, and this robot has none; "
                "set TerrainConfig.collision_window = None"
            )
        from asap_robotics.terrain.window_refill import WindowRefill

        address = int(model.jnt_qposadr[model.joint(free_joint).id])
        return WindowRefill(self.terrain.collision_window_layout(model), root_qpos_address=address)

    # rsl-rl VecEnv -----------------------------------------------------------------------------------

    def get_observations(self) -> TensorDict:
        """A copy of the current observations.

        A copy, like :meth:`step`'s: the env's own buffers are overwritten in place by the next step, so a
        caller that keeps the returned observations (rsl-rl's rollout stores the first ones of each
        ``learn()`` only after stepping) would otherwise find the next state in them.
        """
        return self.obs.clone()

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict[str, Any]]:
        """Advance every world by one env step; done worlds are reset before the observations are taken.

        The returned tensors are copies: the env's own buffers are overwritten by the next step.
        """
        self._actions_in.copy_(actions)
        if self.capture_step:
            self._step_from_graph()
        else:
            self._run_step_core()

        # Host-side progress: the step counter and the curriculum it drives stay out of the graph.
        self.common_step_counter += 1
        self.curriculum_manager.after_step()
        extras: dict[str, Any] = {"time_outs": self._time_outs.clone()}
        if self.common_step_counter % self.cfg.log_interval_steps == 0:
            extras["log"] = self._flush_log()
        return self.obs.clone(), self._reward.clone(), self._dones.clone(), extras

    def end_of_iteration_check(self) -> None:
        """What training runs once per iteration, at one host synchronization: the deferred checks of the
        step's outputs (:meth:`check_outputs_finite`) and of the simulation's buffers
        (:meth:`report_overflows`)."""
        self.report_overflows()
        self.check_outputs_finite()

    def report_overflows(self) -> dict[str, int]:
        """World-steps with a buffer overflow since the last call, per kind; one warning line if any.

        MuJoCo-Warp drops the contacts or constraint rows that do not fit its buffers and goes on: the
        physics is then wrong in those worlds, silently, unless someone counts.
        """
        counts = (self._overflow_steps - self._overflow_steps_checked).tolist()
        self._overflow_steps_checked.copy_(self._overflow_steps)
        found = {kind: n for kind, n in zip(BUFFER_OVERFLOWS, counts, strict=True) if n}
        if found:
            parts = [
                f"{kind} in {n} world-steps (raise {BUFFER_OVERFLOWS[kind][1]})" for kind, n in found.items()
            ]
            print(
                f"warning: MuJoCo-Warp buffers overflowed and dropped what did not fit: {'; '.join(parts)}",
                file=sys.stderr,
                flush=True,
            )
        return found

    def check_outputs_finite(self) -> None:
        """Raise a one-line error if an observation group or the reward held NaN or inf since the last call.

        One host synchronization for all the steps since the last call; the counts start again from zero.
        """
        counts = self._non_finite_output_steps.tolist()
        self._non_finite_output_steps.zero_()
        bad = [
            f"{name} ({count} steps)" for name, count in zip(self._output_names, counts, strict=True) if count
        ]
        if bad:
            raise ValueError(
                f"the env returned NaN or inf in {', '.join(bad)} since the last check; "
                "a term or the physics of this task produces them"
            )

    def _step_from_graph(self) -> None:
        """One step replayed from the recorded graph, recorded after eager steps.

        Reward weights are constants in the graph (and in a compiled step, which recompiles for new ones):
        when a curriculum changes one, the step runs eagerly once, so that any recompilation happens
        outside a capture, and is recorded again.
        """
        key = tuple(self.reward_weights.values())
        if key != self._step_graph_key:
            self._step_graph, self._step_graph_key = None, key
            self._eager_steps_before_capture = max(self._eager_steps_before_capture, 1)
        if self._step_graph is None and self._eager_steps_before_capture > 0:
            self._eager_steps_before_capture -= 1
            self._run_step_core()
            return
        if self._step_graph is None:
            graph = torch.cuda.CUDAGraph()
            try:
                with self.sim.torch_graph_capture(graph):
                    self._run_step_core()
            except Exception as error:
                # A failed capture leaves torch's CUDA generator in capture mode, so stepping on eagerly
                # is not safe either (seen on an H100): stop, saying what to do instead.
                raise RuntimeError(
                    f"recording the env step as a CUDA graph failed ({first_line(error)}); "
                    "run with --no-step-graph (capture_step=False)"
                ) from error
            self._step_graph = graph
        self._step_graph.replay()

    def _step_core(self) -> None:
        """Everything of a step that runs on the device, reading ``_actions_in``, writing the buffers."""
        self.action_manager.process(self._actions_in)
        self.action_manager.apply()
        self.sim.step()
        self.episode_length_buf += 1
        # MuJoCo-Warp's overflow mask is sticky: count this step's overflows, then clear it for the next.
        overflowed = (self.sim.overflow.unsqueeze(-1) & self._overflow_bits) != 0
        self._overflow_steps += overflowed.sum(0)
        self.sim.overflow.zero_()
        for sensor in self._sensors_after_physics:
            sensor.update(self.step_dt)

        # A world whose state blew up is ended and reset like a terminal one; the others go on. The
        # comparison is false for NaN, so a non-finite velocity counts as blown up too.
        bounded = (self.sim.qvel.abs() <= self.cfg.sim.max_qvel).all(-1) & torch.isfinite(self.sim.qpos).all(
            -1
        )
        non_finite = ~bounded
        terminated, time_outs = self.termination_manager.compute(non_finite)
        self._reward.copy_(torch.where(non_finite, 0.0, self.reward_manager.compute()))
        self._dones.copy_(terminated | time_outs)
        self._time_outs.copy_(time_outs)
        self.non_finite_resets += non_finite.sum()
        # Measured, like the rewards, on the state the step's action led to, before the resets.
        self.command_manager.update_metrics()

        # Episode-end curriculum terms (terrain levels) judge the episode before the reset erases it.
        self.curriculum_manager.episodes_end(self._dones)
        # ``_reset`` spelled out: torch.compile splits its graph at each Warp call in every frame on the
        # stack, so a Warp call from a nested method cuts the compiled step into more, unfused pieces.
        self.sim.reset(self._dones)
        self._start_episodes(self._dones)
        if self.cfg.refresh_frames_after_reset:
            self.sim.kinematics()
        self.command_manager.step(self.step_dt)
        self.event_manager.apply_intervals(self.step_dt)
        for sensor in self._sensors_before_observations:
            sensor.update(self.step_dt)
        self._write_observations()
        outputs = [*self._obs_buffers.values(), self._reward.unsqueeze(-1)]
        self._non_finite_output_steps += torch.stack([~torch.isfinite(x).all() for x in outputs])

    # Resume support ----------------------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        """The training-progress counters a resumed run must continue from (curriculum, timers, terrain
        levels)."""
        state: dict[str, Any] = {"common_step_counter": self.common_step_counter}
        if self.terrain_levels is not None:
            state["terrain_levels"] = self.terrain_levels.state_dict()["levels"].cpu()
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue from a checkpoint's counters; an evaluation env keeps a fresh env's step counter (its
        curriculum is frozen at the start)."""
        if not self.evaluation:
            self.common_step_counter = int(state["common_step_counter"])
        levels = state.get("terrain_levels")
        # Levels belong to the env count they were reached with: an evaluation env of another size keeps
        # its fresh ones.
        if self.terrain_levels is not None and levels is not None and len(levels) == self.num_envs:
            self.terrain_levels.load_state_dict({"levels": levels})
        self.curriculum_manager.after_step()

    def sensor(self, name: str, kind: type[SensorT]) -> SensorT:
        """The sensor ``name``, which the calling term needs to be a ``kind`` (e.g. contacts, for forces)."""
        if name not in self.sensors:
            raise ValueError(f"unknown sensor {name!r}; choose one of: {', '.join(self.sensors) or '(none)'}")
        sensor = self.sensors[name]
        if not isinstance(sensor, kind):
            raise TypeError(
                f"sensor {name!r} is a {type(sensor).__name__}, this term needs a {kind.__name__}"
            )
        return sensor

    def reseed(self, seed: int) -> None:
        """Seed torch's and numpy's generators, which every random term (and a policy's sampled actions)
        draws from, so that what follows does not depend on what was drawn before (an evaluation of one
        terrain type after others)."""
        self.seed = seed
        torch.manual_seed(seed)
        np.random.seed(seed % 2**32)

    def start_on_sub_terrain(self, name: str, level: int | None = None) -> None:
        """Start new episodes in every world on tiles of sub-terrain ``name``, the curriculum frozen there
        (a video or an evaluation of one terrain type, e.g. stairs).

        ``level``: the row (difficulty) of the tiles, 0 to the grid's last row (another is a ``ValueError``);
        default the highest start level of training (``EnvConfig.terrain_max_init_level``). On a terrain of
        random tiles, the envs take the tiles of that type in turn, hardest first, and ``level`` is ignored.
        """
        if self.terrain is None or self.terrain_levels is None:
            raise ValueError(f"sub-terrain {name!r} asked for, but this task has no terrain")
        names = self.terrain.type_names
        if name not in names:
            raise ValueError(f"unknown sub-terrain {name!r}; choose one of: {', '.join(names)}")
        rows, cols = np.nonzero(self.terrain.tile_types == names.index(name))
        if len(rows) == 0:
            raise ValueError(f"this task's terrain has no {name!r} tile")
        if self.terrain.config.curriculum:
            top = self.terrain.tile_types.shape[0] - 1
            if level is None:
                level = top if self.cfg.terrain_max_init_level is None else self.cfg.terrain_max_init_level
                level = min(level, top)
            elif not 0 <= level <= top:
                raise ValueError(f"terrain level {level} is off the grid; choose one of 0 to {top}")
            rows, cols = np.full(1, level), cols[:1]
        else:
            order = np.argsort(-self.terrain.difficulty[rows, cols], kind="stable")
            rows, cols = rows[order], cols[order]
        pick = np.arange(self.num_envs) % len(rows)
        self.terrain_levels.assign(
            torch.as_tensor(rows[pick], device=self.device), torch.as_tensor(cols[pick], device=self.device)
        )
        self.terrain_curriculum_active = False
        self._start_every_episode()
        # The policy's next action is taken on these: they must be of the new episodes' first states, not
        # of the states the reset ended.
        self._write_observations()

    def _write_observations(self) -> None:
        """Every observation group of the current state into its buffer (in place: a recorded step graph
        replays into the same memory)."""
        for name in self.cfg.observations:
            self._obs_buffers[name].copy_(self.observation_manager.compute_group(name))

    # Episodes ----------------------------------------------------------------------------------------

    def _reset(self, mask: torch.Tensor, refresh_frames: bool = True) -> None:
        """Start a new episode in the worlds where ``mask`` is true.

        ``refresh_frames=False`` leaves the body and site poses of the reset worlds stale until the next
        physics step (see ``EnvConfig.refresh_frames_after_reset``).
        """
        self.sim.reset(mask)
        self._start_episodes(mask)
        if refresh_frames:
            # Observations of the new episode may read body poses: recompute them from the new joint state.
            self.sim.kinematics()

    def _start_every_episode(self) -> None:
        """Reset every world and take the sensors the first observations read."""
        self._reset(torch.ones(self.num_envs, dtype=torch.bool, device=self.device))
        self.command_manager.follow_state()
        for sensor in self._sensors_before_observations:
            sensor.update(self.step_dt)

    def _start_episodes(self, mask: torch.Tensor) -> None:
        """The torch side of a reset, after the simulation's: records, initial states, commands, timers."""
        self.reward_manager.record_finished(mask)
        self.termination_manager.record_finished(mask)
        for entity in self.entities.values():
            entity.reset(mask)
        self.event_manager.reset(mask)
        self.action_manager.reset(mask)
        for term in self._stateful_terms:
            term.reset(mask)
        for sensor in self.sensors.values():
            sensor.reset(mask)
        self.action_manager.clear(mask)
        self.command_manager.reset(mask)
        self.event_manager.restart_intervals(mask)
        self.episode_length_buf.masked_fill_(mask, 0)

    # Logging -----------------------------------------------------------------------------------------

    def _flush_log(self) -> dict[str, torch.Tensor]:
        """Means over the episodes that finished since the last flush (NaN where none did); ``Sim/*`` are
        counts of faults since the last flush."""
        log = {
            **self.reward_manager.log(self.max_episode_length_s),
            **self.termination_manager.log(),
            **self.command_manager.log(),
        }
        # Fault counters as counts since the previous flush (one rollout in training), so that the
        # per-iteration log shows when they happen.
        if self.terrain_levels is not None:
            log["Curriculum/terrain_levels"] = self.terrain_levels.mean_level()
        log["Sim/non_finite_resets"] = (self.non_finite_resets - self._non_finite_resets_logged).float()
        self._non_finite_resets_logged.copy_(self.non_finite_resets)
        overflowed = self._overflow_steps - self._overflow_steps_logged
        for key, count in zip(OVERFLOW_LOG_KEYS, overflowed, strict=True):
            log[key] = count.float()
        self._overflow_steps_logged.copy_(self._overflow_steps)
        return log
