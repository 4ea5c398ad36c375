"""The dual-LSTM predictor on ONNX Runtime: histories in, intention probabilities and modes out.

No web framework here: the REST and WebSocket handlers, the benchmark's and the evaluation's
callers all go through `Predictor.predict` (the service's batcher with each scene's surroundings
from `scene_neighbours`; a caller with one whole scene may call `predict_scene`). The order inside
is the paper's: the intention network first, then each intention's target lane through the core,
then the trajectory network once per intention (one batch of at most 3 N), then positions by
eq. 9-11.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnxruntime as ort

from app.core import contract, features, kinematics, road, surroundings
from app.core.manifest import ManifestError, load_manifest, lone_networks_mismatches
from app.scene import Scene


@dataclass(frozen=True)
class Predictions:
    """Predictions for N tracks; H = HORIZON_STEPS, modes in INTENTIONS order."""

    probabilities: np.ndarray  # (N, 3) intention probabilities, rows sum to 1
    mode_x: np.ndarray  # (N, 3, H) m, lateral position of each intention's trajectory
    mode_y: np.ndarray  # (N, 3, H) m, longitudinal position
    time_s: np.ndarray  # (H,) s after the last observed step
    # Models with spreads only (manifest.spread), else None. Per mode and step, a Gaussian on the
    # position around (mode_x, mode_y): standard deviations in m, and in world coordinates the
    # correlation of x and y (the road's axes turned into the world's); road-aligned it is 0.
    sigma_x: np.ndarray | None = None  # (N, 3, H) m, of the lateral (road) or world x position
    sigma_y: np.ndarray | None = None  # (N, 3, H) m, of the longitudinal (road) or world y position
    rho_xy: np.ndarray | None = None  # (N, 3, H), in [-1, 1]; world coordinates only

    @property
    def best(self) -> np.ndarray:
        """(N,) index of the most probable intention, whose mode is the answer."""
        return self.probabilities.argmax(axis=1)


def interleave(parts: list[tuple[np.ndarray, Predictions]], n: int) -> Predictions:
    """One Predictions of n tracks from parts that predicted disjoint rows of them: (rows (K,) int,
    their K predictions) each, the rows together covering 0 .. n-1. Road-aligned predictions (no
    rho_xy: app.world turns the joined ones into the world). Parts that disagree on having spreads
    cannot be joined: ValueError (a model's two sets of networks agree, Predictor checks)."""
    first = parts[0][1]
    if len({part.sigma_x is None for _, part in parts}) > 1 or any(part.rho_xy is not None for _, part in parts):
        raise ValueError("predictions joined row by row must all have spreads, or none, and be road-aligned")

    def gathered(name: str) -> np.ndarray | None:
        if getattr(first, name) is None:
            return None
        out = np.empty((n,) + getattr(first, name).shape[1:])
        for rows, part in parts:
            out[rows] = getattr(part, name)
        return out

    return Predictions(
        probabilities=gathered("probabilities"),
        mode_x=gathered("mode_x"),
        mode_y=gathered("mode_y"),
        time_s=first.time_s,
        sigma_x=gathered("sigma_x"),
        sigma_y=gathered("sigma_y"),
    )


def session_options(intra_op_threads: int = 1, inter_op_threads: int = 1) -> ort.SessionOptions:
    """Thread counts set explicitly: ORT's default follows the host's cores, not a container's.

    Spinning is off: with two intra-op threads spinning, single-track calls showed p99 spikes of
    several ms on the 2-core machines this runs on; one thread, or spinning off, avoided them.

    Memory patterns are off: ORT plans and keeps one block per input shape it has seen, and the
    batch size of every call differs (tracks per request, per frame, per edge lane). One process of
    `dual_lstm/12` after batches of 1 to 200 tracks: 191 against 251 MB RSS, a 200-track scene 87
    against 86.5 ms, a single track 0.845 against 0.834 ms (`dual_lstm/9`: 166 against 168 MB;
    docs/PERFORMANCE.md).
    """
    # A prediction service sends nothing anywhere: ORT's usage telemetry is off, on any host.
    ort.disable_telemetry_events()
    options = ort.SessionOptions()
    options.intra_op_num_threads = intra_op_threads
    options.inter_op_num_threads = inter_op_threads
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.enable_mem_pattern = False
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    options.add_session_config_entry("session.intra_op.allow_spinning", "0")
    options.add_session_config_entry("session.inter_op.allow_spinning", "0")
    return options


FeatureFn = Callable[[np.ndarray], np.ndarray]
"""A network as a function: features (B, T, F) float32 -> its output tensor (see the contract)."""
TrajectoryFn = Callable[[np.ndarray], np.ndarray | tuple[np.ndarray, np.ndarray]]
"""The trajectory network as a function: features (B, T, F) float32 -> outputs (B, H, 2), or
(outputs, spreads (B, H, 2) m: sigma_y, sigma_x) for a model with spreads."""


class PredictionPipeline:
    """The paper's pipeline around two networks given as functions (ONNX Runtime sessions when
    serving, PyTorch modules in the parity tests), so that both run the very same steps."""

    def __init__(
        self,
        intention_fn: FeatureFn,
        trajectory_fn: TrajectoryFn,
        default_markings: np.ndarray,
        feature_names: tuple[str, ...] = contract.FEATURE_NAMES,
        lone: PredictionPipeline | None = None,
    ):
        """lone: for networks that see the surroundings, the pipeline (without surroundings) that
        predicts the tracks whose surroundings are unknown instead (`predict`); None: these
        networks predict every track, lone ones from unknown_surroundings."""
        self._intention_fn = intention_fn
        self._trajectory_fn = trajectory_fn
        self.default_markings = road.validate_markings(default_markings)
        self.time_s = kinematics.longitudinal_integration(contract.HORIZON_STEPS, contract.DT_S)[0]
        self.feature_names = tuple(feature_names)
        if lone is not None and (not self.uses_surroundings or lone.uses_surroundings or lone.lone is not None):
            raise ValueError("lone networks go beside networks that see the surroundings, and see none themselves")
        self.lone = lone

    @property
    def uses_surroundings(self) -> bool:
        """True if the networks see the surrounding vehicles: callers then pass surroundings
        (app.core.surroundings.scene_surroundings); without them every track is alone."""
        return contract.uses_surroundings(self.feature_names)

    @property
    def min_history_steps(self) -> int:
        """The fewest history steps this model takes (contract.min_history_steps)."""
        return contract.min_history_steps(self.feature_names)

    def scene_neighbours(self, scene: Scene) -> np.ndarray | None:
        """(N, HISTORY_STEPS, N_SURROUNDING) float32 surroundings of the scene's N predicted tracks
        among all its vehicles (Scene.surroundings), for `predict`'s neighbours; None for a model
        that does not use them, which is then spared computing them."""
        return scene.surroundings(self.default_markings) if self.uses_surroundings else None

    def predict_scene(self, scene: Scene) -> Predictions:
        """Predicts a scene's tracks: `predict` with the scene's road and, for a model that uses them,
        its surroundings. Not for a scene on several roads (Scene.track_markings: the batcher
        predicts each road apart): ValueError."""
        if scene.track_markings is not None:
            raise ValueError("a scene whose tracks are on different roads is predicted one road at a time")
        return self.predict(scene.x, scene.y, scene.markings, self.scene_neighbours(scene))

    def predict(
        self,
        x: np.ndarray,
        y: np.ndarray,
        markings: np.ndarray | None = None,
        neighbours: np.ndarray | None = None,
    ) -> Predictions:
        """Predicts N tracks on one road.

        x, y: (N, HISTORY_STEPS) m, oldest first, already validated (finite where seen, on the
        road), NaN before a short history's first step (at least min_history_steps seen, else
        ValueError); markings: (M,) m, validated; None means the model's own road. neighbours: (N,
        HISTORY_STEPS, N_SURROUNDING) float32, each track's surroundings in its scene, read only by
        a model that uses them (rows of unknown_surroundings for lone tracks); None: every track
        alone, its surroundings unknown. With lone networks (self.lone), the tracks whose
        surroundings are unknown are predicted by those, the others by these.
        """
        markings = self.default_markings if markings is None else markings
        x = np.asarray(x, dtype=np.float64)
        lengths = features.history_lengths(x) if np.isnan(x).any() else None
        if lengths is not None and lengths.min() < self.min_history_steps:
            raise ValueError(f"a history of {lengths.min()} steps; this model needs at least {self.min_history_steps}")
        if self.lone is None:
            return self._predict(x, y, markings, neighbours, lengths)
        # A track whose surroundings were not observed (a single-track request) is the lone networks';
        # their minimum history is at most this model's (Predictor checks), so the check above holds.
        unknown = np.ones(len(x), bool) if neighbours is None else surroundings.surroundings_unknown(neighbours)
        if unknown.all():
            return self.lone._predict(x, y, markings, None, lengths)
        if not unknown.any():
            return self._predict(x, y, markings, neighbours, lengths)
        y = np.asarray(y, dtype=np.float64)
        lone_rows, scene_rows = np.flatnonzero(unknown), np.flatnonzero(~unknown)

        def lengths_of(rows: np.ndarray) -> np.ndarray | None:
            return None if lengths is None else lengths[rows]

        lone = self.lone._predict(x[lone_rows], y[lone_rows], markings, None, lengths_of(lone_rows))
        scene = self._predict(x[scene_rows], y[scene_rows], markings, neighbours[scene_rows], lengths_of(scene_rows))
        return interleave([(lone_rows, lone), (scene_rows, scene)], len(x))

    def _predict(
        self,
        x: np.ndarray,
        y: np.ndarray,
        markings: np.ndarray,
        neighbours: np.ndarray | None,
        lengths: np.ndarray | None,
    ) -> Predictions:
        """`predict` on these networks, for every track, checked: x (N, HISTORY_STEPS) float64;
        lengths (N,) int, each history's steps (features.history_lengths), None if all are whole."""
        tracks = features.smooth_tracks(x, y)
        lane = features.current_lane_of(tracks, markings)
        intentions = np.arange(len(contract.INTENTIONS))
        # (3, N) target centre of every (intention, track) pair; the batch is intention-major.
        centres = road.target_centre(lane[None, :], intentions[:, None], markings)
        per_intention = features.features_per_target(tracks, markings, centres)  # (3, N, T, F)
        if self.uses_surroundings and neighbours is None:
            neighbours = surroundings.unknown_surroundings(x, markings)
        per_intention = features.model_input(
            self.feature_names, per_intention, lengths, neighbours if self.uses_surroundings else None
        )
        # The intention network's input takes x_dev from the current lane's centre
        # (features.intention_features), which is keep's target: the same tensor.
        probabilities = self._intention_fn(per_intention[contract.KEEP]).astype(np.float64)
        outputs = self._trajectories(per_intention, centres)  # (3, N, H, 2 or 4)

        a_y, x_dev = outputs[..., 0], outputs[..., 1]
        # y0, v0 (N,) broadcast over the modes of a_y (3, N, H).
        mode_y = kinematics.integrate_longitudinal(tracks.y[:, -1], tracks.v_y[:, -1], a_y, contract.DT_S)
        mode_x = kinematics.lateral_positions(x_dev, centres)
        spreads = outputs.shape[-1] == 4
        return Predictions(
            probabilities=probabilities,
            mode_x=mode_x.transpose(1, 0, 2),
            mode_y=mode_y.transpose(1, 0, 2),
            time_s=self.time_s,
            sigma_x=outputs[..., 3].transpose(1, 0, 2) if spreads else None,
            sigma_y=outputs[..., 2].transpose(1, 0, 2) if spreads else None,
        )

    def _run_trajectory(self, batch: np.ndarray) -> np.ndarray:
        """(B, T, F) -> (B, H, 2) a_y, x_dev; or (B, H, 4) with sigma_y, sigma_x appended."""
        result = self._trajectory_fn(batch)
        if isinstance(result, tuple):
            return np.concatenate(result, axis=-1)
        return result

    def _trajectories(self, per_intention: np.ndarray, centres: np.ndarray) -> np.ndarray:
        """(3, N, HORIZON_STEPS, C) trajectory-network outputs for every (intention, track) pair:
        C = 2 (a_y, x_dev), or 4 with the spreads (sigma_y, sigma_x) of a model that has them.

        per_intention: (3, N, T, F) float32 features of each pair; centres: (3, N) m, each pair's
        target-lane centre; both in INTENTIONS order, keep first. A change off the road is clamped
        to the current lane (road.target_lane), so its features, and hence its outputs, are
        exactly those of keep: the network runs on the distinct pairs only (a vehicle in an edge
        lane costs two rows, not three; the trajectory network is most of the model's time) and
        keep's rows are copied into the others.
        """
        k, n = centres.shape
        batch = per_intention.reshape((k * n,) + per_intention.shape[2:])
        changes_differ = centres[1:] != centres[0]  # (k - 1, N)
        if changes_differ.all():  # no vehicle in an edge lane: nothing to skip
            result = self._run_trajectory(batch).astype(np.float64)
            return result.reshape(k, n, contract.HORIZON_STEPS, result.shape[-1])
        distinct = np.concatenate([np.ones((1, n), dtype=bool), changes_differ]).ravel()
        result = self._run_trajectory(batch[distinct])
        outputs = np.empty((k * n, contract.HORIZON_STEPS, result.shape[-1]))
        outputs[distinct] = result
        outputs = outputs.reshape(k, n, contract.HORIZON_STEPS, result.shape[-1])
        for mode, differs in enumerate(changes_differ, start=1):
            outputs[mode, ~differs] = outputs[0, ~differs]
        return outputs


class Predictor(PredictionPipeline):
    """The pipeline on both ONNX sessions of one model directory, and on its lone networks' if its
    manifest names them (Manifest.lone_networks, a model directory inside it). `predict` is safe
    to call from several threads at once (ONNX Runtime sessions are); with one intra-op thread
    each call runs on its caller's thread, so two calling threads use two cores."""

    def __init__(self, model_dir: str | Path, intra_op_threads: int = 1, inter_op_threads: int = 1):
        self.model_dir = Path(model_dir)
        self.manifest = load_manifest(self.model_dir)
        options = session_options(intra_op_threads, inter_op_threads)
        files = self.manifest.files
        intention = ort.InferenceSession(
            str(self.model_dir / files.intention), options, providers=["CPUExecutionProvider"]
        )
        trajectory = ort.InferenceSession(
            str(self.model_dir / files.trajectory), options, providers=["CPUExecutionProvider"]
        )
        spread = self.manifest.spread
        graph_outputs = [output.name for output in trajectory.get_outputs()]
        for name in [contract.TRAJECTORY_OUTPUT] + ([spread.output] if spread else []):
            if name not in graph_outputs:
                raise ManifestError(f"{self.model_dir / files.trajectory}: no output {name!r} (it has {graph_outputs})")
        if spread is None:
            trajectory_fn: TrajectoryFn = lambda f: trajectory.run(  # noqa: E731
                [contract.TRAJECTORY_OUTPUT], {contract.TRAJECTORY_INPUT: f}
            )[0]
        else:
            names = [contract.TRAJECTORY_OUTPUT, spread.output]
            trajectory_fn = lambda f: tuple(trajectory.run(names, {contract.TRAJECTORY_INPUT: f}))  # noqa: E731
        lone = None
        if self.manifest.lone_networks:
            lone = Predictor(self.model_dir / self.manifest.lone_networks, intra_op_threads, inter_op_threads)
            problems = "; ".join(lone_networks_mismatches(self.manifest, lone.manifest))
            if problems:
                raise ManifestError(f"{self.model_dir}: lone_networks {self.manifest.lone_networks!r}: {problems}")
        super().__init__(
            lambda f: intention.run([contract.INTENTION_OUTPUT], {contract.INTENTION_INPUT: f})[0],
            trajectory_fn,
            np.asarray(self.manifest.road.markings, dtype=np.float64),
            tuple(self.manifest.contract["features"]),
            lone,
        )

    @property
    def name(self) -> str:
        return self.manifest.name

    @property
    def version(self) -> str:
        return self.manifest.version
