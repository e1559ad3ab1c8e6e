"""Self-contained HTML reports: one file, figures embedded as base64 PNG, no scripts, no
external resources, so it opens from disk in any browser and can be mailed or archived.

A report is a list of blocks, each a ``(kind, content)`` pair:

- ``("h2", text)`` / ``("h3", text)``: headings,
- ``("p", text)``: a paragraph (plain text, escaped),
- ``("table", (header, rows))``: a table of strings/numbers (numbers formatted with
  :func:`format_value`),
- ``("figure", (png_path, caption))``: an embedded PNG,
- ``("details", (summary, blocks))``: a collapsible group of blocks.
"""

import base64
import html
import math
import os
from pathlib import Path

STYLE = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1150px; color: #222; }
table { border-collapse: collapse; margin: 0.6em 0 1.2em; font-size: 0.85em; }
th, td { border: 1px solid #bbb; padding: 0.25em 0.55em; text-align: right; }
th { background: #eef; } td:first-child, th:first-child { text-align: left; }
figure { margin: 1em 0; } figure img { max-width: 100%; border: 1px solid #ddd; }
figcaption { font-size: 0.85em; color: #555; }
p.note { font-size: 0.85em; color: #555; }
"""


def format_value(value):
    """A table cell: floats to 4 significant digits (NaN as an en dash), others as str."""
    if isinstance(value, float):
        if math.isnan(value):
            return "–"
        return f"{value:.4g}"
    return str(value)


def _block_html(kind, content):
    if kind in ("h2", "h3", "p"):
        return f"<{kind}>{html.escape(str(content))}</{kind}>"
    if kind == "table":
        header, rows = content
        head = "".join(f"<th>{html.escape(str(h))}</th>" for h in header)
        body = "".join("<tr>" + "".join(f"<td>{html.escape(format_value(v))}</td>" for v in row) + "</tr>"
                       for row in rows)
        return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"
    if kind == "figure":
        png, caption = content
        data = base64.b64encode(Path(png).read_bytes()).decode("ascii")
        return (f'<figure><img alt="{html.escape(caption, quote=True)}" src="data:image/png;base64,{data}">'
                f"<figcaption>{html.escape(caption)}</figcaption></figure>")
    if kind == "details":
        summary, blocks = content
        inner = "\n".join(_block_html(k, c) for k, c in blocks)
        return f"<details><summary>{html.escape(summary)}</summary>{inner}</details>"
    raise ValueError(f"unknown report block kind {kind!r}")


def render_html(title, blocks):
    """The report as one HTML document (str)."""
    body = "\n".join(_block_html(kind, content) for kind, content in blocks)
    return (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
            f"<title>{html.escape(title)}</title><style>{STYLE}</style></head>\n"
            f"<body><h1>{html.escape(title)}</h1>\n{body}\n</body></html>\n")


def write_text_atomic(text, path):
    """Write text to ``path`` via a temporary file in the same directory and ``os.replace``."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def write_html(path, title, blocks):
    """Render ``blocks`` and write the self-contained report to ``path`` atomically."""
    return write_text_atomic(render_html(title, blocks), path)


def markdown_table(header, rows):
    """The same table as GitHub Markdown (str)."""
    lines = ["| " + " | ".join(str(h) for h in header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(format_value(v) for v in row) + " |" for row in rows]
    return "\n".join(lines)
