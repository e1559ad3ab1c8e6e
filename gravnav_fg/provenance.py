"""What produced a result: code version, commit, command line, and paths that stay valid on
another machine.

Results that are committed or shared (study summaries, metrics, reports) name files by
:func:`portable_path` (relative to a base directory, never absolute) and carry
:func:`provenance` (the command line and code that made them).
"""

import functools
import hashlib
import os
import shlex
import subprocess
import sys
from pathlib import Path

from . import __version__

PACKAGE_DIR = Path(__file__).resolve().parent


@functools.lru_cache(maxsize=1)
def code_version():
    """Package version plus a digest of the package's ``.py`` sources, e.g. ``0.1.0+3f2a9c01b7de``."""
    digest = hashlib.sha256()
    for path in sorted(PACKAGE_DIR.rglob("*.py")):
        digest.update(str(path.relative_to(PACKAGE_DIR)).encode())
        digest.update(path.read_bytes())
    return f"{__version__}+{digest.hexdigest()[:12]}"


@functools.lru_cache(maxsize=1)
def git_commit():
    """``git describe --always --dirty`` of the checkout the package was imported from, or
    ``None`` when it is not a git checkout (an installed package, a copy) or git is missing."""
    try:
        done = subprocess.run(["git", "describe", "--always", "--dirty", "--abbrev=12"], cwd=PACKAGE_DIR,
                              capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.TimeoutExpired):
        return None
    top = subprocess.run(["git", "rev-parse", "--show-toplevel"], cwd=PACKAGE_DIR, capture_output=True, text=True,
                         timeout=10)
    if done.returncode or top.returncode or Path(top.stdout.strip()) != PACKAGE_DIR.parent:
        return None  # not the project's own checkout (e.g. site-packages inside another repository)
    return done.stdout.strip() or None


def portable_path(path, *bases):
    """``path`` relative to the first of ``bases`` that contains it, else its file name alone.

    Parameters
    ----------
    path : path-like
    *bases : path-like
        Directories to try in order (default: the current working directory).

    Returns
    -------
    str
        A POSIX-style relative path; never absolute.
    """
    path = Path(os.path.abspath(path))
    for base in bases or (Path.cwd(),):
        try:
            return path.relative_to(Path(os.path.abspath(base))).as_posix()
        except ValueError:
            continue
    return path.name


def _portable_argument(arg):
    """A command-line argument with an absolute path (``/x/y`` or ``--opt=/x/y``) made
    portable (:func:`portable_path` relative to the working directory)."""
    option, sep, value = arg.rpartition("=") if arg.startswith("-") else ("", "", arg)
    return f"{option}{sep}{portable_path(value, os.getcwd())}" if os.path.isabs(value) else arg


def command_line(argv=None):
    """The command line of this process (``sys.argv``) as one shell-quoted string: a script
    as ``python <its portable path>``, an installed command (``gravnav``) by its name, and
    absolute paths among the arguments made portable (never a machine's directories)."""
    argv = list(sys.argv if argv is None else argv) or ["python"]
    if argv[0].endswith(".py"):
        program = ["python", portable_path(argv[0])]
    else:  # an installed command, or "-c" / "-m" of the interpreter
        program = ["python", argv[0]] if argv[0] in ("-c", "-m") else [Path(argv[0]).name]
    return shlex.join(program + [_portable_argument(arg) for arg in argv[1:]])


def provenance(argv=None):
    """Dict ``command``, ``code_version``, ``git_commit`` (or None) and ``python`` of this process."""
    return {"command": command_line(argv), "code_version": code_version(), "git_commit": git_commit(),
            "python": sys.version.split()[0]}
