"""The env's term pipelines, one manager each: actions, commands, observations, rewards, terminations,
events and curriculum. :class:`asap_robotics.env.Env` builds them from the task's config and calls them in
the order of its step; each holds its terms, acts on boolean world masks, and keeps its own episode
statistics and log entries."""

from asap_robotics.managers.actions import ActionManager
from asap_robotics.managers.commands import CommandManager
from asap_robotics.managers.curriculum import CurriculumManager
from asap_robotics.managers.events import EventManager
from asap_robotics.managers.observations import ObservationManager
from asap_robotics.managers.rewards import RewardManager
from asap_robotics.managers.terminations import TerminationManager

__all__ = [
    "ActionManager",
    "CommandManager",
    "CurriculumManager",
    "EventManager",
    "ObservationManager",
    "RewardManager",
    "TerminationManager",
]
