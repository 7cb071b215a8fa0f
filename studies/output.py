"""Writing a report directory atomically: all of it or nothing.

:func:`new_output_dir` yields a temporary sibling directory to write into; when the block
ends without error it becomes ``out`` (which must not exist or be an empty directory); on
any error (or Ctrl-C) it is removed, so no half-written report is ever left behind.
"""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

__all__ = ["check_new_output_dir", "check_writable", "new_output_dir"]


def check_writable(out: str | Path, what: str = "--out") -> Path:
    """``out`` as a Path, after checking that it can be created: a ``ValueError`` naming it if
    it is empty, lies inside a file, or its nearest existing directory refuses a new entry
    (probed by creating and removing a temporary directory there, which catches read-only
    mounts and pseudo-filesystems that permission bits do not show)."""
    if not str(out).strip():
        raise ValueError(f"{what} must name a path, got {str(out)!r}")
    out = Path(out)
    anc = out.absolute()
    while not anc.exists() and anc != anc.parent:
        anc = anc.parent
    if anc != out.absolute() and not anc.is_dir():
        raise ValueError(f"{what} {out}: {anc} is a file, not a directory")
    probe_in = anc if anc.is_dir() else anc.parent
    try:
        Path(tempfile.mkdtemp(prefix=".lanekeep-probe-", dir=probe_in)).rmdir()
    except OSError as exc:
        raise ValueError(f"{what} {out}: cannot write in {probe_in} ({exc.strerror})") from None
    return out


def check_new_output_dir(out: str | Path) -> Path:
    """``out`` as a Path; a ``ValueError`` if it exists and is not an empty directory, or
    cannot be created (:func:`check_writable`)."""
    out = check_writable(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ValueError(f"--out {out}: exists and is not an empty directory")
    return out


@contextmanager
def new_output_dir(out: str | Path) -> Iterator[Path]:
    """Yield a temporary directory that becomes ``out`` when the block succeeds."""
    out = check_new_output_dir(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        yield tmp
        tmp.chmod(0o755)
        if out.exists():
            out.rmdir()
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
