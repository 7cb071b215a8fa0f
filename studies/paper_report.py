"""Write the paper reproduction: figures 4-11 as PNG, ``claims.json`` and ``claims.md``.

All files are first written into a temporary directory next to the output directory and
then moved into it one by one with :func:`os.replace`, so an error leaves no half-written
file behind and an existing output directory keeps its other files.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

from studies import paper_data as pd
from studies.claims import claims_markdown, claims_summary, compute_claims
from studies.paper_figures import FIGURES

__all__ = ["CLAIMS_FILES", "PaperResult", "check_out_dir", "write_paper"]

#: Names of the claims files written next to the figures.
CLAIMS_FILES = ("claims.json", "claims.md")


@dataclass(frozen=True)
class PaperResult:
    """What :func:`write_paper` wrote: file paths, claim counts and wall time [s]."""

    out_dir: Path
    files: tuple[Path, ...]
    summary: dict
    seconds: float


def check_out_dir(out: str | os.PathLike) -> Path:
    """Validate the output directory: it may exist (as a directory) or be creatable.

    Raises
    ------
    ValueError
        If ``out`` or one of its parents exists and is not a directory.
    """
    from studies.output import check_writable

    check_writable(out)
    path = Path(out).expanduser()
    if path.exists() and not path.is_dir():
        raise ValueError(f"--out {str(out)!r} exists and is not a directory")
    for parent in path.absolute().parents:
        if parent.exists():
            if not parent.is_dir():
                raise ValueError(f"--out {str(out)!r}: parent {str(parent)!r} is not a directory")
            if not os.access(parent, os.W_OK | os.X_OK) and not path.exists():
                raise ValueError(f"--out {str(out)!r}: parent {str(parent)!r} is not writable")
            break
    if path.exists() and not os.access(path, os.W_OK | os.X_OK):
        raise ValueError(f"--out {str(out)!r} is not writable")
    return path


def _log(stream: TextIO | None, msg: str) -> None:
    if stream is not None:
        print(msg, file=stream, flush=True)


#: PNG resolutions [dots per inch]: a figure at 600 dpi is already tens of MB of pixels
DPI_RANGE = (20, 600)


def write_paper(
    out: str | os.PathLike, *, dpi: int = 110, progress: TextIO | None = sys.stderr
) -> PaperResult:
    """Compute and write figures 4-11, ``claims.json`` and ``claims.md`` into ``out``.

    Parameters
    ----------
    out : path
        Output directory; created if missing, existing files of the same names replaced.
    dpi : int
        Resolution of the PNG files, in :data:`DPI_RANGE`.
    progress : text stream or None
        Where to print one line per file (default stderr); None for silence.
    """
    t0 = time.perf_counter()
    if isinstance(dpi, bool) or not isinstance(dpi, int) or not DPI_RANGE[0] <= dpi <= DPI_RANGE[1]:
        raise ValueError(
            f"--dpi must be an integer in [{DPI_RANGE[0]}, {DPI_RANGE[1]}], got {dpi!r}"
        )
    path = check_out_dir(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.tmp-", dir=path.parent))
    n = len(FIGURES) + 1
    try:
        req = zd = None
        for k, spec in enumerate(FIGURES, start=1):
            t = time.perf_counter()
            data = spec.compute()
            if isinstance(data, pd.RequirementData):
                req = data
            if isinstance(data, pd.ZeroDampingData):
                zd = data
            fig, _ = spec.plot(data)
            fig.savefig(tmp / spec.filename, dpi=dpi)
            _log(progress, f"[{k}/{n}] {spec.filename} ({time.perf_counter() - t:.1f} s)")
        t = time.perf_counter()
        claims = compute_claims(req, zd)
        summary = claims_summary(claims)
        doc = {
            "paper": "Guldner, Tan, Patwardhan: analysis of automatic steering control for "
            "highway vehicles with look-down lateral reference systems (California PATH); "
            "sections 2-4",
            "model": "lanekeep_env single-track model (eq. 1), Table 1 car, python-control",
            "summary": summary,
            "claims": [c.to_json() for c in claims],
        }
        (tmp / "claims.json").write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
        captions = [(s.filename, s.caption) for s in FIGURES]
        (tmp / "claims.md").write_text(claims_markdown(claims, captions), encoding="utf-8")
        _log(
            progress,
            f"[{n}/{n}] claims.json, claims.md: {summary['n_agree']} of "
            f"{summary['n_claims']} agree ({time.perf_counter() - t:.1f} s)",
        )
        path.mkdir(exist_ok=True)
        names = [s.filename for s in FIGURES] + list(CLAIMS_FILES)
        for name in names:
            os.replace(tmp / name, path / name)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    seconds = time.perf_counter() - t0
    _log(progress, f"wrote {len(names)} files to {path} in {seconds:.1f} s")
    return PaperResult(path, tuple(path / x for x in names), summary, seconds)
