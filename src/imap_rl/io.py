"""Crash-safe file writes: write to a temporary file in the same folder, fsync, rename."""

from __future__ import annotations

import json
import os
import socket
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any


def atomic_write_bytes(path: Path, data: bytes) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; give the file normal permissions
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_json(path: Path, obj: Any) -> None:
    """Strict JSON (no NaN or Infinity): a non-finite number is refused, naming where it is."""
    try:
        text = json.dumps(obj, indent=2, sort_keys=False, allow_nan=False)
    except ValueError:
        from .errors import ImapError

        raise ImapError(f"refusing to write {path}: {first_non_finite(obj)} is not a finite number") from None
    atomic_write_bytes(path, (text + "\n").encode())


def first_non_finite(obj: Any, where: str = "") -> str | None:
    """The JSON path of the first NaN or infinity in ``obj`` (None if there is none)."""
    import math

    if isinstance(obj, float) and not math.isfinite(obj):
        return where or "the value"
    if isinstance(obj, dict):
        items: Any = obj.items()
    elif isinstance(obj, (list, tuple)):
        items = enumerate(obj)
    else:
        return None
    for k, v in items:
        found = first_non_finite(v, f"{where}.{k}" if where else str(k))
        if found:
            return found
    return None


def check_writable(path: Path, what: str, *, folder: bool = False) -> None:
    """Before any work: ``path`` can be written (its nearest existing ancestor is a writable folder) and
    is not a folder (or, with ``folder``, not a file) — so a command never fails after its work is done."""
    from .errors import ImapError

    path = Path(path)
    if path.exists() and path.is_dir() != folder:
        raise ImapError(
            f"{what} {path} is {'a file' if folder else 'a folder'}, not {'a folder' if folder else 'a file'}"
        )
    parent = path if folder and path.exists() else path.parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise ImapError(f"{what} {path}: {parent} is not a writable folder")
    import tempfile

    try:  # the permission bits do not tell all (root, /proc, a read-only mount): a file is made and removed
        fd, probe = tempfile.mkstemp(prefix=".imap-rl-probe-", dir=parent)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise ImapError(f"{what} {path}: nothing can be written in {parent} ({exc.strerror})") from None


def refuse_symlink(path: Path, what: str) -> None:
    """An ImapError if ``path`` is a symbolic link: nothing in a run directory, a registry or a record is read
    or written through one (a link planted there could make a copy take, or a write overwrite, another file)."""
    if Path(path).is_symlink():
        from .errors import ImapError

        raise ImapError(f"{what} {path} is a symbolic link; refusing to follow it (replace it with the file itself)")


@contextmanager
def exclusive_lock(path: Path, what: str) -> Iterator[None]:
    """Hold ``path`` (a lock file) for this process: a second process fails at once with an ImapError naming
    ``what`` and the holder. The lock is the kernel's (``flock``): released when the holder ends, however. The
    holder removes the file when it is done (a kill leaves it, harmless: the next holder takes it over), so a
    finished or failed command leaves no lock file behind; a process that opened the file just before it was
    removed finds its inode gone from the path after locking it, and opens the path again."""
    import fcntl

    from .errors import ImapError

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    while True:
        refuse_symlink(path, "the lock file")
        try:  # O_NOFOLLOW: a link planted between the check and the open is refused too
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
        except OSError as exc:
            raise ImapError(f"cannot open the lock file {path}: {exc.strerror}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 200, 0).decode(errors="replace").strip() or "another process"
            os.close(fd)
            raise ImapError(
                f"{what} is in use by {holder}; wait for it to end (or stop it) before running this one"
            ) from None
        try:
            current = os.stat(path, follow_symlinks=False).st_ino
        except FileNotFoundError:
            current = None
        if current == os.fstat(fd).st_ino:
            break
        os.close(fd)  # the previous holder removed this file as we opened it: take the path afresh
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()} on {socket.gethostname()}\n".encode(), 0)
        yield
    finally:
        try:
            if os.stat(path, follow_symlinks=False).st_ino == os.fstat(fd).st_ino:
                os.unlink(path)  # still ours: remove it while holding the lock
        except FileNotFoundError:
            pass
        os.close(fd)  # releases the lock
