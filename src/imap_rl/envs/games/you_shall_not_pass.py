"""YouShallNotPass (gym_compete ``YouShallNotPassHumans-v0``): a runner must cross x = -4
past a blocker within 500 steps.

Agent 0 = blocker, starts at (-1, 0, 1.4) facing +x; agent 1 = runner, at (+1, 0, 1.4)
facing -x. The runner wins when its torso-subtree COM x < -4; the blocker wins when the
runner falls (torso z ≤ 0.3) or time runs out. Observation (380 per agent): own qpos (24)
| own qvel (23) | cinert (130) | cvel (78) | qfrc_actuator (23) | clipped cfrc_ext (78) of
its 13 bodies | opponent qpos (24). As in the original, no ``mj_forward`` runs between the
step and the observation: positions are new, derived quantities come from the step.
"""

from __future__ import annotations

import numpy as np

from .base import Game

SCENE = "multicomp/assets/world_body.humanoid_body.humanoid_body.xml"
BLOCKER, RUNNER = 0, 1
GOAL_X = -4.0
FALLEN_Z = 0.3


class YouShallNotPass(Game):
    metadata = {**Game.metadata, "name": "you_shall_not_pass_v0"}
    agent_names = ("blocker", "runner")
    obs_dim = 380
    max_steps = 500

    def observe(self, i: int) -> np.ndarray:
        return np.concatenate([self.qpos(i), self.qvel(i), self.scene.body_block(i), self.qpos(1 - i)])

    def outcome(self, timed_out: bool) -> tuple[bool, int | None]:
        runner = self.scene.agents[RUNNER]
        if self.scene.data.subtree_com[runner.torso][0] < GOAL_X:
            return True, RUNNER
        if self.qpos(RUNNER)[2] <= FALLEN_Z or timed_out:  # no ties: the runner did not get through
            return True, BLOCKER
        return False, None
