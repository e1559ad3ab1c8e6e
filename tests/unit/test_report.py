"""Self-contained HTML report rendering, Markdown tables and the study figures: small
multiples, legends outside the data, NIS captions that say who has no NIS."""

import base64
import html.parser

import numpy as np
import pytest

from gravnav_fg.estimators import REFERENCE
from gravnav_fg.report.study import study_figures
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


FIVE = ("ekf", "ekf-map", "isam2", "fixed-lag", "batch")
T = np.arange(0.0, 1200.0, 20.0)


def error_series(names, d, seed=0):
    """Synthetic plot_errors input: random-walk errors, growing sigma (NaN between the
    smoother's sparse sigmas for batch) and an RMS-over-runs curve."""
    rng = np.random.default_rng(seed)
    out = {}
    for i, name in enumerate(names):
        sigma = (1.0 + i + T / 600.0)[:, None] * np.ones(d)
        if name == "batch":
            sigma[np.arange(T.size) % 5 != 0] = np.nan
        out[name] = {"t": T, "error": np.cumsum(rng.normal(size=(T.size, d)), 0) * 0.2,
                     "sigma": sigma, "spread": 0.9 * (1.0 + i + T / 600.0)[:, None] * np.ones(d)}
    return out


@pytest.fixture
def kept(monkeypatch):
    """The figures the plot functions make, kept open for inspection (closed afterwards)."""
    made = []
    monkeypatch.setattr(figures.plt, "close", made.append)
    yield made
    monkeypatch.undo()
    for fig in made:
        figures.plt.close(fig)


def grid(fig):
    """(rows, columns) of the figure's subplot grid."""
    spec = fig.axes[0].get_subplotspec().get_gridspec()
    return spec.nrows, spec.ncols


def assert_legends_outside(fig):
    """Every legend lies inside the figure and overlaps no axes (display coordinates)."""
    renderer = fig.canvas.get_renderer()
    legends = list(fig.legends) + [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None]
    assert legends
    for legend in legends:
        box = legend.get_window_extent(renderer)
        assert fig.bbox.x0 <= box.x0 and box.x1 <= fig.bbox.x1 and fig.bbox.y0 <= box.y0 and box.y1 <= fig.bbox.y1
        for ax in fig.axes:
            assert not box.overlaps(ax.get_window_extent(renderer)), (legend, ax)


@pytest.mark.parametrize("kind, d", [("pos_m", 2), ("att_rad", 3)])
def test_error_figure_is_one_row_of_panels_per_estimator(kept, tmp_path, kind, d):
    path = figures.plot_errors(error_series(FIVE, d), kind, tmp_path / "e.png")
    assert path.read_bytes().startswith(PNG_MAGIC)
    (fig,) = kept
    assert grid(fig) == (len(FIVE), d) and len(fig.axes) == len(FIVE) * d
    rows = {}
    for ax in fig.axes:
        rows.setdefault(ax.get_subplotspec().rowspan.start, []).append(ax)
        assert len(ax.collections) == 1                     # one +/-1 sigma band per panel
        assert len(ax.get_legend_handles_labels()[0]) == 0  # no per-panel legend
    for r, name in enumerate(FIVE):
        assert rows[r][0].get_ylabel().startswith(name)
    column = [ax for ax in fig.axes if ax.get_subplotspec().colspan.start == 0]
    assert all(column[0].get_shared_y_axes().joined(column[0], ax) for ax in column)
    assert fig.axes[-1].get_xlabel() == "time [min]"
    assert [t.get_text() for t in fig.legends[0].get_texts()] == [
        "first run's error", "±1σ estimated (mean over runs)", "±RMS over runs"]
    assert_legends_outside(fig)


def test_consistency_and_innovation_legends_lie_outside_the_data(kept, tmp_path):
    rng = np.random.default_rng(1)
    six = (REFERENCE,) + FIVE
    nees = {n: (T, (1.0 + 50.0 * i * T / T[-1]) * rng.uniform(0.8, 1.2, T.size)) for i, n in enumerate(six)}
    nis = {n: (T, rng.uniform(0.8, 1.2, T.size)) for n in FIVE[:4]}
    figures.plot_consistency(nees, (0.8, 1.25), tmp_path / "nees.png", "NEES", "NEES")
    figures.plot_consistency(nis, (0.7, 1.4), tmp_path / "nis.png", "NIS", "NIS")
    z = rng.normal(size=(T.size, 1))
    figures.plot_innovations({n: (T, z, np.ones_like(z)) for n in FIVE[:4]}, tmp_path / "inn.png", "innov", "mGal")
    figures.plot_bars({n: 10.0 ** i for i, n in enumerate(six)}, tmp_path / "bars.png", "cost", "x", log=True)
    nees_fig, nis_fig, inn_fig, _ = kept
    assert nees_fig.axes[0].get_yscale() == "log"       # spans decades
    assert nis_fig.axes[0].get_yscale() == "linear"     # does not
    assert len(nees_fig.axes[0].get_legend().get_texts()) == len(six) + 1
    assert grid(inn_fig) == (4, 1)
    for fig in (nees_fig, nis_fig, inn_fig):
        assert_legends_outside(fig)


def test_nis_caption_says_which_estimators_have_no_nis_and_why(tmp_path):
    names = (REFERENCE, "ekf", "batch")
    empty = (np.zeros(0), np.zeros(0))
    aggregate = {n: {"truth": True, "runs": 2, "pos_rms_m_per_run": [1.0, 2.0], "realtime_ratio": 10.0,
                     "peak_increase_mb": 5.0, "memory_method": "VmHWM", "nis_gravity_dof": 1} for n in names}
    series = {n: {"nees_pos": (T, np.ones(T.size)), "track": (np.zeros(T.size), np.zeros(T.size)), "innovations": {},
                  **{k: error_series([n], d)[n] for k, d in (("pos_m", 2), ("vel_m_s", 2), ("att_rad", 3))}}
              for n in names}
    series["ekf"]["nis_gravity"] = (T, np.ones(T.size))
    series["batch"]["nis_gravity"] = empty
    captions = {p.name: c for p, c in study_figures({"aggregate": aggregate, "series": series}, tmp_path)
                if p is not None}
    nis = captions["nis_gravity.png"]
    assert "batch: no gravity NIS (a batch smoother has no prediction step, hence no innovations)." in nis
    assert f"{REFERENCE}: no gravity NIS (the free-inertial reference has no measurements)." in nis
    assert "ekf:" not in nis
    assert "one row per estimator" in captions["errors_position.png"]
