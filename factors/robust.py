"""Robust losses as iteratively reweighted least squares weights (Zhang 1997, M-estimators).

For a whitened residual norm e and threshold k: Huber ``w = 1`` if ``e <= k`` else ``k / e``;
Cauchy ``w = 1 / (1 + (e / k)^2)``; 'none' ``w = 1``. A factor's whitened rows are scaled
by ``sqrt(w)``, which is what GTSAM's robust noise models do at one linearization.
"""

import numpy as np

from diacube.errors import ConfigError

LOSSES = ("huber", "cauchy", "none")


def robust_weights(e: np.ndarray, loss: str, k: float) -> np.ndarray:
    """IRLS weights for whitened residual norms ``e`` (n,)."""
    e = np.asarray(e, dtype=float)
    if loss == "none":
        return np.ones_like(e)
    if loss == "huber":
        return np.where(e <= k, 1.0, k / np.maximum(e, 1e-300))
    if loss == "cauchy":
        return 1.0 / (1.0 + (e / k) ** 2)
    raise ConfigError(
        f"unknown robust loss {loss!r} (choose from {', '.join(LOSSES)})",
        field="smoother.robust_loss",
    )
