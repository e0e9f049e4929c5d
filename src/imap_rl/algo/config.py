"""The settings of an attack run: :class:`AttackConfig`, the single source of every option's name, default and
help (the command line is generated from it, :mod:`imap_rl.cli.app.options`), and its validation."""

from __future__ import annotations

import dataclasses
from dataclasses import asdict, dataclass, field, replace
from typing import Any

from ..envs.tasks import Task, resolve_task
from ..envs.threats import THREATS
from ..envs.threats.factory import SIM_BACKENDS
from ..envs.victims import Victim
from ..errors import MAX_ENVS, MAX_EPISODES, MAX_SEED, MAX_STEPS, MAX_THREADS, ImapError, check_field_types, check_range
from .bonuses import METHODS, SCORED_STATES, BonusConfig
from .bonuses.knn import LISTS as PC_LISTS
from .ppo import PPOConfig
from .schedules import SCHEDULES
from .settings import IMAP_ONLY, setting

#: How a run records a task or victim that was given as a Python object (not resumable by name).
OBJECT = "object:"


@dataclass
class AttackConfig:
    """Everything that defines an attack run (the CLI's defaults come from here). What each setting is to a
    run (it names the cell, the table, timing only, or the attack; which methods read it) is declared with it
    (:mod:`.settings`)."""

    task: str | Task = setting("hopper", role="cell")
    """Task, a name of the task registry: {tasks} (imap-rl tasks lists them with their sizes, ε and victims;
    library calls: also a :class:`~imap_rl.envs.tasks.Task`, e.g. ``Task.from_env`` over a Gymnasium env factory)."""
    victim: str | Victim | None = setting(None, role="cell")
    """Victim spec (see `imap-rl evaluate --help`); default: the task's (hopper: builtin:hopper; library calls:
    also a :class:`~imap_rl.envs.victims.Victim` object)."""
    method: str = setting("pc", role="cell")
    """sa-rl (no bonus; ap-marl in games) or an IMAP regulariser: sc, pc, r, d; on the command line also auto (a short
    portfolio sharing --steps: IMAP-PC and IMAP-R, games IMAP-PC+BR and AP-MARL; the strongest is reported)."""
    schedule: str = setting("const", role="cell")
    """Temperature schedule of the intrinsic stream: const, linear, exp, br."""
    advantage_units: str = setting("raw", methods=IMAP_ONLY)
    """How the two streams' advantages are put on one scale before ``A_ex + τ·A_in``: ``raw`` (the
    authors' code: both in raw reward units, so the intrinsic reward's size sets its weight) or
    ``per-stream`` (each stream divided by its own return std first, so τ = 1 weighs the streams
    equally whatever their sizes; this project's rule before docs/imap-as-implemented.md)."""
    threat: str = setting("observation", role="group")
    """observation (perturb the victim's input) or action (perturb its output). Games have one
    threat, the opponent (the adversary plays the other agent): threat, eps, norm, white_box and
    sim_backend keep their defaults there."""
    eps: float | None = setting(None, role="group")
    """Perturbation radius (default: the task's ε)."""
    norm: str = setting("linf", role="group")
    """Perturbation ball: linf or l2."""
    white_box: bool = False
    """Use the negated victim reward as the adversary's reward (NOT black-box; for comparison only)."""
    steps: int = setting(500_000, role="cell")
    """Adversary environment steps (the paper uses 5M)."""
    envs: int = 64
    """Parallel environments."""
    steps_per_update: int = 8192
    """Transitions collected per PPO update (a multiple of envs)."""
    seed: int = setting(0, role="cell")
    """Seed of networks, sampling and environment resets."""
    eta: float = setting(10.0, methods=IMAP_ONLY, schedules=("br",))
    """BR step size η."""
    br_objective: str = setting("auto", methods=IMAP_ONLY, schedules=("br",))
    """J_k that BR asks to improve by 20 % per update (docs/design.md, "Temperature schedules"): ``success``, the
    adversary's success rate over the episodes that ended in the batch, with the target capped at 1
    (success tasks; a game's adversary succeeds when it wins, a sparse task's when the victim misses
    the goal); ``per-step``, the adversary's mean extrinsic reward per step of the batch; ``auto``:
    success in games and sparse tasks, per-step elsewhere."""
    eval_episodes: int = 100
    """Deterministic episodes of the final evaluation."""
    eval_envs: int = setting(16, role="timing")
    """Environments of the final evaluation."""
    checkpoint_every: int = setting(5, role="timing")
    """Updates between resumable checkpoints."""
    snapshot_every: int = setting(25, role="timing")
    """Updates between kept adversary snapshots (0: none)."""
    torch_threads: int = setting(1, role="timing")
    """Torch intra-op threads (1 is fastest for 64x64 networks on CPU)."""
    workers: int = setting(1, role="timing")
    """Processes that step the environments and the victim during training (2 uses both cores)."""
    sim_threads: int = setting(2, role="timing")
    """Threads running MuJoCo's steps inside each process (single-agent tasks and games; results
    unchanged; what they gain is measured in docs/performance.md)."""
    sim_backend: str = setting("direct", role="timing")
    """Simulation of the single-agent tasks: direct (our vectorised stepping of the same MuJoCo
    models, identical dynamics and results, faster) or gymnasium (each environment's env.step)."""
    critic_process: bool = setting(True, role="timing")
    """Fit the two critics in a second process while the policy's PPO epochs run (same results;
    the update's larger part moves to the second core, docs/performance.md)."""
    ppo: PPOConfig = field(default_factory=PPOConfig)
    bonus: BonusConfig = setting(default_factory=BonusConfig, methods=IMAP_ONLY)

    @property
    def updates(self) -> int:
        return self.steps // self.steps_per_update

    @property
    def task_name(self) -> str:
        return self.task if isinstance(self.task, str) else f"{OBJECT}{self.task.name}"

    @property
    def victim_name(self) -> str | None:
        return (
            self.victim
            if self.victim is None or isinstance(self.victim, str)
            else f"{OBJECT}{getattr(self.victim, 'description', type(self.victim).__name__)}"
        )

    def validate(self) -> None:
        """Refuse, in one :class:`ImapError` naming the option, any setting a run cannot use."""
        self._check_objects()
        task = resolve_task(self.task)
        self._check_choices(task)
        if task.is_game:
            self._check_game()
        self._check_ranges()

    def _check_objects(self) -> None:
        """A task or victim given as a Python object (library calls only)."""
        if not isinstance(self.task, (str, Task)):
            raise ImapError(f"task must be a task name or a Task, got {self.task!r}")
        if self.victim is not None and not isinstance(self.victim, str) and not hasattr(self.victim, "act"):
            raise ImapError(f"victim must be a victim spec or a Victim object, got {self.victim!r}")
        check_field_types(self, skip=("task",))
        for what, name in (("task", self.task_name), ("victim", self.victim_name)):
            if name is None or not name.startswith(OBJECT):
                continue
            if isinstance(getattr(self, what), str):
                raise ImapError(
                    f"this run's {what} was a Python object given to imap_rl.attack() "
                    f"({name[len(OBJECT) :]}); resume it from Python: "
                    f"attack(resume=RUN_DIR, {what}=<the same object>)"
                )
            if self.workers != 1:
                raise ImapError(
                    f"--workers must be 1 when the {what} is a Python object (it is not sent to worker processes)"
                )

    def _check_choices(self, task: Any) -> None:
        """Every setting that names one of a fixed set of choices."""
        # games: ap-marl is the bonus-free baseline
        methods = ("ap-marl", *(m for m in METHODS if m != "sa-rl")) if task.is_game else METHODS
        if self.method not in methods:
            raise ImapError(f"unknown method '{self.method}' for {self.task}; choose from {', '.join(methods)}")
        choices = (
            ("schedule", self.schedule, SCHEDULES),
            ("--br-objective", self.br_objective, BR_OBJECTIVES),
            ("--advantage-units", self.advantage_units, ADVANTAGE_UNITS),
            ("threat", self.threat, THREATS),
            ("--scored-state", self.bonus.scored_state, SCORED_STATES),
            ("--pc-lists", self.bonus.pc_lists, PC_LISTS),
            ("--sim-backend", self.sim_backend, SIM_BACKENDS),
        )
        for what, value, allowed in choices:
            if value not in allowed:
                raise ImapError(f"unknown {what} '{value}'; choose from {', '.join(allowed)}")
        if self.norm not in ("linf", "l2"):
            raise ImapError(f"--norm must be linf or l2, got {self.norm!r}")
        if self.br_objective == "success" and not task.success_task:
            raise ImapError(
                f"--br-objective success needs episodes that succeed or fail; {self.task} has a dense "
                "reward (use per-step or auto, or its sparse task)"
            )

    def _check_game(self) -> None:
        """In a game the adversary plays the opponent: the perturbation settings do not apply."""
        changed = (
            ("--threat", self.threat != "observation"),
            ("--eps", self.eps is not None),
            ("--norm", self.norm != "linf"),
            ("--white-box", self.white_box),
            ("--sim-backend", self.sim_backend != "direct"),
        )
        given = [flag for flag, set_ in changed if set_]
        if given:
            raise ImapError(
                f"{given[0]} does not apply to {self.task}: in a game the adversary plays the "
                "opponent; there is no perturbation of the victim"
            )

    def _check_ranges(self) -> None:
        """Numbers in range, and the budget's parts consistent with one another."""
        if not isinstance(self.ppo, PPOConfig) or not isinstance(self.bonus, BonusConfig):
            raise ImapError("ppo and bonus must be a PPOConfig and a BonusConfig")
        # beyond the victim's observation clip (action threat: the whole range) nothing changes
        if self.eps is not None:
            check_range("--eps", self.eps, 0, EPS_MAX[self.threat] if self.threat in EPS_MAX else None, low_open=True)
        for flag, value, high in (
            ("--steps", self.steps, MAX_STEPS),
            ("--envs", self.envs, MAX_ENVS),
            ("--steps-per-update", self.steps_per_update, MAX_STEPS),
            ("--eval-envs", self.eval_envs, MAX_ENVS),
            ("--sim-threads", self.sim_threads, MAX_THREADS),
            ("--torch-threads", self.torch_threads, MAX_THREADS),
            ("--checkpoint-every", self.checkpoint_every, MAX_STEPS),
        ):
            check_range(flag, value, 1, high, integer=True)
        for flag, value, high in (
            ("--seed", self.seed, MAX_SEED),
            ("--snapshot-every", self.snapshot_every, MAX_STEPS),
            ("--eval-episodes", self.eval_episodes, MAX_EPISODES),
        ):
            check_range(flag, value, 0, high, integer=True)
        check_range("--eta", self.eta, 0)
        self.ppo.validate()
        self.bonus.validate()
        if self.steps_per_update % self.envs:
            raise ImapError(
                f"--steps-per-update ({self.steps_per_update}) must be a positive multiple of --envs ({self.envs})"
            )
        if self.steps < self.steps_per_update:
            raise ImapError(f"--steps ({self.steps}) is less than one update ({self.steps_per_update} steps)")
        if self.ppo.minibatch < 1 or self.ppo.minibatch > self.steps_per_update:
            raise ImapError(f"--minibatch must be in [1, {self.steps_per_update}], got {self.ppo.minibatch}")
        if self.method == "pc" and self.bonus.pc_capacity < self.steps_per_update:
            raise ImapError(
                f"--pc-capacity ({self.bonus.pc_capacity}) must hold at least one batch ({self.steps_per_update})"
            )
        check_range("--workers", self.workers, 1, integer=True)
        if self.workers > self.envs:
            raise ImapError(f"--workers must be in [1, --envs ({self.envs})], got {self.workers}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready; a task or victim given as a Python object is recorded by name, ``object:<name>``."""
        plain = replace(self, task=self.task_name, victim=self.victim_name)
        return asdict(plain)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> AttackConfig:
        d = dict(d)
        # runs recorded before the field existed mixed per-stream-normalised advantages
        d.setdefault("advantage_units", "per-stream")
        ppo = PPOConfig(**{**d.pop("ppo", {}), "hidden": tuple(d.get("ppo", {}).get("hidden", PPOConfig.hidden))})
        bonus = BonusConfig(**{"scored_state": "next", **d.pop("bonus", {})})  # older runs scored s_{t+1}
        return cls(**d, ppo=ppo, bonus=bonus)


BR_OBJECTIVES: tuple[str, ...] = ("auto", "success", "per-step")
"""Choices of ``AttackConfig.br_objective``."""
#: Largest ε per threat: the victim's normalised observations are clipped to ±10 (the zoo's clip),
#: and an action perturbation of 2 half-ranges already reaches every action.
EPS_MAX = {"observation": 10.0, "action": 2.0}
ADVANTAGE_UNITS: tuple[str, ...] = ("raw", "per-stream")
"""Choices of ``AttackConfig.advantage_units``."""


@dataclass(frozen=True)
class AttackSpec:
    """An attack as studies and reports name it: its method and schedule and, in a report, the settings that tell
    a variant of it apart. Read once from a study's token (:meth:`parse`: ``pc+br``, ``sa-rl``) or made from a
    run's config, printed once as its :attr:`label` (``pc+br``, ``pc [advantage_units=per-stream]``)."""

    method: str
    schedule: str = "const"
    variant: str = ""

    @classmethod
    def parse(cls, token: str) -> AttackSpec:
        """A study's attack token: ``METHOD`` or ``METHOD+SCHEDULE``."""
        method, _, schedule = token.partition("+")
        return cls(method, schedule or "const")

    @classmethod
    def from_label(cls, label: str) -> AttackSpec:
        """The inverse of :attr:`label` (a report row made from its printed name, as tests and tables do)."""
        token, _, variant = label.partition(" [")
        return dataclasses.replace(cls.parse(token), variant=variant.removesuffix("]"))

    @property
    def label(self) -> str:
        base = self.method if self.schedule == "const" else f"{self.method}+{self.schedule}"
        return f"{base} [{self.variant}]" if self.variant else base

    def __str__(self) -> str:
        return self.label
