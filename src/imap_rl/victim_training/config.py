"""The settings of ``imap-rl train-victim`` (:class:`TrainVictimConfig`, the CLI's defaults) and the card a
trained victim carries (:class:`VictimCard`)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import MAX_ENVS, MAX_EPISODES, MAX_SEED, MAX_STEPS, MAX_THREADS, ImapError, check_field_types, check_range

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
        from ..envs.tasks import resolve_task

        check_field_types(self)
        if self.algo not in ALGOS:
            raise ImapError(f"unknown --algo '{self.algo}'; choose from {', '.join(ALGOS)}")
        task = resolve_task(self.task)
        if task.is_game:
            raise ImapError(f"train-victim trains single-agent victims; {self.task} is a two-player game")
        check_range("--steps", self.steps, 1, MAX_STEPS, integer=True)
        check_range("--seed", self.seed, 0, MAX_SEED, integer=True)
        check_range("--envs", self.envs, 1, MAX_ENVS, integer=True)
        check_range("--eval-episodes", self.eval_episodes, 1, MAX_EPISODES, integer=True)
        check_range("--checkpoint-every", self.checkpoint_every, 0, MAX_STEPS, integer=True)
        check_range("--torch-threads", self.torch_threads, 1, MAX_THREADS, integer=True)
        if self.gamma is not None:
            check_range("--gamma", self.gamma, 0.0, 1.0, low_open=True)
        check_range("--critics", self.critics, 0, integer=True)
        check_range("--lr", self.lr, 0.0, 1.0)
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
        from ..envs.tasks import GoalTask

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
        from ..envs.victims.trained import verified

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
        from ..rundir import slug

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
