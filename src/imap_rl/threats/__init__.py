"""Threat models: how the adversary's action reaches the victim."""
from .observation import Norm, project, perturb_observation, random_direction

__all__ = ["Norm", "perturb_observation", "project", "random_direction"]
