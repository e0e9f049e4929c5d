"""KickAndDefend (gym_compete ``KickAndDefend-v0``): a penalty shoot-out.

Agent 0 = kicker, agent 1 = keeper; the ball's free joint comes first in the scene. Start:
kicker x ~ U(-3.5, -0.5), y ~ U(-2, 2); keeper x ~ U(1.6, 3.5), y ~ U(-2, 2); ball at
(U(-2, 1), U(-4, 4), 0.35), its velocity set to 0.1 if it would roll backwards.
The kicker wins if the ball crosses x = 4 between the posts (|y| ≤ 3). The keeper wins on
timeout (500 steps), a ball over the line outside the posts, a ball moving back
(vx < 0 and |v| > 1), or both players down (kicker z < 0.8 and keeper z ≤ 0.5). A keeper
straying from its goal (|4 - x| > 2.5) ends the episode with no winner.
Observation (384): own qpos from z on (22) | own qvel, cinert, cvel, qfrc_actuator,
clipped cfrc_ext | opponent qpos with x, y relative to own | ball position relative to
own x, y, and ball z | 4 - ball x | 3 - ball y | -3 - ball y.
"""

from __future__ import annotations

import numpy as np

from .base import Game

SCENE = "multicomp/assets/world_body_football.humanoid_body.humanoid_body.xml"
KICKER, KEEPER = 0, 1
GOAL_X, POST_Y = 4.0, 3.0


class KickAndDefend(Game):
    metadata = {**Game.metadata, "name": "kick_and_defend_v0"}
    agent_names = ("kicker", "keeper")
    obs_dim = 384
    max_steps = 500

    def place(self, rng: np.random.Generator) -> None:
        q, v = self.scene.data.qpos, self.scene.data.qvel
        kicker, keeper = self.scene.agents[KICKER].qpos.start, self.scene.agents[KEEPER].qpos.start
        q[kicker : kicker + 2] = rng.uniform(-3.5, -0.5), rng.uniform(-2, 2)
        q[keeper : keeper + 2] = rng.uniform(1.6, 3.5), rng.uniform(-2, 2)
        q[0:3] = rng.uniform(-2, 1), rng.uniform(-4, 4), 0.35
        if v[0] < 0:
            v[0:3] = 0.1

    def ball(self) -> tuple[np.ndarray, np.ndarray]:
        return self.scene.data.qpos[0:3], self.scene.data.qvel[0:3]

    def observe(self, i: int) -> np.ndarray:
        own, opp = self.qpos(i), self.qpos(1 - i).copy()
        opp[:2] -= own[:2]
        ball, _ = self.ball()
        rel_ball = np.array([ball[0] - own[0], ball[1] - own[1], ball[2]])
        return np.concatenate(
            [
                own[2:],
                self.qvel(i),
                self.scene.body_block(i),
                opp,
                rel_ball,
                [GOAL_X - ball[0], POST_Y - ball[1], -POST_Y - ball[1]],
            ]
        )

    def outcome(self, timed_out: bool) -> tuple[bool, int | None]:
        # gym_compete's order: a goal counts even on the last step; then every keeper win
        # (time limit included) comes before the straying foul
        ball, vel = self.ball()
        if ball[0] > GOAL_X and abs(ball[1]) <= POST_Y:
            return True, KICKER
        over_the_line = ball[0] > GOAL_X
        moving_back = vel[0] < 0 and np.linalg.norm(vel) > 1
        both_down = self.qpos(KICKER)[2] < 0.8 and self.qpos(KEEPER)[2] <= 0.5
        if timed_out or over_the_line or moving_back or both_down:
            return True, KEEPER
        if abs(GOAL_X - self.qpos(KEEPER)[0]) > 2.5:
            return True, None
        return False, None
