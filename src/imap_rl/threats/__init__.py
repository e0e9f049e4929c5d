"""Threat models: how the adversary's action reaches the victim."""
from .base import EpisodeRecord, SlotStep, SlotThreat, StepBatch, ThreatEnv
from .observation import Norm, perturb_observation, project, random_direction
from .single_agent import THREATS, SingleAgentThreat, ThreatKind

__all__ = ["THREATS", "EpisodeRecord", "Norm", "SingleAgentThreat", "SlotStep", "SlotThreat", "StepBatch",
           "ThreatEnv", "ThreatKind", "perturb_observation", "project", "random_direction"]
