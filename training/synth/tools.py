"""The SUMO programs the twin runs (netconvert, sumo), found in the installed eclipse-sumo package.

eclipse-sumo puts the binaries in its own directory, <site-packages>/sumo/bin (the package's
SUMO_HOME), and only small Python wrappers into the environment's bin directory. That directory is
on PATH only while the environment is activated: `/path/to/venv/bin/trajpred synth` run from a
script, a cron job or an IDE has no netconvert on PATH. So the binaries are looked up in the
package, never on PATH (which could also hold a SUMO of another version than the pinned libsumo).
"""

from __future__ import annotations

import importlib.metadata
import importlib.util
import os
import sys
from pathlib import Path

PACKAGE = "eclipse-sumo"
"""The distribution that ships SUMO's programs (its import name is `sumo`)."""


class MissingToolError(FileNotFoundError):
    """A SUMO program that is not installed here; the message names it and how to install it."""


def _requirement() -> str:
    """eclipse-sumo as trajpred's train extra pins it, e.g. 'eclipse-sumo==1.28.0'."""
    try:
        requirements = importlib.metadata.requires("trajpred") or []
    except importlib.metadata.PackageNotFoundError:
        requirements = []
    for requirement in requirements:
        spec = requirement.split(";", 1)[0].strip()
        if spec.startswith(PACKAGE):
            return spec
    return PACKAGE


def _missing(name: str, why: str) -> MissingToolError:
    return MissingToolError(
        f"{name} not found: {why}; install it with pip install 'trajpred[train]' (or pip install '{_requirement()}')"
    )


def sumo_home() -> Path | None:
    """The installed eclipse-sumo package's directory (its SUMO_HOME), or None if it is not installed.

    Found without importing the package: importing it sets SUMO_HOME in this process's environment.
    """
    spec = importlib.util.find_spec("sumo")
    if spec is None or spec.origin is None:
        return None
    return Path(spec.origin).parent


def sumo_tool(name: str) -> str:
    """Absolute path of the SUMO program `name` ('netconvert', 'sumo'); raises MissingToolError."""
    home = sumo_home()
    if home is None:
        raise _missing(name, f"SUMO's programs come with the {PACKAGE} package, which {sys.executable} does not have")
    path = home / "bin" / name
    if not path.is_file() or not os.access(path, os.X_OK):
        raise _missing(name, f"the {PACKAGE} package at {home} has no executable bin/{name}")
    return str(path)


def tool_env() -> dict[str, str]:
    """The environment to run a SUMO program in: this one, with SUMO_HOME (which the programs need
    to validate their XML input) defaulting to the package's, as eclipse-sumo's own wrappers do."""
    env = dict(os.environ)
    home = sumo_home()
    if home is not None:
        env.setdefault("SUMO_HOME", str(home))
    return env
