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

__all__ = ["check_new_output_dir", "new_output_dir"]


def check_new_output_dir(out: str | Path) -> Path:
    """``out`` as a Path; a ``ValueError`` if it exists and is not an empty directory."""
    out = Path(out)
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
