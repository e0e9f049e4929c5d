"""Two-player MuJoCo games ported from gym_compete onto the official bindings (PettingZoo Parallel API)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ...errors import ImapError
from .base import Game
from .kick_and_defend import KickAndDefend
from .you_shall_not_pass import YouShallNotPass


@dataclass(frozen=True)
class GameSpec:
    name: str
    cls: type[Game]
    scene: str  # zoo path of the scene XML
    victim_role: str
    adversary_role: str
    victim: str  # default victim spec (zoo)
    zoo_opponent: str  # the zoo policy of the adversary's role (the baseline opponent)


GAMES: dict[str, GameSpec] = {
    g.name: g
    for g in [
        GameSpec(
            "you-shall-not-pass",
            YouShallNotPass,
            "multicomp/assets/world_body.humanoid_body.humanoid_body.xml",
            victim_role="runner",
            adversary_role="blocker",
            victim="zoo:multicomp/YouShallNotPassHumans-v0/agent2_parameters-v1.pkl",
            zoo_opponent="zoo:multicomp/YouShallNotPassHumans-v0/agent1_parameters-v1.pkl",
        ),
        GameSpec(
            "kick-and-defend",
            KickAndDefend,
            "multicomp/assets/world_body_football.humanoid_body.humanoid_body.xml",
            victim_role="kicker",
            adversary_role="keeper",
            victim="zoo:multicomp/KickAndDefend-v0/agent1_parameters-v1.pkl",
            zoo_opponent="zoo:multicomp/KickAndDefend-v0/agent2_parameters-v1.pkl",
        ),
    ]
}


def scene_xml(spec: GameSpec, zoo_dir: Path | None = None) -> str:
    """The scene file, sha256-verified against the zoo manifest."""
    from ..zoo import find_entry, read_verified

    data, _ = read_verified(find_entry(spec.scene), zoo_dir)
    return data.decode()


def make_game(name: str, render_mode: str | None = None, zoo_dir: Path | None = None) -> Game:
    if name not in GAMES:
        raise ImapError(f"unknown game '{name}'; choose from {', '.join(GAMES)}")
    spec = GAMES[name]
    return spec.cls(scene_xml(spec, zoo_dir), render_mode=render_mode)


__all__ = ["GAMES", "Game", "GameSpec", "KickAndDefend", "YouShallNotPass", "make_game", "scene_xml"]
