"""Threat models: how the adversary's action reaches the victim."""

from .base import EpisodeRecord, SlotStep, SlotThreat, StepBatch, ThreatEnv
from .factory import SIM_BACKENDS, build_threat, build_training_threat, make_threat
from .observation import Norm, perturb_observation, project, random_direction
from .single_agent import THREATS, SingleAgentThreat, ThreatKind

__all__ = [
    "SIM_BACKENDS",
    "THREATS",
    "EpisodeRecord",
    "Norm",
    "SingleAgentThreat",
    "SlotStep",
    "SlotThreat",
    "StepBatch",
    "ThreatEnv",
    "ThreatKind",
    "build_threat",
    "build_training_threat",
    "make_threat",
    "perturb_observation",
    "project",
    "random_direction",
]
