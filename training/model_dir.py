"""Where `trajpred train` may write a model, decided before any minute of training is spent.

- A model directory that exists is never replaced unless the caller says --force: export would
  otherwise silently overwrite the shipped model.
- With no --out, the model goes to the next free version of `model_store/<name>/`.
- A model written into the project's own model_store/ is one that may ship, so it must come from
  a committed tree: code_revision then names exactly the code that made it. A dirty tree is
  refused there unless the caller allows it, and the manifest then lists what was uncommitted.
"""

from __future__ import annotations

import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

PROJECT_ROOT = Path(__file__).resolve().parents[1]
"""The checkout this code runs from (in an installed copy, site-packages: no git there)."""
PROJECT_STORE = PROJECT_ROOT / "model_store"
"""The store whose models ship with the project (and in its container)."""
DEFAULT_STORE = Path("model_store")
"""Where --out defaults to a new version: the current directory's store, as `trajpred serve` reads."""
DEFAULT_NAME = "dual_lstm"


class ModelDirError(ValueError):
    """The requested model directory cannot be written (exists, or a dirty tree for the store)."""


@dataclass(frozen=True)
class Revision:
    """The code that trains: its git commit and the paths git reports as changed (empty: clean)."""

    commit: str  # 40 hex digits, or 'unknown' outside a git checkout
    uncommitted: tuple[str, ...]

    @property
    def label(self) -> str:
        """'<commit>' for a clean tree, '<commit>+dirty' otherwise (as manifests record it)."""
        return self.commit + ("+dirty" if self.uncommitted else "")


def code_revision(root: Path = PROJECT_ROOT) -> Revision:
    """The git revision of the checkout at root; untracked files count as uncommitted changes."""
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, check=True)
        status = subprocess.run(["git", "status", "--porcelain"], cwd=root, capture_output=True, text=True, check=True)
    except (OSError, subprocess.CalledProcessError):
        return Revision("unknown", ())
    changed = tuple(line[3:] for line in status.stdout.splitlines() if line.strip())
    return Revision(head.stdout.strip(), changed)


def add_out_options(parser) -> None:
    """--out, --force and --allow-dirty: where a command that writes a model writes it (choose_out_dir)."""
    parser.add_argument(
        "--out",
        default=None,
        help="model directory <store>/<name>/<version> (default: the next free version of model_store/dual_lstm)",
    )
    parser.add_argument("--force", action="store_true", help="replace --out if it exists")
    parser.add_argument(
        "--allow-dirty",
        action="store_true",
        help="write into the project's model_store from a tree with uncommitted changes (listed in the manifest)",
    )


def next_version(store: Path, name: str = DEFAULT_NAME) -> Path:
    """store/name/<1 + the largest integer version there> (1 if there is none)."""
    versions = [int(p.name) for p in (store / name).glob("*") if p.is_dir() and p.name.isdigit()]
    return store / name / str(max(versions, default=0) + 1)


def is_inside(path: Path, parent: Path) -> bool:
    try:
        path.resolve().relative_to(parent.resolve())
        return True
    except ValueError:
        return False


def choose_out_dir(
    out: str | None,
    force: bool,
    allow_dirty: bool,
    revision: Revision,
    default_store: Path = DEFAULT_STORE,
    shipped_store: Path = PROJECT_STORE,
) -> Path:
    """The directory to train into, or ModelDirError saying why not and what to pass instead."""
    out_dir = Path(out) if out else next_version(default_store)
    if out_dir.exists() and not force:
        raise ModelDirError(f"{out_dir} exists; pass --force to replace it, or choose another --out")
    if is_inside(out_dir, shipped_store) and revision.uncommitted and not allow_dirty:
        shown = ", ".join(revision.uncommitted[:5]) + (" ..." if len(revision.uncommitted) > 5 else "")
        raise ModelDirError(
            f"{out_dir} is in the project's model_store but the tree has uncommitted changes ({shown}); "
            "commit them first (a shipped model names the commit that made it), or pass --allow-dirty"
        )
    return out_dir


def move_into_place(staging: Path, out_dir: Path) -> None:
    """Moves a finished model directory from staging to out_dir. An existing out_dir (--force) is
    set aside first and removed after, so that out_dir never lacks a whole model; names starting
    with a dot, as the set-aside one, are skipped by the store (app.settings)."""
    if out_dir.exists():
        retired = out_dir.with_name(f".{out_dir.name}.old")
        shutil.rmtree(retired, ignore_errors=True)
        out_dir.rename(retired)
        staging.rename(out_dir)
        shutil.rmtree(retired, ignore_errors=True)
    else:
        staging.rename(out_dir)
