"""Shared fixtures. Tests that need zoo files fail (never skip) when a file is missing."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

import imap_rl.offscreen  # noqa: F401 — the in-process report and render tests draw offscreen, as the CLI does

REPO = Path(__file__).resolve().parents[1]


def zoo_root() -> Path:
    return Path(os.environ.get("IMAP_RL_ZOO") or REPO.parent / "shared" / "zoo")


@pytest.fixture(scope="session")
def zoo() -> Path:
    root = zoo_root()
    if not (root / "mujoco_robust").is_dir():
        pytest.fail(f"zoo directory {root} is missing; set IMAP_RL_ZOO to a copy of the public zoo")
    return root


@pytest.fixture
def zoo_file(zoo: Path):
    def get(rel: str) -> Path:
        p = zoo / rel
        if not p.is_file():
            pytest.fail(f"zoo file {p} is missing")
        return p

    return get


@pytest.fixture(autouse=True)
def _isolated_cache(tmp_path_factory, monkeypatch):
    # never touch the user's real download cache
    monkeypatch.setenv("IMAP_RL_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))


@pytest.fixture
def registry(tmp_path, monkeypatch):
    """An empty victim registry (``$IMAP_RL_VICTIMS``) for ``train-victim`` and ``pack-victim``."""
    root = tmp_path / "victims"
    monkeypatch.setenv("IMAP_RL_VICTIMS", str(root))
    return root
