"""The model contract: the one definition of time steps, lengths, classes and features.

Training writes these values into every model's manifest; the service refuses a model whose
manifest disagrees with them; the API schemas take their bounds from here. Change anything in
this file and bump CONTRACT_VERSION, so that old models stop being served instead of being
served wrongly.
"""

from __future__ import annotations

CONTRACT_VERSION = "1"

DT_S = 0.1
"""Sampling period of every track, seconds (NGSIM's 10 Hz)."""

HISTORY_STEPS = 50
"""Observed steps fed to both networks (5 s), oldest first."""

HORIZON_STEPS = 50
"""Predicted future steps (5 s); step k lies (k + 1) * DT_S after the last observed step."""

INTENTIONS: tuple[str, ...] = ("keep", "left", "right")
"""Intention classes in network output order. 'left' means towards smaller x."""

KEEP, LEFT, RIGHT = range(3)

FEATURE_NAMES: tuple[str, ...] = (
    "x_rel",  # m, lateral offset from the nearest lane marking (paper eq. 1)
    "x_rel_dot",  # m/s, its first time derivative
    "x_rel_ddot",  # m/s^2, its second time derivative
    "x_dev",  # m, lateral offset from the target lane's centre (paper eq. 2)
    "x_dev_dot",  # m/s
    "x_dev_ddot",  # m/s^2
    "v_y",  # m/s, longitudinal speed
    "a_y",  # m/s^2, longitudinal acceleration
)
N_FEATURES = len(FEATURE_NAMES)
X_DEV = FEATURE_NAMES.index("x_dev")
"""Index of the one feature that depends on the target lane."""
X_DEV_DOT = FEATURE_NAMES.index("x_dev_dot")
"""Index of the lateral speed (m/s) as the networks see it."""

TRAJECTORY_OUTPUTS: tuple[str, ...] = ("a_y", "x_dev")
"""Per future step the trajectory network predicts a_y (m/s^2) and x_dev (m), in this order."""

# ONNX tensor names, shared by export and serving. Batch axis first and dynamic everywhere.
INTENTION_INPUT = "features"  # (B, HISTORY_STEPS, N_FEATURES) float32, raw units
INTENTION_OUTPUT = "probabilities"  # (B, len(INTENTIONS)) float32, rows sum to 1
TRAJECTORY_INPUT = "features"  # (B, HISTORY_STEPS, N_FEATURES) float32, raw units
TRAJECTORY_OUTPUT = "outputs"  # (B, HORIZON_STEPS, len(TRAJECTORY_OUTPUTS)) float32, raw units


def contract_dict() -> dict:
    """The contract as written into a manifest and compared against at load time."""
    return {
        "version": CONTRACT_VERSION,
        "dt_s": DT_S,
        "history_steps": HISTORY_STEPS,
        "horizon_steps": HORIZON_STEPS,
        "intentions": list(INTENTIONS),
        "features": list(FEATURE_NAMES),
        "trajectory_outputs": list(TRAJECTORY_OUTPUTS),
        "tensors": {
            "intention": {
                "input": {"name": INTENTION_INPUT, "shape": ["batch", HISTORY_STEPS, N_FEATURES]},
                "output": {"name": INTENTION_OUTPUT, "shape": ["batch", len(INTENTIONS)]},
            },
            "trajectory": {
                "input": {"name": TRAJECTORY_INPUT, "shape": ["batch", HISTORY_STEPS, N_FEATURES]},
                "output": {
                    "name": TRAJECTORY_OUTPUT,
                    "shape": ["batch", HORIZON_STEPS, len(TRAJECTORY_OUTPUTS)],
                },
            },
        },
    }


def contract_mismatches(manifest_contract: dict) -> list[str]:
    """Names every field where a manifest's contract differs from this code's; empty if equal."""
    expected = contract_dict()
    problems = []
    for key, value in expected.items():
        if key not in manifest_contract:
            problems.append(f"contract.{key} is missing")
        elif manifest_contract[key] != value:
            problems.append(f"contract.{key} is {manifest_contract[key]!r}, code expects {value!r}")
    return problems
