"""``imap-rl train-victim``: SB3 training, a measured card, the registry, and refusals that write nothing."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from cli_helpers import one_error_line, run

from imap_rl.envs.tasks import get_task
from imap_rl.envs.victims import load_victim


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_a_trained_victim_is_measured_registered_and_found_by_name(registry, algo):
    import stable_baselines3 as sb3

    from imap_rl.envs.victims.sb3 import _read_vecnormalize

    # any layer sizes load as a victim; --critics and --lr reach SB3
    net = ["--net", "32,16", "--critics", "3", "--lr", "5e-4", "--ent-coef", "auto_0.1", "--tau", "0.03"]
    net = [*net, "--action-noise", "0.3", "--learning-starts", "50", "--no-norm-reward"] if algo == "sac" else []
    result = run(
        "train-victim", "--task", "sparse-hopper", "--algo", algo, "--steps", "150", "--eval-episodes", "4", *net
    )
    assert result.exit_code == 0, result.output
    progress = [ln for ln in result.output.splitlines() if ln.startswith(f"train-victim sparse-hopper-{algo}-s0:")]
    assert progress and all("ETA" in ln for ln in progress), result.output  # each progress line whole, unwrapped
    folder = registry / f"sparse-hopper-{algo}-s0"
    card = json.loads((folder / "card.json").read_text())
    assert card["task"] == "sparse-hopper" and card["victim_task"] == "hopper" and card["algo"] == algo
    assert card["steps"] == 150 and card["seed"] == 0 and card["measured"]["episodes"] == 4
    assert 0 <= card["measured"]["success"] <= 1 and np.isfinite(card["measured"]["return"])
    assert {"stable_baselines3", "torch", "mujoco", "gymnasium"} <= set(card["versions"])
    assert set(card["sha256"]) == {"model.zip", "vecnormalize.pkl"}
    assert card["config"]["gamma"] is None and card["gamma"] == 0.99
    assert card["config"]["net"] == ("32,16" if algo == "sac" else "")
    # the dense task's env, under the sparse task's 500-step limit
    assert card["training_env"] == {"id": "Hopper-v4", "kwargs": {}, "max_episode_steps": 500}
    assert not list(registry.glob(".*.partial"))  # no staging folder left
    # the sparse task's victim serves the dense task too, and acts as SB3's predict does
    victim = load_victim(f"trained:sparse-hopper-{algo}-s0", get_task("hopper"))
    model = {"ppo": sb3.PPO, "sac": sb3.SAC}[algo].load(folder / "model.zip", device="cpu")
    assert model.learning_rate == (5e-4 if algo == "sac" else 3e-4)
    if algo == "sac":
        assert model.policy.critic.n_critics == 3 and card["config"]["critics"] == 3
        assert model.tau == 0.03 and model.ent_coef == "auto_0.1" and card["config"]["ent_coef"] == "auto_0.1"
        assert np.isclose(float(model.log_ent_coef.exp()), 0.1, rtol=0.2)  # learnt from 0.1 (150 steps)
        assert model.buffer_size == 152  # the training's steps and two spare per env, not SB3's 1M
        assert model.learning_starts == 50 and np.allclose(model.action_noise._sigma, np.full(3, 0.3))
    # rewards scaled by their return statistics unless --no-norm-reward
    assert _read_vecnormalize(folder / "vecnormalize.pkl").get("norm_reward") == (algo == "ppo")
    obs = np.random.default_rng(0).normal(size=(5, 11))
    nobs = victim.normalize(obs)
    want, _ = model.predict(nobs, deterministic=True)
    np.testing.assert_allclose(victim.act(nobs), want, rtol=1e-4, atol=1e-5)
    listed = json.loads(run("tasks", "--json").output)
    assert f"trained:sparse-hopper-{algo}-s0" in next(t for t in listed if t["name"] == "hopper")["victims"]


def test_train_victim_refusals_write_nothing(registry):
    cases = [
        (["--algo", "dqn"], "unknown --algo 'dqn'"),
        (["--task", "sparse-nope"], "unknown task 'sparse-nope'"),
        (["--task", "you-shall-not-pass"], "two-player game"),
        (["--her"], "--her needs a goal-conditioned task"),
        (["--steps", "0"], "--steps must be ≥ 1"),
        (["--name", "../x"], "--name must be a plain name"),
        (["--gamma", "0"], "--gamma must be"),
        (["--gamma", "1.5"], "--gamma must be"),
        (["--net", "256,x"], "--net must be comma-separated positive layer sizes"),
        (["--net", "0"], "--net must be comma-separated positive layer sizes"),
        (["--critics", "2"], "--critics sets SAC's Q-networks: add --algo sac"),
        (["--algo", "sac", "--critics", "-1"], "--critics must be"),
        (["--lr", "-1e-3"], "--lr must be"),
        (["--ent-coef", "auto"], "--ent-coef is a setting of SAC: add --algo sac"),
        (["--tau", "0.01"], "--tau is a setting of SAC: add --algo sac"),
        (["--algo", "sac", "--ent-coef", "auto_x"], "--ent-coef takes auto, auto_X or a number X"),
        (["--algo", "sac", "--ent-coef", "-0.1"], "--ent-coef takes auto, auto_X or a number X"),
        (["--algo", "sac", "--ent-coef", "auto_0"], "--ent-coef takes auto, auto_X or a number X"),
        (["--algo", "sac", "--tau", "1.5"], "--tau must be"),
        (["--action-noise", "0.3"], "--action-noise is a setting of SAC: add --algo sac"),
        (["--learning-starts", "10"], "--learning-starts is a setting of SAC: add --algo sac"),
        (["--algo", "sac", "--action-noise", "-0.3"], "--action-noise must be"),
        (["--algo", "sac", "--learning-starts", "-1"], "--learning-starts must be"),
        (["--torch-threads", "0"], "--torch-threads must be"),
    ]
    for args, message in cases:
        assert message in one_error_line(run("train-victim", *args))
    assert not registry.exists()


def test_a_victim_of_another_task_or_with_changed_files_is_refused(registry):
    assert run("train-victim", "--steps", "200", "--eval-episodes", "2", "--name", "h").exit_code == 0
    line = one_error_line(run("evaluate", "--task", "walker2d", "--victim", "trained:h", "--episodes", "2"))
    assert "trained for hopper, not for walker2d" in line
    assert "exists" in one_error_line(run("train-victim", "--steps", "200", "--name", "h"))
    from imap_rl.io import exclusive_lock

    with exclusive_lock(registry / ".h2.lock", "a test"):  # another process training the same name
        line = one_error_line(run("train-victim", "--steps", "200", "--name", "h2"))
    assert f"is in use by pid {os.getpid()}" in line and not (registry / ".h2.partial").exists()
    assert "no trained victim named 'g'" in one_error_line(run("evaluate", "--victim", "trained:g"))
    with open(registry / "h" / "model.zip", "ab") as f:
        f.write(b"\0")
    line = one_error_line(run("evaluate", "--victim", "trained:h", "--episodes", "2"))
    assert "does not match the sha256 on its card" in line


def test_a_killed_training_resumes_from_its_checkpoint(registry):
    """SIGKILL after the first checkpoint; the same command finishes the training from there (other settings,
    or a checkpoint that does not match its sha256, are refused)."""
    args = ["train-victim", "--steps", "6144", "--checkpoint-every", "2048", "--eval-episodes", "2", "--name", "k"]
    env = {**os.environ, "IMAP_RL_VICTIMS": str(registry)}
    p = subprocess.Popen([sys.executable, "-m", "imap_rl", *args], env=env, stderr=subprocess.DEVNULL)
    progress = registry / ".k.partial" / "progress.json"
    deadline = time.time() + 300
    while not progress.exists() and time.time() < deadline:
        time.sleep(0.05)
    p.send_signal(signal.SIGKILL)
    p.wait()
    done = json.loads(progress.read_text())["steps"]
    assert 2048 <= done < 6144 and not (registry / "k").exists()
    assert "with other settings" in one_error_line(run(*args[:-2], "--name", "k", "--seed", "3"))
    model = registry / ".k.partial" / json.loads(progress.read_text())["files"]["model"]
    data = model.read_bytes()
    model.write_bytes(data[:-1] + bytes([data[-1] ^ 1]))
    assert "does not match" in one_error_line(run(*args))
    model.write_bytes(data)
    short = [a if a != "6144" else str(done - 1) for a in args]
    assert f"--steps {done - 1} is below the {done} steps of the checkpoint" in one_error_line(run(*short))
    # how it runs may change on resume, and how long; what it trains may not
    longer = [a if a != "6144" else "8192" for a in args]
    result = run(*longer, "--torch-threads", "2")
    assert result.exit_code == 0, result.output
    # the resumed run reports from its checkpoint: no rate yet there (the resumed steps took no time of this run)
    first = next(ln for ln in result.output.splitlines() if ln.startswith("train-victim k:"))
    assert first == f"train-victim k: {done}/8192 steps · return – · – steps/s · ETA ?", first
    card = json.loads((registry / "k" / "card.json").read_text())
    assert card["steps"] == 8192 and not (registry / ".k.partial").exists()
    assert not list((registry / "k").glob("checkpoint-*")) and not (registry / "k" / "progress.json").exists()


def test_a_training_starts_from_another_victims_networks_and_statistics(registry):
    """--init copies a trained victim's networks, SAC's entropy coefficient and the VecNormalize statistics into
    the new training (the card records it); a victim of another algorithm, observation size or network is refused
    before anything is written."""
    import stable_baselines3 as sb3
    import torch
    from stable_baselines3.common.vec_env import VecNormalize

    from imap_rl.victim_training import TrainVictimConfig, make_sb3_model, make_training_env, warm_start

    small = ["--algo", "sac", "--net", "32,16", "--eval-episodes", "2"]
    assert run("train-victim", "--task", "sparse-hopper", "--steps", "300", *small, "--name", "a").exit_code == 0
    cfg = TrainVictimConfig(task="hopper", algo="sac", steps=300, net="32,16", init="trained:a")
    venv = make_training_env(cfg)
    model = make_sb3_model(cfg, venv)
    fresh = {k: v.clone() for k, v in model.policy.state_dict().items()}
    record = warm_start(cfg, model, venv)
    theirs = sb3.SAC.load(registry / "a" / "model.zip", device="cpu")
    for key, value in theirs.policy.state_dict().items():
        assert torch.equal(model.policy.state_dict()[key], value), key
    assert any(not torch.equal(fresh[k], v) for k, v in theirs.policy.state_dict().items())  # it did change them
    assert torch.equal(model.log_ent_coef, theirs.log_ent_coef) and float(theirs.log_ent_coef.detach()) != 0.0
    stats = VecNormalize.load(str(registry / "a" / "vecnormalize.pkl"), venv.venv)
    np.testing.assert_array_equal(venv.obs_rms.mean, stats.obs_rms.mean)
    np.testing.assert_array_equal(venv.ret_rms.var, stats.ret_rms.var)
    assert venv.obs_rms.count == stats.obs_rms.count > 300
    card_a = json.loads((registry / "a" / "card.json").read_text())
    assert record == {"victim": "trained:a", "task": "sparse-hopper", "steps": 300, "sha256": card_a["sha256"]}

    result = run("train-victim", "--task", "hopper", "--steps", "200", *small, "--init", "trained:a", "--name", "b")
    assert result.exit_code == 0, result.output
    assert json.loads((registry / "b" / "card.json").read_text())["init"] == record
    cases = [
        (["--init", "a"], "--init takes trained:NAME"),
        (["--init", "trained:nope"], "no trained victim named 'nope'"),
        (["--init", "trained:a", "--algo", "ppo"], "was trained with sac; this training is ppo"),
        (
            ["--init", "trained:a", "--task", "point-umaze", "--her"],
            "was trained with sac; this training is sac with --her",
        ),
        (
            ["--init", "trained:a", "--task", "sparse-walker2d"],
            "reads plain observations of 11 values; sparse-walker2d's victims read plain observations of 17 values",
        ),
        (["--init", "trained:a", "--task", "point-umaze"], "point-umaze's victims read plain observations of 8"),
        (["--init", "trained:a", "--net", "64,64"], "its networks do not fit this training's"),
    ]
    for args, message in cases:
        defaults = ["--algo", "sac", "--net", "32,16", "--steps", "200", "--name", "c"]
        assert message in one_error_line(run("train-victim", *defaults, *args)), args
    assert sorted(p.name for p in registry.iterdir() if not p.name.endswith(".lock")) == ["a", "b"]

    # a victim whose card vouches for files that would run code when unpickled: refused, nothing run or written
    import pickle
    import shutil
    import zipfile

    from imap_rl.envs.victims.trained import sha256

    class Boom:
        def __reduce__(self):
            return (os.system, (f"touch {registry / 'pwned'}",))

    for member in ("vecnormalize.pkl", "policy.pth"):
        evil = registry / "evil"
        shutil.rmtree(evil, ignore_errors=True)
        shutil.copytree(registry / "a", evil)
        if member == "vecnormalize.pkl":
            (evil / member).write_bytes(pickle.dumps(Boom()))
        else:
            with zipfile.ZipFile(registry / "a" / "model.zip") as src, zipfile.ZipFile(evil / "model.zip", "w") as dst:
                for item in src.namelist():
                    dst.writestr(item, pickle.dumps({"x": Boom()}) if item == member else src.read(item))
        card = json.loads((evil / "card.json").read_text())
        card["sha256"] = {f: sha256(evil / f) for f in card["sha256"]}
        (evil / "card.json").write_text(json.dumps(card))
        line = one_error_line(run("train-victim", "--algo", "sac", "--net", "32,16", "--init", "trained:evil"))
        named = evil / ("model.zip" if member == "policy.pth" else member)
        assert line.startswith(f"error: {named}") and "refused" in line, line
        assert not (registry / "pwned").exists() and not list(registry.glob(".*.partial"))
        line = one_error_line(run("pack-victim", "evil", "--out", str(registry.parent / "packed")))  # not re-signed
        assert line.startswith(f"error: {named}") and "refused" in line, line
        assert not (registry / "pwned").exists() and not (registry.parent / "packed" / "evil").exists()


def test_a_sac_checkpoint_restores_networks_optimisers_statistics_and_replay_buffer(registry):
    """A resume copies the checkpoint into a model built afresh: its state then saves to the same tensors
    (networks, optimisers, entropy coefficient, counters, VecNormalize statistics) and its replay buffer holds the
    checkpoint's transitions; it may extend the training past the first run's --steps (the buffer is built for
    the new budget)."""
    import torch

    from imap_rl.victim_training import TrainVictimConfig, make_sb3_model, make_training_env, train_victim
    from imap_rl.victim_training.checkpoints import _resume, model_state

    class Stop(Exception):
        pass

    staging = registry / ".s.partial"
    progress = staging / "progress.json"

    def stop_after_a_checkpoint(step, total, mean_return):
        if progress.exists():
            raise Stop

    cfg = dict(task="sparse-hopper", algo="sac", net="16", checkpoint_every=150, eval_episodes=2, name="s")
    with pytest.raises(Stop):
        train_victim(TrainVictimConfig(steps=300, **cfg), stop_after_a_checkpoint)
    record = json.loads(progress.read_text())
    done = record["steps"]
    assert 150 <= done < 300 and sorted(record["files"]) == ["model", "replay_buffer", "state", "vecnormalize"]

    longer = TrainVictimConfig(steps=1000, **cfg)
    fresh = make_sb3_model(longer, make_training_env(longer))
    untouched = model_state(fresh)
    _resume(longer, staging, record, fresh)
    saved = torch.load(staging / record["files"]["state"], weights_only=True)
    leaves = torch.utils._pytree.tree_leaves
    restored, before, expected = leaves(model_state(fresh)), leaves(untouched), leaves(saved)
    assert len(restored) == len(expected) > 20
    same = [
        torch.equal(a, b) if isinstance(a, torch.Tensor) else a == b for a, b in zip(restored, expected, strict=True)
    ]
    assert all(same)
    assert not all(torch.equal(a, b) for a, b in zip(before, expected, strict=True) if isinstance(a, torch.Tensor))
    assert fresh.num_timesteps == done and fresh._n_updates > 0
    buffer = fresh.replay_buffer
    with np.load(staging / record["files"]["replay_buffer"], allow_pickle=False) as arrays:
        rows = arrays["observations"].shape[0]
        assert rows == buffer.pos == done and buffer.buffer_size == 1002  # built for --steps 1000 (302 at first)
        for field in ("observations", "next_observations", "actions", "rewards", "dones", "timeouts"):
            assert np.array_equal(getattr(buffer, field)[:rows], arrays[field])
            assert arrays[field].any() or field in ("dones", "timeouts")
    card = train_victim(longer).card  # extended past the first run's buffer
    assert card["steps"] == 1000 and card["config"]["steps"] == 1000


def test_a_planted_checkpoint_never_runs_code(registry):
    """Checkpoint files a writer of the folder replaced with pickles that would run code, progress.json re-signed
    to match: the resume refuses them in one error line; nothing runs. Old-format checkpoints (SB3 pickles) are
    refused unread; a registry writable by others is refused before any training."""
    import hashlib
    import pickle

    import torch

    class Boom:
        def __reduce__(self):
            return (os.system, (f"touch {registry / 'pwned'}",))

    args = ["train-victim", "--steps", "4096", "--checkpoint-every", "2048", "--eval-episodes", "2", "--name", "p"]
    env = {**os.environ, "IMAP_RL_VICTIMS": str(registry)}
    p = subprocess.Popen([sys.executable, "-m", "imap_rl", *args], env=env, stderr=subprocess.DEVNULL)
    staging = registry / ".p.partial"
    progress = staging / "progress.json"
    deadline = time.time() + 300
    while not progress.exists() and time.time() < deadline:
        time.sleep(0.05)
    p.send_signal(signal.SIGKILL)
    p.wait()
    record = json.loads(progress.read_text())
    state = staging / record["files"]["state"]
    original = state.read_bytes()
    for payload in (pickle.dumps(Boom()), _torch_bytes(torch, {"format": "x", "state_dicts": Boom()})):
        state.write_bytes(payload)
        for file in ("model", "vecnormalize"):  # the SB3 files too: a resume must not read them at all
            (staging / record["files"][file]).write_bytes(pickle.dumps(Boom()))
        digests = {k: hashlib.sha256((staging / v).read_bytes()).hexdigest() for k, v in record["files"].items()}
        signed = {**record, "sha256": digests}
        progress.write_text(json.dumps(signed))
        line = one_error_line(run(*args))
        assert line.startswith(f"error: {state} is not a checkpoint of this training"), line
        assert not (registry / "pwned").exists() and not (registry / "p").exists()
    state.write_bytes(original)
    progress.write_text(json.dumps({k: v for k, v in record.items() if k != "format"}))
    line = one_error_line(run(*args))
    assert "checkpoint of an older imap-rl (SB3 pickles, which are never loaded)" in line, line
    registry.chmod(0o777)
    try:
        line = one_error_line(run(*args))
    finally:
        registry.chmod(0o755)
    assert "is writable by group or others" in line and "chmod go-w" in line, line
    assert not (registry / "pwned").exists()


def _torch_bytes(torch, obj):
    import io

    buf = io.BytesIO()
    torch.save(obj, buf)
    return buf.getvalue()


def test_a_checkpoint_older_than_a_setting_resumes_with_its_default():
    from dataclasses import asdict

    from imap_rl.victim_training import TrainVictimConfig, _settings

    cfg = asdict(TrainVictimConfig(task="ant-waypoints", algo="sac"))
    older = {k: v for k, v in cfg.items() if k not in ("ent_coef", "tau")}
    assert _settings(older) == _settings(cfg)
    assert _settings({**older, "tau": 0.03}) != _settings(cfg)
