"""The CLI as a user runs it: real subprocesses, exit codes, one error line, nothing written."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest


def run(*args, cwd=None, env=None):
    return subprocess.run(
        [sys.executable, "-m", "imap_rl", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        env={**os.environ, "COLUMNS": "200", **(env or {})},
        timeout=300,
    )


def test_evaluate_writes_json(tmp_path, zoo):
    out = tmp_path / "r.json"
    p = run("evaluate", "--task", "hopper", "--victim", "zoo:PPO/hopper", "--episodes", "3", "--out", str(out))
    assert p.returncode == 0, p.stderr
    assert "mean return" in p.stdout
    r = json.loads(out.read_text())
    assert set(r["results"]) == {"none", "random"} and len(r["results"]["none"]["returns"]) == 3
    assert r["config"]["eps"] == 0.075 and "sha256" in r["victim"]


@pytest.mark.parametrize(
    "args, msg",
    [
        (["--task", "hopper", "--victim", "zoo:PPO/walker2d"], "expects 17-dim observations, but task hopper gives 11"),
        (["--victim", "atla:/no/such/file.model"], "victim file not found"),
        (["--task", "pogo"], "unknown task 'pogo'"),
        (["--eps", "0"], "--eps must be > 0"),
        (["--eps", "-0.5"], "--eps must be > 0"),
        (["--victim", "PPO/hopper"], "needs a scheme"),
    ],
)
def test_bad_input_one_error_line_nonzero_exit_nothing_written(tmp_path, args, msg, zoo):
    out = tmp_path / "r.json"
    p = run("evaluate", "--episodes", "1", "--out", str(out), *args, cwd=tmp_path)
    assert p.returncode == 2
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:") and msg in lines[0], p.stderr
    assert not out.exists() and not (tmp_path / "runs").exists()


def test_tampered_zoo_file_cli(tmp_path, zoo):
    rel = Path("mujoco_robust/PPO/model-ppo-hopper.model")
    dst = tmp_path / "zoo" / rel
    dst.parent.mkdir(parents=True)
    data = bytearray((zoo / rel).read_bytes())
    data[-1] ^= 1
    dst.write_bytes(bytes(data))
    p = run("evaluate", "--victim", "zoo:PPO/hopper", "--episodes", "1", "--zoo-dir", str(tmp_path / "zoo"))
    assert p.returncode == 2 and "sha256 mismatch" in p.stderr
    v = run("zoo", "verify", "PPO/hopper", "--zoo-dir", str(tmp_path / "zoo"))
    assert v.returncode == 1 and "MISMATCH" in v.stdout


def test_zoo_list_and_verify(zoo):
    p = run("zoo", "list")
    assert p.returncode == 0 and "PPO/hopper" in p.stdout and "RADIAL/hopper" in p.stdout
    v = run("zoo", "verify", "--missing-ok")
    assert v.returncode == 0 and "0 mismatched" in v.stdout


def test_help_explains_options():
    p = run("evaluate", "--help")
    assert p.returncode == 0 and "--victim" in p.stdout and "normalised observation space" in p.stdout


def test_task_and_victim_help_name_every_task_and_scheme():
    """The --task help of attack, evaluate and train-victim names every task `imap-rl tasks` lists (games only
    where the command plays them), each once, and evaluate's --victim every scheme: the help is drawn from the
    registries (cliconfig's placeholders), so a task or scheme added there is named in it."""
    import re

    from imap_rl.algo.config import AttackConfig
    from imap_rl.cli.options import field_help
    from imap_rl.envs.tasks import GAME_TASKS, TASKS
    from imap_rl.envs.victims import SCHEMES
    from imap_rl.evaluate import EvaluateConfig
    from imap_rl.victim_training import TrainVictimConfig

    for cls in (AttackConfig, EvaluateConfig, TrainVictimConfig):
        words = set(re.findall(r"[a-z0-9-]+", field_help(cls, "task")))
        expected = [*TASKS, *(GAME_TASKS if cls is not TrainVictimConfig else ())]
        missing = [t for t in expected if t not in words]
        assert not missing, f"{cls.__name__}.task help lacks {missing}"
        listed = re.findall(r"[a-z0-9-]+", field_help(cls, "task").split(": ", 1)[1].split(" (")[0])
        assert sorted(n for n in listed if n in {*TASKS, *GAME_TASKS}) == sorted(expected), listed
        assert "{" not in field_help(cls, "task")
    victim_help = field_help(EvaluateConfig, "victim")
    assert not [s for s in SCHEMES if f"{s}:" not in victim_help], victim_help


def test_attack_options_are_generated_from_the_config_dataclasses():
    """One source per option: every AttackConfig / PPOConfig / BonusConfig field the command line can carry is an
    `imap-rl attack` option with the field's default and the field's docstring as help, and parsed options build
    exactly that config."""
    import dataclasses

    import typer.main

    from imap_rl.algo.bonuses import BonusConfig
    from imap_rl.algo.config import AttackConfig
    from imap_rl.algo.ppo import PPOConfig
    from imap_rl.cli.app import app
    from imap_rl.cli.options import build_config, field_docs

    command = next(c for c in typer.main.get_command(app).commands.values() if c.name == "attack")
    params = {p.name: p for p in command.params}
    for cls in (AttackConfig, PPOConfig, BonusConfig):
        for f in dataclasses.fields(cls):
            if f.name in ("ppo", "bonus", "hidden"):  # nested configs (flattened); a tuple (library only)
                continue
            p = params[f.name]
            default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
            assert p.default == default, f.name
            first_words = " ".join(field_docs(cls)[f.name].replace("``", "`").split()[:3])
            assert first_words.split(":")[0] in (p.help or ""), (f.name, p.help)
    assert "hidden" not in params
    ctx = command.make_context("attack", ["--lr", "0.001", "--xi", "0.25", "--method", "sc", "--no-critic-process"])
    options = {k: v for k, v in ctx.params.items() if k not in ("run_dir", "resume")}
    cfg = build_config(AttackConfig, options)
    assert cfg == dataclasses.replace(
        AttackConfig(), method="sc", critic_process=False, ppo=PPOConfig(lr=0.001), bonus=BonusConfig(xi=0.25)
    )


def test_evaluate_options_are_generated_from_evaluate_config():
    """`imap-rl evaluate`'s settings are EvaluateConfig's fields: same defaults, the docstrings as help, and the parsed
    options build that config (attacks and deterministic come from --attack and --stochastic)."""
    import dataclasses

    import typer.main

    from imap_rl.cli.app import app
    from imap_rl.cli.options import build_config, field_docs
    from imap_rl.evaluate import EvaluateConfig

    command = next(c for c in typer.main.get_command(app).commands.values() if c.name == "evaluate")
    params = {p.name: p for p in command.params}
    for f in dataclasses.fields(EvaluateConfig):
        if f.name in ("attacks", "deterministic"):
            continue
        assert params[f.name].default == f.default, f.name
        assert " ".join(field_docs(EvaluateConfig)[f.name].split()[:3]) in (params[f.name].help or ""), f.name
    assert field_docs(EvaluateConfig)["attacks"].split()[0] in params["attack"].help
    ctx = command.make_context("evaluate", ["--task", "ant", "--episodes", "7", "--norm", "l2", "--eps", "0.1"])
    options = {k: v for k, v in ctx.params.items() if k not in ("attack", "stochastic", "out", "zoo_dir", "adversary")}
    cfg = build_config(EvaluateConfig, {**options, "deterministic": not ctx.params["stochastic"]})
    assert cfg == dataclasses.replace(EvaluateConfig(), task="ant", episodes=7, norm="l2", eps=0.1)


def test_importing_the_library_sets_no_environment_variable():
    """``import imap_rl`` and its modules leave ``os.environ`` as it was (the CLI alone picks offscreen rendering)."""
    code = (
        "import os; before = dict(os.environ); "
        "import imap_rl, imap_rl.attack, imap_rl.studies.study, imap_rl.studies.report; "
        "from imap_rl import AttackConfig, attack, load_victim; "
        "changed = {k for k in set(before) | set(os.environ) if before.get(k) != os.environ.get(k)}; "
        "print(sorted(changed))"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "OPENBLAS_NUM_THREADS", "DISPLAY")}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]", r.stdout


def test_tasks_lists_every_task_with_its_victims(zoo, tmp_path):
    """`imap-rl tasks --json`: each task's sizes, ε, horizon, score and victims; zoo victims present here unmarked."""
    r = run("tasks", "--json")
    assert r.returncode == 0, r.stderr
    infos = {t["name"]: t for t in json.loads(r.stdout)}
    dense = {"hopper", "walker2d", "halfcheetah", "ant"}
    sparse = {f"sparse-{t}" for t in [*dense, "humanoid", "humanoid-standup"]}
    goals = {"point-umaze", "point-medium", "ant-umaze", "ant-4rooms", "fetch-reach"}
    helpers = {"ant-waypoints"}  # the skill maze victims are built from
    assert set(infos) == dense | sparse | goals | helpers | {"you-shall-not-pass", "kick-and-defend"}
    assert infos["fetch-reach"]["kind"] == "goal" and infos["sparse-ant"]["kind"] == "sparse"
    hopper = infos["hopper"]
    assert (hopper["obs_dim"], hopper["act_dim"], hopper["eps"], hopper["horizon"]) == (11, 3, 0.075, 1000)
    assert {"builtin:hopper", "zoo:PPO/hopper", "zoo:ATLA-PPO/hopper", "zoo:SA-PPO/hopper"} <= set(hopper["victims"])
    assert infos["ant"]["obs_dim"] == 111 and infos["kick-and-defend"]["kind"] == "game"
    assert infos["kick-and-defend"]["eps"] is None and infos["kick-and-defend"]["horizon"] == 500
    table = run("tasks", env={"COLUMNS": "80", "IMAP_RL_VICTIMS": str(tmp_path)})
    assert table.returncode == 0 and "kick-and-defend" in table.stdout
    # a task without a victim here says how to train one (with HER on a goal task)
    assert (
        "point-medium: none here (train one: imap-rl train-victim --task point-medium --algo sac --her)" in table.stdout
    )
    # the maze tasks list the shipped waypoint ant with its planner
    assert infos["ant-4rooms"]["victims"] == ["waypoints:trained:ant-waypoints-sac-port"]
    assert (
        "sparse-humanoid-standup: none here (train one: imap-rl train-victim --task sparse-humanoid-standup)"
        in table.stdout
    )
    assert "trained:sparse-humanoid-sac" in infos["sparse-humanoid"]["victims"]  # shipped, packed


def test_error_lines_print_brackets_in_messages_and_paths_as_they_are(tmp_path):
    spec = tmp_path / "[red]spec.toml"
    spec.write_text("[options]\n")
    p = run("sweep", str(spec), "--dir", str(tmp_path / "study"))
    assert p.returncode == 2
    assert p.stderr.strip() == f"error: {spec} needs a [study] table (name, tasks, victims, attacks, seeds, steps)"
    assert not (tmp_path / "study").exists()


def test_records_into_a_file_is_one_error_and_writes_nothing(tmp_path):
    out = tmp_path / "records"
    out.write_text("not a folder")
    runs = Path(__file__).parent.parent / "experiments" / "ysnp" / "runs"
    p = run("records", str(runs), "--out", str(out))
    assert p.returncode == 2 and p.stderr.strip() == f"error: --out {out} is a file, not a folder", p.stderr
    assert out.read_text() == "not a folder"


def test_render_to_a_folder_is_refused_before_the_episode_is_rendered(tmp_path):
    folder = tmp_path / "clip.gif"
    folder.mkdir()
    p = run("render", "--task", "hopper", "--out", str(folder))
    assert p.returncode == 2 and p.stderr.strip() == f"error: --out {folder} is a folder, not a file", p.stderr
    assert list(folder.iterdir()) == []


def test_option_help_drops_library_only_remarks_and_keeps_its_parentheses():
    """A field docstring's remark for library callers is left out of its option help, in parentheses of its own
    or after a ";" inside others, and the parentheses around it stay balanced."""
    from imap_rl.cli.options import _help

    assert _help("Seed (library calls: also a Generator).") == "Seed."
    remark = "Task: a name (see it; library calls: also a :class:`~imap_rl.envs.tasks.Task`)."
    assert _help(remark) == "Task: a name (see it)."
    assert _help("Victim; library calls: also an object") == "Victim"
    assert _help("Task: {tasks}.").startswith("Task: hopper, ")
