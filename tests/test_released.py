"""Released learned attackers of the ATLA release as an evaluation row (``evaluate --adversary released:…``)."""

import hashlib
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from imap_rl.envs.victims import load_victim
from imap_rl.envs.victims.released import load_released, released_target
from imap_rl.envs.zoo import attacker_aliases, find_entry
from imap_rl.errors import ImapError
from imap_rl.evaluate import EvaluateConfig, evaluate

ATTACKERS = "mujoco_robust/attackers"


def run(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "imap_rl", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        env={**os.environ, "COLUMNS": "200"},
        timeout=300,
    )


def test_every_released_attacker_is_named_and_present(zoo):
    names = attacker_aliases()
    assert len(names) == 16  # PPO, ATLA-PPO, SA-PPO, ATLA-LSTM-SAPPO × four tasks
    for name, path in names.items():
        assert (zoo / path).is_file(), path
        assert released_target(f"released:{name}") == (name.partition("/")[2], f"zoo:{name}")


def test_mlp_attacker_outputs_hardtanh_of_its_mean_in_the_victims_normalised_space(zoo):
    adv = load_released("released:PPO/hopper")
    victim = load_victim("zoo:PPO/hopper")
    assert (adv.obs_dim, adv.act_dim, adv.task, adv.zoo_victim) == (11, 11, "hopper", "zoo:PPO/hopper")
    assert adv.sha256 == find_entry(f"{ATTACKERS}/PPO/attack-ppo-hopper.model").sha256
    obs = np.random.default_rng(0).normal(size=(5, 11))
    a = adv.attach(victim).act(obs)
    mean = adv.policy.mean_action(victim.normalize(obs).astype(np.float32))
    assert a.dtype == np.float32 and np.abs(a).max() <= 1.0
    np.testing.assert_allclose(a, np.clip(mean, -1, 1), rtol=1e-6, atol=1e-6)
    assert (np.abs(mean) > 1).any()  # the squashing matters: some means lie outside the unit cube


def test_lstm_attacker_keeps_its_state_through_the_episode_and_restarts_it(zoo):
    adv = load_released("released:ATLA-LSTM-SAPPO/hopper").attach(load_victim("zoo:ATLA-LSTM-SAPPO/hopper"))
    obs = np.random.default_rng(1).normal(size=(2, 11))
    adv.reset(np.ones(2, bool))
    first = adv.act(obs)
    second = adv.act(obs)
    assert not np.allclose(first, second)  # the same state, another history: another perturbation
    adv.reset(np.array([True, False]))
    third = adv.act(obs)
    np.testing.assert_allclose(third[0], first[0], rtol=1e-6)  # slot 0 restarted
    assert not np.allclose(third[1], first[1])


def test_released_attacker_breaks_ppo_hopper_through_the_victims_filter(zoo):
    # PPO/hopper's attacker was trained against another victim, whose filter its file stores; read through the
    # attacked victim's filter (the authors' rule) it leaves ~574 of ~1970; through its file's own, ~1030.
    cfg = EvaluateConfig(
        task="hopper",
        victim="zoo:PPO/hopper",
        adversary="released:PPO/hopper",
        attacks=("none", "adversary"),
        episodes=10,
    )
    r = evaluate(cfg)
    clean, attacked = (r["results"][a]["summary"]["mean"] for a in ("none", "adversary"))
    assert attacked < 800 < 1500 < clean
    assert r["adversary"]["sha256"] == find_entry(f"{ATTACKERS}/PPO/attack-ppo-hopper.model").sha256


def test_cli_released_row_defaults_to_the_victim_it_was_released_against(tmp_path, zoo):
    out = tmp_path / "r.json"
    p = run("evaluate", "--adversary", "released:SA-PPO/halfcheetah", "--episodes", "2", "--out", str(out))
    assert p.returncode == 0, p.stderr
    r = json.loads(out.read_text())
    assert list(r["results"]) == ["none", "random", "adversary"]
    assert r["config"]["task"] == "halfcheetah" and r["config"]["victim"] == "zoo:SA-PPO/halfcheetah"
    assert r["config"]["adversary"] == "released:SA-PPO/halfcheetah" and r["config"]["eps"] == 0.15
    data = (zoo / f"{ATTACKERS}/SAPPO/attack-sappo-convex-halfcheetah.model").read_bytes()
    assert r["adversary"]["sha256"] == hashlib.sha256(data).hexdigest()
    assert "adversary" in p.stdout


@pytest.mark.parametrize(
    "args, msg",
    [
        (["--adversary", "released:PPO/ant", "--task", "hopper"], "attacks ant victims, not hopper"),
        (["--adversary", "released:RADIAL/hopper"], "unknown released attacker 'RADIAL/hopper'"),
        (["--adversary", "released:"], "name a released attacker"),
        (["--adversary", "released:mujoco_robust/PPO/model-ppo-hopper.model"], "is a zoo victim, not a released"),
        (["--adversary", "released:/no/such/attack.model", "--task", "ant"], "released attacker file not found"),
        (["--adversary", "released:PPO/ant", "--attack", "none"], "do not name adversary"),
        (["--adversary", "released:PPO/ant", "--task", "you-shall-not-pass"], "you-shall-not-pass is a game"),
        (
            ["--victim", f"zoo:{ATTACKERS}/PPO/attack-ppo-ant.model", "--task", "ant"],
            "is a released attacker, not a victim",
        ),
    ],
)
def test_bad_released_input_one_error_line_exit_2_nothing_written(tmp_path, zoo, args, msg):
    out = tmp_path / "r.json"
    p = run("evaluate", "--episodes", "1", "--out", str(out), *args, cwd=tmp_path)
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert p.returncode == 2 and len(lines) == 1 and lines[0].startswith("error:") and msg in lines[0], p.stderr
    assert not out.exists() and not (tmp_path / "runs").exists()


def test_released_file_for_another_task_and_victim_file_refused(tmp_path, zoo):
    ant = zoo / f"{ATTACKERS}/PPO/attack-ppo-ant.model"
    with pytest.raises(ImapError, match="perturbs 111-dim observations .* task hopper's adversary sees 11"):
        evaluate(
            EvaluateConfig(
                task="hopper", victim="zoo:PPO/hopper", adversary=f"released:{ant}", attacks=("adversary",), episodes=1
            )
        )
    with pytest.raises(ImapError, match="holds no adversary_policy_model"):
        load_released(f"released:{zoo / 'mujoco_robust/PPO/model-ppo-hopper.model'}")
    tampered = tmp_path / "zoo" / ATTACKERS / "PPO" / "attack-ppo-hopper.model"
    tampered.parent.mkdir(parents=True)
    data = bytearray((zoo / f"{ATTACKERS}/PPO/attack-ppo-hopper.model").read_bytes())
    data[-1] ^= 1
    tampered.write_bytes(bytes(data))
    with pytest.raises(ImapError, match="sha256 mismatch"):
        load_released("released:PPO/hopper", zoo_dir=tmp_path / "zoo")
