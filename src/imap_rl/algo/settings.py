"""What each setting of an attack is to a run, declared beside the setting (dataclass field metadata).

- ``role``: ``identity`` (the default: runs that differ in it are different attacks, and a report labels them
  apart), ``cell`` (it names the cell, the table's row or column: task, victim, method, schedule, budget,
  seed), ``group`` (it names the table: threat, ε, norm) or ``timing`` (how fast a run goes, never what it
  computes: processes, threads, checkpoints, the evaluation's batch).
- ``methods`` / ``schedules``: the only methods or schedules that read it (SA-RL has no intrinsic stream, the
  BR step size is read by BR alone, …); a run of another method or schedule ignores it.
"""

from __future__ import annotations

import dataclasses
import functools
import typing
from dataclasses import dataclass
from typing import Any, Literal

Role = Literal["identity", "cell", "group", "timing"]

#: The IMAP regularisers: the methods with an intrinsic stream.
IMAP_ONLY: tuple[str, ...] = ("sc", "pc", "r", "d")


@dataclass(frozen=True)
class Setting:
    role: Role = "identity"
    methods: tuple[str, ...] | None = None
    schedules: tuple[str, ...] | None = None

    def read_by(self, method: str, schedule: str) -> bool:
        """Whether a run of ``method`` with ``schedule`` reads this setting."""
        return (self.methods is None or method in self.methods) and (
            self.schedules is None or schedule in self.schedules
        )


def setting(
    default: Any = dataclasses.MISSING,
    *,
    role: Role = "identity",
    methods: tuple[str, ...] | None = None,
    schedules: tuple[str, ...] | None = None,
    default_factory: Any = dataclasses.MISSING,
) -> Any:
    """A dataclass field with its :class:`Setting` (its docstring stays under it, as every field's)."""
    meta = {"setting": Setting(role, methods, schedules)}
    if default_factory is not dataclasses.MISSING:
        return dataclasses.field(default_factory=default_factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


@functools.cache
def settings_of(cls: type, prefix: str = "") -> dict[str, Setting]:
    """Every setting of config class ``cls`` by its dotted name (``bonus.k``), nested configs included; a field
    without declared metadata is an ``identity`` setting read by every method. A nested config's own role and
    methods apply to each of its settings that declares none. (Computed once per class: do not mutate it.)"""
    hints = typing.get_type_hints(cls)
    out: dict[str, Setting] = {}
    for f in dataclasses.fields(cls):
        own = f.metadata.get("setting", Setting())
        if dataclasses.is_dataclass(hints[f.name]):
            for name, s in settings_of(hints[f.name], f"{prefix}{f.name}.").items():
                out[name] = s if s != Setting() else own
        else:
            out[f"{prefix}{f.name}"] = own
    return out
