"""Scale quantiles and the scale gate in numpy: the quantile transform of mask scales and the gated features.

The gate ``S(q) = sigmoid(W q + b)`` is trained as :class:`pointgs_stages.distill.training.ScaleGate` (torch);
:func:`gated_features` applies a trained gate from a features.h5. Numpy only and below the stages: the distill
stage maps its mask scales to quantiles with it, the cluster stage gates the features with it, neither importing
the other.
"""

from __future__ import annotations

import numpy as np


def quantile_table(mask_scales: np.ndarray, bins: int) -> np.ndarray:
    """The uniform quantile transform fitted on a scene's mask scales, stored as scale values at quantiles.

    Args:
        mask_scales: 3D scales of all masks of the scene part. [M].
        bins: Q, the number of quantiles.

    Returns:
        Scale at quantile ``i / (Q - 1)`` for i = 0..Q-1 (non-decreasing). [Q] float32.
    """
    scales = np.asarray(mask_scales, dtype=np.float64).ravel()
    if scales.size == 0:
        raise ValueError("no mask scales to fit a quantile transform on")
    return np.quantile(scales, np.linspace(0.0, 1.0, bins)).astype(np.float32)


def scale_to_quantile(scales: np.ndarray, table: np.ndarray) -> np.ndarray:
    """Maps 3D scales to quantiles in [0, 1] through a :func:`quantile_table` (clipped outside its range).

    Ties in the table (many masks of one scale) are resolved as scikit-learn's QuantileTransformer does: the mean
    of interpolating upwards and downwards, so a scale shared by a block of quantiles maps to the block's middle.

    Args:
        scales: 3D scales. [N].
        table: Scales at evenly spaced quantiles. [Q].

    Returns:
        Quantiles. [N] float32.
    """
    xp = np.asarray(table, dtype=np.float64)
    fp = np.linspace(0.0, 1.0, len(xp))
    x = np.asarray(scales, dtype=np.float64)
    up = np.interp(x, xp, fp)
    down = -np.interp(-x, -xp[::-1], -fp[::-1])
    return (0.5 * (up + down)).astype(np.float32)


def gated_features(features_h5_data: dict[str, np.ndarray], scale_gate_quantile: float) -> np.ndarray:
    """Per-Gaussian features gated at one scale quantile and L2-normalised (what the cluster stage clusters).

    Args:
        features_h5_data: The datasets of a features.h5 (``features``, ``gate_weight``, ``gate_bias``).
        scale_gate_quantile: The gate's input, a scale quantile in [0, 1] (paper: 0.4 S3DIS, 0.3 ScanNet).

    Returns:
        Gated, normalised features. [G, D] float32.
    """
    features = np.asarray(features_h5_data["features"], dtype=np.float32)
    weight = np.asarray(features_h5_data["gate_weight"], dtype=np.float64).ravel()
    bias = np.asarray(features_h5_data["gate_bias"], dtype=np.float64).ravel()
    gate = 1.0 / (1.0 + np.exp(-(weight * float(scale_gate_quantile) + bias)))
    gated = features * gate.astype(np.float32)[None, :]
    norms = np.linalg.norm(gated, axis=1, keepdims=True)
    return (gated / np.maximum(norms, 1e-12)).astype(np.float32)
