"""The rows a constraint adds to an estimator: residuals, Jacobian blocks and covariance.

Every constraint module (:mod:`~diacube.factors.gyro`, :mod:`~diacube.factors.delta`,
:mod:`~diacube.factors.epsilon`, :mod:`~diacube.factors.priors`,
:mod:`~diacube.factors.random_walk`) returns :class:`Rows` for n instances of itself at once,
with the Jacobians taken with respect to named physical variables (:data:`VARIABLES`). An
estimator maps the names onto its own state (the factor graph onto its keys and columns,
the EKF onto its error state) and stacks the blocks; it computes no residual itself.
Residuals are ``r = h(x) - z``-like (zero at the truth); attitude Jacobians are for right
perturbations ``R Exp(dtheta)``.
"""

from dataclasses import dataclass

import numpy as np

THETA_A = "theta_a"
THETA_B = "theta_b"
B_G = "b_g"
B_G_B = "b_g_b"
P = "p"
S_H = "s_h"
B_H = "b_h"
F_E = "f_e"
TAU_C = "tau_c"
TAU_H = "tau_h"
CONSTANTS = "constants"
CONSTANTS_B = "constants_b"

VARIABLES = {
    THETA_A: "attitude error at the first time of the constraint (gyro: t_k; camera: t_ref), 3",
    THETA_B: "attitude error at the second time (gyro: t_k+1; camera: t_test), 3",
    B_G: "primary drift at the first time, rad/s, 3",
    B_G_B: "primary drift at the second time, rad/s, 3",
    P: "primary scale factors and misalignments [s, m], 9",
    S_H: "secondary scale-factor error, 1",
    B_H: "secondary drift, rad/s, 1",
    F_E: "camera focal error, 1",
    TAU_C: "camera latency behind the primaries, s, 1",
    TAU_H: "secondary gyro latency behind the primaries, s, 1",
    CONSTANTS: "an estimator's vector of constant errors (priors and links on it), n_c",
    CONSTANTS_B: "the same vector one block later (links), n_c",
}
"""Names of the variables a constraint's Jacobian blocks refer to."""


@dataclass(frozen=True, eq=False)
class Rows:
    """m rows of each of n constraints.

    Attributes:
        residual: (n, m).
        jacobians: variable name (:data:`VARIABLES`) -> d residual / d variable, (n, m, d).
        cov: residual covariance, (n, m, m).
    """

    residual: np.ndarray
    jacobians: dict[str, np.ndarray]
    cov: np.ndarray

    def __post_init__(self) -> None:
        n, m = self.residual.shape
        if self.cov.shape != (n, m, m):
            raise ValueError(f"Rows.cov: expected {(n, m, m)}, got {self.cov.shape}")
        for name, J in self.jacobians.items():
            if name not in VARIABLES or J.shape[:2] != (n, m) or J.ndim != 3:
                raise ValueError(f"Rows.jacobians[{name!r}]: shape {J.shape}, rows {(n, m)}")

    def __len__(self) -> int:
        return len(self.residual)

    def take(self, index: np.ndarray) -> "Rows":
        """The constraints at ``index`` (any integer index array)."""
        return Rows(
            self.residual[index],
            {k: J[index] for k, J in self.jacobians.items()},
            self.cov[index],
        )


def correlated(first: Rows, second: Rows, cross: np.ndarray) -> Rows:
    """The rows of ``first`` then ``second`` for the same n constraints, one noise vector.

    Args:
        first, second: rows of two constraints on the same n instances.
        cross: covariance of ``first``'s noise with ``second``'s, (n, m1, m2).

    Returns:
        ``m1 + m2`` rows; a variable one of them does not depend on has zero Jacobian rows.
    """
    n, m1 = first.residual.shape
    m2 = second.residual.shape[1]
    cov = np.zeros((n, m1 + m2, m1 + m2))
    cov[:, :m1, :m1] = first.cov
    cov[:, m1:, m1:] = second.cov
    cov[:, :m1, m1:] = cross
    cov[:, m1:, :m1] = np.swapaxes(cross, 1, 2)
    jacobians = {}
    for name in dict.fromkeys([*first.jacobians, *second.jacobians]):
        source = first.jacobians[name] if name in first.jacobians else second.jacobians[name]
        J = np.zeros((n, m1 + m2, source.shape[2]))
        if name in first.jacobians:
            J[:, :m1] = first.jacobians[name]
        if name in second.jacobians:
            J[:, m1:] = second.jacobians[name]
        jacobians[name] = J
    return Rows(np.concatenate([first.residual, second.residual], axis=1), jacobians, cov)


def concatenate(parts: list[Rows]) -> Rows:
    """The constraints of several :class:`Rows` of the same row count, in order."""
    names = parts[0].jacobians
    return Rows(
        np.concatenate([r.residual for r in parts]),
        {k: np.concatenate([r.jacobians[k] for r in parts]) for k in names},
        np.concatenate([r.cov for r in parts]),
    )
