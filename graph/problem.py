"""The smoothing problem of one log and its linearised factors (docs/design.md §3 and §5).

Every factor is linearised at a point (attitudes ``R_k``, states ``x_k = [dtheta, b_g]``,
constants ``c``) by the pure functions of :mod:`diacube.factors` and whitened into
built-in ``JacobianFactor``s on the increments (x_k, x_k+1, c: at most three keys); the
three solvers differ only in which factors they linearise when. Attitude Jacobians are
taken with respect to ``dtheta`` through ``Jr(dtheta)`` (``R = R_nominal Exp(dtheta)``).
Graph variables are in prior-sigma units (:attr:`Problem.scale_x`, :attr:`Problem.scale_c`):
GTSAM's elimination declares a system indeterminate when columns differ by many orders of
magnitude (rad vs rad/s vs fraction).
"""

from dataclasses import dataclass
from functools import cached_property

import gtsam
import numpy as np

from diacube import so3
from diacube.factors.delta import delta_residual
from diacube.factors.epsilon import epsilon_residual
from diacube.factors.gyro import Preintegrated, gyro_residual, preintegrate
from diacube.factors.linear import jacobian_factors, whiten
from diacube.factors.priors import PriorSigmas, attitude_prior_residual
from diacube.factors.robust import robust_weights
from diacube.graph.config import SmootherConfig
from diacube.graph.keyframes import Intervals
from diacube.graph.keys import const_key, state_key
from diacube.graph.layout import ATT, DRIFT, STATE_DIM, ConstLayout

COV_FLOOR_RAD2 = 1e-20
"""Added to every gyro-factor covariance so a zero-ARW data sheet stays solvable."""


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
    layout: ConstLayout
    config: SmootherConfig
    sigmas: PriorSigmas
    arw_primary: float
    arw_secondary: float
    use_delta: bool
    drift_q: float
    axis_b: np.ndarray
    R_bc: np.ndarray
    omega_ie_n: np.ndarray
    R_prior: np.ndarray

    @cached_property
    def block(self) -> np.ndarray:
        """Constants block of every keyframe (K,)."""
        t = self.intervals.t_kf_s
        return np.floor((t - t[0]) / self.config.const_block_s).astype(int)

    @property
    def n_blocks(self) -> int:
        return int(self.block[-1]) + 1

    @property
    def K(self) -> int:
        return len(self.intervals.t_kf_s)

    @cached_property
    def scale_x(self) -> np.ndarray:
        """Prior sigmas of x_k (6,): the graph's unit of each entry."""
        s = self.sigmas
        return np.array([s.attitude_rad] * 3 + [s.drift_radps] * 3)

    @cached_property
    def scale_c(self) -> np.ndarray:
        """Prior sigmas of c (n_c,)."""
        lay, s = self.layout, self.sigmas
        out = np.empty(lay.dim)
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

    def _factors(self, keys, blocks, res, cov, weights=None):
        blocks, rhs, e = whiten(blocks, res, cov)
        if weights is not None:
            w = np.sqrt(weights(e))
            blocks = [B * w[:, None, None] for B in blocks]
            rhs = rhs * w[:, None]
        scales = [self.scale_x, self.scale_x, self.scale_c][: len(blocks)]
        blocks = [B * s for B, s in zip(blocks, scales, strict=True)]
        return jacobian_factors(keys, blocks, rhs), e

    def gyro_factors(
        self,
        ks: np.ndarray,
        pre: Preintegrated,
        p_pre: np.ndarray,
        b_pre: np.ndarray,
        R_k: np.ndarray,
        R_k1: np.ndarray,
        x_k: np.ndarray,
        c: np.ndarray,
        Jr_k: np.ndarray,
        Jr_k1: np.ndarray,
    ) -> list[gtsam.JacobianFactor]:
        """Gyro (+ delta, correlated noise) factors of intervals ``ks`` on (x_k, x_k+1, c).

        Args:
            ks: interval indices (n,).
            pre: their preintegration, done at ``p_pre`` (9,) and ``b_pre`` (n, 3).
            R_k, R_k1: attitudes at the linearisation point (n, 3, 3).
            x_k: states at the linearisation point (n, 6); c: constants of each interval's
                block (n, n_c).
            Jr_k, Jr_k1: ``Jr(dtheta)`` of both keyframes (n, 3, 3).
        """
        lay, n = self.layout, len(ks)
        p_lin = lay.p_of(c)
        b_lin = x_k[:, DRIFT]
        u = np.einsum("nij,nj->ni", pre.J_p, p_lin - p_pre)
        u += np.einsum("nij,nj->ni", pre.J_b, b_lin - b_pre)
        r, J_k, J_k1, J_u = gyro_residual(R_k, R_k1, pre.dR, u, self.earth_rotation(pre.dT))
        with_h = self.use_delta & self.intervals.has_h[ks]
        A_k = np.zeros((n, 4, STATE_DIM))
        A_k1 = np.zeros((n, 4, STATE_DIM))
        A_c = np.zeros((n, 4, lay.dim))
        A_k[:, :3, ATT] = J_k @ Jr_k
        A_k1[:, :3, ATT] = J_k1 @ Jr_k1
        A_k[:, :3, DRIFT] = J_u @ pre.J_b
        A_c[:, :3, lay.p_active] = (J_u @ pre.J_p)[:, :, lay.p_active]
        res = np.zeros((n, 4))
        res[:, :3] = r
        cov = np.zeros((n, 4, 4))
        cov[:, :3, :3] = pre.cov + COV_FLOOR_RAD2 * np.eye(3)
        cov[:, 3, 3] = 1.0
        if with_h.any():
            s_h = c[:, lay.s_h] if lay.secondary else 0.0
            b_h = c[:, lay.b_h] if lay.secondary else 0.0
            d = delta_residual(
                self.intervals.H[ks], self.intervals.W[ks], pre.dT, p_lin, b_lin,
                s_h, b_h, self.axis_b, self.arw_primary, self.arw_secondary,
            )  # fmt: skip
            A_k[:, 3, DRIFT] = d.J_b
            A_c[:, 3, lay.p_active] = d.J_p[:, lay.p_active]
            if lay.secondary:
                A_c[:, 3, lay.s_h] = d.J_sh
                A_c[:, 3, lay.b_h] = d.J_bh
            res[:, 3] = d.r
            cov[:, 3, 3] = d.var + COV_FLOOR_RAD2
            cov[:, :3, 3] = cov[:, 3, :3] = pre.cross_h
        out: list = [None] * n
        m = np.where(with_h, 4, 3)
        for rows in (3, 4):
            sel = np.flatnonzero(m == rows)
            if len(sel) == 0:
                continue
            keys = [_keys(ks[sel]), _keys(ks[sel] + 1), self.const_keys(ks[sel])]
            blocks = [A_k[sel, :rows], A_k1[sel, :rows], A_c[sel, :rows]]
            factors, _ = self._factors(keys, blocks, res[sel, :rows], cov[sel, :rows, :rows])
            for f, s in zip(factors, sel, strict=True):
                out[s] = f
        return out

    def link_factors(
        self, ks: np.ndarray, x_k: np.ndarray, x_k1: np.ndarray
    ) -> list[gtsam.JacobianFactor]:
        """Drift random walk ``b_k+1 - b_k ~ N(0, q^2 dT)`` (exactly linear)."""
        n = len(ks)
        sig = np.maximum(
            self.drift_q * np.sqrt(self.intervals.dT[ks]), 1e-6 * self.sigmas.drift_radps
        )
        S = np.zeros((3, STATE_DIM))
        S[:, DRIFT] = np.eye(3)
        A_k = np.broadcast_to(-S, (n, 3, STATE_DIM)) / sig[:, None, None] * self.scale_x
        A_k1 = np.broadcast_to(S, (n, 3, STATE_DIM)) / sig[:, None, None] * self.scale_x
        rhs = -(x_k1[:, DRIFT] - x_k[:, DRIFT]) / sig[:, None]
        return jacobian_factors([_keys(ks), _keys(ks + 1)], [A_k, A_k1], rhs)

    def camera_factors(
        self,
        ms: np.ndarray,
        R_i: np.ndarray,
        R_j: np.ndarray,
        c: np.ndarray,
        Jr_i: np.ndarray,
        Jr_j: np.ndarray,
        robust: bool = True,
    ) -> tuple[list[gtsam.JacobianFactor], np.ndarray]:
        """Epsilon factors of measurements ``ms`` on (x_i, x_j, c), IRLS-weighted at this point
        (unit weights when ``robust`` is false).

        Returns:
            The factors and the robust weights (n,).
        """
        lay, cam, n = self.layout, self.camera, len(ms)
        f_e = c[:, lay.f_e] if lay.focal else np.zeros(n)
        r, J_f, cov = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3, 3))
        J_i, J_j = np.zeros((n, 3, 3)), np.zeros((n, 3, 3))
        for fe in np.unique(f_e):
            g = np.flatnonzero(f_e == fe)
            r[g], J_i[g], J_j[g], J_f[g], cov[g] = epsilon_residual(
                R_i[g], R_j[g], cam.theta_meas_c[ms[g]], cam.cov_c_rad2[ms[g]], fe, self.R_bc
            )
        A_i = np.zeros((n, 3, STATE_DIM))
        A_j = np.zeros((n, 3, STATE_DIM))
        A_c = np.zeros((n, 3, lay.dim))
        A_i[:, :, ATT] = J_i @ Jr_i
        A_j[:, :, ATT] = J_j @ Jr_j
        if lay.focal:
            A_c[:, :, lay.f_e] = J_f
        cfg = self.config

        def weigh(e: np.ndarray) -> np.ndarray:
            if not robust:
                return np.ones_like(e)
            return robust_weights(e, cfg.robust_loss, cfg.robust_threshold)

        keys = [_keys(cam.i[ms]), _keys(cam.j[ms]), self.const_keys(cam.j[ms])]
        factors, e = self._factors(
            keys, [A_i, A_j, A_c], r, cov,
            weights=weigh,
        )  # fmt: skip
        return factors, weigh(e)

    def prior_factors(
        self, R_0: np.ndarray, x_0: np.ndarray, c: np.ndarray, Jr_0: np.ndarray
    ) -> list[gtsam.JacobianFactor]:
        """Priors on x_0 (attitude about the prior attitude, drift) and on the constants."""
        r = x_0.copy()
        r[ATT] = attitude_prior_residual(self.R_prior, R_0)
        J = np.eye(STATE_DIM)
        J[ATT, ATT] = so3.right_jacobian_inv(r[ATT]) @ Jr_0
        sx, sc = self.scale_x, self.scale_c
        fx = jacobian_factors(
            [_keys(np.array([0]))], [(J / sx[:, None] * sx)[None]], (-r / sx)[None]
        )
        fc = jacobian_factors([np.array([const_key(0)])], [np.eye(len(sc))[None]], (-c / sc)[None])
        return fx + fc

    def const_keys(self, ks: np.ndarray) -> np.ndarray:
        """Constants keys of keyframes ``ks``."""
        return np.array([const_key(int(j)) for j in self.block[ks]], dtype=np.int64)

    def const_link_factors(
        self, js: np.ndarray, c_j: np.ndarray, c_j1: np.ndarray
    ) -> list[gtsam.JacobianFactor]:
        """``c_j+1 - c_j ~ N(0, (rel sigma_prior)^2)`` between consecutive blocks (linear);
        the scale factors add a random walk ``q^2 T_block`` when
        ``noise.scale_factor_rw_ppm_per_rth`` is set (docs/design.md §3: constant or a slow random walk)."""
        n, sc, cfg = len(js), self.scale_c, self.config
        sig = cfg.const_link_sigma_rel * sc
        q_s = cfg.noise.scale_factor_density
        s = self.layout.s
        sig[s] = np.sqrt(sig[s] ** 2 + q_s**2 * cfg.const_block_s)
        I = np.eye(len(sc))
        A_j = np.broadcast_to(-I / sig[:, None] * sc, (n, len(sc), len(sc)))
        A_j1 = np.broadcast_to(I / sig[:, None] * sc, (n, len(sc), len(sc)))
        keys = [
            np.array([const_key(int(j)) for j in js]),
            np.array([const_key(int(j) + 1) for j in js]),
        ]
        return jacobian_factors(keys, [A_j, A_j1], -(c_j1 - c_j) / sig)


def _keys(ks: np.ndarray) -> np.ndarray:
    return np.array([state_key(int(k)) for k in ks], dtype=np.int64)
