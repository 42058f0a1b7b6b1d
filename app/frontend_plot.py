"""Frontend plot: confidence over time and, when truth exists, the rotation errors."""

from pathlib import Path

import numpy as np

from diacube.relative_rotations import RelativeRotations


def plot_rotations(
    path: Path, rotations: RelativeRotations, errors_rad: np.ndarray | None = None
) -> None:
    """PNG: confidence (accepted / rejected) over time, and, when truth exists, the rotation
    errors (deg, perpendicular x, y and axial z) with their 1-sigma; written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from diacube.atomic import atomic_path

    n_ax = 2 if errors_rad is not None else 1
    fig, axes = plt.subplots(n_ax, 1, figsize=(10, 3.2 * n_ax), sharex=True, squeeze=False)
    t, acc = rotations.t_test_s, rotations.accepted
    ax = axes[0, 0]
    ax.plot(t[acc], rotations.confidence[acc], ".", color="tab:green", label="accepted")
    ax.plot(t[~acc], rotations.confidence[~acc], "x", color="tab:red", label="rejected")
    ax.set_ylabel("confidence")
    ax.set_ylim(-0.05, 1.05)
    ax.legend(loc="lower left")
    if errors_rad is not None:
        ax = axes[1, 0]
        sigma = np.sqrt(np.diagonal(rotations.cov_c_rad2, axis1=1, axis2=2))
        for k, (name, color) in enumerate(
            zip("xyz", ("tab:blue", "tab:orange", "tab:purple"), strict=True)
        ):
            ax.plot(t[acc], np.degrees(errors_rad[acc, k]), ".", color=color, label=f"err {name}")
            ax.plot(t[acc], np.degrees(sigma[acc, k]), "-", color=color, lw=0.5, alpha=0.6)
        ax.set_ylabel("error, deg (lines: 1 sigma)")
        ax.legend(loc="lower left", ncol=3)
    axes[-1, 0].set_xlabel("test image time, s")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=100)
    plt.close(fig)
