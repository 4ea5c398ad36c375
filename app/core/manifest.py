"""The manifest of an exported model: what `model_store/<name>/<version>/manifest.json` holds.

One typed model (pydantic) for every party: training describes its run (`ModelDescription`),
export adds what it alone knows (contract, files, normalisation, spread, parity) and writes the
whole `Manifest`; the service loads and checks it, refusing a model whose contract differs from
the code's (app.core.contract); `/v1/model` returns it; tests build it. No numpy needed to read it.

The free-form reports (`trained_on.statistics`, `training`'s per-network summaries, `metrics`)
stay plain JSON objects: they are written for people and read by no code path that serves.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from app.core.contract import HORIZON_STEPS, contract_mismatches, min_history_steps, uses_surroundings

MANIFEST_FILE = "manifest.json"
INTENTION_FILE = "intention.onnx"
TRAJECTORY_FILE = "trajectory.onnx"

SPREAD_OUTPUT = "spreads"
"""Name of the trajectory graph's optional second output: (B, HORIZON_STEPS, 2) float32, metres."""
SPREAD_COLUMNS: tuple[str, str] = ("sigma_y", "sigma_x")
"""Its columns: the spread of the longitudinal (y) and lateral (x) position, a Gaussian's standard
deviation or a Student-t's scale (Spread.distribution)."""


class ManifestError(ValueError):
    """A model directory that cannot be served: missing files, bad JSON, contract mismatch."""


class _Part(BaseModel):
    # A misspelt key is an error, not a silently absent value.
    model_config = ConfigDict(extra="forbid")


class RoadInfo(_Part):
    """The road the model was trained on, its default when a request names none."""

    name: str
    markings: list[float] = Field(min_length=2, description="lane markings, m, increasing")


class TrainedOn(BaseModel):
    """What the model learnt from, said plainly (training.datasets.describe_data)."""

    model_config = ConfigDict(extra="allow")  # the statistics grow with the data readers

    kind: str = Field(description="simulated, highd, ngsim, mixed, or none (untrained test models)")
    description: str
    files: list[dict[str, Any]] = Field(default_factory=list)
    statistics: dict[str, Any] = Field(default_factory=dict)


class Training(BaseModel):
    """How the run went: its settings and each network's summary (epochs, losses)."""

    model_config = ConfigDict(extra="allow")

    config: dict[str, Any]
    windows: dict[str, Any]
    intention: dict[str, Any]
    trajectory: dict[str, Any]
    no_intention: dict[str, Any] | None = None
    spread: dict[str, Any] | None = None
    wall_time_s: float | None = None
    command: str = ""


class DataSplit(_Part):
    """How vehicles were split into train / val / test; evaluation remakes the split from it."""

    seed: int
    fractions: list[float]
    by: Literal["vehicle"] = "vehicle"
    counts: dict[str, Any] = Field(default_factory=dict)


class ModelDescription(_Part):
    """The part of the manifest that training writes: what, from what, how."""

    name: str
    version: str
    created: str | None = None
    code_revision: str | None = None
    uncommitted_changes: list[str] = Field(default_factory=list)
    road: RoadInfo
    trained_on: TrainedOn
    training: Training | None = None
    data_split: DataSplit | None = None
    metrics: dict[str, Any] = Field(default_factory=dict)


class NetworkNormalisation(_Part):
    feature_mean: list[float]
    feature_std: list[float]
    output_scale: list[float] | None = None


class Normalisation(_Part):
    note: str = "applied inside both ONNX graphs; inputs are raw features"
    intention: NetworkNormalisation
    trajectory: NetworkNormalisation


class Files(_Part):
    intention: str
    trajectory: str


class Parity(_Part):
    """Largest |ONNX - PyTorch| per exported graph (every output), on `windows` real windows."""

    max_abs_diff: dict[str, float]
    atol: float
    windows: int


SPREAD_DISTRIBUTIONS = ("gaussian", "student_t")
"""What sigma_x, sigma_y describe (Spread.distribution): a Gaussian's standard deviation, or a
Student-t's scale, with the degrees of freedom per step and axis in the calibration."""


def _positive_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and 0 < value < float("inf")


class Spread(_Part):
    """The trajectory graph's per-step spreads: present only in models that predict them.

    Per future step and mode, independent distributions of the longitudinal and lateral position
    around that mode's point, sigma in metres: Gaussians with standard deviation sigma, or, where
    calibration.distribution is "student_t", Student-t's of scale sigma with calibration.dof_x and
    dof_y degrees of freedom per step (training.spread, rule "student_t"; manifests without the
    key are Gaussian). Predicted on positions, not on a_y and x_dev: a_y errors are correlated
    over the horizon, and eq. 9-10 would need their whole covariance.
    """

    output: str = SPREAD_OUTPUT
    columns: list[str] = Field(default_factory=lambda: list(SPREAD_COLUMNS))
    unit: Literal["m"] = "m"
    shape: list[str | int] = Field(default_factory=lambda: ["batch", HORIZON_STEPS, len(SPREAD_COLUMNS)])
    calibration: dict[str, Any] = Field(
        default_factory=dict,
        description="how the spreads were scaled after training, and on what data; distribution "
        '("gaussian" when absent, or "student_t" with dof_x, dof_y: the degrees of freedom per step)',
    )

    @field_validator("columns")
    @classmethod
    def _known_columns(cls, value: list[str]) -> list[str]:
        if value != list(SPREAD_COLUMNS):
            raise ValueError(f"columns must be {list(SPREAD_COLUMNS)}, got {value}")
        return value

    @field_validator("calibration")
    @classmethod
    def _known_distribution(cls, value: dict[str, Any]) -> dict[str, Any]:
        # The one part of the free-form calibration that changes what an answer's sigma means.
        distribution = value.get("distribution", "gaussian")
        if distribution not in SPREAD_DISTRIBUTIONS:
            raise ValueError(f"distribution must be one of {list(SPREAD_DISTRIBUTIONS)}, got {distribution!r}")
        if distribution == "student_t":
            for key in ("dof_x", "dof_y"):
                dof = value.get(key)
                if not (isinstance(dof, list) and len(dof) == HORIZON_STEPS and all(map(_positive_number, dof))):
                    raise ValueError(f"a student_t calibration needs {key}: {HORIZON_STEPS} finite numbers > 0")
        return value

    @property
    def distribution(self) -> str:
        """What sigma_x, sigma_y describe: "gaussian" or "student_t"."""
        return self.calibration.get("distribution", "gaussian")

    @property
    def dof(self) -> tuple[list[float], list[float]] | None:
        """(nu_x, nu_y) per step of a Student-t model, None for a Gaussian one."""
        if self.distribution != "student_t":
            return None
        return list(self.calibration["dof_x"]), list(self.calibration["dof_y"])


class Manifest(ModelDescription):
    """The whole manifest.json of a model directory, as export writes it."""

    normalisation: Normalisation | None = None
    contract: dict[str, Any]
    files: Files
    ablations: dict[str, str] = Field(default_factory=dict)
    pytorch_weights: str | None = None
    parity: Parity
    spread: Spread | None = None
    lone_networks: str | None = Field(
        default=None,
        description='a model directory inside this one (its name, e.g. "lone") whose networks, which see no '
        "surroundings, predict the tracks whose surroundings are unknown (a single-track request without "
        "context); this directory's networks predict every track of an observed scene",
    )

    @field_validator("lone_networks")
    @classmethod
    def _plain_subdirectory(cls, value: str | None) -> str | None:
        # A name inside the model directory, so that the directory moves and ships as one.
        if value is not None and (not value or "/" in value or "\\" in value or value in (".", "..")):
            raise ValueError(f"must name a directory inside the model directory, got {value!r}")
        return value

    @field_validator("contract")
    @classmethod
    def _same_contract(cls, value: dict[str, Any]) -> dict[str, Any]:
        problems = contract_mismatches(value)
        if problems:
            raise ValueError(f"contract mismatch: {'; '.join(problems)}")
        return value

    @property
    def has_spread(self) -> bool:
        return self.spread is not None

    def to_json(self) -> str:
        """The file's text: absent optional parts are left out rather than written as null."""
        return self.model_dump_json(indent=2, exclude_none=True) + "\n"


def lone_networks_mismatches(manifest: Manifest, lone: Manifest) -> list[str]:
    """Why lone (the manifest of manifest.lone_networks) cannot answer for manifest's model: its
    answers must mean what the model's do (the same spreads, at least as short a history) and it
    must be what the name says (no surroundings, no lone networks of its own). Empty if it can."""
    problems = []
    features, lone_features = manifest.contract["features"], lone.contract["features"]
    if not uses_surroundings(features):
        problems.append("the model does not see the surroundings, so no track of it is lone")
    if uses_surroundings(lone_features):
        problems.append("the lone networks see the surroundings")
    if lone.lone_networks:
        problems.append("the lone networks have lone networks of their own")
    if min_history_steps(lone_features) > min_history_steps(features):
        problems.append(
            f"the lone networks need {min_history_steps(lone_features)} history steps, "
            f"the model {min_history_steps(features)}"
        )
    if (manifest.spread is None) != (lone.spread is None):
        problems.append("one has spreads and the other not")
    elif manifest.spread is not None and lone.spread is not None:
        if (manifest.spread.distribution, manifest.spread.dof) != (lone.spread.distribution, lone.spread.dof):
            problems.append("their spreads are different distributions")
    return problems


def _one_line(exc: ValidationError) -> str:
    """Each problem as `field.path: message`, joined: names what is wrong in one line."""
    parts = []
    for error in exc.errors():
        where = ".".join(str(part) for part in error["loc"])
        message = error["msg"].removeprefix("Value error, ")
        parts.append(f"{where}: {message}" if where else message)
    return "; ".join(parts)


def parse_manifest(text: str, where: str = MANIFEST_FILE) -> Manifest:
    """A manifest from its JSON text; raises ManifestError naming each bad or missing field."""
    try:
        return Manifest.model_validate_json(text)
    except ValidationError as exc:
        if any(error["type"] == "json_invalid" for error in exc.errors()):
            raise ManifestError(f"{where}: unreadable manifest: {exc.errors()[0]['msg']}") from exc
        raise ManifestError(f"{where}: {_one_line(exc)}") from exc


def load_manifest(model_dir: str | Path) -> Manifest:
    """Reads and checks a model directory's manifest and that its files exist; raises
    ManifestError naming the problem."""
    model_dir = Path(model_dir)
    path = model_dir / MANIFEST_FILE
    if not path.is_file():
        raise ManifestError(f"{path}: no manifest (is this a model directory?)")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise ManifestError(f"{path}: unreadable manifest: {exc}") from exc
    manifest = parse_manifest(text, str(path))
    named = {"intention": manifest.files.intention, "trajectory": manifest.files.trajectory}
    named |= {f"ablation {name}": file for name, file in manifest.ablations.items()}
    for role, name in named.items():
        if not (model_dir / name).is_file():
            raise ManifestError(f"{path}: {role} model file {name!r} is missing")
    if manifest.lone_networks and not (model_dir / manifest.lone_networks / MANIFEST_FILE).is_file():
        raise ManifestError(f"{path}: lone_networks {manifest.lone_networks!r} is not a model directory inside it")
    return manifest
