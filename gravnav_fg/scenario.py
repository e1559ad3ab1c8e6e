"""Scenario files (TOML) -> validated, frozen dataclasses.

A scenario describes one experiment: the motion (initial state and a list of segments), the
sensor specifications in the units navigation engineers write them (deg/h, deg/sqrt(h),
micro-g), the true gravity field and the map database, the initial uncertainty and optional
estimator overrides. See ``data/scenarios/*.toml`` for annotated examples.

Every refusal raises :class:`gravnav_fg.errors.ScenarioError` naming the file, the key (as a
dotted path such as ``imu.gyro.bias_deg_h``), the bad value and what is expected. A key whose
quantity is known but whose unit suffix is not (``bias_deg_s`` for ``bias_deg_h``) is refused
with the expected spelling.

Sensor faults are declared in an optional ``[faults]`` section, injected by
:mod:`gravnav_fg.simulation` through :mod:`gravnav_fg.faults`; times are seconds from the
scenario start and every window must lie inside ``scenario.duration_s``::

    [[faults.log_dropout]]          # no log samples in [start_s, start_s + duration_s)
    start_s = 1200.0
    duration_s = 300.0
    [[faults.gravimeter_dropout]]   # no gravimeter samples in the window
    [[faults.gravimeter_outlier]]   # spikes of +-magnitude_mgal (random sign) in the window,
    start_s = 600.0                 # at rate_hz or `count` randomly chosen samples
    duration_s = 600.0
    rate_hz = 0.5
    magnitude_mgal = 200.0
    [[faults.gravimeter_step]]      # a permanent offset of magnitude_mgal from start_s on
    [[faults.imu_gap]]              # no IMU samples ending in (start_s, start_s + duration_s]
    [faults.sea_current]            # the log measures ground velocity minus this current
    east_m_s = 0.3
    north_m_s = -0.2
    [faults.map_crop]               # the on-board map keeps only the nodes inside this box
    lat_max_deg = 31.0              # (any of lat_min/lat_max/lon_min/lon_max_deg)

A map offset or misregistration is ``[map] offset_mgal / shift_north_m / shift_east_m``.
"""

import dataclasses
import json
import re
import tomllib
from dataclasses import dataclass, field

from .errors import ScenarioError
from .gravity.field import FieldSpec
from .gravity.production import MapSpec
from .schema import LATITUDE, LONGITUDE, NONNEG, POSITIVE, build_dataclass, read_toml_text, unknown_key_error


@dataclass(frozen=True)
class InitialState:
    """Initial position, speed and attitude of the vehicle (truth)."""

    lat_deg: float = field(metadata={"min": -89.0, "max": 89.0})
    lon_deg: float = field(metadata={"min": -180.0, "max": 360.0})
    height_m: float = 0.0
    speed_m_s: float = field(default=0.0, metadata=NONNEG)
    heading_deg: float = 0.0
    pitch_deg: float = field(default=0.0, metadata={"min": -89.0, "max": 89.0})
    roll_deg: float = field(default=0.0, metadata={"min": -89.0, "max": 89.0})


SEGMENT_KINDS = {
    # kind: (required keys, optional keys)
    "cruise": ({"duration_s"}, set()),
    "accelerate": ({"to_speed_m_s", "accel_m_s2"}, set()),
    "turn": ({"rate_deg_s"}, {"duration_s", "to_heading_deg"}),
    "depth": ({"to_height_m", "vertical_rate_m_s"}, set()),
    "waypoint": ({"lat_deg", "lon_deg"}, {"turn_rate_deg_s"}),
}


@dataclass(frozen=True)
class Segment:
    """One motion segment.

    Kinds and their keys:

    - ``cruise``: constant velocity for ``duration_s``.
    - ``accelerate``: change speed to ``to_speed_m_s`` at ``accel_m_s2`` (magnitude).
    - ``turn``: turn at ``rate_deg_s`` (positive = clockwise, to starboard) for ``duration_s``
      or until heading ``to_heading_deg`` (the turn takes the sign of ``rate_deg_s``).
    - ``depth``: change height to ``to_height_m`` at ``vertical_rate_m_s`` (magnitude); the
      pitch follows the flight-path angle asin(v_U / speed).
    - ``waypoint``: turn at ``turn_rate_deg_s`` (default 0.5) to the rhumb-line bearing of
      (``lat_deg``, ``lon_deg``) on the ellipsoid, then hold that heading until arrival.
    """

    kind: str
    duration_s: float | None = field(default=None, metadata=POSITIVE)
    to_speed_m_s: float | None = field(default=None, metadata=NONNEG)
    accel_m_s2: float | None = field(default=None, metadata=POSITIVE)
    rate_deg_s: float | None = None
    to_heading_deg: float | None = None
    to_height_m: float | None = None
    vertical_rate_m_s: float | None = field(default=None, metadata=POSITIVE)
    lat_deg: float | None = field(default=None, metadata={"min": -89.0, "max": 89.0})
    lon_deg: float | None = field(default=None, metadata={"min": -180.0, "max": 360.0})
    turn_rate_deg_s: float | None = field(default=None, metadata=POSITIVE)


@dataclass(frozen=True)
class GyroSpec:
    """Gyro triad errors (paper section 2.1, Fig. 1)."""

    bias_deg_h: float = 0.0
    random_constant_deg_h: float = field(default=0.0, metadata=NONNEG)
    markov_sigma_deg_h: float = field(default=0.0, metadata=NONNEG)
    markov_tau_s: float = field(default=3600.0, metadata=POSITIVE)
    arw_deg_sqrt_h: float = field(default=0.0, metadata=NONNEG)
    misalignment_arcsec: float = field(default=0.0, metadata=NONNEG)
    scale_factor_ppm: float = field(default=0.0, metadata=NONNEG)


@dataclass(frozen=True)
class AccelSpec:
    """Accelerometer triad errors (paper section 2.1, Fig. 1)."""

    bias_ug: float = 0.0
    random_constant_ug: float = field(default=0.0, metadata=NONNEG)
    markov_sigma_ug: float = field(default=0.0, metadata=NONNEG)
    markov_tau_s: float = field(default=3600.0, metadata=POSITIVE)
    vrw_ug_sqrt_hz: float = field(default=0.0, metadata=NONNEG)
    misalignment_arcsec: float = field(default=0.0, metadata=NONNEG)
    scale_factor_ppm: float = field(default=0.0, metadata=NONNEG)


@dataclass(frozen=True)
class ImuSpec:
    """Strapdown IMU: output rate and the two triads' error specifications."""

    rate_hz: float = field(default=100.0, metadata=POSITIVE)
    gyro: GyroSpec = field(default_factory=GyroSpec)
    accel: AccelSpec = field(default_factory=AccelSpec)


@dataclass(frozen=True)
class LogSpec:
    """Speed log. ``model="enu"`` is the paper's (ENU velocity + white noise); ``"body"`` is a
    forward/lateral log with scale factor that measures velocity through the water (sea
    current)."""

    rate_hz: float = field(default=1.0, metadata=POSITIVE)
    model: str = field(default="enu", metadata={"choices": ("enu", "body")})
    white_m_s: float = field(default=0.8, metadata=NONNEG)
    scale_factor_ppm: float = 0.0
    current_east_m_s: float = 0.0
    current_north_m_s: float = 0.0


@dataclass(frozen=True)
class GravimeterSpec:
    """Marine gravimeter: gamma + dg_true - E_c + bias + drift t + white noise."""

    rate_hz: float = field(default=1.0, metadata=POSITIVE)
    white_mgal: float = field(default=5.0, metadata=NONNEG)
    bias_mgal: float = 0.0
    drift_mgal_h: float = 0.0


@dataclass(frozen=True)
class DepthSpec:
    """Depth/height sensor (pressure gauge or sea surface): true height + white noise."""

    rate_hz: float = field(default=1.0, metadata=POSITIVE)
    white_m: float = field(default=0.0, metadata=NONNEG)


@dataclass(frozen=True)
class InitialUncertainty:
    """1-sigma initial navigation errors: the simulator draws the SINS's initial error from
    them and every estimator starts with this covariance."""

    level_arcmin: float = field(default=0.5, metadata=NONNEG)
    heading_arcmin: float = field(default=3.0, metadata=NONNEG)
    velocity_m_s: float = field(default=0.1, metadata=NONNEG)
    position_m: float = field(default=100.0, metadata=NONNEG)


@dataclass(frozen=True)
class FaultWindow:
    """A fault active over [start_s, start_s + duration_s) (s from the scenario start): a log
    or gravimeter dropout, or an IMU gap."""

    start_s: float = field(metadata=NONNEG)
    duration_s: float = field(metadata=POSITIVE)


@dataclass(frozen=True)
class OutlierFault:
    """Gravimeter outliers of +-``magnitude_mgal`` (random sign) in a window, either one every
    1/``rate_hz`` s from ``start_s`` or ``count`` samples drawn at random (exactly one of the
    two)."""

    start_s: float = field(metadata=NONNEG)
    duration_s: float = field(metadata=POSITIVE)
    magnitude_mgal: float = field(metadata=POSITIVE)
    rate_hz: float | None = field(default=None, metadata=POSITIVE)
    count: int | None = field(default=None, metadata={"min": 1})


@dataclass(frozen=True)
class StepFault:
    """A gravimeter step: ``magnitude_mgal`` (non-zero) added to every reading from ``start_s``."""

    start_s: float = field(metadata=NONNEG)
    magnitude_mgal: float


@dataclass(frozen=True)
class SeaCurrent:
    """A horizontal sea current (ENU, m/s) the estimators do not know: the log measures the
    velocity through the water, ground velocity minus current (both log models)."""

    east_m_s: float = 0.0
    north_m_s: float = 0.0


@dataclass(frozen=True)
class MapCrop:
    """Crop the on-board map database to a lat/lon box (deg; unset sides are not cropped): the
    track leaves the map where it crosses the box's edge and comes back if it turns round."""

    lat_min_deg: float | None = field(default=None, metadata=LATITUDE)
    lat_max_deg: float | None = field(default=None, metadata=LATITUDE)
    lon_min_deg: float | None = field(default=None, metadata=LONGITUDE)
    lon_max_deg: float | None = field(default=None, metadata=LONGITUDE)


@dataclass(frozen=True)
class Faults:
    """The ``[faults]`` section (module docstring); empty by default (no faults)."""

    log_dropout: tuple[FaultWindow, ...] = ()
    gravimeter_dropout: tuple[FaultWindow, ...] = ()
    gravimeter_outlier: tuple[OutlierFault, ...] = ()
    gravimeter_step: tuple[StepFault, ...] = ()
    imu_gap: tuple[FaultWindow, ...] = ()
    sea_current: SeaCurrent = field(default_factory=SeaCurrent)
    map_crop: MapCrop | None = None

    @property
    def any(self):
        """Whether any fault is declared."""
        return bool(self.log_dropout or self.gravimeter_dropout or self.gravimeter_outlier
                    or self.gravimeter_step or self.imu_gap or self.map_crop is not None
                    or self.sea_current != SeaCurrent())


#: The list-valued fault kinds and the dataclass of each entry.
FAULT_LISTS = {"log_dropout": FaultWindow, "gravimeter_dropout": FaultWindow,
               "gravimeter_outlier": OutlierFault, "gravimeter_step": StepFault, "imu_gap": FaultWindow}


@dataclass(frozen=True)
class Scenario:
    """A validated scenario. ``text`` is the file's exact content (saved in every stream)."""

    name: str
    duration_s: float
    initial: InitialState
    segments: tuple[Segment, ...]
    imu: ImuSpec
    log: LogSpec
    gravimeter: GravimeterSpec
    depth: DepthSpec
    field: FieldSpec
    map: MapSpec
    uncertainty: InitialUncertainty
    estimator: dict
    text: str
    source: str
    description: str = ""
    faults: Faults = field(default_factory=Faults)


def _build_segment(table, source, index):
    prefix = f"segment[{index}]"
    if not isinstance(table, dict) or "kind" not in table:
        raise ScenarioError(source, f"{prefix}.kind", "every segment needs a kind")
    kind = table["kind"]
    if not isinstance(kind, str) or kind not in SEGMENT_KINDS:
        raise ScenarioError(source, f"{prefix}.kind", f"{kind!r} is not one of {', '.join(SEGMENT_KINDS)}")
    required, optional = SEGMENT_KINDS[kind]
    for key in table:
        if key != "kind" and key not in required | optional:
            allowed = sorted(required | optional)
            err = unknown_key_error(source, f"{prefix}.{key}", key, allowed)
            if "unit suffix" in str(err):
                raise err
            raise ScenarioError(source, f"{prefix}.{key}",
                                f"not a key of a {kind!r} segment (expected {', '.join(allowed)})")
    for key in sorted(required):
        if key not in table:
            raise ScenarioError(source, f"{prefix}.{key}", f"required for a {kind!r} segment")
    if kind == "turn" and ("duration_s" in table) == ("to_heading_deg" in table):
        raise ScenarioError(source, prefix, "a turn needs exactly one of duration_s or to_heading_deg")
    if kind == "turn" and not isinstance(table["rate_deg_s"], bool) and table["rate_deg_s"] == 0:
        raise ScenarioError(source, f"{prefix}.rate_deg_s", "a turn rate must not be zero")
    return build_dataclass(Segment, table, source, prefix)


def _check_window(source, path, start_s, duration_s, scenario_s, strict_end=False):
    """Refuse a fault window starting at or after the scenario's end or ending after it
    (``strict_end``: at or after it)."""
    if start_s >= scenario_s:
        raise ScenarioError(source, f"{path}.start_s", f"value {start_s!r} s is not before the "
                                                       f"scenario's end (duration_s = {scenario_s!r} s)")
    end = start_s + duration_s
    if end > scenario_s or (strict_end and end >= scenario_s):
        rel = "before" if strict_end else "at or before"
        raise ScenarioError(source, f"{path}.duration_s",
                            f"the window ends at {end!r} s; it must end {rel} the scenario's end "
                            f"(duration_s = {scenario_s!r} s)")


def _build_faults(table, source, scenario_s):
    """The ``[faults]`` section as :class:`Faults`, each window checked against the duration."""
    if not isinstance(table, dict):
        raise ScenarioError(source, "faults", f"expected a table, got {table!r}")
    known = [f.name for f in dataclasses.fields(Faults)]
    kwargs = {}
    for key, value in table.items():
        path = f"faults.{key}"
        if key not in known:
            raise unknown_key_error(source, path, key, known)
        if key in FAULT_LISTS:
            if not isinstance(value, list):
                raise ScenarioError(source, path, f"expected an array of tables ([[{path}]]), got {value!r}")
            entries = []
            for i, entry in enumerate(value):
                item = build_dataclass(FAULT_LISTS[key], entry, source, f"{path}[{i}]")
                _check_fault(source, f"{path}[{i}]", key, item, scenario_s)
                entries.append(item)
            kwargs[key] = tuple(entries)
        elif key == "sea_current":
            kwargs[key] = build_dataclass(SeaCurrent, value, source, path)
        else:
            crop = build_dataclass(MapCrop, value, source, path)
            for lo, hi in (("lat_min_deg", "lat_max_deg"), ("lon_min_deg", "lon_max_deg")):
                a, b = getattr(crop, lo), getattr(crop, hi)
                if a is not None and b is not None and not a < b:
                    raise ScenarioError(source, f"{path}.{hi}", f"value {b!r} must be greater than {lo} = {a!r}")
            kwargs[key] = crop
    return Faults(**kwargs)


def _check_fault(source, path, kind, item, scenario_s):
    """Per-kind checks of one fault entry beyond types and ranges."""
    if kind == "gravimeter_step":
        if item.start_s >= scenario_s:
            raise ScenarioError(source, f"{path}.start_s", f"value {item.start_s!r} s is not before the "
                                                           f"scenario's end (duration_s = {scenario_s!r} s)")
        if item.magnitude_mgal == 0.0:
            raise ScenarioError(source, f"{path}.magnitude_mgal", "a step of 0 mGal is no fault; give a non-zero value")
        return
    _check_window(source, path, item.start_s, item.duration_s, scenario_s, strict_end=kind == "imu_gap")
    if kind == "gravimeter_outlier" and (item.rate_hz is None) == (item.count is None):
        raise ScenarioError(source, path, "an outlier fault needs exactly one of rate_hz or count")


def parse_scenario(text, source="<string>"):
    """Parse scenario TOML text into a :class:`Scenario`.

    Parameters
    ----------
    text : str
        The TOML document.
    source : str
        The file name used in error messages.
    """
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(source, "<toml>", f"not valid TOML: {exc}") from None
    known = {"scenario", "initial", "segment", "imu", "log", "gravimeter", "depth", "field",
             "map", "uncertainty", "estimator", "faults"}
    for key in doc:
        if key not in known:
            raise ScenarioError(source, key, f"unknown section (expected one of {', '.join(sorted(known))})")
    head = doc.get("scenario", {})
    if not isinstance(head, dict):
        raise ScenarioError(source, "scenario", f"expected a table, got {head!r}")
    for key in head:
        if key not in ("name", "duration_s", "description"):
            raise unknown_key_error(source, f"scenario.{key}", key, ["name", "duration_s", "description"])
    if "name" not in head or not isinstance(head["name"], str) or not head["name"]:
        raise ScenarioError(source, "scenario.name", "a non-empty string is required")
    duration = head.get("duration_s")
    if (isinstance(duration, bool) or not isinstance(duration, (int, float)) or not duration > 0
            or duration == float("inf")):
        raise ScenarioError(source, "scenario.duration_s", f"must be a positive number of seconds, got {duration!r}")
    if "initial" not in doc:
        raise ScenarioError(source, "initial", "the [initial] section is required")
    segments = doc.get("segment", [])
    if not isinstance(segments, list) or not segments:
        raise ScenarioError(source, "segment", "at least one [[segment]] is required")
    estimator = doc.get("estimator", {})
    if not isinstance(estimator, dict):
        raise ScenarioError(source, "estimator", "expected a table")
    description = head.get("description", "")
    if not isinstance(description, str):
        raise ScenarioError(source, "scenario.description", f"expected a string, got {description!r}")
    return Scenario(
        name=head["name"],
        duration_s=float(duration),
        description=description,
        initial=build_dataclass(InitialState, doc["initial"], source, "initial"),
        segments=tuple(_build_segment(s, source, i) for i, s in enumerate(segments)),
        imu=build_dataclass(ImuSpec, doc.get("imu", {}), source, "imu"),
        log=build_dataclass(LogSpec, doc.get("log", {}), source, "log"),
        gravimeter=build_dataclass(GravimeterSpec, doc.get("gravimeter", {}), source, "gravimeter"),
        depth=build_dataclass(DepthSpec, doc.get("depth", {}), source, "depth"),
        field=build_dataclass(FieldSpec, doc.get("field", {}), source, "field"),
        map=build_dataclass(MapSpec, doc.get("map", {}), source, "map"),
        uncertainty=build_dataclass(InitialUncertainty, doc.get("uncertainty", {}), source, "uncertainty"),
        estimator=estimator,
        faults=_build_faults(doc.get("faults", {}), source, float(duration)),
        text=text,
        source=str(source),
    )


def load_scenario(path, duration_s=None):
    """Read and validate a scenario file.

    Parameters
    ----------
    path : path-like
        The TOML file (``data/scenarios/*.toml`` are annotated examples).
    duration_s : float, optional
        Cut the scenario to its first ``duration_s`` seconds (:func:`with_duration`).

    Returns
    -------
    Scenario
        See :func:`parse_scenario`; refusals raise :class:`gravnav_fg.errors.ScenarioError`.
    """
    text = read_toml_text(path)
    if duration_s is not None:
        text = with_duration(text, duration_s, str(path))
    return parse_scenario(text, source=str(path))


def with_value(text, table, key, value, source="<scenario>"):
    """Scenario text with ``key = value`` of TOML table ``[table]`` replaced (the line's
    comment is dropped); the result must parse and carry the new value."""
    lines = text.splitlines(keepends=True)
    section = None
    for i, line in enumerate(lines):
        stripped = line.split("#", 1)[0].strip()
        if stripped.startswith("["):
            section = stripped
        elif section == f"[{table}]" and re.match(rf"{re.escape(key)}\s*=", stripped):
            lines[i] = f"{key} = {json.dumps(value)}\n"
            new = "".join(lines)
            parse_scenario(new, source)
            return new
    raise ScenarioError(source, f"{table}.{key}", f"cannot be rewritten (expected a line '{key} = ...' in the "
                                                  f"[{table}] table)")


def with_table(text, table, values, comment="", source="<scenario>"):
    """Scenario text with TOML table ``[table]`` replaced by ``values`` (a dict of strings and
    numbers; the old table's lines, up to the next table header, are dropped; appended at the
    end if there was none), headed by ``comment`` lines; the result must parse."""
    lines = text.splitlines(keepends=True)
    start = next((i for i, line in enumerate(lines) if line.split("#", 1)[0].strip() == f"[{table}]"), None)
    end = start
    if start is not None:
        end = next((i for i in range(start + 1, len(lines)) if lines[i].split("#", 1)[0].strip().startswith("[")),
                   len(lines))
        while len(lines) > end > start + 1 and lines[end - 1].lstrip().startswith("#"):   # the next table's
            end -= 1
    block = [f"# {line}\n" for line in comment.splitlines()] + [f"[{table}]\n"]
    block += [f"{key} = {json.dumps(value)}\n" for key, value in values.items()]
    if start is None:
        head = "".join(lines).rstrip("\n") + "\n\n"
        new = head + "".join(block)
    else:
        while start > 0 and lines[start - 1].lstrip().startswith("#"):        # this table's comments
            start -= 1
        new = "".join(lines[:start] + block + lines[end:])
    parse_scenario(new, source)
    return new


def with_duration(text, duration_s, source="<scenario>"):
    """Scenario text with ``[scenario] duration_s`` replaced (the motion is cut there)."""
    return with_value(text, "scenario", "duration_s", float(duration_s), source)
