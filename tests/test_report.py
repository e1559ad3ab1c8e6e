"""Self-contained HTML report rendering, Markdown tables and the innovation figure."""

import base64
import html.parser

import numpy as np
import pytest

from gravnav_fg.report import figures
from gravnav_fg.report.html import format_value, markdown_table, render_html, write_html

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


class _Collector(html.parser.HTMLParser):
    def __init__(self):
        super().__init__()
        self.tags, self.images, self.cells, self.in_cell = [], [], [], False

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)
        self.in_cell = tag == "td"
        if tag == "img":
            self.images.append(dict(attrs)["src"])

    def handle_endtag(self, tag):
        self.in_cell = False

    def handle_data(self, data):
        if self.in_cell:
            self.cells.append(data)


@pytest.fixture(scope="module")
def png(tmp_path_factory):
    t = np.arange(0.0, 600.0, 10.0)
    z = np.stack([np.sin(t / 60), np.cos(t / 60)], 1) * 0.5
    path = tmp_path_factory.mktemp("fig") / "innov.png"
    figures.plot_innovations({"ekf": (t, z, np.full_like(z, 0.8))}, path, "log innovations", "m/s")
    return path


def test_innovation_figure_is_a_png(png):
    data = png.read_bytes()
    assert data.startswith(PNG_MAGIC) and len(data) > 5000


def test_report_embeds_figures_and_escapes_text(png, tmp_path):
    blocks = [("p", "a < b & c"), ("table", (["name", "value"], [["ekf<1>", 0.123456], ["batch", float("nan")]])),
              ("figure", (png, "the figure")), ("details", ("more", [("h3", "inner")]))]
    path = write_html(tmp_path / "r.html", "Title & more", blocks)
    text = path.read_text()
    parser = _Collector()
    parser.feed(text)
    assert parser.images and all(src.startswith("data:image/png;base64,") for src in parser.images)
    assert base64.b64decode(parser.images[0].split(",", 1)[1]) == png.read_bytes()
    assert "a &lt; b &amp; c" in text and "<title>Title &amp; more</title>" in text
    assert parser.cells == ["ekf<1>", "0.1235", "batch", "–"]
    assert "http" not in text.replace("http-equiv", "") and "<script" not in text
    assert not list(tmp_path.glob(".*.tmp"))


def test_unknown_block_is_refused():
    with pytest.raises(ValueError, match="block kind"):
        render_html("x", [("video", "y")])


def test_markdown_table_and_formatting():
    table = markdown_table(["a", "b"], [["x", 1234.5678], ["y", 7]])
    assert table.splitlines() == ["| a | b |", "|---|---|", "| x | 1235 |", "| y | 7 |"]
    assert format_value(float("nan")) == "–" and format_value(1e-7) == "1e-07"
