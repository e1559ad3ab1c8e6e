"""TOML tables -> validated dataclasses: every configuration the project reads (scenarios,
estimator configurations, map production) declares its keys once, as dataclass fields whose
``metadata`` gives the allowed range or choices, and is read by :func:`build_dataclass`.

Refusals raise :class:`gravnav_fg.errors.ScenarioError` naming the file, the key as a dotted
path (``imu.gyro.bias_deg_h``) and the value; a key whose quantity is known but whose unit
suffix is not (``bias_deg_s`` for ``bias_deg_h``) is refused with the expected spelling.
"""

import dataclasses
from pathlib import Path

from .errors import ScenarioError

#: Field metadata: a number >= 0, > 0, a latitude and a longitude in degrees.
NONNEG = {"min": 0.0}
POSITIVE = {"min": 0.0, "exclusive": True}
LATITUDE = {"min": -90.0, "max": 90.0}
LONGITUDE = {"min": -180.0, "max": 360.0}

#: Words that may end a key as its unit (``speed_m_s`` -> ``m``, ``s``); a key whose stem
#: (the key without its trailing unit words) matches a known key's is a unit misspelling.
UNIT_WORDS = frozenset({"s", "ms", "min", "h", "hz", "khz", "deg", "rad", "arcsec", "arcmin", "sqrt",
                        "ug", "mg", "g", "ppm", "pct", "m", "km", "mm", "cm", "ft", "nm", "kn", "kt",
                        "knots", "mps", "mgal", "gal", "gu", "um", "s2", "ms2", "mrad", "urad"})


def _check_value(source, key, value, f):
    """Type- and range-check one value against a dataclass field's annotation and metadata."""
    meta = f.metadata
    if f.type in (str,) or f.type == "str":
        if not isinstance(value, str):
            raise ScenarioError(source, key, f"expected a string, got {value!r}")
        if "choices" in meta and value not in meta["choices"]:
            raise ScenarioError(source, key, f"{value!r} is not one of {', '.join(meta['choices'])}")
        return value
    if f.type in (bool, "bool"):
        if not isinstance(value, bool):
            raise ScenarioError(source, key, f"expected true or false, got {value!r}")
        return value
    if f.type in (int, "int", int | None):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(source, key, f"expected an integer, got {value!r}")
        if "min" in meta and value < meta["min"]:
            raise ScenarioError(source, key, f"value {value!r} must be >= {meta['min']}")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(source, key, f"expected a number, got {value!r}")
    value = float(value)
    if value != value or value in (float("inf"), float("-inf")):
        raise ScenarioError(source, key, f"expected a finite number, got {value!r}")
    lo = meta.get("min")
    if lo is not None and (value < lo or (meta.get("exclusive") and value == lo)):
        rel = ">" if meta.get("exclusive") else ">="
        raise ScenarioError(source, key, f"value {value!r} must be {rel} {lo}")
    hi = meta.get("max")
    if hi is not None and value > hi:
        raise ScenarioError(source, key, f"value {value!r} must be <= {hi}")
    return value


def _stem(key):
    """A key without its trailing unit words (:data:`UNIT_WORDS`)."""
    words = key.lower().split("_")
    while len(words) > 1 and words[-1] in UNIT_WORDS:
        words.pop()
    return "_".join(words)


def unknown_key_error(source, path, key, known):
    """The ScenarioError for an unknown ``key``: a unit misspelling when a known key has the
    same stem (``bias_deg_s`` -> ``bias_deg_h``), else the list of known keys."""
    same = [k for k in known if k != key and _stem(k) == _stem(key) and _stem(k) != k]
    if same:
        return ScenarioError(source, path, f"unknown key: unit suffix missing or not understood; this quantity "
                                           f"is given as {' or '.join(same)}")
    return ScenarioError(source, path, f"unknown key (expected one of {', '.join(known)})")


def build_dataclass(cls, table, source, prefix):
    """Build dataclass ``cls`` from a TOML table, refusing unknown keys and bad values."""
    if not isinstance(table, dict):
        raise ScenarioError(source, prefix, f"expected a table, got {table!r}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in table.items():
        path = f"{prefix}.{key}" if prefix else key
        if key not in fields:
            raise unknown_key_error(source, path, key, list(fields))
        f = fields[key]
        if dataclasses.is_dataclass(f.default_factory if f.default_factory is not dataclasses.MISSING else None):
            kwargs[key] = build_dataclass(f.default_factory, value, source, path)
        else:
            kwargs[key] = _check_value(source, path, value, f)
    missing = [n for n, f in fields.items() if n not in kwargs
               and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
    if missing:
        raise ScenarioError(source, f"{prefix}.{missing[0]}" if prefix else missing[0], "required key is missing")
    return cls(**kwargs)


def read_toml_text(path):
    """The text of a configuration file, or a ScenarioError naming it (unreadable, not UTF-8)."""
    path = Path(path)
    try:
        return path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ScenarioError(path, "<file>", f"cannot be read: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise ScenarioError(path, "<file>", "is not UTF-8 text") from None
