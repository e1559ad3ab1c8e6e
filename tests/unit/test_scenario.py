"""Scenario parsing: shipped files load, and every refusal names the file, key and value."""

from pathlib import Path

import pytest

from gravnav_fg.errors import ScenarioError
from gravnav_fg.scenario import load_scenario, parse_scenario

SCENARIOS = Path(__file__).resolve().parents[2] / "data" / "scenarios"

MINIMAL = """
[scenario]
name = "t"
duration_s = 60.0
[initial]
lat_deg = 30.0
lon_deg = 120.0
speed_m_s = 5.0
[[segment]]
kind = "cruise"
duration_s = 60.0
"""


@pytest.mark.parametrize("name", ["paper-nav-grade", "paper-as-printed", "manoeuvre"])
def test_shipped_scenarios_load(name):
    s = load_scenario(SCENARIOS / f"{name}.toml")
    assert s.name == name
    assert s.duration_s == 18000.0
    assert s.text == (SCENARIOS / f"{name}.toml").read_text()


def test_paper_readings_differ_only_in_gyro():
    printed = load_scenario(SCENARIOS / "paper-as-printed.toml")
    nav = load_scenario(SCENARIOS / "paper-nav-grade.toml")
    assert printed.imu.gyro.bias_deg_h == 10.0 and nav.imu.gyro.bias_deg_h == 0.01
    assert printed.imu.accel == nav.imu.accel
    assert printed.initial == nav.initial and printed.log == nav.log and printed.map == nav.map


def test_defaults_fill_in():
    s = parse_scenario(MINIMAL, "m.toml")
    assert s.imu.rate_hz == 100.0
    assert s.gravimeter.white_mgal == 5.0
    assert s.segments[0].kind == "cruise"


@pytest.mark.parametrize("patch,key", [
    (("[initial]", "[initial]\nbogus = 1"), "initial.bogus"),
    (("speed_m_s = 5.0", 'speed_m_s = "fast"'), "initial.speed_m_s"),
    (("speed_m_s = 5.0", "speed_m_s = -5.0"), "initial.speed_m_s"),
    (("duration_s = 60.0\n[initial]", "duration_s = 0\n[initial]"), "scenario.duration_s"),
    (('kind = "cruise"', 'kind = "loop"'), "segment[0].kind"),
    (("[[segment]]", "[gravimeter]\nwhite_mgal = -1.0\n[[segment]]"), "gravimeter.white_mgal"),
    (("[[segment]]", "[imu.gyro]\nbias_deg = 1.0\n[[segment]]"), "imu.gyro.bias_deg"),
    (("[[segment]]", '[log]\nmodel = "dvl"\n[[segment]]'), "log.model"),
    (("[[segment]]", "[wind]\nspeed = 1\n[[segment]]"), "wind"),
])
def test_refusals_name_file_and_key(patch, key):
    text = MINIMAL.replace(*patch)
    with pytest.raises(ScenarioError) as err:
        parse_scenario(text, "bad.toml")
    assert err.value.key == key
    assert "bad.toml" in str(err.value) and key in str(err.value)


def test_turn_needs_one_end_condition():
    text = MINIMAL + '[[segment]]\nkind = "turn"\nrate_deg_s = 1.0\n'
    with pytest.raises(ScenarioError, match="exactly one"):
        parse_scenario(text, "t.toml")


def test_missing_file_and_bad_toml(tmp_path):
    with pytest.raises(ScenarioError, match="cannot be read"):
        load_scenario(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[scenario\nname=")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(bad)


def test_with_table_replaces_a_table_with_its_comments_or_appends_one():
    from gravnav_fg.scenario import with_table

    text = (SCENARIOS / "survey.toml").read_text()
    new = with_table(text, "estimator.map_error", {"sigma_mgal": 2.0, "length_km": 1.5, "model": "field"},
                     "measured\nby a test")
    scenario = parse_scenario(new)
    assert scenario.estimator["map_error"] == {"sigma_mgal": 2.0, "length_km": 1.5, "model": "field"}
    assert new.count("[estimator.map_error]") == 1 and "# measured\n# by a test\n[estimator.map_error]" in new
    assert "3.16 km" not in new and "tie line 2" in new          # the old table's comments go, the rest stays
    assert parse_scenario(text).uncertainty == scenario.uncertainty
    bare = text[:text.index("[estimator.map_error]")]
    appended = with_table(bare, "estimator.map_error", {"sigma_mgal": 1.0})
    assert parse_scenario(appended).estimator["map_error"] == {"sigma_mgal": 1.0}
