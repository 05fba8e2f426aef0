"""report.html: a study's report.md as one self-contained web page.

    render(markdown_text, base) -> str     the page: figures read from `base` and embedded
    write_report_html(out, markdown_text)  OUT/report.html, written atomically

The page is the same text as report.md (whatever study wrote it: this module knows nothing of
study kinds), turned into HTML by markdown-it-py (CommonMark with GitHub's tables), with

- every image whose source is a file under `base` (``figures/fig17_nu_scaling.png``) embedded
  as a ``data:`` URI, so that the page can be mailed or moved on its own; an image that is not
  there is replaced by a visible note (class ``missing-figure``), never by a broken link;
- a list of the sections (the ``##`` headings) at the top, each heading with an anchor;
- a small style sheet of its own (no fonts, scripts or styles fetched from anywhere).
"""
from __future__ import annotations

import base64
import html as _html
import mimetypes
import re
from pathlib import Path

from markdown_it import MarkdownIt

from incore.experiment.rundir import atomic_write

MIME = {".png": "image/png", ".svg": "image/svg+xml", ".jpg": "image/jpeg",
        ".jpeg": "image/jpeg", ".gif": "image/gif"}

STYLE = """
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; line-height: 1.45;
       max-width: 72rem; margin: 1.5rem auto; padding: 0 1rem; color: #1d1d1f; }
h1 { font-size: 1.7rem; border-bottom: 2px solid #ccc; padding-bottom: .3rem; }
h2 { font-size: 1.3rem; margin-top: 2.2rem; border-bottom: 1px solid #ddd; }
table { border-collapse: collapse; margin: .8rem 0; font-size: .92rem; }
th, td { border: 1px solid #ccc; padding: .25rem .5rem; vertical-align: top; text-align: left; }
th { background: #f0f0f3; }
tr:nth-child(even) td { background: #fafafa; }
code { background: #f3f3f5; padding: 0 .2rem; border-radius: 3px; font-size: .9em; }
img { max-width: 100%; height: auto; display: block; margin: .6rem 0 1.4rem;
      border: 1px solid #eee; }
nav.toc { background: #f7f7f9; border: 1px solid #e3e3e8; padding: .4rem 1rem; }
nav.toc ul { margin: .3rem 0; }
.missing-figure { color: #a00; font-weight: bold; }
"""

_IMG = re.compile(r'<img src="([^"]*)" alt="([^"]*)"\s*/?>')
_H2 = re.compile(r"<h2>(.*?)</h2>")


def _parser() -> MarkdownIt:
    return MarkdownIt("commonmark", {"html": False}).enable("table")


def _slug(text: str, seen: dict) -> str:
    s = re.sub(r"[^\w]+", "-", re.sub(r"<[^>]+>", "", text).lower()).strip("-") or "section"
    n = seen.get(s, 0)
    seen[s] = n + 1
    return s if n == 0 else f"{s}-{n}"


def data_uri(path: Path) -> str:
    mime = MIME.get(path.suffix.lower()) or mimetypes.guess_type(path.name)[0] or "application/octet-stream"
    return f"data:{mime};base64,{base64.b64encode(path.read_bytes()).decode('ascii')}"


def _embed(match, base: Path) -> str:
    src, alt = _html.unescape(match.group(1)), match.group(2)
    if src.startswith(("data:", "http://", "https://")):
        return match.group(0)
    path = (base / src).resolve()
    if not path.is_file():
        return f'<p class="missing-figure">figure not found: {_html.escape(src)}</p>'
    return f'<img src="{data_uri(path)}" alt="{alt}" title="{alt}">'


def render(markdown_text: str, base) -> str:
    """The whole page for `markdown_text`, whose relative image paths are under `base`."""
    base = Path(base)
    body = _parser().render(markdown_text)
    body = _IMG.sub(lambda m: _embed(m, base), body)
    seen, toc = {}, []

    def anchor(m):
        slug = _slug(m.group(1), seen)
        toc.append((slug, m.group(1)))
        return f'<h2 id="{slug}">{m.group(1)}</h2>'
    body = _H2.sub(anchor, body)
    h1 = re.search(r"<h1>(.*?)</h1>", body)
    title = re.sub(r"<[^>]+>", "", h1.group(1)) if h1 else "report"
    nav = ""
    if toc:
        items = "".join(f'<li><a href="#{s}">{t}</a></li>' for s, t in toc)
        nav = f'<nav class="toc"><strong>Sections</strong><ul>{items}</ul></nav>'
        body = body.replace("</h1>", "</h1>\n" + nav, 1) if h1 else nav + body
    return ("<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
            "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n"
            f"<title>{title}</title>\n<style>{STYLE}</style>\n</head>\n<body>\n{body}</body>\n</html>\n")


def write_report_html(out, markdown_text: str) -> Path:
    """OUT/report.html from the text of OUT/report.md (its figures under OUT), atomically."""
    out = Path(out)
    page = render(markdown_text, out)
    atomic_write(out / "report.html", lambda fh: fh.write(page.encode("utf-8")), mode="wb")
    return out / "report.html"
