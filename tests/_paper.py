"""Shared test scenarios: the paper-nav-grade file shortened, optionally error-free."""

import re
from pathlib import Path

from gravnav_fg.scenario import parse_scenario, with_duration, with_value

PAPER_PATH = Path(__file__).resolve().parents[1] / "data" / "scenarios" / "paper-nav-grade.toml"
PAPER = PAPER_PATH.read_text()
#: Every sensor-error key of the paper scenario (set to zero for an error-free run).
ERROR_KEYS = ("bias_deg_h", "random_constant_deg_h", "markov_sigma_deg_h", "arw_deg_sqrt_h", "misalignment_arcsec",
              "scale_factor_ppm", "bias_ug", "vrw_ug_sqrt_hz", "white_m_s", "white_mgal", "white_m",
              "white_error_mgal")


def paper_text(duration_s, error_free=False, map_error=True, keyframe_s=1.0):
    """The paper-nav-grade text cut to ``duration_s``; error-free: no sensor errors and a
    vanishing initial uncertainty (the SINS starts on the truth); without ``map_error``, no
    ``[estimator.map_error]`` table (the paper's white V_g in every estimator).

    The smoothers' keyframes every ``keyframe_s``: the package default, 1 s, at which the
    tests' figures were measured and their windows sized (``None``: the file's 5 s; the tests
    that read the file itself run at 5 s)."""
    text = with_duration(PAPER, duration_s, str(PAPER_PATH))
    if keyframe_s is not None:
        text = with_value(text, "estimator.graph", "dt_kf_s", float(keyframe_s), str(PAPER_PATH))
    if not map_error:
        text = re.sub(r"^\[estimator\.map_error\].*\n(?:[^\[\n].*\n|\n)*", "", text, flags=re.M)
    if error_free:
        for key in ERROR_KEYS:
            text = re.sub(rf"^{key} = .*$", f"{key} = 0.0", text, flags=re.M)
        for key in ("level_arcmin", "heading_arcmin", "velocity_m_s", "position_m"):
            text = re.sub(rf"^{key} = .*$", f"{key} = 1e-6", text, flags=re.M)
    return text


def paper_scenario(duration_s, error_free=False, extra="", map_error=True, keyframe_s=1.0):
    """:func:`paper_text` (plus ``extra`` TOML) parsed."""
    return parse_scenario(paper_text(duration_s, error_free, map_error, keyframe_s) + extra, f"paper-{duration_s}.toml")
