"""Hostile input, generated: configs, option values and corrupted files end in success or one clear error.

Property tests (Hypothesis, bounded examples so that the default suite stays fast) over the config
validation behind every command, the CLI, and the loaders fed truncated, bit-flipped and NaN data.
Never a traceback, never a NaN.
"""

import dataclasses
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from imap_rl.algo.bonuses import BonusConfig
from imap_rl.algo.config import AttackConfig
from imap_rl.algo.ppo import PPOConfig
from imap_rl.errors import ImapError
from imap_rl.evaluate import EvaluateConfig
from imap_rl.rundir import RunDir

SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
numbers = st.one_of(
    st.integers(-(10**12), 10**12),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, 1, -1, 0.0, 1e-300, 1e300]),
)
values = st.one_of(numbers, st.text(max_size=8), st.none(), st.booleans())


def _fields(cls):
    return [f.name for f in dataclasses.fields(cls) if f.name not in ("ppo", "bonus")]


@SETTINGS
@given(
    field=st.sampled_from(_fields(AttackConfig)),
    value=values,
    ppo_field=st.sampled_from(_fields(PPOConfig)),
    ppo_value=numbers,
    bonus_field=st.sampled_from(_fields(BonusConfig)),
    bonus_value=numbers,
)
def test_attack_config_is_valid_or_one_clear_error(field, value, ppo_field, ppo_value, bonus_field, bonus_value):
    try:
        cfg = AttackConfig(
            **{field: value}, ppo=PPOConfig(**{ppo_field: ppo_value}), bonus=BonusConfig(**{bonus_field: bonus_value})
        )
        cfg.validate()
    except ImapError as exc:
        assert str(exc) and "\n" not in str(exc)
        return
    # accepted: every number it holds is finite and in range
    for v in [
        *dataclasses.asdict(cfg).values(),
        *dataclasses.asdict(cfg.ppo).values(),
        *dataclasses.asdict(cfg.bonus).values(),
    ]:
        if isinstance(v, float):
            assert math.isfinite(v)
    assert cfg.steps >= cfg.steps_per_update >= cfg.envs >= 1 and cfg.ppo.lr > 0 and cfg.ppo.epochs >= 1


@SETTINGS
@given(field=st.sampled_from(["episodes", "envs", "seed", "eps", "norm", "sim_threads", "task"]), value=values)
def test_evaluate_config_is_valid_or_one_clear_error(field, value):
    try:
        cfg = EvaluateConfig(**{field: value})
        cfg.validate()
    except ImapError as exc:
        assert str(exc) and "\n" not in str(exc)
        return
    assert cfg.episodes >= 1 and cfg.envs >= 1 and (cfg.eps is None or 0 < cfg.eps <= 10)


OPTIONS = [
    "--eps",
    "--lr",
    "--epochs",
    "--minibatch",
    "--steps",
    "--envs",
    "--steps-per-update",
    "--sc-recent",
    "--pc-capacity",
    "--xi",
    "--eta",
    "--seed",
    "--eval-episodes",
    "--checkpoint-every",
]


@settings(max_examples=12, deadline=None)
@given(
    option=st.sampled_from(OPTIONS),
    value=st.sampled_from(["nan", "inf", "-inf", "-1", "0", "1e9", "1e-300", "abc", "", "3.5", "-0"]),
)
def test_cli_attack_options_error_in_one_line(tmp_path_factory, option, value):
    out = tmp_path_factory.mktemp("cli") / "run"
    # a budget below one update makes every valid value end in a (clear) error before training starts
    args = [option, value] + (["--steps", "1"] if option != "--steps" else ["--steps-per-update", "8192"])
    p = subprocess.run(
        [sys.executable, "-m", "imap_rl", "attack", "--run-dir", str(out), *args],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 2, (args, p.stdout[-500:], p.stderr[-2000:])
    assert "Traceback" not in p.stderr and "nan" not in p.stdout.lower()
    assert not out.exists()


@pytest.fixture(scope="module")
def builtin_bytes():
    from imap_rl.envs.victims.native import builtin_path

    return builtin_path("hopper").read_bytes()


def _corrupt(data: bytes, how: str, where: float, byte: int) -> bytes:
    i = int(where * (len(data) - 1))
    if how == "truncate":
        return data[:i]
    if how == "flip":
        return data[:i] + bytes([data[i] ^ (byte or 1)]) + data[i + 1 :]
    return data[:i] + bytes([byte]) * 64 + data[i + 64 :]  # overwrite a run of bytes


corruptions = dict(how=st.sampled_from(["truncate", "flip", "smear"]), where=st.floats(0, 1), byte=st.integers(0, 255))


def _act_finite_or_error(victim):
    try:
        from imap_rl.envs.victims.base import finite_actions

        x = np.zeros((3, victim.obs_dim), np.float32)
        finite_actions(victim, victim.act(victim.normalize(x)))
    except ImapError:
        pass


@SETTINGS
@given(**corruptions)
def test_corrupted_native_victim_loads_or_errors(tmp_path_factory, builtin_bytes, how, where, byte):
    from imap_rl.envs.victims import load_victim

    f = tmp_path_factory.mktemp("npz") / "v.npz"
    f.write_bytes(_corrupt(builtin_bytes, how, where, byte))
    try:
        victim = load_victim(f"native:{f}")
    except ImapError as exc:
        assert "\n" not in str(exc)
        return
    _act_finite_or_error(victim)


@pytest.mark.parametrize(
    "name", ["mujoco_robust/PPO/model-ppo-hopper.model", "multicomp/YouShallNotPassHumans-v0/agent2_parameters-v1.pkl"]
)
def test_corrupted_zoo_formats_load_or_error(zoo, name):
    """The ATLA (torch zip) and gym_compete (pickle) formats through the restricted unpickler, corrupted."""
    from imap_rl.envs.victims.atla import load_checkpoint, victim_from_checkpoint
    from imap_rl.envs.victims.gym_compete import unpickle_parameters, victim_from_parameters

    data = (Path(zoo) / name).read_bytes()

    @settings(max_examples=25, deadline=None)
    @given(**corruptions)
    def check(how, where, byte):
        try:
            if name.endswith(".model"):
                victim = victim_from_checkpoint(load_checkpoint(_corrupt(data, how, where, byte)), "corrupt")
            else:
                victim = victim_from_parameters(unpickle_parameters(_corrupt(data, how, where, byte)))
        except ImapError as exc:
            assert "\n" not in str(exc)
            return
        _act_finite_or_error(victim)

    check()


@SETTINGS
@given(**corruptions)
def test_corrupted_checkpoint_is_reported(tmp_path_factory, how, where, byte):
    run = RunDir(tmp_path_factory.mktemp("run"))
    run.save_checkpoint({"update": 3, "step": 3072, "actor": {"w": np.arange(50.0)}})
    good = run.checkpoint_path.read_bytes()
    bad = _corrupt(good, how, where, byte)
    run.checkpoint_path.write_bytes(bad)
    try:
        state = run.load_checkpoint()
    except ImapError as exc:
        assert "\n" not in str(exc) and "unreadable" in str(exc) or "not an imap-rl checkpoint" in str(exc)
        return
    assert isinstance(state, dict)  # a flip inside padding can leave a readable file


@SETTINGS
@given(text=st.text(max_size=300))
def test_garbage_metrics_file_is_cut_back_not_fatal(tmp_path_factory, text):
    from imap_rl.algo.trainer import METRIC_FIELDS

    run = RunDir(tmp_path_factory.mktemp("m"))
    run.metrics_path.write_text(text)
    try:
        run.truncate_metrics(5, METRIC_FIELDS)
    except ImapError as exc:
        assert "\n" not in str(exc)
        return
    assert run.metrics_path.read_text().splitlines()[0] == ",".join(METRIC_FIELDS)


def _adversary_file(tmp_path_factory, **changes):
    import io

    import torch

    src = Path(__file__).parent.parent / "experiments" / "dense-zoo" / "runs" / "hopper-zoo-PPO-hopper-pc-2M-s0"
    d = torch.load(src / "adversary.pt", map_location="cpu", weights_only=True)
    d.update(changes)
    buf = io.BytesIO()
    torch.save(d, buf)
    return buf.getvalue()


@pytest.mark.parametrize(
    "change, message",
    [
        ({"version": "1"}, "format version '1'"),
        ({"meta": "{}"}, "damaged imap-rl adversary file \\(KeyError"),
        ({"policy": {}}, "damaged imap-rl adversary file \\(RuntimeError"),
        ({"obs_rms": {"mean": np.zeros(3), "var": np.ones(3), "count": 1.0}}, "damaged"),
        ({"obs_clip": "wide"}, "damaged imap-rl adversary file \\(ValueError"),
    ],
)
def test_an_adversary_file_with_the_wrong_contents_is_one_error_line(tmp_path_factory, change, message):
    import torch

    from imap_rl.algo.adversary import load_adversary

    if "obs_rms" in change:  # torch's weights-only loader takes tensors, not arrays
        change = {"obs_rms": {k: torch.as_tensor(v) for k, v in change["obs_rms"].items()}}
    path = tmp_path_factory.mktemp("adv") / "adversary.pt"
    path.write_bytes(_adversary_file(tmp_path_factory, **change))
    with pytest.raises(ImapError, match=message) as info:
        load_adversary(path)
    assert "\n" not in str(info.value)


@SETTINGS
@given(**corruptions)
def test_a_corrupted_adversary_file_loads_or_is_one_error_line(tmp_path_factory, how, where, byte):
    from imap_rl.algo.adversary import load_adversary

    path = tmp_path_factory.mktemp("adv") / "adversary.pt"
    path.write_bytes(_corrupt(_adversary_file(tmp_path_factory), how, where, byte))
    try:
        adv = load_adversary(path)
    except ImapError as exc:
        assert "\n" not in str(exc) and str(path) in str(exc)
        return
    assert adv.meta["obs_dim"] == 11 and adv.act(np.zeros(11)).shape == (11,)  # a flip inside a weight loads


def test_evaluate_with_an_empty_adversary_file_is_one_error_line(tmp_path):
    (tmp_path / "adversary.pt").write_bytes(b"")
    p = subprocess.run(
        [sys.executable, "-m", "imap_rl", "evaluate", "--adversary", str(tmp_path / "adversary.pt")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 2
    assert p.stderr.strip() == (
        f"error: cannot read adversary file {tmp_path / 'adversary.pt'}: not a file torch loads with weights only"
        " (EOFError)"
    ), p.stderr


# Every field of every command's config, given each of these, validates or raises one clear ImapError: the
# deterministic companion of the property tests above, which sample (field, value) pairs at random.
HOSTILE = [None, "x", True, -1, 0, 10**15, -1.5, float("nan"), float("inf"), [], {}]


def _configs():
    from imap_rl.victim_training import TrainVictimConfig

    def attack(**kw):
        return AttackConfig(**kw)

    def ppo(**kw):
        return AttackConfig(ppo=PPOConfig(**kw))

    def bonus(**kw):
        return AttackConfig(bonus=BonusConfig(**kw))

    return [
        *((attack, f) for f in _fields(AttackConfig)),
        *((ppo, f) for f in _fields(PPOConfig)),
        *((bonus, f) for f in _fields(BonusConfig)),
        *((EvaluateConfig, f) for f in _fields(EvaluateConfig)),
        *((TrainVictimConfig, f) for f in _fields(TrainVictimConfig)),
    ]


@pytest.mark.parametrize(("make", "field"), _configs(), ids=lambda x: x if isinstance(x, str) else x.__name__)
def test_every_config_field_refuses_a_wrong_value_in_one_clear_error(make, field):
    for value in HOSTILE:
        try:
            make(**{field: value}).validate()
        except ImapError as exc:
            assert str(exc) and "\n" not in str(exc), (field, value)
        except Exception as exc:  # noqa: BLE001 - the point: anything but an ImapError is a defect
            pytest.fail(f"{field}={value!r}: {type(exc).__name__}: {exc}")
