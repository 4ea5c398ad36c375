"""Prior-shift correction of the intention network, chosen on the validation split.

The intention network is trained with class weights and with extra windows before every lane
change (training/train.py, training/pipeline.py), so its outputs assume lane changes are far more
common than they are among the windows it will see. Softmax outputs trained under one class prior
move to another by adding log(prior_new / prior_train) to the logits (Saerens et al., 2002):
that is a shift of the dense layer's bias, so the exported graph stays the paper's network.

How far to shift (alpha in [0, 1], 0 = none, 1 = the full correction) trades recognising changes
early against false alarms; it is picked on the validation split by macro-F1 and never on test.
"""

from __future__ import annotations

import numpy as np
import torch

from app.core.contract import INTENTIONS
from training.metrics import classification_report

ALPHAS = (0.0, 0.25, 0.5, 0.75, 1.0)


def log_prior_ratio(train_labels: np.ndarray, class_weights: np.ndarray, deploy_labels: np.ndarray) -> np.ndarray:
    """(3,) log(prior among deployment-like windows / effective weighted training prior)."""
    k = len(INTENTIONS)
    train = np.bincount(train_labels, minlength=k) * np.asarray(class_weights, dtype=np.float64)
    deploy = np.bincount(deploy_labels, minlength=k).astype(np.float64)
    train, deploy = np.maximum(train, 1e-9) / train.sum(), np.maximum(deploy, 1e-9) / deploy.sum()
    return np.log(deploy) - np.log(train)


def choose_shift(net, log_ratio: np.ndarray, val_features: np.ndarray, val_labels: np.ndarray) -> dict:
    """Tries each alpha on the validation windows; returns {alpha, shift, macro_f1 per alpha}."""
    with torch.no_grad():
        logits = net.logits(torch.from_numpy(val_features)).numpy().astype(np.float64)
    scores = {}
    for alpha in ALPHAS:
        pred = (logits + alpha * log_ratio).argmax(axis=1)
        scores[alpha] = classification_report(val_labels, pred)["macro_f1"]
    best = max(ALPHAS, key=lambda a: (scores[a], -a))  # ties: the smaller shift
    return {"alpha": best, "shift": (best * log_ratio).tolist(), "val_macro_f1": {str(a): s for a, s in scores.items()}}


def apply_shift(net, shift) -> None:
    """Adds shift (3,) to the intention network's output bias, in place."""
    with torch.no_grad():
        net.head.bias += torch.as_tensor(shift, dtype=net.head.bias.dtype)
