"""``imap-rl train-victim``: train a victim with Stable-Baselines3, measure it, register it by name.

The training is plain SB3 (``PPO`` or ``SAC`` with ``MlpPolicy`` and their library defaults, the
env wrapped in ``Monitor`` and ``VecNormalize``, of the rewards too unless ``--no-norm-reward``): imap-rl
adds no layer to the training loop, only the task's environment, a progress line, a measured card and a
registry entry. ``--her`` (SAC on a goal-conditioned task) trains ``MultiInputPolicy`` on the dict observations with a
``HerReplayBuffer`` (future strategy, 4 sampled goals) and the settings in :data:`HER_SETTINGS`. A victim is trained
on its task's environment and that environment's own reward (a sparse task's goal is applied by the
threat, not by its env: a sparse task's victim trains on the dense reward, with the sparse task's
500-step limit, and serves the dense task too) and is measured on the task it was asked for: success
over 200 deterministic episodes on a success task, the return elsewhere. ``--init trained:NAME`` starts
from another trained victim instead of fresh networks (its policy and critic weights, SAC's entropy
coefficient and its VecNormalize statistics; a fresh replay buffer and optimiser): a maze victim from one of
a smaller maze, say. The card's ``init`` names it with its steps and sha256.

Nothing is registered until training and measurement have finished: the files are written into a
hidden folder beside the registry entry (``.<name>.partial``) and renamed into place at the end. Long
trainings are resumable: every ``--checkpoint-every`` steps the model, its VecNormalize statistics and
(SAC) its replay buffer are saved there under new names, then ``progress.json`` — steps done, wall time,
the settings and the files' sha256 — is replaced, then the older files are removed, so a kill at any
moment leaves one complete checkpoint. The same command again resumes from it: the settings must be
the same (``--steps`` may change: a training may be cut short down to its checkpoint's steps, or extended
where SAC's replay buffer holds the longer training whole), and each file must match its sha256 (only
files this training wrote are ever deserialised, by SB3's own loaders).
"""

from __future__ import annotations

import json
import shutil
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from ...errors import ImapError, check_field_types, check_range
from ...io import atomic_write_json, check_writable, exclusive_lock
from .trained import CARD, CARD_FORMAT, MODEL, VECNORM, registry_dir, sha256

ALGOS: tuple[str, ...] = ("ppo", "sac")
#: SB3's default replay buffer size (SAC).
SB3_BUFFER_SIZE = 1_000_000
#: SAC settings of ``--her`` (goal-conditioned tasks): SB3's defaults otherwise.
HER_SETTINGS: dict[str, Any] = {
    "learning_rate": 1e-3,
    "batch_size": 256,
    "gamma": 0.95,
    "learning_starts": 1000,
    "policy_kwargs": {"net_arch": [64, 64], "n_critics": 1},
}


@dataclass
class TrainVictimConfig:
    """Settings of ``imap-rl train-victim`` (the CLI's defaults come from here)."""

    task: str = "hopper"
    """Task to train for, a name of the task registry: {single_agent_tasks} (a sparse task trains on the dense
    task it is a goal over; on a goal-conditioned task --her adds hindsight relabelling; imap-rl tasks lists
    them)."""
    algo: str = "ppo"
    """Stable-Baselines3 algorithm: ppo or sac (MlpPolicy, SB3's default hyperparameters)."""
    steps: int = 1_000_000
    """Environment steps of training."""
    seed: int = 0
    """Seed of SB3 and of the training environments."""
    envs: int = 1
    """Training environments (SB3's DummyVecEnv)."""
    her: bool = False
    """Hindsight experience replay (SAC on goal-conditioned tasks only)."""
    gamma: float | None = None
    """Discount factor (default: SB3's 0.99; with --her 0.95, rl-zoo's FetchReach setting)."""
    net: str = ""
    """Hidden layer sizes of the policy and value networks, comma-separated, e.g. 256,256 (default: SB3's; with
    --her 64,64, rl-zoo's FetchReach setting)."""
    critics: int = 0
    """SAC's Q-networks (0: SB3's 2, double Q; with --her 1, rl-zoo's FetchReach setting)."""
    lr: float = 0.0
    """Learning rate (0: SB3's 3e-4; with --her 1e-3, rl-zoo's FetchReach setting)."""
    ent_coef: str = ""
    """SAC's entropy coefficient as SB3 takes it: auto (learnt, from 1), auto_X (learnt, from X) or a fixed
    number (default: SB3's auto)."""
    tau: float = 0.0
    """SAC's target-network update rate (0: SB3's 0.005)."""
    action_noise: float = 0.0
    """SAC: standard deviation of Gaussian noise added to its actions while it collects, on the [−1, 1] action
    scale (SB3's NormalActionNoise; 0: none, SB3's default)."""
    learning_starts: int = 0
    """SAC: steps of uniform random actions before the first gradient step (0: SB3's 100; with --her 1000)."""
    norm_reward: bool = True
    """Scale the rewards SB3 learns from by VecNormalize's running return statistics (--no-norm-reward: the
    env's rewards as they are). Never with --her, whose rewards are the env's sparse −1/0."""
    name: str = ""
    """Registry name (default: <task>-<algo>-s<seed>); --victim trained:NAME finds it."""
    eval_episodes: int = 200
    """Deterministic no-attack episodes measured for the card."""
    checkpoint_every: int = 100_000
    """Steps between checkpoints of the training (0: none); the same command again resumes from the last."""
    init: str = ""
    """Start from the networks and observation statistics of a victim trained here (trained:NAME, with the same
    --algo, --her, --net and --critics and observations of the same shape), e.g. ant-4rooms from
    trained:ant-umaze-sac-her; the card records it. Default: fresh networks."""
    torch_threads: int = 1
    """Torch intra-op threads. 1 is fastest here: beside busy cores SB3's SAC trained 8-10x faster with 1 than
    with torch's default 2 (docs/performance.md). Not a setting of the victim: a resume may change it."""

    def validate(self) -> None:
        from ..tasks import resolve_task

        check_field_types(self)
        if self.algo not in ALGOS:
            raise ImapError(f"unknown --algo '{self.algo}'; choose from {', '.join(ALGOS)}")
        task = resolve_task(self.task)
        if task.is_game:
            raise ImapError(f"train-victim trains single-agent victims; {self.task} is a two-player game")
        check_range("--steps", self.steps, 1, integer=True)
        check_range("--seed", self.seed, 0, integer=True)
        check_range("--envs", self.envs, 1, integer=True)
        check_range("--eval-episodes", self.eval_episodes, 1, integer=True)
        check_range("--checkpoint-every", self.checkpoint_every, 0, integer=True)
        check_range("--torch-threads", self.torch_threads, 1, integer=True)
        if self.gamma is not None:
            check_range("--gamma", self.gamma, 0.0, 1.0, low_open=True)
        check_range("--critics", self.critics, 0, integer=True)
        check_range("--lr", self.lr, 0.0)
        if self.critics and self.algo != "sac":
            raise ImapError("--critics sets SAC's Q-networks: add --algo sac")
        check_range("--tau", self.tau, 0.0, 1.0)
        check_range("--action-noise", self.action_noise, 0.0)
        check_range("--learning-starts", self.learning_starts, 0, integer=True)
        sac_only = (
            ("--ent-coef", self.ent_coef),
            ("--tau", self.tau),
            ("--action-noise", self.action_noise),
            ("--learning-starts", self.learning_starts),
        )
        for flag, value in sac_only:
            if value and self.algo != "sac":
                raise ImapError(f"{flag} is a setting of SAC: add --algo sac")
        self.entropy_coefficient  # noqa: B018 — raises on a malformed --ent-coef
        self.hidden_sizes  # noqa: B018 — raises on a malformed --net
        from ..tasks import GoalTask

        if self.her and not isinstance(task, GoalTask):
            raise ImapError(f"--her needs a goal-conditioned task (dict observations); {self.task} has flat ones")
        if self.her and self.algo != "sac":
            raise ImapError("--her trains with SAC: add --algo sac")
        try:
            import stable_baselines3  # noqa: F401
        except ImportError:
            raise ImapError("train-victim needs Stable-Baselines3: pip install 'imap-rl[sb3]'") from None
        if self.init:
            self.init_victim()  # noqa: B018 — raises on an unknown or unfitting --init
        name = self.registry_name
        if not name or "/" in name or name.startswith(".") or any(c.isspace() for c in name):
            raise ImapError(f"--name must be a plain name (no '/', spaces or leading '.'), got {name!r}")

    @property
    def discount(self) -> float:
        """The discount factor used: ``gamma``, else the algorithm's default (HER's: :data:`HER_SETTINGS`)."""
        if self.gamma is not None:
            return self.gamma
        return float(HER_SETTINGS["gamma"]) if self.her else 0.99

    @property
    def entropy_coefficient(self) -> str | float | None:
        """``ent_coef`` as SB3 takes it (None: SB3's default)."""
        if not self.ent_coef:
            return None
        text = self.ent_coef.removeprefix("auto_")
        if text == "auto":
            return "auto"
        try:
            value = float(text)
        except ValueError:
            value = float("nan")
        if not value > 0 or value == float("inf"):
            raise ImapError(f"--ent-coef takes auto, auto_X or a number X, with X > 0; got {self.ent_coef!r}")
        return self.ent_coef if self.ent_coef.startswith("auto_") else value

    @property
    def hidden_sizes(self) -> list[int] | None:
        """``net`` as layer sizes (None: the algorithm's default)."""
        if not self.net:
            return None
        try:
            sizes = [int(x) for x in self.net.split(",")]
        except ValueError:
            sizes = []
        if not sizes or any(n < 1 for n in sizes):
            raise ImapError(f"--net must be comma-separated positive layer sizes, e.g. 256,256; got {self.net!r}")
        return sizes

    def init_victim(self) -> tuple[Path, dict[str, Any]]:
        """The folder and card of ``init`` (sha256-verified), once its algorithm and --her match this training's."""
        from .trained import verified

        if not self.init.startswith("trained:") or self.init == "trained:":
            raise ImapError(f"--init takes trained:NAME, a victim train-victim made; got {self.init!r}")
        folder, card = verified(self.init.removeprefix("trained:"))
        if card.get("packed"):
            raise ImapError(
                f"--init {self.init} is a packed victim (its acting network only, no critics or optimiser "
                "states); start from the full victim train-victim registered"
            )
        theirs = card.get("config", {})
        if card.get("algo") != self.algo or bool(theirs.get("her")) != self.her:
            how = f"{card.get('algo')}{' with --her' if theirs.get('her') else ''}"
            mine = f"{self.algo}{' with --her' if self.her else ''}"
            raise ImapError(f"--init {self.init} was trained with {how}; this training is {mine}")
        return folder, card

    @property
    def registry_name(self) -> str:
        from ...rundir import slug

        return self.name or f"{slug(self.task)}-{self.algo}-s{self.seed}"


@dataclass(frozen=True)
class VictimCard:
    """What ``train-victim`` returns (and writes as ``card.json``)."""

    name: str
    folder: Path
    card: dict[str, Any]

    @property
    def spec(self) -> str:
        return f"trained:{self.name}"


ProgressFn = Callable[[int, int, float], None]
"""(steps done, total steps, mean return of the last episodes) → None."""


def make_sb3_model(cfg: TrainVictimConfig, venv: Any) -> Any:
    """The SB3 model ``train-victim`` trains (also what the throughput benchmark compares with)."""
    import stable_baselines3 as sb3

    lr = {"learning_rate": cfg.lr} if cfg.lr else {}
    # SAC's replay buffer holds every step of a training shorter than SB3's default size (1M) either way; sized
    # to the training, its checkpoints are smaller (SB3 pickles the whole array) and the training is the same
    buffer = {"buffer_size": min(SB3_BUFFER_SIZE, cfg.steps + 2 * cfg.envs)}
    policy = {  # --net and --critics, over the defaults (SB3's, or HER_SETTINGS' with --her)
        **({"net_arch": cfg.hidden_sizes} if cfg.hidden_sizes else {}),
        **({"n_critics": cfg.critics} if cfg.critics else {}),
    }
    sac = {  # the SAC options given, over the defaults (SB3's, or HER_SETTINGS' with --her)
        **buffer,
        **({"ent_coef": cfg.entropy_coefficient} if cfg.ent_coef else {}),
        **({"tau": cfg.tau} if cfg.tau else {}),
        **({"learning_starts": cfg.learning_starts} if cfg.learning_starts else {}),
        **({"action_noise": _action_noise(cfg.action_noise, venv)} if cfg.action_noise else {}),
    }
    if cfg.her:
        policy_kwargs = {**HER_SETTINGS["policy_kwargs"], **policy}
        return sb3.SAC(
            "MultiInputPolicy",
            venv,
            replay_buffer_class=sb3.HerReplayBuffer,
            replay_buffer_kwargs={"goal_selection_strategy": "future", "n_sampled_goal": 4},
            seed=cfg.seed,
            device="cpu",
            verbose=0,
            **{**HER_SETTINGS, "gamma": cfg.discount, "policy_kwargs": policy_kwargs, **lr, **sac},
        )
    algo = {"ppo": sb3.PPO, "sac": sb3.SAC}[cfg.algo]
    extra = {**lr, **({"policy_kwargs": policy} if policy else {}), **(sac if cfg.algo == "sac" else {})}
    return algo("MlpPolicy", venv, gamma=cfg.discount, seed=cfg.seed, device="cpu", verbose=0, **extra)


def _action_noise(sigma: float, venv: Any) -> Any:
    import numpy as np
    from stable_baselines3.common.noise import NormalActionNoise

    n = int(np.prod(venv.action_space.shape))
    return NormalActionNoise(mean=np.zeros(n), sigma=np.full(n, sigma))


def make_training_env(cfg: TrainVictimConfig) -> Any:
    """``cfg.envs`` Monitor-wrapped environments of the task's victims, under VecNormalize."""
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    from ..tasks import GoalTask, get_task

    task = get_task(cfg.task)
    if isinstance(task, GoalTask) and cfg.her:  # dict observations, the env's own sparse reward
        venv = make_vec_env(task.make_her_env, n_envs=cfg.envs, seed=cfg.seed)
        return VecNormalize(venv, gamma=cfg.discount, norm_reward=False)
    # the env's own (dense) reward; a sparse task's goal lives in the threat, not in its env
    venv = make_vec_env(task.make_env, n_envs=cfg.envs, seed=cfg.seed)
    return VecNormalize(venv, gamma=cfg.discount, norm_reward=cfg.norm_reward)


PROGRESS = "progress.json"


def _progress_callback(
    total: int, progress: ProgressFn | None, checkpoint: Callable[[Any], None] | None = None, every: int = 0
) -> Any:
    from stable_baselines3.common.callbacks import BaseCallback

    class Progress(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.returns: list[float] = []
            self.last = 0
            self.last_checkpoint = -1

        def _on_step(self) -> bool:
            for info in self.locals.get("infos", ()):
                if "episode" in info:
                    self.returns = [*self.returns[-19:], float(info["episode"]["r"])]
            if progress is not None and (self.num_timesteps - self.last >= max(1, total // 100)):
                self.last = self.num_timesteps
                progress(min(self.num_timesteps, total), total, self.mean_return())
            return True

        def _on_training_start(self) -> None:
            self.last_checkpoint = self.num_timesteps

        def _on_rollout_end(self) -> None:
            # between rollouts (PPO: a whole rollout buffer; SAC: every step), so a resume continues a whole one
            if checkpoint is None or not every:
                return
            if self.num_timesteps - self.last_checkpoint >= every:
                self.last_checkpoint = self.num_timesteps
                checkpoint(self.model)

        def mean_return(self) -> float:
            return sum(self.returns) / len(self.returns) if self.returns else float("nan")

    return Progress()


def train_victim(cfg: TrainVictimConfig, progress: ProgressFn | None = None, command: str | None = None) -> VictimCard:
    """Train, measure and register a victim (see the module doc); returns its card. One process at a time trains
    a given name (a second fails at once, naming the first)."""
    cfg.validate()
    name = cfg.registry_name
    root = registry_dir()
    final = root / name
    if final.exists():
        raise ImapError(f"a trained victim named {name} exists ({final}); choose another --name or remove it")
    check_writable(root, "victim registry", folder=True)
    with exclusive_lock(root / f".{name}.lock", f"the training of trained victim {name}"):
        return _train(cfg, progress, command, root, final)


def _train(
    cfg: TrainVictimConfig, progress: ProgressFn | None, command: str | None, root: Path, final: Path
) -> VictimCard:
    import torch

    from ...evaluate import EvaluateConfig, evaluate, versions

    name = cfg.registry_name
    staging = root / f".{name}.partial"
    previous = _read_progress(staging, cfg)  # refuses a partial training with other settings
    torch.set_num_threads(cfg.torch_threads)
    if previous is None:
        shutil.rmtree(staging, ignore_errors=True)
    staging.mkdir(parents=True, exist_ok=True)
    try:
        venv = make_training_env(cfg)
        if previous is None:
            model, done, spent = make_sb3_model(cfg, venv), 0, 0.0
            init = warm_start(cfg, model, venv) if cfg.init else None
        else:
            model, venv = _resume(cfg, staging, previous, venv)
            done, spent, init = int(previous["steps"]), float(previous["training_seconds"]), previous.get("init")
        t0 = time.perf_counter()

        def checkpoint(m: Any) -> None:
            _save_checkpoint(cfg, staging, m, spent + time.perf_counter() - t0, init)

        callback = _progress_callback(cfg.steps, progress, checkpoint, cfg.checkpoint_every)
        if progress is not None:
            progress(done, cfg.steps, float("nan"))  # where this run starts (a resume: at its checkpoint)
        if done < cfg.steps:
            model.learn(total_timesteps=cfg.steps - done, callback=callback, reset_num_timesteps=previous is None)
        wall = spent + time.perf_counter() - t0
        if progress is not None:
            progress(cfg.steps, cfg.steps, callback.mean_return())
        model.save(staging / MODEL)
        venv.save(str(staging / VECNORM))
        venv.close()
        result = evaluate(
            EvaluateConfig(
                task=cfg.task,
                victim=f"sb3:{staging / MODEL}+{staging / VECNORM}",
                attacks=("none",),
                episodes=cfg.eval_episodes,
                envs=min(16, cfg.eval_episodes),
            )
        )
        summary = result["results"]["none"]["summary"]
        measured = {"episodes": summary["episodes"], "return": summary["mean"], "return_std": summary["std"]}
        if "success" in summary:
            measured |= {"success": summary["success"], "success_ci95": summary["success_ci95"]}
        card = {
            "format": CARD_FORMAT,
            "version": 1,
            "name": name,
            "task": cfg.task,
            "victim_task": _victim_task(cfg.task),
            "algo": cfg.algo,
            "steps": cfg.steps,
            "seed": cfg.seed,
            "gamma": cfg.discount,
            "config": asdict(cfg),
            **({"init": init} if init else {}),
            "training_env": _training_env(cfg),
            "command": command
            or f"imap-rl train-victim --task {cfg.task} --algo {cfg.algo} --steps {cfg.steps} --seed {cfg.seed}",
            "training_seconds": wall,
            "training_steps_per_second": cfg.steps / wall,
            "measured": measured,
            "versions": {**versions(), **_training_versions()},
            "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "sha256": {MODEL: sha256(staging / MODEL), VECNORM: sha256(staging / VECNORM)},
        }
        atomic_write_json(staging / CARD, card)
        for leftover in [*staging.glob("checkpoint-*"), staging / PROGRESS]:
            leftover.unlink(missing_ok=True)
        staging.rename(final)
    except BaseException:
        if not (staging / PROGRESS).exists():  # nothing to resume from: leave nothing behind
            shutil.rmtree(staging, ignore_errors=True)
        raise
    return VictimCard(name, final, card)


def _checkpoint_files(step: int, off_policy: bool) -> dict[str, str]:
    names = {"model": f"checkpoint-{step}-model.zip", "vecnormalize": f"checkpoint-{step}-vecnormalize.pkl"}
    return names | ({"replay_buffer": f"checkpoint-{step}-replay.pkl"} if off_policy else {})


def _save_checkpoint(
    cfg: TrainVictimConfig, staging: Path, model: Any, seconds: float, init: dict[str, Any] | None = None
) -> None:
    """New files first, then ``progress.json`` naming them (atomically), then the older files go."""
    step = int(model.num_timesteps)
    files = _checkpoint_files(step, hasattr(model, "replay_buffer"))
    model.save(staging / files["model"])
    model.get_vec_normalize_env().save(str(staging / files["vecnormalize"]))
    if "replay_buffer" in files:
        model.save_replay_buffer(staging / files["replay_buffer"])
    record = {
        "config": asdict(cfg),
        "steps": step,
        "training_seconds": seconds,
        "files": files,
        "sha256": {k: sha256(staging / v) for k, v in files.items()},
        **({"init": init} if init else {}),
    }
    atomic_write_json(staging / PROGRESS, record)
    keep = set(files.values())
    for old in staging.glob("checkpoint-*"):
        if old.name not in keep:
            old.unlink(missing_ok=True)


RUN_ONLY = ("torch_threads", "steps")
"""Fields of :class:`TrainVictimConfig` a resume may change: how a training runs, and how long (``steps``: a
training may be extended, or cut short down to its checkpoint's steps; SB3's default schedules are constant)."""


def _settings(config: dict[str, Any]) -> dict[str, Any]:
    """The settings a resume must share, a field a checkpoint's config predates taking its default."""
    return {k: v for k, v in {**asdict(TrainVictimConfig()), **config}.items() if k not in RUN_ONLY}


def _read_progress(staging: Path, cfg: TrainVictimConfig) -> dict[str, Any] | None:
    """The last checkpoint of a partial training of ``cfg`` (None: none to resume); other settings are refused."""
    path = staging / PROGRESS
    if not path.is_file():
        return None
    try:
        record = json.loads(path.read_text())
        same = _settings(record["config"]) == _settings(asdict(cfg))
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ImapError(f"{path} is unreadable ({exc}); remove {staging} to start afresh") from None
    if not same:
        raise ImapError(
            f"a partial training of {cfg.registry_name} with other settings is in {staging} "
            f"({record['config']}); run it with those settings to resume, or remove the folder"
        )
    for key, file in record["files"].items():
        p = staging / file
        if not p.is_file() or sha256(p) != record["sha256"][key]:
            raise ImapError(f"{p} does not match {path}; refusing to resume from it (remove {staging})")
    if cfg.steps < int(record["steps"]):
        raise ImapError(
            f"--steps {cfg.steps} is below the {record['steps']} steps of the checkpoint in {staging}; "
            f"ask for {record['steps']} or more to resume from it"
        )
    return dict(record)


def _resume(cfg: TrainVictimConfig, staging: Path, record: dict[str, Any], venv: Any) -> tuple[Any, Any]:
    """The model and VecNormalize of the checkpoint in ``record`` (files this training wrote, sha256-checked)."""
    import stable_baselines3 as sb3
    from stable_baselines3.common.vec_env import VecNormalize

    files = record["files"]
    venv = VecNormalize.load(str(staging / files["vecnormalize"]), venv.venv)
    algo: Any = {"ppo": sb3.PPO, "sac": sb3.SAC}[cfg.algo]
    model = algo.load(staging / files["model"], env=venv, device="cpu")
    if "replay_buffer" in files:
        if model.buffer_size < min(SB3_BUFFER_SIZE, cfg.steps + 2 * cfg.envs):
            raise ImapError(
                f"the replay buffer of the checkpoint in {staging} holds {model.buffer_size} steps (sized to the "
                f"--steps it was started with) and would evict some of {cfg.steps}; resume with --steps "
                f"{model.buffer_size - 2 * cfg.envs} or less, or continue the finished victim with --init"
            )
        model.load_replay_buffer(staging / files["replay_buffer"])
    return model, venv


def warm_start(cfg: TrainVictimConfig, model: Any, venv: Any) -> dict[str, Any]:
    """Copy ``cfg.init``'s networks (SAC: and its entropy coefficient) into the fresh ``model`` and its running
    observation (and return) statistics into ``venv``, the VecNormalize it trains under; returns what the card
    records of it. Read pickle-free (tensors) and restricted-unpickled (statistics) after the sha256 check."""
    import numpy as np
    import torch

    from .sb3 import read_sb3_zip, read_vecnormalize_stats

    folder, card = cfg.init_victim()
    obs, ret = read_vecnormalize_stats(folder / VECNORM)
    ours = venv.obs_rms
    theirs_sizes = {k: v[0].size for k, v in obs.items()} if isinstance(obs, dict) else obs[0].size
    our_sizes = {k: v.mean.size for k, v in ours.items()} if isinstance(ours, dict) else ours.mean.size
    if theirs_sizes != our_sizes:
        raise ImapError(
            f"--init {cfg.init} reads {_observations(theirs_sizes)}; "
            f"{cfg.task}'s victims read {_observations(our_sizes)}"
        )
    pairs = [(ours[k], obs[k]) for k in sorted(obs)] if isinstance(obs, dict) else [(ours, obs)]
    _, state = read_sb3_zip(folder / MODEL)
    try:
        model.policy.load_state_dict(state)
    except RuntimeError as exc:
        first = str(exc).splitlines()[0][:200]
        raise ImapError(
            f"--init {cfg.init}: its networks do not fit this training's (--net, --critics): {first}"
        ) from None
    if isinstance(getattr(model, "log_ent_coef", None), torch.Tensor):  # SAC's learned entropy coefficient
        _, variables = read_sb3_zip(folder / MODEL, "pytorch_variables.pth")
        if "log_ent_coef" in variables:
            with torch.no_grad():
                model.log_ent_coef.copy_(variables["log_ent_coef"])
    for rms, (mean, var, count) in pairs:
        rms.mean, rms.var, rms.count = mean.copy(), var.copy(), count
    if ret is not None and venv.norm_reward:
        venv.ret_rms.mean, venv.ret_rms.var, venv.ret_rms.count = np.copy(ret[0]), np.copy(ret[1]), ret[2]
    return {"victim": cfg.init, "task": card.get("task"), "steps": card.get("steps"), "sha256": card.get("sha256")}


def _observations(sizes: int | dict[str, int]) -> str:
    if isinstance(sizes, dict):
        return "goal-conditioned observations (" + ", ".join(f"{k}: {n}" for k, n in sorted(sizes.items())) + ")"
    return f"plain observations of {sizes} values"


def _victim_task(task: str) -> str:
    from ..tasks import get_task

    return get_task(task).victims_of


def _training_env(cfg: TrainVictimConfig) -> dict[str, Any]:
    """The environment the victim was trained on, for its card: id, kwargs and time limit (a maze under HER
    trains on its continuing form, :meth:`GoalTask.make_her_env`)."""
    from ..tasks import GoalTask, get_task

    task = get_task(cfg.task)
    her = task.her_env_kwargs if isinstance(task, GoalTask) and cfg.her else {}
    return {"id": task.env_id, "kwargs": {**task.env_kwargs, **her}, "max_episode_steps": task.max_episode_steps}


def _training_versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for name in ("stable_baselines3", "gymnasium_robotics"):
        try:
            out[name] = version(name.replace("_", "-"))
        except PackageNotFoundError:
            continue
    return out


def command_line() -> str:
    return " ".join(["imap-rl", *sys.argv[1:]])
