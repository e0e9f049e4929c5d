"""The attack engine end to end: determinism, learning, bad input, resume and SIGKILL safety."""

import csv
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from imap_rl.algo.bonuses import BonusConfig
from imap_rl.algo.config import AttackConfig
from imap_rl.algo.ppo import PPOConfig
from imap_rl.attack import attack
from imap_rl.errors import ImapError

TIMING = {"time_s", "fps", "t_collect", "t_bonus", "t_learn", "rss_mb"}  # machine-dependent


def tiny(**kw):
    base = dict(
        steps=2048,
        envs=8,
        steps_per_update=1024,
        eval_episodes=2,
        eval_envs=2,
        checkpoint_every=1,
        ppo=PPOConfig(minibatch=256, epochs=2),
    )
    base.update(kw)
    return AttackConfig(**base)


def metrics(run_dir):
    with (Path(run_dir) / "metrics.csv").open() as f:
        return list(csv.DictReader(f))


def same(a, b):
    return a == b or (isinstance(a, str) and a.lower() == "nan" and b.lower() == "nan")


def assert_same_metrics(ra, rb):
    """Every metrics row equal, column by column, except the machine-dependent timings."""
    assert len(ra) == len(rb)
    for x, y in zip(ra, rb):
        for k in x:
            if k not in TIMING:
                assert same(x[k], y[k]), (k, x[k], y[k])


@pytest.mark.parametrize("method", ["sa-rl", "sc", "pc", "r", "d"])
def test_same_seed_same_metrics(tmp_path, method):
    attack(tiny(method=method, schedule="br"), run_dir=tmp_path / "a")
    attack(tiny(method=method, schedule="br"), run_dir=tmp_path / "b")
    ra = metrics(tmp_path / "a")
    assert len(ra) == 2
    assert_same_metrics(ra, metrics(tmp_path / "b"))
    if method != "sa-rl":
        assert float(ra[-1]["r_in"]) != 0.0
    ea = json.loads((tmp_path / "a" / "evaluation.json").read_text())
    eb = json.loads((tmp_path / "b" / "evaluation.json").read_text())
    assert ea["results"]["adversary"]["returns"] == eb["results"]["adversary"]["returns"]


def test_run_dir_contents(tmp_path):
    res = attack(tiny(snapshot_every=1), run_dir=tmp_path / "r")
    run, result = res.run_dir, res.evaluation
    names = {p.name for p in run.iterdir()}
    want = {"config.json", "metrics.csv", "tb", "checkpoint.pt", "adversary.pt", "evaluation.json", "snapshots"}
    assert want <= names
    assert any((run / "tb").iterdir()) and len(list((run / "snapshots").iterdir())) == 1
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["format"] == "imap-rl/attack-run" and cfg["config"]["method"] == "pc" and "mujoco" in cfg["versions"]
    assert set(result["results"]) == {"none", "random", "adversary"}


@pytest.mark.parametrize(
    "kw, msg",
    [
        ({"method": "imap"}, "unknown method 'imap'"),
        ({"schedule": "cosine"}, "unknown schedule 'cosine'"),
        ({"eps": 0.0}, "--eps must be > 0"),
        ({"eps": -1.0}, "--eps must be > 0"),
        ({"steps": 1000}, "less than one update"),
        ({"threat": "reward"}, "unknown threat"),
        ({"task": "pogo"}, "unknown task"),
        ({"victim": "zoo:PPO/ant"}, "expects 111-dim observations"),
        ({"sim_threads": 0}, "--sim-threads must be"),
        (
            {"method": "pc", "bonus": BonusConfig(pc_lists="int8")},
            "unknown --pc-lists 'int8'; choose from float32, float16",
        ),
        ({"br_objective": "return"}, "unknown --br-objective 'return'; choose from auto, success, per-step"),
        ({"br_objective": "success"}, "--br-objective success needs episodes that succeed or fail; hopper has a dense"),
    ],
)
def test_bad_config_writes_nothing(tmp_path, kw, msg):
    with pytest.raises(ImapError, match=msg):
        attack(tiny(**kw), run_dir=tmp_path / "r")
    assert not (tmp_path / "r").exists()


def test_existing_run_dir_is_not_overwritten(tmp_path):
    d = tmp_path / "r"
    d.mkdir()
    (d / "notes.txt").write_text("mine")
    with pytest.raises(ImapError, match="already exists"):
        attack(tiny(), run_dir=d)
    assert [p.name for p in d.iterdir()] == ["notes.txt"]


def test_resume_rejects_foreign_and_unreadable_dirs(tmp_path):
    with pytest.raises(ImapError, match="not a directory"):
        attack(resume=tmp_path / "missing")
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "config.json").write_text('{"format": "something-else"}')
    with pytest.raises(ImapError, match="not an imap-rl attack run"):
        attack(resume=foreign)
    (foreign / "config.json").write_text("{broken")
    with pytest.raises(ImapError, match="cannot read"):
        attack(resume=foreign)
    assert sorted(p.name for p in foreign.iterdir()) == ["config.json"]
    run = attack(tiny(), run_dir=tmp_path / "ok").run_dir
    (run / "evaluation.json").unlink()  # as if killed before the end
    before = {p.name: p.stat().st_mtime_ns for p in run.iterdir()}
    (run / "checkpoint.pt").write_bytes(b"garbage")
    with pytest.raises(ImapError, match="checkpoint .* is unreadable"):
        attack(resume=run)
    after = {p.name: p.stat().st_mtime_ns for p in run.iterdir() if p.name not in ("checkpoint.pt", ".lock")}
    assert after == {k: v for k, v in before.items() if k not in ("checkpoint.pt", ".lock")}


def _cli(args, **kw):
    return subprocess.Popen(
        [sys.executable, "-m", "imap_rl", "attack", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "COLUMNS": "200"},
        **kw,
    )


SMALL = [
    "--envs",
    "8",
    "--steps-per-update",
    "512",
    "--minibatch",
    "256",
    "--epochs",
    "2",
    "--eval-episodes",
    "2",
    "--method",
    "pc",
    "--steps",
    str(512 * 12),
]


def test_sigkill_at_any_moment_resumes_cleanly(tmp_path):
    run = tmp_path / "run"
    # kill repeatedly at different moments, then let it finish
    for delay in (0.3, 1.9, 3.1):
        p = _cli([*SMALL, "--run-dir", str(run)] if not run.exists() else ["--resume", str(run)])
        deadline = time.time() + 120
        while not (run / "metrics.csv").exists() and time.time() < deadline and p.poll() is None:
            time.sleep(0.05)
        time.sleep(delay)
        p.send_signal(signal.SIGKILL)
        p.wait()
        for name in ("config.json",):
            json.loads((run / name).read_text())
    p = _cli(["--resume", str(run)])
    out, err = p.communicate(timeout=300)
    assert p.returncode == 0, err
    rows = metrics(run)
    assert [int(r["update"]) for r in rows] == list(range(1, 13))
    assert (run / "adversary.pt").exists() and json.loads((run / "evaluation.json").read_text())["results"]
    assert not [p for p in run.rglob("*.tmp")]


def test_cli_bad_input_exit_code(tmp_path):
    for args, msg in (
        (["--method", "imap"], "unknown method"),
        (["--schedule", "x"], "unknown schedule"),
        (["--eps", "0"], "--eps must be > 0"),
        (["--steps", "10"], "less than one update"),
        (["--br-objective", "x"], "unknown --br-objective 'x'"),
        (["--resume", str(tmp_path)], "not an imap-rl run"),
    ):
        p = _cli([*args, "--run-dir", str(tmp_path / "r")] if "--resume" not in args else args)
        out, err = p.communicate(timeout=120)
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert p.returncode == 2 and len(lines) == 1 and msg in lines[0], err
        assert not (tmp_path / "r").exists()


def test_evaluate_reloads_a_trained_adversary(tmp_path):
    res = attack(tiny(eval_episodes=3, eval_envs=3), run_dir=tmp_path / "r")
    run, result = res.run_dir, res.evaluation
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "imap_rl",
            "evaluate",
            "--adversary",
            str(run),
            "--episodes",
            "3",
            "--envs",
            "3",
            "--out",
            str(tmp_path / "e.json"),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert p.returncode == 0, p.stderr
    again = json.loads((tmp_path / "e.json").read_text())
    assert again["results"]["adversary"]["returns"] == result["results"]["adversary"]["returns"]
    assert math.isfinite(again["results"]["none"]["summary"]["mean"])
    # --attack picks rows, also with --adversary; without --episodes / --envs the run's own (3 and 3) replay its
    # final evaluation's episodes
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "imap_rl",
            "evaluate",
            "--adversary",
            str(run),
            "--attack",
            "adversary",
            "--out",
            str(tmp_path / "a.json"),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert p.returncode == 0, p.stderr
    only = json.loads((tmp_path / "a.json").read_text())["results"]
    assert list(only) == ["adversary"] and only["adversary"]["returns"] == result["results"]["adversary"]["returns"]
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "imap_rl",
            "evaluate",
            "--adversary",
            str(run),
            "--episodes",
            "3",
            "--attack",
            "zoo",
            "--out",
            str(tmp_path / "bad.json"),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert p.returncode == 2 and "unknown attack zoo" in p.stderr and not (tmp_path / "bad.json").exists(), p.stderr
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "imap_rl",
            "evaluate",
            "--adversary",
            str(run),
            "--episodes",
            "0",
            "--out",
            str(tmp_path / "bad.json"),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert p.returncode == 2 and "--episodes must be ≥ 1, got 0" in p.stderr and not (tmp_path / "bad.json").exists()
    # a run that skipped its evaluation: the default number of episodes, not none
    run0 = attack(tiny(eval_episodes=0), run_dir=tmp_path / "r0").run_dir
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "imap_rl",
            "evaluate",
            "--adversary",
            str(run0),
            "--attack",
            "adversary",
            "--envs",
            "8",
            "--out",
            str(tmp_path / "z.json"),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert p.returncode == 0, p.stderr
    assert json.loads((tmp_path / "z.json").read_text())["results"]["adversary"]["summary"]["episodes"] == 50


# IMAP-PC in the default suite; SA-RL (the same trainer without the intrinsic stream) with -m slow
@pytest.mark.parametrize("method", [pytest.param("sa-rl", marks=pytest.mark.slow), "pc"])
def test_adversary_learns_to_break_the_zoo_hopper(tmp_path, zoo, method):
    """246k adversary steps take the zoo PPO Hopper far below its clean return, on average over two seeds: one seed
    alone is a coin toss at this budget (measured with mujoco 4.2.0: IMAP-PC 73 % of clean with seed 0, 49 % with
    seed 1; SA-RL 27 % with seed 0; random noise does not hurt this victim)."""
    fractions, below_random = [], []
    for seed in (0, 1):
        cfg = AttackConfig(
            task="hopper",
            victim="zoo:PPO/hopper",
            method=method,
            steps=4096 * 60,
            envs=32,
            steps_per_update=4096,
            seed=seed,
            eval_episodes=20,
            eval_envs=10,
            ppo=PPOConfig(minibatch=512),
        )
        result = attack(cfg, run_dir=tmp_path / f"r{seed}").evaluation
        s = {k: v["summary"]["mean"] for k, v in result["results"].items()}
        fractions.append(s["adversary"] / s["none"])
        below_random.append(s["random"] - s["adversary"])
    assert np.mean(fractions) < 0.7, fractions
    assert np.mean(below_random) > 500, below_random


def test_two_worker_processes_give_the_same_run(tmp_path):
    attack(tiny(method="pc", workers=1), run_dir=tmp_path / "one")
    attack(tiny(method="pc", workers=2), run_dir=tmp_path / "two")
    for x, y in zip(metrics(tmp_path / "one"), metrics(tmp_path / "two")):
        for k in ("r_ex", "r_in", "loss_pi", "loss_v_ex", "victim_return", "episodes"):
            assert same(x[k], y[k]), (k, x[k], y[k])
    with pytest.raises(ImapError, match="--workers must be in"):
        attack(tiny(workers=9), run_dir=tmp_path / "bad")


def test_adversary_env_passes_gymnasium_checker_and_trains_with_sb3():
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3 import PPO

    from imap_rl.envs.threats import make_threat
    from imap_rl.envs.threats.gym_adapter import AdversaryEnv

    env = AdversaryEnv(lambda: make_threat("hopper", None, 1))
    check_env(env, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    _, r, *_ = env.step(np.zeros(11, np.float32))
    assert obs.shape == (11,) and r == pytest.approx(-1.0, abs=0.5)  # surrogate reward -0.1 vx - 1
    PPO("MlpPolicy", env, n_steps=64, batch_size=32, n_epochs=1, seed=0).learn(128)
    env.close()


@pytest.mark.parametrize("scored", ["current", "next"])
def test_pc_fed_while_collecting_gives_the_same_run(tmp_path, monkeypatch, scored):
    """The background kNN worker (states fed during collection) changes timing, not results."""
    import imap_rl.algo.bonuses.coverage as coverage
    from imap_rl.algo.bonuses import BonusConfig

    monkeypatch.setattr(coverage, "STREAM_FROM", 0)  # stream from the first batch on
    attack(
        tiny(method="pc", steps=1024 * 3, bonus=BonusConfig(pc_background=True, scored_state=scored)),
        run_dir=tmp_path / "bg",
    )
    attack(
        tiny(method="pc", steps=1024 * 3, bonus=BonusConfig(pc_background=False, scored_state=scored)),
        run_dir=tmp_path / "fg",
    )
    ra = metrics(tmp_path / "bg")
    assert len(ra) == 3
    assert_same_metrics(ra, metrics(tmp_path / "fg"))


@pytest.mark.parametrize("method", ["pc", "d"])
def test_critics_in_their_own_process_give_the_same_run(tmp_path, method):
    """Fitting the critics in a second process (the default) changes timing, not results."""
    import torch

    attack(tiny(method=method, critic_process=True), run_dir=tmp_path / "proc")
    attack(tiny(method=method, critic_process=False), run_dir=tmp_path / "here")
    ra = metrics(tmp_path / "proc")
    assert len(ra) == 2 and all(math.isfinite(float(r["loss_v_in"])) for r in ra)
    assert_same_metrics(ra, metrics(tmp_path / "here"))
    a, b = (torch.load(tmp_path / d / "checkpoint.pt", weights_only=True)["state"] for d in ("proc", "here"))

    def equal(x, y, where):
        if isinstance(x, dict):
            assert x.keys() == y.keys(), where
            for k in x:
                equal(x[k], y[k], f"{where}.{k}")
        elif isinstance(x, torch.Tensor):
            assert torch.equal(x, y), where
        else:
            assert x == y, where

    for key in ("critic_ex", "critic_in", "opt_ex", "opt_in", "actor"):
        equal(a[key], b[key], key)
    assert a["opt_in"]["state"][0]["step"] > 0  # the checkpoint holds the worker's trained critics


def test_gymnasium_backend_gives_the_same_run(tmp_path):
    """--sim-backend gymnasium (each env.step) and the default direct stepping: identical dynamics, same run."""
    from imap_rl.envs.threats import build_threat

    for backend, direct in (("gymnasium", False), ("direct", True)):
        threat = build_threat(tiny(sim_backend=backend), 2)
        assert (threat._direct is not None) is direct
        threat.close()
    attack(tiny(method="pc", sim_backend="gymnasium"), run_dir=tmp_path / "gym")
    attack(tiny(method="pc"), run_dir=tmp_path / "direct")
    ra = metrics(tmp_path / "gym")
    assert len(ra) == 2
    assert_same_metrics(ra, metrics(tmp_path / "direct"))
    with pytest.raises(ImapError, match="unknown --sim-backend 'envpool'; choose from direct, gymnasium"):
        attack(tiny(sim_backend="envpool"), run_dir=tmp_path / "bad")
    assert not (tmp_path / "bad").exists()


@pytest.mark.parametrize("objective", ["auto", "per-step"])
def test_bias_reduction_in_a_game(tmp_path, zoo, objective):
    """A game is a success task for BR (docs/design.md): by default J_k is the adversary's win rate over the
    episodes that ended in the batch and the target is min(1.2·J_{k-1}, 1); ``per-step`` feeds the
    mean reward per step (the ±1 outcomes arrive at episode ends). Replaying the logged batches
    through Schedule gives the logged λ and τ, update by update (τ_k is set from batch k itself)."""
    from imap_rl.algo.schedules import Schedule

    cfg = AttackConfig(
        task="you-shall-not-pass",
        method="pc",
        schedule="br",
        steps=3 * 2048,
        envs=16,
        steps_per_update=2048,
        eval_episodes=0,
        br_objective=objective,
        ppo=PPOConfig(minibatch=512, epochs=1),
    )
    attack(cfg, run_dir=tmp_path / "r")
    rows = metrics(tmp_path / "r")
    assert [int(r["episodes"]) > 0 for r in rows] == [False, True, True]  # episodes last > 128 steps per env
    replay = Schedule("br", eta=cfg.eta, success_task=objective == "auto")
    for r in rows:
        n = int(r["episodes"])
        if objective == "auto":  # no episode ended: J_k is J_{k-1} (0 before any)
            j = float(r["asr"]) if n else (replay.prev_j if replay.prev_j is not None else 0.0)
        else:
            j = float(r["r_ex"]) * n / cfg.steps_per_update if n else 0.0  # r_ex: the mean outcome per episode
        replay.update(0.0, j)
        assert float(r["tau"]) == pytest.approx(replay.tau)  # τ used in this update, from this batch
        assert float(r["lambda"]) == pytest.approx(replay.lam, abs=1e-12)
    assert json.loads((tmp_path / "r" / "config.json").read_text())["config"]["br_objective"] == objective


@pytest.mark.parametrize("scored", ["current", "next"])
def test_coverage_scores_the_chosen_state(scored):
    """SC's bonus of the first batch is the kNN particle bonus of s_t as the policy saw it (``current``,
    the authors' rule) or of s_{t+1} (``next``); the victim's view of s_t follows its episodes."""
    from imap_rl.algo.bonuses import particle_bonus
    from imap_rl.algo.trainer import Trainer
    from imap_rl.envs.threats import build_threat

    cfg = tiny(method="sc", envs=4, steps_per_update=2048, bonus=BonusConfig(scored_state=scored), critic_process=False)
    threat = build_threat(cfg, cfg.envs)
    try:
        trainer = Trainer(cfg, threat)
        batch = trainer.collect()
        r_in = trainer.intrinsic_rewards(batch)
        T, n = batch.r.shape
        states = batch.obs if scored == "current" else trainer.obs_rms.normalize(batch.next, 10.0)
        flat = states.reshape(T * n, -1)
        np.testing.assert_allclose(r_in.reshape(-1), particle_bonus(flat, flat, cfg.bonus.k), rtol=1e-5, atol=1e-6)
        batches = [batch, trainer.collect(), trainer.collect()]  # the victim's s_t is carried across batches
        keys = ("term", "trunc", "vnow", "vstart", "vnext")
        cat = {k: np.concatenate([getattr(b, k) for b in batches]) for k in keys}
        done = cat["term"] | cat["trunc"]
        assert done[:-1].sum() >= 2
        np.testing.assert_array_equal(cat["vnow"][0], cat["vstart"][0])
        want = np.where(done[:-1, :, None], cat["vstart"][1:], cat["vnext"][:-1])
        np.testing.assert_array_equal(cat["vnow"][1:], want)
        trainer.close()
    finally:
        threat.close()
