"""Command-line options generated from the config dataclasses: each option's name, type, default and help
exist once, in the dataclass (its field, its default, the docstring under it).

:func:`dataclass_options` turns the fields of a config (nested configs flattened: ``AttackConfig.ppo.lr``
is ``--lr``) into typer options; :func:`with_options` gives a command function the signature typer reads;
:func:`build_config` turns the parsed values back into the config.
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import inspect
import re
import textwrap
import types
import typing
from collections.abc import Callable
from typing import Any

import typer

_SIMPLE = (bool, int, float, str)


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """The docstring written under each field of dataclass ``cls`` (``""`` where there is none)."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    body = tree.body[0].body  # type: ignore[attr-defined]
    docs: dict[str, str] = {}
    for stmt, nxt in zip(body, [*body[1:], None]):
        if isinstance(stmt, ast.AnnAssign) and isinstance(stmt.target, ast.Name):
            text = ""
            if isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant) and isinstance(nxt.value.value, str):
                text = " ".join(nxt.value.value.split())
            docs[stmt.target.id] = text
    return docs


def field_help(cls: type, name: str) -> str:
    """The option help of field ``name`` of dataclass ``cls`` (its docstring)."""
    return _help(field_docs(cls).get(name, ""))


def catalogue_lists() -> dict[str, str]:
    """What a field docstring's placeholders stand for in its option help: the lists of the task registry and
    of the victim schemes (``{tasks}``, ``{single_agent_tasks}`` without the games, ``{victim_specs}``), drawn
    from the catalogue so that no list of names is written by hand."""
    from ..envs.catalog import task_list, victim_spec_list

    return {"tasks": task_list(), "single_agent_tasks": task_list(games=False), "victim_specs": victim_spec_list()}


_PLACEHOLDER = re.compile(r"\{(tasks|single_agent_tasks|victim_specs)\}")


def _help(text: str) -> str:
    """A field docstring as option help: placeholders filled from the catalogue (:func:`catalogue_lists`),
    reST roles and literals as plain text, library-only remarks dropped."""
    if _PLACEHOLDER.search(text):
        lists = catalogue_lists()
        text = _PLACEHOLDER.sub(lambda m: lists[m.group(1)], text)
    text = re.sub(r":[a-z]+:`~?([^`]+)`", lambda m: m.group(1).rsplit(".", 1)[-1], text)
    text = text.replace("``", "`")
    # a remark in its own parentheses goes with them; one after a ";" ends at the parenthesis that closes around it
    return re.sub(r" ?\(library calls?: [^)]*\)|;? ?library calls?: [^)]*", "", text).strip()


def _cli_type(hint: Any) -> tuple[type, bool] | None:
    """(the option's type, whether it may be None) for a field's type hint; None if the CLI cannot carry it."""
    if hint in _SIMPLE:
        return hint, False
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        args = typing.get_args(hint)
        simple = [a for a in args if a in _SIMPLE]
        if len(simple) == 1:  # str | Task, str | Victim | None, float | None: the CLI passes the simple part
            return simple[0], type(None) in args
    if typing.get_origin(hint) is typing.Literal:
        values = typing.get_args(hint)
        if all(isinstance(v, str) for v in values):
            return str, False
    return None


def _default(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    factory: Any = f.default_factory
    return factory()


def dataclass_options(
    cls: type, *, skip: frozenset[str] = frozenset(), panel: str | None = None, panels: dict[str, str] | None = None
) -> list[inspect.Parameter]:
    """Keyword parameters with typer options, one per field of ``cls`` (nested dataclass fields flattened,
    each nested config in its own help panel from ``panels``); fields in ``skip`` or of types the command line
    cannot carry (tuples) are left out."""
    hints = typing.get_type_hints(cls)
    docs = field_docs(cls)
    params: list[inspect.Parameter] = []
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        hint = hints[f.name]
        if isinstance(hint, type) and dataclasses.is_dataclass(hint):
            params += dataclass_options(hint, skip=skip, panel=(panels or {}).get(f.name, f.name))
            continue
        kind = _cli_type(hint)
        if kind is None:
            continue
        typ, optional = kind
        flag = "--" + f.name.replace("_", "-")
        decls = [f"{flag}/--no-{flag[2:]}"] if typ is bool else []
        option = typer.Option(
            _default(f),
            *decls,
            help=_help(docs.get(f.name, "")),
            rich_help_panel=panel,
            show_default=_default(f) is not None,
        )
        annotation: Any = typ | None if optional else typ
        params.append(inspect.Parameter(f.name, inspect.Parameter.KEYWORD_ONLY, default=option, annotation=annotation))
    return params


def with_options(fn: Callable[..., Any], params: list[inspect.Parameter]) -> Callable[..., Any]:
    """``fn`` (which takes ``**options``) with a signature holding its own parameters and ``params``: typer
    reads the signature, so the generated options appear as if written out."""
    sig = inspect.signature(fn)
    own = [p for p in sig.parameters.values() if p.kind is not inspect.Parameter.VAR_KEYWORD]
    taken = {p.name for p in own}
    clash = [p.name for p in params if p.name in taken]
    if clash:
        raise ValueError(f"{fn.__name__}: options {clash} are declared twice")
    fn.__signature__ = sig.replace(parameters=[*own, *params])  # type: ignore[attr-defined]
    return fn


def build_config(cls: type, values: dict[str, Any]) -> Any:
    """An instance of ``cls`` from flat option values (nested configs from the values of their own fields);
    fields without a value keep their defaults."""
    hints = typing.get_type_hints(cls)
    kwargs: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if dataclasses.is_dataclass(hints[f.name]):
            kwargs[f.name] = build_config(hints[f.name], values)
        elif f.name in values:
            kwargs[f.name] = values[f.name]
    return cls(**kwargs)
