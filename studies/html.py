"""Self-contained HTML pages from lanekeep's Markdown reports.

The Markdown (tables, images, links) is converted with the ``markdown`` package (the
``tables`` extension); every local PNG the page shows is embedded as a ``data:`` URI, so
the one ``.html`` file can be mailed or archived alone. Links to other reports'
``report.md`` point at the ``report.html`` beside them when it exists.
"""

from __future__ import annotations

import base64
import html
import re
from pathlib import Path

__all__ = ["markdown_to_html", "write_html"]

_STYLE = """
body { font-family: system-ui, sans-serif; max-width: 72rem; margin: 2rem auto; padding: 0 1rem;
       color: #1b1b1b; line-height: 1.45; }
table { border-collapse: collapse; margin: 1rem 0; font-size: 0.9rem; }
th, td { border: 1px solid #c8c8c8; padding: 0.25rem 0.5rem; text-align: right; }
th:first-child, td:first-child { text-align: left; }
thead { background: #f0f0f0; }
img { max-width: 100%; height: auto; }
code { background: #f4f4f4; padding: 0 0.2rem; }
"""

_IMG = re.compile(r'(<img\b[^>]*\bsrc=")([^"]+)(")')
_HREF = re.compile(r'(<a\b[^>]*\bhref=")([^"]+)(")')


def _embed(match: re.Match, base: Path) -> str:
    src = match.group(2)
    path = base / src
    if src.startswith(("data:", "http:", "https:")) or not path.is_file():
        return match.group(0)
    kind = "image/png" if path.suffix.lower() == ".png" else "image/svg+xml"
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return f"{match.group(1)}data:{kind};base64,{data}{match.group(3)}"


def _relink(match: re.Match, base: Path) -> str:
    href = match.group(2)
    if href.endswith(".md") and (base / href).with_suffix(".html").is_file():
        href = href[:-3] + ".html"
    return f"{match.group(1)}{href}{match.group(3)}"


def markdown_to_html(text: str, base_dir: str | Path, title: str = "lanekeep report") -> str:
    """One HTML document from Markdown ``text`` whose relative paths start at ``base_dir``."""
    import markdown

    base = Path(base_dir)
    body = markdown.markdown(text, extensions=["tables", "fenced_code"], output_format="html")
    body = _IMG.sub(lambda m: _embed(m, base), body)
    body = _HREF.sub(lambda m: _relink(m, base), body)
    return (
        '<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        f"<title>{html.escape(title)}</title>\n<style>{_STYLE}</style>\n</head>\n"
        f"<body>\n{body}\n</body>\n</html>\n"
    )


def write_html(md_path: str | Path, title: str | None = None) -> Path:
    """Write ``report.html`` beside the Markdown file ``md_path`` (renamed into place)."""
    md_path = Path(md_path)
    text = md_path.read_text()
    if title is None:
        first = next((ln for ln in text.splitlines() if ln.startswith("# ")), "# lanekeep report")
        title = first[2:].strip()
    out = md_path.with_suffix(".html")
    tmp = out.with_name(f".{out.name}.tmp")
    tmp.write_text(markdown_to_html(text, md_path.parent, title))
    tmp.replace(out)
    return out
