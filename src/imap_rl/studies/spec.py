"""Study specs: a TOML grid of tasks × victims × attacks × seeds × budgets (and extra grids), read and
checked, expanded into cells whose names are a function of the cell alone."""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..algo.config import AttackSpec
from ..errors import ImapError
from ..rundir import slug

_STUDY_KEYS = {"name", "tasks", "victims", "attacks", "seeds", "steps", "reuse", "extra"}
_GRID_KEYS = {"tasks", "victims", "attacks", "seeds", "steps"}
_TOP_KEYS = {"study", "options"}
#: Cell options a study may not set: they name the cell or its directory.
_CELL_FIELDS = {"task", "victim", "method", "schedule", "seed", "steps"}


@dataclass(frozen=True)
class Cell:
    """One attack of a study: its name (= its run directory's name) and full config."""

    name: str
    config: Any  # AttackConfig


def _victims_of(task: str) -> str:
    from ..envs.tasks import resolve_task

    t = resolve_task(task)
    return str(getattr(t, "victims_of", t.name))


@dataclass(frozen=True)
class Grid:
    """Tasks × victims × attacks × budgets × seeds: the cells of a study, or of one of its ``[[study.extra]]``."""

    tasks: tuple[str, ...]
    attacks: tuple[str, ...]
    seeds: tuple[int, ...]
    steps: tuple[int, ...]
    victims: tuple[str, ...] = ()
    """Victim specs; ``{task}`` is replaced by the name of the task whose victims serve the cell's task (its own
    name; a sparse task's dense task, e.g. ``zoo:PPO/{task}`` on ``sparse-hopper`` is ``zoo:PPO/hopper``); empty:
    each task's default victim."""


@dataclass(frozen=True)
class StudySpec:
    """A parsed study spec; :meth:`cells` expands it."""

    name: str
    grid: Grid
    """The study's own cells (``[study]``)."""
    options: dict[str, Any] = field(default_factory=dict)
    reuse: tuple[Path, ...] = ()
    """Folders of finished runs (study folders or record folders, relative to the spec file) from which a
    cell with identical settings is copied instead of trained again."""
    source: str = ""
    """The TOML text the spec was read from."""
    extra: tuple[Grid, ...] = ()
    """More grids of cells in the same study (``[[study.extra]]``): a row's follow-up attacks or seeds."""

    @classmethod
    def from_toml(cls, path: Path | str) -> StudySpec:
        path = Path(path)
        try:
            text = path.read_text()
        except FileNotFoundError:
            raise ImapError(f"study spec {path} does not exist") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise ImapError(f"cannot read study spec {path}: {exc}") from exc
        return cls.from_text(text, str(path), base=path.parent)

    @classmethod
    def from_text(cls, text: str, where: str = "study spec", base: Path | None = None) -> StudySpec:
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ImapError(f"{where} is not valid TOML: {exc}") from exc
        _no_unknown(data, _TOP_KEYS, where)
        study = data.get("study")
        if not isinstance(study, dict):
            raise ImapError(f"{where} needs a [study] table (name, tasks, victims, attacks, seeds, steps)")
        _no_unknown(study, _STUDY_KEYS, f"{where} [study]")
        missing = [k for k in ("name", "tasks", "attacks", "seeds", "steps") if k not in study]
        if missing:
            raise ImapError(f"{where} [study] lacks {', '.join(missing)}")
        options = data.get("options", {})
        if not isinstance(options, dict):
            raise ImapError(f"{where}: [options] must be a table of AttackConfig fields")
        name = study["name"]
        if not isinstance(name, str) or not name or slug(name) != name:
            raise ImapError(f"{where}: study name must be a non-empty file-name-safe string, got {name!r}")
        spec = cls(
            name=name,
            grid=_grid(study, where),
            options=options,
            source=text,
            reuse=tuple((base or Path.cwd()) / r for r in _strings(study, "reuse", where, allow_empty=True))
            if "reuse" in study
            else (),
            extra=_extra_grids(study, where),
        )
        spec.cells()  # every cell's config is valid, or this raises
        return spec

    @property
    def grids(self) -> tuple[Grid, ...]:
        """The study's own grid, then its extra grids."""
        return (self.grid, *self.extra)

    def cells(self) -> list[Cell]:
        """Every cell of the grids, in a fixed order (per grid: task, victim, attack, budget, seed)."""
        from ..algo.config import AttackConfig
        from ..envs.victims import check_spec

        base = _config_from_options(self.options)
        out: list[Cell] = []
        for grid in self.grids:
            for task in grid.tasks:
                victims_of = _victims_of(task)
                for victim in grid.victims or (None,):
                    v = victim.replace("{task}", victims_of) if victim else None
                    if v is not None:
                        try:
                            check_spec(v)
                        except ImapError as exc:
                            raise ImapError(f"study {self.name}: victim {v}: {exc}") from None
                    for token in grid.attacks:
                        spec = AttackSpec.parse(token)
                        for steps in grid.steps:
                            for seed in grid.seeds:
                                cfg: AttackConfig = dataclasses.replace(
                                    base,
                                    task=task,
                                    victim=v,
                                    method=spec.method,
                                    schedule=spec.schedule,
                                    steps=steps,
                                    seed=seed,
                                )
                                cfg.validate()
                                out.append(Cell(cell_name(cfg), cfg))
        if not out:
            raise ImapError(f"study {self.name}: the grid is empty")
        names = [c.name for c in out]
        if len(set(names)) != len(names):
            dup = next(n for n in names if names.count(n) > 1)
            raise ImapError(f"study {self.name}: two cells share the name {dup} (a value repeated in the spec?)")
        return out


def _steps_label(steps: int) -> str:
    for unit, div in (("M", 1_000_000), ("k", 1_000)):
        if steps % div == 0:
            return f"{steps // div}{unit}"
    return str(steps)


def cell_name(cfg: Any) -> str:
    """``<task>-<victim>-<attack>-<steps>-s<seed>``, e.g. ``hopper-zoo-PPO-hopper-pc+br-2M-s0``."""
    victim = slug(cfg.victim_name or "default")
    attack = AttackSpec(cfg.method, cfg.schedule).label
    return f"{slug(cfg.task_name)}-{victim}-{attack}-{_steps_label(cfg.steps)}-s{cfg.seed}"


def _extra_grids(study: dict[str, Any], where: str) -> tuple[Grid, ...]:
    """The ``[[study.extra]]`` tables: tasks and attacks required; victims, seeds and steps default to the study's."""
    extra = study.get("extra", [])
    if not isinstance(extra, list) or not all(isinstance(g, dict) for g in extra):
        raise ImapError(f"{where}: extra must be tables ([[study.extra]]), got {extra!r}")
    grids = []
    for i, g in enumerate(extra, 1):
        at = f"{where} [[study.extra]] #{i}"
        _no_unknown(g, _GRID_KEYS, at)
        missing = [k for k in ("tasks", "attacks") if k not in g]
        if missing:
            raise ImapError(f"{at} lacks {', '.join(missing)}")
        grids.append(_grid({k: study[k] for k in ("victims", "seeds", "steps") if k in study} | g, at))
    return tuple(grids)


def _grid(d: dict[str, Any], where: str) -> Grid:
    """The grid a table names (the study's own, or one of its extras with the study's defaults filled in)."""
    return Grid(
        tasks=_strings(d, "tasks", where),
        attacks=_strings(d, "attacks", where),
        seeds=_ints(d, "seeds", where, minimum=0),
        steps=_ints(d, "steps", where, minimum=1),
        victims=_strings(d, "victims", where, allow_empty=True) if "victims" in d else (),
    )


def _no_unknown(d: dict[str, Any], allowed: set[str], where: str) -> None:
    unknown = sorted(set(d) - allowed)
    if unknown:
        raise ImapError(f"{where}: unknown key '{unknown[0]}'; allowed: {', '.join(sorted(allowed))}")


def _strings(d: dict[str, Any], key: str, where: str, allow_empty: bool = False) -> tuple[str, ...]:
    v = d[key]
    if not isinstance(v, list) or not all(isinstance(x, str) and x for x in v):
        raise ImapError(f"{where}: {key} must be a list of non-empty strings, got {v!r}")
    if not v and not allow_empty:
        raise ImapError(f"{where}: {key} is empty, so the grid is empty")
    return tuple(v)


def _ints(d: dict[str, Any], key: str, where: str, minimum: int) -> tuple[int, ...]:
    v = d[key]
    if not isinstance(v, list) or not all(isinstance(x, int) and not isinstance(x, bool) for x in v):
        raise ImapError(f"{where}: {key} must be a list of integers, got {v!r}")
    if not v:
        raise ImapError(f"{where}: {key} is empty, so the grid is empty")
    bad = [x for x in v if x < minimum]
    if bad:
        what = "budget" if key == "steps" else key[:-1]
        raise ImapError(f"{where}: {what} {bad[0]} must be ≥ {minimum}")
    return tuple(v)


def _config_from_options(options: dict[str, Any]) -> Any:
    """An AttackConfig with ``options`` applied; unknown or cell-defining keys are errors."""
    from ..algo.bonuses import BonusConfig
    from ..algo.config import AttackConfig
    from ..algo.ppo import PPOConfig

    nested = {"ppo": PPOConfig, "bonus": BonusConfig}
    fields = {f.name for f in dataclasses.fields(AttackConfig)}
    kwargs: dict[str, Any] = {}
    for key, value in options.items():
        if key in _CELL_FIELDS:
            raise ImapError(f"[options] {key}: set it in [study] (it defines the cells)")
        if key not in fields:
            raise ImapError(
                f"[options]: unknown key '{key}' (AttackConfig has {', '.join(sorted(fields - _CELL_FIELDS))})"
            )
        if key in nested:
            if not isinstance(value, dict):
                raise ImapError(f"[options.{key}] must be a table")
            sub = {f.name for f in dataclasses.fields(nested[key])}
            bad = sorted(set(value) - sub)
            if bad:
                raise ImapError(f"[options.{key}]: unknown key '{bad[0]}'; allowed: {', '.join(sorted(sub))}")
            if key == "ppo" and "hidden" in value:
                hidden = value["hidden"]
                if not isinstance(hidden, list) or not all(
                    isinstance(h, int) and not isinstance(h, bool) for h in hidden
                ):
                    raise ImapError(
                        f"[options.ppo] hidden must be a list of layer sizes, e.g. [64, 64]; got {hidden!r}"
                    )
                value = {**value, "hidden": tuple(hidden)}
            kwargs[key] = nested[key](**value)
        else:
            kwargs[key] = value
    if kwargs.get("eval_episodes", 1) == 0:
        raise ImapError("[options] eval_episodes = 0: a study's cells are their evaluations; give 1 or more")
    try:
        return AttackConfig(**kwargs)
    except TypeError as exc:
        raise ImapError(f"[options]: {exc}") from exc
