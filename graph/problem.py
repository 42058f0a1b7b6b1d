"""The smoothing problem of one log and its linearised factors (DESIGN §3 and §5).

Every factor is linearised at a point (attitudes ``R_k``, error states ``X_k``) by the pure
functions of :mod:`diacube.factors` and whitened into built-in ``JacobianFactor``s on the
state increments; the three solvers differ only in which factors they linearise when.
The attitude Jacobians are taken with respect to the state's ``dtheta`` through
``Jr(dtheta)`` (``R = R_nominal Exp(dtheta)``).
"""

from dataclasses import dataclass

import gtsam
import numpy as np

from diacube.factors import so3
from diacube.factors.delta import delta_residual
from diacube.factors.epsilon import epsilon_residual
from diacube.factors.gyro import Preintegrated, gyro_residual, preintegrate
from diacube.factors.linear import jacobian_factors, whiten
from diacube.factors.priors import PriorSigmas, attitude_prior_residual
from diacube.factors.random_walk import link_sigmas
from diacube.factors.robust import robust_weights
from diacube.graph.config import SmootherConfig
from diacube.graph.keyframes import Intervals
from diacube.graph.keys import state_key
from diacube.graph.layout import StateLayout

COV_FLOOR_RAD2 = 1e-20
"""Added to every gyro-factor covariance so a zero ARW data sheet stays solvable."""


@dataclass(frozen=True, eq=False)
class CameraMeasurements:
    """Accepted camera measurements mapped to keyframes: ``i`` (reference), ``j`` (test)."""

    i: np.ndarray
    j: np.ndarray
    theta_meas_c: np.ndarray
    cov_c_rad2: np.ndarray


@dataclass(frozen=True, eq=False)
class Problem:
    """Everything the solvers need: data, layout, noise figures, priors."""

    intervals: Intervals
    camera: CameraMeasurements
    layout: StateLayout
    config: SmootherConfig
    sigmas: PriorSigmas
    arw_primary: float
    arw_secondary: float
    use_delta: bool
    drift_q: float
    const_link_sigma: np.ndarray
    const_rw: np.ndarray
    axis_b: np.ndarray
    R_bc: np.ndarray
    omega_ie_n: np.ndarray
    R_prior: np.ndarray

    @property
    def scale(self) -> np.ndarray:
        """Units of the graph variables: each state entry divided by its prior sigma (dim,).

        GTSAM's QR declares nearly indeterminate systems when columns differ by many orders
        of magnitude (rad vs rad/s vs fraction), so the graph works in prior-sigma units.
        """
        return self.prior_sigma_vector()

    @property
    def K(self) -> int:
        return len(self.intervals.t_kf_s)

    def prior_sigma_vector(self) -> np.ndarray:
        """Prior 1-sigma of every state entry (dim,)."""
        lay, s = self.layout, self.sigmas
        out = np.empty(lay.dim)
        out[lay.att] = s.attitude_rad
        out[lay.drift] = s.drift_radps
        out[lay.s] = s.scale_factor
        out[lay.m] = s.misalignment_rad
        if lay.secondary:
            out[lay.s_h] = s.secondary_scale_factor
            out[lay.b_h] = s.secondary_drift_radps
        if lay.focal:
            out[lay.f_e] = s.focal_error
        return out

    def earth_rotation(self, dT: np.ndarray) -> np.ndarray:
        """``Exp(omega_ie_n dT)`` (n, 3, 3)."""
        return so3.exp(dT[:, None] * self.omega_ie_n[None, :])

    def preintegrate(self, k0: int, k1: int, p: np.ndarray, b: np.ndarray) -> Preintegrated:
        """Preintegrate intervals ``k0..k1-1`` at ``p`` (9,) and drifts ``b`` (n, 3)."""
        omega, dt = self.intervals.padded(k0, k1)
        return preintegrate(omega, dt, p, b, self.arw_primary, self.axis_b)

    def gyro_factors(
        self,
        ks: np.ndarray,
        pre: Preintegrated,
        p_pre: np.ndarray,
        b_pre: np.ndarray,
        R_k: np.ndarray,
        R_k1: np.ndarray,
        X_k: np.ndarray,
        Jr_k: np.ndarray,
        Jr_k1: np.ndarray,
    ) -> list[gtsam.JacobianFactor]:
        """Gyro (+ delta, correlated) factors of intervals ``ks`` between x_k and x_k+1."""
        lay, n = self.layout, len(ks)
        p_lin = lay.p_of(X_k)
        b_lin = X_k[:, lay.drift]
        dp, db = p_lin - p_pre, b_lin - b_pre
        u = np.einsum("nij,nj->ni", pre.J_p, dp) + np.einsum("nij,nj->ni", pre.J_b, db)
        r, J_k, J_k1, J_u = gyro_residual(R_k, R_k1, pre.dR, u, self.earth_rotation(pre.dT))
        with_h = self.use_delta & self.intervals.has_h[ks]
        m = 3 + with_h.astype(int)
        A_k = np.zeros((n, 4, lay.dim))
        A_k1 = np.zeros((n, 4, lay.dim))
        A_k[:, :3, lay.att] = J_k @ Jr_k
        A_k1[:, :3, lay.att] = J_k1 @ Jr_k1
        A_k[:, :3, lay.drift] = J_u @ pre.J_b
        A_k[:, :3, lay.p_index] = (J_u @ pre.J_p)[:, :, lay.p_active]
        res = np.zeros((n, 4))
        res[:, :3] = r
        cov = np.zeros((n, 4, 4))
        cov[:, :3, :3] = pre.cov + COV_FLOOR_RAD2 * np.eye(3)
        cov[:, 3, 3] = 1.0
        if with_h.any():
            s_h = X_k[:, lay.s_h] if lay.secondary else np.zeros(n)
            b_h = X_k[:, lay.b_h] if lay.secondary else np.zeros(n)
            d = delta_residual(
                self.intervals.H[ks], self.intervals.W[ks], pre.dT, p_lin, b_lin,
                s_h, b_h, self.axis_b, self.arw_primary, self.arw_secondary,
            )  # fmt: skip
            A_k[:, 3, lay.drift] = d.J_b
            A_k[:, 3, lay.p_index] = d.J_p[:, lay.p_active]
            if lay.secondary:
                A_k[:, 3, lay.s_h] = d.J_sh
                A_k[:, 3, lay.b_h] = d.J_bh
            res[:, 3] = d.r
            cov[:, 3, 3] = d.var + COV_FLOOR_RAD2
            cov[:, :3, 3] = cov[:, 3, :3] = pre.cross_h
        out = [None] * n
        for rows in (3, 4):
            sel = np.flatnonzero(m == rows)
            if len(sel) == 0:
                continue
            blocks, rhs, _ = whiten(
                [A_k[sel, :rows], A_k1[sel, :rows]], res[sel, :rows], cov[sel, :rows, :rows]
            )
            keys = [_keys(ks[sel]), _keys(ks[sel] + 1)]
            blocks = [B * self.scale for B in blocks]
            for f, s in zip(jacobian_factors(keys, blocks, rhs), sel, strict=True):
                out[s] = f
        return out

    def link_factors(
        self, ks: np.ndarray, X_k: np.ndarray, X_k1: np.ndarray
    ) -> list[gtsam.JacobianFactor]:
        """Drift random walk and constant links between x_k and x_k+1 (exactly linear)."""
        lay, n = self.layout, len(ks)
        sig = link_sigmas(self.intervals.dT[ks], self.drift_q, self.const_link_sigma, self.const_rw)
        d = lay.dim - 3
        S = np.zeros((d, lay.dim))
        S[:, 3:] = np.eye(d)
        A_k = np.broadcast_to(-S, (n, d, lay.dim)) / sig[:, :, None]
        A_k1 = np.broadcast_to(S, (n, d, lay.dim)) / sig[:, :, None]
        rhs = -(X_k1[:, 3:] - X_k[:, 3:]) / sig
        blocks = [A_k * self.scale, A_k1 * self.scale]
        return jacobian_factors([_keys(ks), _keys(ks + 1)], blocks, rhs)

    def camera_factors(
        self,
        ms: np.ndarray,
        R_i: np.ndarray,
        R_j: np.ndarray,
        X_j: np.ndarray,
        Jr_i: np.ndarray,
        Jr_j: np.ndarray,
    ) -> tuple[list[gtsam.JacobianFactor], np.ndarray]:
        """Epsilon factors of measurements ``ms`` (robust IRLS weights at this point).

        Returns:
            The factors and the robust weights (n,).
        """
        lay, cam, n = self.layout, self.camera, len(ms)
        f_e = X_j[:, lay.f_e] if lay.focal else np.zeros(n)
        r = np.zeros((n, 3))
        A_i = np.zeros((n, 3, lay.dim))
        A_j = np.zeros((n, 3, lay.dim))
        cov = np.zeros((n, 3, 3))
        for fe in np.unique(f_e):
            sel = np.flatnonzero(f_e == fe)
            r[sel], J_i, J_j, J_f, cov[sel] = epsilon_residual(
                R_i[sel], R_j[sel], cam.theta_meas_c[ms[sel]], cam.cov_c_rad2[ms[sel]], fe,
                self.R_bc,
            )  # fmt: skip
            A_i[sel, :, lay.att] = J_i @ Jr_i[sel]
            A_j[sel, :, lay.att] = J_j @ Jr_j[sel]
            if lay.focal:
                A_j[sel, :, lay.f_e] = J_f
        blocks, rhs, e = whiten([A_i, A_j], r, cov)
        w = np.sqrt(robust_weights(e, self.config.robust_loss, self.config.robust_threshold))
        blocks = [B * w[:, None, None] * self.scale for B in blocks]
        keys = [_keys(cam.i[ms]), _keys(cam.j[ms])]
        return jacobian_factors(keys, blocks, rhs * w[:, None]), w**2

    def prior_factor(self, R_0: np.ndarray, X_0: np.ndarray, Jr_0: np.ndarray):
        """Prior on x_0: attitude (right perturbation about the prior) and sensor errors."""
        lay = self.layout
        sig = self.prior_sigma_vector()
        r = X_0.copy()
        r[lay.att] = attitude_prior_residual(self.R_prior, R_0)
        J = np.eye(lay.dim)
        J[lay.att, lay.att] = so3.right_jacobian_inv(r[lay.att]) @ Jr_0
        A = J / sig[:, None] * self.scale
        return jacobian_factors([_keys(np.array([0]))], [A[None]], (-r / sig)[None])[0]


def _keys(ks: np.ndarray) -> np.ndarray:
    return np.array([state_key(int(k)) for k in ks], dtype=np.int64)
