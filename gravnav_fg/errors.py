"""Error types for user input (each message names the file, the key or variable and the value),
and the checks of output paths that the commands run before doing any work."""

import math
from pathlib import Path


class InputError(ValueError):
    """Bad user-supplied input (scenario, map, stream, CSV).

    The CLI turns it into a one-line message and exit status 2, without a traceback.

    Parameters
    ----------
    source : str
        The file (or other source) the bad input came from.
    key : str
        The key, variable or column at fault.
    message : str
        What is wrong and what is expected.
    """

    def __init__(self, source, key, message):
        self.source = str(source)
        self.key = str(key)
        self.detail = str(message)
        super().__init__(f"{self.source}: {self.key}: {message}")

    def __reduce__(self):
        # picklable with its three arguments, so that an error raised in a worker process
        # reaches the command line unchanged
        return type(self), (self.source, self.key, self.detail)


class ScenarioError(InputError):
    """A scenario TOML file is invalid."""


class MapError(InputError):
    """A gravity map grid is invalid or unreadable."""


class StreamError(InputError):
    """A stream or solution file is invalid, truncated or unreadable."""


def check_output_file(path, option="--out"):
    """``path`` as a :class:`~pathlib.Path` if a file can be written there, checked before any
    work is done: refuse an existing directory and a missing parent directory (InputError
    naming the path and the option)."""
    path = Path(path)
    if path.is_dir():
        raise InputError(path, option, "is a directory; give the name of a file to write")
    if not path.parent.is_dir():
        raise InputError(path, option, f"cannot be written: directory {path.parent} does not exist")
    return path


def check_output_directory(path, option="--out"):
    """``path`` as a :class:`~pathlib.Path` if it is, or can be made, a directory: refuse an
    existing file and a missing parent directory."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise InputError(path, option, "exists and is not a directory")
    if not path.exists() and not path.parent.is_dir():
        raise InputError(path, option, f"cannot be made: directory {path.parent} does not exist")
    return path


def check_positive_seconds(value, option, zero=False):
    """``value`` if it is a positive (``zero``: or zero) finite number of seconds, else
    InputError naming ``option``."""
    if not (math.isfinite(value) and (value >= 0 if zero else value > 0)):
        raise InputError(option, value, f"must be a {'non-negative' if zero else 'positive'} finite number of seconds")
    return value
