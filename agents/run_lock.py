"""An advisory lock on a run (or sweep) directory for the lifetime of its one writer.

The lock is ``fcntl.flock`` on a sibling file ``.<name>.lock`` next to the directory (so it
exists before the directory does and survives its atomic rename into place). The kernel
releases a flock when its process dies, so a killed writer never leaves the directory
stuck; the file itself may stay behind and is harmless. If the directory does not exist
when the writer is done (a refused input for a new directory), the lock file and any parent
directories made for it are removed again; next to a path that existed before (a refused
existing ``--out``) the lock file stays (removing a lock file another process may have
opened would let two writers hold a lock each).
The lock file records the holder's pid, for the message a second writer gets.
"""

from __future__ import annotations

import errno
import fcntl
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

__all__ = ["DirectoryLocked", "lock_path", "locked"]


class DirectoryLocked(ValueError):
    """Another process holds the directory's lock (a user error: one line, exit 2)."""


def lock_path(directory: str | Path) -> Path:
    """The lock file of ``directory``: ``<parent>/.<name>.lock``."""
    directory = Path(directory).absolute()
    return directory.with_name(f".{directory.name}.lock")


def _remove_empty_parents(path: Path, top: Path | None) -> None:
    """Remove the directories from ``path``'s parent up to ``top`` (the outermost one a call
    made) while they are empty: another writer may have started a run in one of them
    meanwhile, which stays."""
    if top is None:
        return
    top = Path(top).absolute()
    for p in Path(path).absolute().parents:
        if top != p and top not in p.parents:
            break
        try:
            p.rmdir()
        except OSError:
            break


@contextmanager
def locked(directory: str | Path, what: str = "--out") -> Iterator[None]:
    """Hold the exclusive lock of ``directory`` for the block, or refuse at once.

    Raises
    ------
    DirectoryLocked
        Another live process holds it (named by its pid); nothing has been changed.
    """
    path = lock_path(directory)
    created = next(
        (p for p in reversed([path.parent, *path.parent.parents]) if not p.exists()), None
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            if exc.errno not in (errno.EAGAIN, errno.EACCES):
                raise
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
            raise DirectoryLocked(
                f"{what} {directory}: another lanekeep process (pid {holder}) is writing it; "
                "wait for it to finish or choose another directory"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        try:
            yield
        finally:
            os.ftruncate(fd, 0)
            if not Path(directory).exists():  # nothing was written: leave no trace either
                path.unlink(missing_ok=True)
                _remove_empty_parents(path, created)
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)
