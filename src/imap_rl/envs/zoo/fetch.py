"""Download zoo files from their pinned upstream commit into the cache, verified and atomic."""

from __future__ import annotations

import os
import urllib.error
import urllib.request
from collections.abc import Callable
from pathlib import Path

from ...errors import ImapError
from ...io import atomic_write_bytes
from .manifest import ZooEntry, cache_dir, sha256_bytes

DEFAULT_BASE_URL = "https://raw.githubusercontent.com"


def base_url() -> str:
    return os.environ.get("IMAP_RL_ZOO_URL", DEFAULT_BASE_URL).rstrip("/")


def fetch(
    entry: ZooEntry,
    *,
    dest: Path | None = None,
    url: str | None = None,
    force: bool = False,
    progress: Callable[[int, int], None] | None = None,
    timeout: float = 60.0,
) -> Path:
    """Download ``entry`` to ``dest`` (default: the cache). Nothing is written unless the
    downloaded bytes match the manifest's size and sha256."""
    target = Path(dest or cache_dir()) / entry.path
    if target.is_file() and not force and sha256_bytes(target.read_bytes()) == entry.sha256:
        return target
    src = f"{(url or base_url()).rstrip('/')}/{entry.url_path}"
    chunks, got = [], 0
    try:
        with urllib.request.urlopen(src, timeout=timeout) as resp:
            while chunk := resp.read(1 << 16):
                chunks.append(chunk)
                got += len(chunk)
                if got > entry.size:
                    raise ImapError(f"{src}: more than the expected {entry.size} bytes; aborted")
                if progress:
                    progress(got, entry.size)
    except urllib.error.HTTPError as exc:
        raise ImapError(f"download failed: {src}: HTTP {exc.code}") from exc
    except (urllib.error.URLError, OSError, TimeoutError) as exc:
        raise ImapError(f"download failed: {src}: {getattr(exc, 'reason', exc)}") from exc
    data = b"".join(chunks)
    digest = sha256_bytes(data)
    if digest != entry.sha256:
        raise ImapError(f"{src}: sha256 {digest} does not match the manifest ({entry.sha256}); nothing written")
    atomic_write_bytes(target, data)
    return target
