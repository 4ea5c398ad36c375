"""The dataset readers that `--data` knows, one entry each in READERS.

An entry declares everything the rest of the project asks of a format: which paths are its files
(and which of them a directory holds), how to read one into Recordings, what kind of data it is
and how a model's manifest describes it, and where on the vehicle its positions are measured (the
replay draws the box from it). training/data/sources.py dispatches on the entries,
training/datasets.py describes data by them and replay/recording.py places boxes by them.

A new format is one module beside ngsim.py and highd.py (its reader returning the same
Recording / Road, with a FormatError of its own that names file, line and column) and one entry
here. Its functions are named by "module:function" and imported when first called: every
`trajpred` start imports this module (through sources.add_data_option), while the readers pull in
numpy.
"""

from __future__ import annotations

import importlib
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

if TYPE_CHECKING:
    from training.data.tracks import Recording, Road

REFERENCES: tuple[str, ...] = ("front", "centre")
"""Where on the vehicle a Track's (x, y) lies: the front bumper's centre or the box's centre."""


class Lazy:
    """The function `module:name`, imported when called; looked up again on every call, so a
    test that stands another module in (sys.modules) is heard."""

    def __init__(self, target: str):
        module, _, name = target.partition(":")
        if not module or not name:
            raise ValueError(f"expected 'module:function', got {target!r}")
        self.target = target
        self._module, self._name = module, name

    def resolve(self) -> Callable[..., Any]:
        """The function itself (imports its module)."""
        return getattr(importlib.import_module(self._module), self._name)

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        return self.resolve()(*args, **kwargs)

    def __repr__(self) -> str:
        return f"Lazy({self.target!r})"


@dataclass(frozen=True)
class Reader:
    """One dataset format that `--data` may name."""

    name: str  # as its users call it, in messages: "highD"
    help: str  # what --data takes of it, for --help: "highD recordings (DIR/NN or one of its files)"
    # read(path) -> Recording or list of Recordings when own_road, else read(path, road); road
    # None: the reader chooses it (NGSIM: from the file's name).
    read: Callable[..., Any]
    # claims(path) -> bool: path is one of this format's files (or a name for them, as highD's
    # prefix DIR/NN). None: the fallback, every path no other reader claims; exactly one has None.
    claims: Callable[[str], bool] | None
    kinds: dict[str, str]  # each kind of data it may hold, as a manifest names it -> its description
    reference: Literal["front", "centre"]  # where on the vehicle its positions are (REFERENCES)
    kind_of: Callable[[str], str] | None = None  # kind_of(path) -> one of kinds; None: its only kind
    # lists(directory) -> the paths of its recordings in a directory, in order; None: none are.
    lists: Callable[[str], list[str]] | None = None
    listed: str = ""  # what lists looks for, in the error naming a directory that holds none
    own_road: bool = False  # the files carry their lane markings: a forced road is refused

    def __post_init__(self) -> None:
        if self.reference not in REFERENCES:
            raise ValueError(f"{self.name}: reference must be one of {REFERENCES}, got {self.reference!r}")
        if self.kind_of is None and len(self.kinds) != 1:
            raise ValueError(f"{self.name}: several kinds need a kind_of")

    def kind(self, path: str) -> str:
        """The kind of data at path, as the manifest names it."""
        return self.kind_of(path) if self.kind_of is not None else next(iter(self.kinds))

    def recordings(self, path: str, road: Road | None = None) -> list[Recording]:
        """The Recordings at path, which this reader claims; road forces the road where the
        format has none of its own."""
        if self.own_road:
            if road is not None:
                raise ValueError(f"{path}: a {self.name} recording carries its own lane markings; drop --road")
            got = self.read(path)
        else:
            got = self.read(path, road)
        return list(got) if isinstance(got, list | tuple) else [got]


SIMULATED_DESCRIPTION = (
    "simulated data: the SUMO twin of I-80 made by `trajpred synth` (a SUMO simulation written "
    "in the NGSIM format), not real NGSIM recordings"
)
USER_SUPPLIED_DESCRIPTION = "user-supplied NGSIM-format files (origin not verified by trajpred)"
HIGHD_DESCRIPTION = (
    "real highD recordings (German motorways filmed from a drone; ika, RWTH Aachen University; "
    "licensed for non-commercial research only)"
)


def simulated_or_user_supplied(path: str) -> str:
    """The kind of an NGSIM file: simulated when a synth_manifest.json beside it lists it (`trajpred
    synth` wrote it), else user_supplied; its origin is never guessed from its content."""
    file = Path(path)
    synth = file.parent / "synth_manifest.json"
    if not synth.is_file():
        return "user_supplied"
    try:
        info = json.loads(synth.read_text())
        listed = {Path(f.get("file", f) if isinstance(f, dict) else f).name for f in info.get("files", [])}
    except (ValueError, AttributeError):
        return "user_supplied"
    return "simulated" if file.name in listed else "user_supplied"


NGSIM = Reader(
    name="NGSIM",
    help="NGSIM trajectory files",
    read=Lazy("training.data.ngsim:read_ngsim"),
    # The fallback: an NGSIM file has no telling name (native or CSV, told apart by content), and
    # for a path that is nothing, the NGSIM reader's error says what is wrong with it.
    claims=None,
    kinds={"simulated": SIMULATED_DESCRIPTION, "user_supplied": USER_SUPPLIED_DESCRIPTION},
    kind_of=simulated_or_user_supplied,
    reference="front",  # Local_X / Local_Y: the front bumper's centre (training/data/ngsim.py)
)

HIGHD = Reader(
    name="highD",
    help="highD recordings (DIR/NN or one of its files)",
    read=Lazy("training.data.highd:read_highd"),  # one Recording per driving direction
    claims=Lazy("training.data.highd:is_highd"),
    kinds={"highd": HIGHD_DESCRIPTION},
    reference="centre",  # the bounding box's centre (training/data/highd.py turns its corner into it)
    lists=Lazy("training.data.highd:recording_prefixes"),
    listed="highD recording (NN_tracks.csv[.gz])",
    own_road=True,
)

READERS: tuple[Reader, ...] = (NGSIM, HIGHD)
"""Every format, in the order --help names them; the fallback (claims None) is asked last."""


def reader_for(path: str) -> Reader:
    """The reader of a file or recording name: the first that claims it, else the fallback."""
    fallback = None
    for reader in READERS:
        if reader.claims is None:
            fallback = reader
        elif reader.claims(path):
            return reader
    if fallback is None:
        raise LookupError(f"{path}: no reader claims it, and none takes what the others do not")
    return fallback


def recordings_in(directory: str) -> list[str]:
    """The recordings a directory holds, every reader's that lists them; none is an error naming it."""
    found: list[str] = []
    for reader in READERS:
        if reader.lists is not None:
            found.extend(reader.lists(directory))
    if not found:
        looked_for = " or ".join(reader.listed for reader in READERS if reader.lists is not None)
        raise ValueError(f"{directory}: a directory, but it holds no {looked_for}")
    return found


def kind_descriptions() -> dict[str, str]:
    """Every kind of data any reader may hold -> its description."""
    return {kind: text for reader in READERS for kind, text in reader.kinds.items()}
