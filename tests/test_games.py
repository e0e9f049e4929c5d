"""The two-player games: both physics fixes, observation layouts, win rules, victims, bad input."""

import mujoco
import numpy as np
import pytest

from imap_rl.envs.games import GAMES, KickAndDefend, YouShallNotPass, make_game, scene_xml
from imap_rl.envs.games.physics import Scene
from imap_rl.envs.tasks import resolve_task
from imap_rl.envs.threats import make_threat
from imap_rl.envs.victims import load_victim
from imap_rl.errors import ImapError
from imap_rl.evaluate import EvaluateConfig, evaluate

LEGACY_HUMANOID_KG = 39.646


def test_legacy_capsule_inertia_restores_the_old_masses(zoo):
    scene = Scene(scene_xml(GAMES["you-shall-not-pass"]))
    assert scene.agent_mass(0) == pytest.approx(LEGACY_HUMANOID_KG, abs=1e-3)
    assert scene.agent_mass(1) == pytest.approx(LEGACY_HUMANOID_KG, abs=1e-3)
    modern = mujoco.MjModel.from_xml_string(scene_xml(GAMES["you-shall-not-pass"]))
    assert modern.body_mass[scene.agents[0].bodies].sum() == pytest.approx(42.12, abs=0.01)
    # every body's mass equals the (near-constant) mass entry of the zoo runner's cinert statistics
    runner = load_victim(GAMES["you-shall-not-pass"].victim)
    cinert_mass = runner.normalizer.mean[24 + 23 + 9 : 24 + 23 + 130 : 10]
    np.testing.assert_allclose(scene.model.body_mass[scene.agents[1].bodies], cinert_mass, atol=2e-3)


def test_cfrc_ext_is_filled_in_contact(zoo):
    game = make_game("you-shall-not-pass")
    obs, _ = game.reset(seed=0)
    for _ in range(20):  # let the feet settle on the floor
        obs, *_ = game.step({a: np.zeros(17) for a in game.possible_agents})
    cfrc = obs["runner"][24 + 23 + 130 + 78 + 23 : 24 + 23 + 130 + 78 + 23 + 78]
    assert np.abs(cfrc).max() > 0.1
    # without mj_rnePostConstraint, plain mj_step leaves those entries at zero in the same state
    scene = game.scene
    plain = mujoco.MjData(scene.model)
    plain.qpos[:], plain.qvel[:] = scene.data.qpos, scene.data.qvel
    for _ in range(5):
        mujoco.mj_step(scene.model, plain)
    assert plain.ncon > 0 and np.abs(plain.cfrc_ext[scene.agents[1].bodies]).max() == 0.0


@pytest.mark.parametrize("name, dim", [("you-shall-not-pass", 380), ("kick-and-defend", 384)])
def test_observation_layout_and_spaces(zoo, name, dim):
    game = make_game(name)
    obs, _ = game.reset(seed=3)
    for agent in game.possible_agents:
        assert obs[agent].shape == (dim,) == game.observation_space(agent).shape
        assert game.action_space(agent).shape == (17,)
    if name == "you-shall-not-pass":
        np.testing.assert_allclose(obs["runner"][-24:], obs["blocker"][:24])  # opponent qpos is absolute
        assert obs["blocker"][0] == pytest.approx(-1.0, abs=0.11) and obs["runner"][0] == pytest.approx(1.0, abs=0.11)
    else:
        kicker, keeper = game.qpos(0), game.qpos(1)
        assert -3.5 <= kicker[0] <= -0.5 and 1.6 <= keeper[0] <= 3.5
        np.testing.assert_allclose(obs["kicker"][22 + 23 + 309 : 22 + 23 + 309 + 2], keeper[:2] - kicker[:2])
        ball = game.scene.data.qpos[0:3]
        np.testing.assert_allclose(
            obs["kicker"][-6:],
            [ball[0] - kicker[0], ball[1] - kicker[1], ball[2], 4 - ball[0], 3 - ball[1], -3 - ball[1]],
        )


def test_you_shall_not_pass_rules(zoo):
    game = make_game("you-shall-not-pass")
    game.reset(seed=0)
    q = game.scene.data.qpos
    q[game.scene.agents[1].qpos.start + 2] = 0.2  # runner's torso on the floor
    assert game.outcome(timed_out=False) == (True, 0)
    game.reset(seed=0)
    for _ in range(500):  # a limp runner collapses: the blocker wins
        _, rewards, terms, truncs, info = game.step({a: np.zeros(17) for a in game.possible_agents})
        if terms["runner"]:
            break
    assert terms["runner"] and info["runner"]["winner"] == "blocker" and rewards == {"blocker": 1.0, "runner": -1.0}
    game.reset(seed=0)
    game._t = game.max_steps - 1  # the step limit is a rule: no ties, the blocker wins, the episode terminates
    _, rewards, terms, truncs, info = game.step({a: np.zeros(17) for a in game.possible_agents})
    assert terms["runner"] and not truncs["runner"] and info["runner"]["winner"] == "blocker"


def test_kick_and_defend_goal_and_straying(zoo):
    game = make_game("kick-and-defend")
    game.reset(seed=0)
    game.scene.data.qpos[0:3] = [4.5, 0.0, 0.3]
    _, rewards, _, _, info = game.step({a: np.zeros(17) for a in game.possible_agents})
    assert info["kicker"]["winner"] == "kicker" and rewards["kicker"] == 1.0
    game.reset(seed=1)
    game.scene.data.qpos[game.scene.agents[1].qpos.start] = 0.5  # keeper 3.5 from its goal line
    _, rewards, terms, _, info = game.step({a: np.zeros(17) for a in game.possible_agents})
    assert terms["kicker"] and info["kicker"]["winner"] is None and rewards == {"kicker": 0.0, "keeper": 0.0}
    game.reset(seed=1)
    game.scene.data.qpos[game.scene.agents[1].qpos.start] = 0.5
    game._t = game.max_steps - 1  # at the final whistle the keeper wins, even off its line
    _, rewards, _, _, info = game.step({a: np.zeros(17) for a in game.possible_agents})
    assert info["kicker"]["winner"] == "keeper"


def test_runner_beats_a_do_nothing_blocker_and_loses_some_to_the_zoo_blocker(zoo):
    r = evaluate(EvaluateConfig(task="you-shall-not-pass", attacks=("none", "zoo"), episodes=24, envs=8))
    assert r["results"]["none"]["summary"]["victim_win_rate"] >= 0.9
    zoo_asr = r["results"]["zoo"]["summary"]["asr"]
    assert 0.2 <= zoo_asr <= 0.75  # 200-episode figure in docs/results.md


def test_opponent_threat_rewards_and_records(zoo):
    threat = make_threat("you-shall-not-pass", None, 2)
    threat.reset(seed=0)
    episodes = []
    for _ in range(500):
        out = threat.step(np.zeros((2, 17), np.float32))
        episodes += out.episodes
        assert set(np.unique(out.reward)) <= {-1.0, 0.0, 1.0}
        if len(episodes) >= 2:
            break
    assert episodes and all(e.success is not None and e.adversary_won is not None for e in episodes)
    assert all(e.adversary_return == (1.0 if e.adversary_won else -1.0 if e.success else 0.0) for e in episodes)


@pytest.mark.parametrize("name, steps", [("you-shall-not-pass", 160), ("kick-and-defend", 400)])
def test_games_simulated_in_threads_give_the_same_episodes(zoo, name, steps):
    """sim_threads > 1 steps the games' physics in threads (chunks from one queue); every slot's
    trajectory, reward and episode record is the same as with one thread, resets included."""
    n, act_dim = 9, 17
    runs = []
    for threads in (1, 3):
        threat = make_threat(name, None, n, sim_threads=threads)
        assert threat.sim_threads == threads and (threat._sim.pool is None) == (threads == 1)
        rng = np.random.default_rng(5)
        obs, eps, rewards = [threat.reset(seed=0)], [], []
        for _ in range(steps):
            out = threat.step(rng.uniform(-1, 1, (n, act_dim)).astype(np.float32))
            obs.append(out.next_obs)
            rewards.append(out.reward)
            eps += [(e.victim_return, e.length, e.adversary_won) for e in out.episodes]
        threat.close()
        runs.append((np.array(obs), np.array(rewards), eps))
    (o1, r1, e1), (o3, r3, e3) = runs
    assert e1, "no episode ended: the comparison must cover resets"
    np.testing.assert_array_equal(o1, o3)
    np.testing.assert_array_equal(r1, r3)
    assert e1 == e3


def test_bad_game_inputs(zoo, tmp_path, monkeypatch):
    with pytest.raises(ImapError, match="expects 384-dim observations, but task you-shall-not-pass gives 380"):
        load_victim("zoo:multicomp/KickAndDefend-v0/agent1_parameters-v1.pkl", resolve_task("you-shall-not-pass"))
    with pytest.raises(ImapError, match="unknown game"):
        make_game("tic-tac-toe")
    import imap_rl.envs.zoo.manifest as manifest

    monkeypatch.setenv("IMAP_RL_ZOO", str(tmp_path))
    monkeypatch.setattr(manifest, "_beside_checkout", lambda: tmp_path / "elsewhere")
    with pytest.raises(
        ImapError, match="zoo file multicomp/assets/world_body.humanoid_body.humanoid_body.xml not found"
    ):
        scene_xml(GAMES["you-shall-not-pass"])
    with pytest.raises(ImapError, match="not found"):
        evaluate(EvaluateConfig(task="you-shall-not-pass", episodes=1))


@pytest.mark.parametrize(
    "given, flag",
    [
        ({"threat": "action"}, "--threat"),
        ({"eps": 0.1}, "--eps"),
        ({"norm": "l2"}, "--norm"),
        ({"white_box": True}, "--white-box"),
        ({"sim_backend": "gymnasium"}, "--sim-backend"),
    ],
)
def test_single_agent_options_are_refused_on_games(given, flag):
    from imap_rl.algo.config import AttackConfig

    AttackConfig(task="kick-and-defend", method="ap-marl").validate()  # the defaults pass
    with pytest.raises(ImapError, match=f"^{flag} does not apply to kick-and-defend"):
        AttackConfig(task="kick-and-defend", **given).validate()


def test_game_method_and_option_errors_on_the_command_line(zoo, tmp_path):
    import subprocess
    import sys

    for args, msg in (
        (["--method", "sa-rl"], "unknown method 'sa-rl' for you-shall-not-pass; choose from ap-marl, sc"),
        (["--eps", "0.05"], "--eps does not apply to you-shall-not-pass"),
    ):
        p = subprocess.run(
            [
                sys.executable,
                "-m",
                "imap_rl",
                "attack",
                "--task",
                "you-shall-not-pass",
                *args,
                "--run-dir",
                str(tmp_path / "r"),
            ],
            capture_output=True,
            text=True,
            timeout=120,
        )
        lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
        assert p.returncode == 2 and len(lines) == 1 and msg in lines[0], p.stderr
        assert not (tmp_path / "r").exists()
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "imap_rl",
            "evaluate",
            "--task",
            "kick-and-defend",
            "--eps",
            "0.1",
            "--out",
            str(tmp_path / "e.json"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 2 and "--eps does not apply to kick-and-defend" in p.stderr
    assert not (tmp_path / "e.json").exists()


def test_game_classes_are_pettingzoo_parallel_envs(zoo):
    from pettingzoo.test import parallel_api_test

    for cls, name in ((YouShallNotPass, "you-shall-not-pass"), (KickAndDefend, "kick-and-defend")):
        parallel_api_test(cls(scene_xml(GAMES[name])), num_cycles=30)


def test_render_an_episode_to_video(zoo, tmp_path):
    import subprocess
    import sys

    out = tmp_path / "ysnp.mp4"
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "imap_rl",
            "render",
            "--task",
            "you-shall-not-pass",
            "--attack",
            "zoo",
            "--max-steps",
            "12",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert p.returncode == 0, p.stderr
    import imageio.v2 as imageio

    frames = imageio.mimread(out, memtest=False)
    assert len(frames) == 13 and frames[0].shape == (480, 640, 3) and frames[5].std() > 5
