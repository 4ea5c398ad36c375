"""Export both networks to ONNX, prove parity with PyTorch, and write the model directory.

The directory `model_store/<name>/<version>/` is written to a temporary sibling first and renamed
into place only once both graphs pass the parity check and the manifest is complete, so a failed
export never leaves a half-written model that the service could load.
"""

from __future__ import annotations

import shutil
import tempfile
import warnings
from pathlib import Path

import numpy as np
import onnxruntime as ort
import torch

from app.core import contract
from app.core.manifest import (
    INTENTION_FILE,
    MANIFEST_FILE,
    SPREAD_OUTPUT,
    TRAJECTORY_FILE,
    Files,
    Manifest,
    ModelDescription,
    NetworkNormalisation,
    Normalisation,
    Parity,
    Spread,
    load_manifest,
)
from training.model_dir import move_into_place
from training.models import IntentionNet, TrajectoryNet, WithSpreads

PYTORCH_FILE = "pytorch_state.pt"
PARITY_ATOL = 1e-4
"""Largest allowed difference between PyTorch and ONNX Runtime outputs (probabilities, m/s^2, m)."""


class ExportError(RuntimeError):
    """An exported graph disagrees with its PyTorch module, or the directory cannot be written."""


def n_features_of(module: torch.nn.Module) -> int:
    """Input features per step of a network (IntentionNet, TrajectoryNet or a wrapper of one)."""
    return next(m for m in module.modules() if isinstance(m, torch.nn.LSTM)).input_size


def feature_set_of_width(n: int) -> tuple[str, ...]:
    """The contract's feature set (names) of n input features: every set has its own width."""
    try:
        return contract.feature_set_with_width(n)
    except ValueError:
        raise ExportError(f"a network with {n} input features matches no feature set of the contract") from None


def feature_set_of(module: torch.nn.Module) -> tuple[str, ...]:
    """The contract's feature set (names) a network's input width stands for."""
    return feature_set_of_width(n_features_of(module))


def export_onnx(module: torch.nn.Module, path: Path, input_name: str, output_names: list[str]) -> None:
    """Writes `module` as ONNX with a dynamic batch axis on its input and every output."""
    module = module.eval()
    example = torch.zeros(2, contract.HISTORY_STEPS, n_features_of(module))
    with warnings.catch_warnings():
        # The TorchScript exporter warns about its own future; it still makes a single fused
        # LSTM node, which ONNX Runtime runs fastest.
        warnings.simplefilter("ignore")
        torch.onnx.export(
            module,
            (example,),
            str(path),
            input_names=[input_name],
            output_names=output_names,
            dynamic_axes={input_name: {0: "batch"}, **{name: {0: "batch"} for name in output_names}},
            opset_version=17,
            dynamo=False,
        )


def parity_error(module: torch.nn.Module, path: Path, inputs: np.ndarray, input_name: str) -> float:
    """Largest absolute difference between PyTorch and ONNX Runtime on inputs (B, T, F), over
    every output of the graph (a spread-predicting trajectory graph has two)."""
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    onnx_outs = session.run(None, {input_name: inputs.astype(np.float32)})
    with torch.no_grad():
        torch_outs = module.eval()(torch.from_numpy(inputs.astype(np.float32)))
    torch_outs = [torch_outs] if isinstance(torch_outs, torch.Tensor) else list(torch_outs)
    if len(onnx_outs) != len(torch_outs):
        raise ExportError(f"{path.name}: {len(onnx_outs)} ONNX outputs, PyTorch has {len(torch_outs)}")
    worst = 0.0
    for onnx_out, torch_out in zip(onnx_outs, (t.numpy() for t in torch_outs), strict=True):
        if onnx_out.shape != torch_out.shape:
            raise ExportError(f"{path.name}: ONNX output shape {onnx_out.shape} != PyTorch {torch_out.shape}")
        worst = max(worst, float(np.max(np.abs(onnx_out - torch_out))))
    return worst


def _normalisation(intention_net: IntentionNet, trajectory_net: TrajectoryNet) -> Normalisation:
    """The statistics both graphs apply inside, read back from their buffers."""
    return Normalisation(
        intention=NetworkNormalisation(
            feature_mean=intention_net.normalise.mean.tolist(), feature_std=intention_net.normalise.std.tolist()
        ),
        trajectory=NetworkNormalisation(
            feature_mean=trajectory_net.normalise.mean.tolist(),
            feature_std=trajectory_net.normalise.std.tolist(),
            output_scale=trajectory_net.output_scale.tolist(),
        ),
    )


def write_model_dir(
    out_dir: str | Path,
    intention_net: IntentionNet,
    trajectory_net: TrajectoryNet,
    description: ModelDescription,
    parity_inputs: np.ndarray,
    ablations: dict[str, TrajectoryNet] | None = None,
    spread_calibration: dict | None = None,
) -> Path:
    """Exports both networks into out_dir with their manifest; replaces an existing out_dir.

    description: what training knows (name, version, data, run); the contract, files,
    normalisation, spread and parity are filled in here from the networks themselves.
    parity_inputs: (B, T, F) real feature windows (several batch sizes are checked from them).
    ablations: trajectory-shaped networks kept for evaluation only (the service ignores them),
    written as ablation_<name>.onnx and listed in the manifest.
    spread_calibration: how the trajectory net's spreads were calibrated (training.spread), for
    the manifest; only with a spread head.
    """
    ablations = ablations or {}
    out_dir = Path(out_dir)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", dir=out_dir.parent))
    try:
        parity = {}
        outputs = [contract.TRAJECTORY_OUTPUT]
        trajectory_graph: torch.nn.Module = trajectory_net
        if trajectory_net.has_spread:
            outputs.append(SPREAD_OUTPUT)
            trajectory_graph = WithSpreads(trajectory_net)
        networks = [
            ("intention", intention_net, INTENTION_FILE, contract.INTENTION_INPUT, [contract.INTENTION_OUTPUT]),
            ("trajectory", trajectory_graph, TRAJECTORY_FILE, contract.TRAJECTORY_INPUT, outputs),
        ] + [
            (name, module, f"ablation_{name}.onnx", contract.TRAJECTORY_INPUT, [contract.TRAJECTORY_OUTPUT])
            for name, module in ablations.items()
        ]
        for role, module, file_name, in_name, out_names in networks:
            path = staging / file_name
            export_onnx(module, path, in_name, out_names)
            # Batch sizes other than the export's prove the batch axis really is dynamic.
            worst = max(parity_error(module, path, parity_inputs[:b], in_name) for b in (1, 3, len(parity_inputs)))
            if not worst <= PARITY_ATOL:
                raise ExportError(f"{role}: ONNX differs from PyTorch by {worst:.2e} (> {PARITY_ATOL:.0e})")
            parity[role] = worst
        # The PyTorch weights too, for offline comparison and fine-tuning; the service never reads them.
        states = {"intention": intention_net.state_dict(), "trajectory": trajectory_net.state_dict()}
        states.update({name: module.state_dict() for name, module in ablations.items()})
        torch.save(states, staging / PYTORCH_FILE)
        manifest = Manifest(
            **dict(description),
            normalisation=_normalisation(intention_net, trajectory_net),
            contract=contract.contract_dict(feature_set_of(intention_net)),
            files=Files(intention=INTENTION_FILE, trajectory=TRAJECTORY_FILE),
            ablations={name: f"ablation_{name}.onnx" for name in ablations},
            pytorch_weights=PYTORCH_FILE,
            parity=Parity(max_abs_diff=parity, atol=PARITY_ATOL, windows=int(len(parity_inputs))),
            spread=Spread(calibration=spread_calibration or {}) if trajectory_net.has_spread else None,
        )
        (staging / MANIFEST_FILE).write_text(manifest.to_json())
        load_manifest(staging)  # the service's own check, before anything is moved into place
        move_into_place(staging, out_dir)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return out_dir


def update_manifest(model_dir: str | Path, **fields) -> Manifest:
    """Replaces top-level manifest fields (e.g. metrics=...), atomically, re-checked by the type."""
    path = Path(model_dir) / MANIFEST_FILE
    manifest = load_manifest(model_dir)
    updated = Manifest.model_validate({**manifest.model_dump(), **fields})
    tmp = path.with_name(f".{MANIFEST_FILE}.tmp")
    tmp.write_text(updated.to_json())
    tmp.replace(path)
    return load_manifest(model_dir)


def load_pytorch_networks(model_dir: str | Path) -> dict[str, torch.nn.Module]:
    """The PyTorch modules of an exported model, by role (intention, trajectory, ablations)."""
    states = torch.load(Path(model_dir) / PYTORCH_FILE, weights_only=True)
    modules = {}
    for role, state in states.items():
        n_features = int(state["normalise.mean"].shape[0])
        zeros, ones = np.zeros(n_features), np.ones(n_features)
        masked = contract.takes_short_histories(feature_set_of_width(n_features))
        if role == "intention":
            module = IntentionNet(zeros, ones, masked=masked)
        else:
            module = TrajectoryNet(zeros, ones, np.ones(2), masked=masked)
            if "spread_head.weight" in state:
                module.add_spread_head()
            # Models saved before the velocity skip existed used the position-only skip.
            state.setdefault("lateral_skip_time_s", module.lateral_skip_time_s.clone())
        module.load_state_dict(state)
        modules[role] = module.eval()
    return modules
