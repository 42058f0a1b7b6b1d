"""The smoothing problem of one log and its linearised factors (docs/design.md §3 and §5).

Every factor is linearised at a point (attitudes ``R_k``, states ``x_k = [dtheta, b_g]``,
constants ``c``) by its module of :mod:`diacube.factors`, which returns its rows
(:class:`diacube.factors.rows.Rows`: residual, Jacobian blocks on named variables,
covariance); this module only places the blocks in the graph layout and whitens them into
built-in ``JacobianFactor``s on the increments (x_k, x_k+1, c: at most three keys); the
three solvers differ only in which factors they linearise when. Attitude Jacobians are
taken with respect to ``dtheta`` through ``Jr(dtheta)`` (``R = R_nominal Exp(dtheta)``).
Graph variables are in prior-sigma units (:attr:`Problem.scale_x`, :attr:`Problem.scale_c`):
GTSAM's elimination declares a system indeterminate when columns differ by many orders of
magnitude (rad vs rad/s vs fraction).
"""

from dataclasses import dataclass, replace
from functools import cached_property

import gtsam
import numpy as np

from diacube import so3
from diacube.factors.delta import delta_rows
from diacube.factors.epsilon import epsilon_rows, focal_jacobian
from diacube.factors.gyro import Preintegrated, correction_matrix, gyro_rows, preintegrate
from diacube.factors.keyframes import Intervals
from diacube.factors.linear import jacobian_factors, whiten
from diacube.factors.measurement_space import measurement_space_rows, primary_measurement_rows
from diacube.factors.priors import PriorSigmas, attitude_drift_prior_rows, constants_prior_rows
from diacube.factors.random_walk import constants_walk_rows, drift_walk_rows
from diacube.factors.robust import robust_weights
from diacube.factors.rows import (
    B_G,
    B_G_B,
    B_H,
    CONSTANTS,
    CONSTANTS_B,
    F_E,
    S_H,
    TAU_C,
    TAU_H,
    THETA_A,
    THETA_B,
    P,
    Rows,
    concatenate,
)
from diacube.factors.shared_reference import shared_reference_rows
from diacube.factors.time_offset import (
    LATENCY_RATE_HALF_WINDOW_S,
    cumulative_angle,
    latency_rotation,
    rate_at,
    rate_instrument,
    shifted_epsilon_rows,
    stamp_steps,
)
from diacube.graph.config import SmootherConfig
from diacube.graph.keys import const_key, const_keys_of, reference_keys, state_keys
from diacube.graph.layout import ATT, DRIFT, STATE_DIM, ConstLayout
from diacube.logs import spill
from diacube.streams import interp_bracketed

SPILL_BLOCK = 65536
"""Rows per block of the file-backed arrays made here (:func:`spilled_cumulative_angle`)."""


def drop_interval_pages(intervals: Intervals, k0: int, k1: int) -> None:
    """Drop the resident pages of the segments of intervals ``k0..k1-1`` (file-backed when
    built with :class:`diacube.logs.spill.Appender`, :func:`diacube.graph.run.build_problem`)."""
    s0 = int(intervals.seg_first[k0])
    s1 = int(intervals.seg_first[k1 - 1] + intervals.seg_count[k1 - 1])
    spill.evict(intervals.seg_omega_b, s0, s1)
    spill.evict(intervals.seg_dt_s, s0, s1)


def spilled_cumulative_angle(
    t_s: np.ndarray, omega: np.ndarray, squared: bool = False
) -> np.ndarray:
    """``theta[k] = sum_{l < k} w[l] (t[l+1] - t[l])`` (N, 3), ``w = omega`` (or ``omega**2``
    with ``squared``), as :func:`diacube.factors.time_offset.cumulative_angle`, summed block by
    block into an array that a long log keeps in an unlinked file
    (:func:`diacube.logs.spill.empty`), each block's pages dropped once written
    (docs/design.md §9). Each block's running sum starts from the last one's end, so the
    additions are the same, in the same order, as one ``cumsum`` over the stream: equal to
    the bit."""
    N, width = len(t_s), omega.shape[1]
    out = spill.empty((N, width))
    out[:1] = 0.0
    for a in range(0, N - 1, SPILL_BLOCK):
        b = min(a + SPILL_BLOCK, N - 1)
        w = omega[a:b] ** 2 if squared else omega[a:b]
        steps = w * np.diff(t_s[a : b + 1])[:, None]
        if a:
            steps[0] += out[a]
        out[a + 1 : b + 1] = np.cumsum(steps, axis=0)
        for array in (out, omega, t_s):
            spill.evict(array, a, b + 1)
    for array in (out, omega, t_s):
        spill.evict(array)  # and the pages the reads of each block's start mapped around it
    return out


@dataclass(frozen=True, eq=False)
class CameraMeasurements:
    """Accepted camera measurements mapped to keyframes: ``i`` (reference), ``j`` (test).

    Attributes:
        cov_c_rad2: the covariances for use as independent measurements (m, 3, 3).
        ref: each measurement's reference image (m,), indices into ``ref_k``, when the
            covariances include an error shared per reference; None otherwise.
        ref_k: keyframe of each reference image (n_ref,).
        own_cov_c_rad2: each measurement's covariance without the shared error (m, 3, 3).
        ref_cov_c_rad2: the shared error's covariance of each reference (n_ref, 3, 3)
            (:mod:`diacube.factors.shared_reference`).
    """

    i: np.ndarray
    j: np.ndarray
    theta_meas_c: np.ndarray
    cov_c_rad2: np.ndarray
    ref: np.ndarray | None = None
    ref_k: np.ndarray | None = None
    own_cov_c_rad2: np.ndarray | None = None
    ref_cov_c_rad2: np.ndarray | None = None

    @property
    def n_ref(self) -> int:
        return 0 if self.ref_k is None else len(self.ref_k)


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
    gyro_t_s: np.ndarray | None = None
    gyro_omega_b: np.ndarray | None = None
    secondary_t_s: np.ndarray | None = None
    secondary_omega_h: np.ndarray | None = None
    shared_reference: bool = False
    """The camera rows are taken from each reference image's own attitude variable, with the
    measurements' own covariances, and the error they share is the factor tying that
    attitude to its keyframe (:mod:`diacube.factors.shared_reference`); otherwise from the
    reference keyframe with the covariances for independent use. Set by the solvers that
    hold the reference variables (:meth:`with_shared_reference`)."""

    def with_shared_reference(self) -> "Problem":
        """This problem with the shared reference error modelled, when its camera
        measurements carry one (:attr:`shared_reference`)."""
        return replace(self, shared_reference=self.camera.ref is not None)

    @cached_property
    def gyro_angle(self) -> np.ndarray:
        """Cumulative raw primary angle at the gyro stamps (N, 3), for the latency rotation
        (:func:`spilled_cumulative_angle`)."""
        return spilled_cumulative_angle(self.gyro_t_s, self.gyro_omega_b)

    @cached_property
    def gyro_angle_sq(self) -> np.ndarray:
        """Cumulative ``omega_meas**2 dt`` at the gyro stamps (N, 3), for the latency
        regressor's window variance (:func:`spilled_cumulative_angle`)."""
        return spilled_cumulative_angle(self.gyro_t_s, self.gyro_omega_b, squared=True)

    def drop_gyro_pages(self) -> None:
        """Drop the resident pages of the full-rate gyro arrays that a long log keeps in
        unlinked files (:func:`diacube.logs.spill.evict`; read back when next needed)."""
        for name in ("gyro_angle", "gyro_angle_sq"):
            if name in self.__dict__:
                spill.evict(self.__dict__[name])
        gyro = (self.gyro_t_s, self.gyro_omega_b, self.secondary_t_s, self.secondary_omega_h)
        for array in gyro:
            if array is not None:
                spill.evict(array)

    @cached_property
    def gyro_steps_s(self) -> tuple[float, float]:
        """Median and smallest step of the primary gyro stamps, s (the latency regressor's
        window, :func:`diacube.factors.time_offset.rate_instrument`, asks at every update)."""
        return stamp_steps(self.gyro_t_s, spill.evict)

    @cached_property
    def gyro_sample_var(self) -> float:
        """Variance of one raw primary sample's white noise, ``ARW^2 / dt``, (rad/s)^2."""
        return self.arw_primary**2 / self.gyro_steps_s[0]

    @cached_property
    def secondary_angle(self) -> np.ndarray:
        """Cumulative raw secondary angle at its stamps (N_h,)."""
        return cumulative_angle(self.secondary_t_s, self.secondary_omega_h[:, None])[:, 0]

    def secondary_sums(self, ks: np.ndarray, tau_h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Secondary angle over intervals ``ks`` with a latency ``tau_h`` (n,), and its
        derivative: a sample stamped ``t`` was measured at ``t - tau_h``, so the angle over
        ``[t_k, t_k+1]`` is ``theta_h(t_k+1 + tau_h) - theta_h(t_k + tau_h)`` in stamped time,
        ``dH/dtau_h = omega_h(t_k+1 + tau_h) - omega_h(t_k + tau_h)`` (held rates); the angle
        read at the stamps around the intervals only
        (:func:`diacube.streams.interp_bracketed`)."""
        t_kf, t_h, w_h = self.intervals.t_kf_s, self.secondary_t_s, self.secondary_omega_h
        a, b = t_kf[ks] + tau_h, t_kf[ks + 1] + tau_h
        theta = self.secondary_angle
        H = interp_bracketed(b, t_h, theta) - interp_bracketed(a, t_h, theta)
        dH = rate_at(t_h, w_h[:, None], b)[:, 0] - rate_at(t_h, w_h[:, None], a)[:, 0]
        return H, dH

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
        if lay.time_offset:
            out[lay.tau_c] = s.camera_time_offset_s
        if lay.secondary_time_offset:
            out[lay.tau_h] = s.secondary_time_offset_s
        return out

    def earth_rotation(self, dT: np.ndarray) -> np.ndarray:
        """``Exp(omega_ie_n dT)`` (n, 3, 3)."""
        return so3.exp(dT[:, None] * self.omega_ie_n[None, :])

    def preintegrate(self, k0: int, k1: int, p: np.ndarray, b: np.ndarray) -> Preintegrated:
        """Preintegrate intervals ``k0..k1-1`` at ``p`` (9,) and drifts ``b`` (n, 3)."""
        omega, dt = self.intervals.padded(k0, k1)
        drop_interval_pages(self.intervals, k0, k1)
        return preintegrate(omega, dt, p, b, self.arw_primary, self.axis_b)

    def _factors(self, keys, rows: Rows, blocks, scales, weights=None, shift=None):
        """Whitened factors of ``rows`` with Jacobian ``blocks`` on ``keys``; columns in graph
        units (``scales``); IRLS ``weights(e)`` of the whitened residual norms when given,
        at the linearisation point or, with ``shift`` (per key (n, d_i), graph units), at
        ``point + shift`` to first order: ``|L^-1 r0 + sum_i A_i shift_i|``."""
        blocks, rhs, e = whiten(blocks, rows.residual, rows.cov)
        blocks = [B * s for B, s in zip(blocks, scales, strict=True)]
        if shift is not None:
            moved = sum(np.einsum("nmd,nd->nm", B, d) for B, d in zip(blocks, shift, strict=True))
            e = np.linalg.norm(moved - rhs, axis=1)
        if weights is not None:
            w = np.sqrt(weights(e))
            blocks = [B * w[:, None, None] for B in blocks]
            rhs = rhs * w[:, None]
        return jacobian_factors(keys, blocks, rhs), e

    def state_blocks(
        self, rows: Rows, Jr_a: np.ndarray | None = None, Jr_b: np.ndarray | None = None
    ) -> list[np.ndarray]:
        """Jacobian blocks of ``rows`` on (x_a, x_b, c): the named variables of
        :mod:`diacube.factors.rows` placed in the graph layout, attitude columns chained
        through ``Jr(dtheta)`` of each keyframe (module doc), (n, m, 6), (n, m, 6), (n, m, n_c)."""
        lay, J = self.layout, rows.jacobians
        n, m = rows.residual.shape
        A_a = np.zeros((n, m, STATE_DIM))
        A_b = np.zeros((n, m, STATE_DIM))
        A_c = np.zeros((n, m, lay.dim))
        if THETA_A in J:
            A_a[:, :, ATT] = J[THETA_A] @ Jr_a
        if THETA_B in J:
            A_b[:, :, ATT] = J[THETA_B] @ Jr_b
        if B_G in J:
            A_a[:, :, DRIFT] = J[B_G]
        if B_G_B in J:
            A_b[:, :, DRIFT] = J[B_G_B]
        if P in J:
            A_c[:, :, lay.p_active] = J[P][:, :, lay.p_active]
        for name, col in (
            (S_H, lay.s_h), (B_H, lay.b_h), (F_E, lay.f_e), (TAU_C, lay.tau_c), (TAU_H, lay.tau_h)
        ):  # fmt: skip
            if name in J and col is not None:
                A_c[:, :, col] = J[name][:, :, 0]
        return [A_a, A_b, A_c]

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
        R_regressor: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> list[gtsam.JacobianFactor]:
        """Gyro factors of intervals ``ks`` on (x_k, x_k+1, c), with the delta row of the same
        interval where the secondary covers it (one factor, correlated noise), both in
        measurement space (:mod:`diacube.factors.measurement_space`: the primaries' noise out
        of the regressors, the secondary compared with the attitude states).

        Args:
            ks: interval indices (n,).
            pre: their preintegration, done at ``p_pre`` (9,) and ``b_pre`` (n, 3).
            R_k, R_k1: attitudes at the linearisation point (n, 3, 3).
            x_k: states at the linearisation point (n, 6); c: constants of each interval's
                block (n, n_c).
            Jr_k, Jr_k1: ``Jr(dtheta)`` of both keyframes (n, 3, 3).
            R_regressor: attitudes (R_k, R_k+1) at which the p-regressor of the
                measurement-space rows is evaluated, when not at the linearisation point
                (:func:`diacube.factors.measurement_space.primary_measurement_rows`).
        """
        lay, n = self.layout, len(ks)
        p_lin = lay.p_of(c)
        b_lin = x_k[:, DRIFT]
        E_k = self.earth_rotation(pre.dT)
        gyro = gyro_rows(pre, R_k, R_k1, p_lin, b_lin, p_pre, b_pre, E_k)
        r_reg = None
        if R_regressor is not None:
            r_reg = gyro_rows(pre, *R_regressor, p_lin, b_lin, p_pre, b_pre, E_k).residual
        with_h = self.use_delta & self.intervals.has_h[ks]
        groups = [(np.flatnonzero(~with_h), None)]
        h = np.flatnonzero(with_h)
        if len(h):
            s_h = c[h, lay.s_h] if lay.secondary else 0.0
            b_h = c[h, lay.b_h] if lay.secondary else 0.0
            kh = ks[h]
            H = self.intervals.H[kh]
            if lay.secondary_time_offset:
                H, dH = self.secondary_sums(kh, c[h, lay.tau_h])
            delta = delta_rows(
                H, self.intervals.W[kh], pre.dT[h], p_lin[h], b_lin[h],
                s_h, b_h, self.axis_b, self.arw_primary, self.arw_secondary,
            )  # fmt: skip
            if lay.secondary_time_offset:
                J_tau = ((1.0 + s_h) * dH)[:, None, None]
                delta = Rows(delta.residual, {**delta.jacobians, TAU_H: J_tau}, delta.cov)
            rows = measurement_space_rows(
                gyro.take(h), delta, pre.cross_h[h], p_lin[h], s_h, self.axis_b,
                None if r_reg is None else r_reg[h],
            )  # fmt: skip
            groups.append((h, rows))
        out: list = [None] * n
        for sel, rows in groups:
            if len(sel) == 0:
                continue
            if rows is None:
                reg = None if r_reg is None else r_reg[sel]
                rows = primary_measurement_rows(gyro.take(sel), p_lin[sel], reg)
            keys = [state_keys(ks[sel]), state_keys(ks[sel] + 1), self.const_keys(ks[sel])]
            blocks = self.state_blocks(rows, Jr_k[sel], Jr_k1[sel])
            factors, _ = self._factors(keys, rows, blocks, self._scales_abc)
            for f, s in zip(factors, sel, strict=True):
                out[s] = f
        return out

    @cached_property
    def _scales_abc(self) -> list[np.ndarray]:
        return [self.scale_x, self.scale_x, self.scale_c]

    def link_factors(
        self, ks: np.ndarray, x_k: np.ndarray, x_k1: np.ndarray
    ) -> list[gtsam.JacobianFactor]:
        """Drift random walk ``b_k+1 - b_k ~ N(0, q^2 dT)`` (exactly linear)."""
        rows = drift_walk_rows(
            x_k[:, DRIFT],
            x_k1[:, DRIFT],
            self.intervals.dT[ks],
            self.drift_q,
            1e-6 * self.sigmas.drift_radps,
        )
        blocks = self.state_blocks(rows)[:2]
        keys = [state_keys(ks), state_keys(ks + 1)]
        return self._factors(keys, rows, blocks, self._scales_abc[:2])[0]

    def camera_factors(
        self,
        ms: np.ndarray,
        R_i: np.ndarray,
        R_j: np.ndarray,
        c: np.ndarray,
        Jr_i: np.ndarray,
        Jr_j: np.ndarray,
        b_regressor: tuple[np.ndarray, np.ndarray],
        robust: bool = True,
        shift: list[np.ndarray] | None = None,
        focal_at_shift: bool = False,
    ) -> tuple[list[gtsam.JacobianFactor], np.ndarray]:
        """Epsilon factors of measurements ``ms`` on (x_i, x_j, c), IRLS-weighted (unit
        weights when ``robust`` is false) at this point or, ``shift`` given (increments of
        x_i, x_j, c from it, graph units), at the shifted point to first order
        (:meth:`_factors`); with ``focal_at_shift`` the ``f_e`` column too is that of the
        shifted point (:meth:`_focal_column_at`).

        Args:
            b_regressor: drifts (b_g,i, b_g,j) (n, 3) each, rad/s, of the latency
                regressor (:meth:`_latency`): the linearisation point's (batch) or the
                current estimate (iSAM2, fixed-lag).

        With :attr:`shared_reference`, ``R_i`` and ``Jr_i`` are those of the measurements'
        reference attitudes and the factors are on (reference, x_j, c).

        Returns:
            The factors and the robust weights (n,).
        """
        rows = self._camera_rows(ms, R_i, R_j, c, b_regressor)
        cfg = self.config

        def weigh(e: np.ndarray) -> np.ndarray:
            if not robust:
                return np.ones_like(e)
            return robust_weights(e, cfg.robust_loss, cfg.robust_threshold)

        cam = self.camera
        keys = [state_keys(cam.i[ms]), state_keys(cam.j[ms]), self.const_keys(cam.j[ms])]
        blocks = self.state_blocks(rows, Jr_i, Jr_j)
        scales = self._scales_abc
        if focal_at_shift and shift is not None and self.layout.focal:
            blocks[2][:, :, self.layout.f_e] = self._focal_column_at(ms, rows, blocks, c, shift)
        if self.shared_reference:
            keys[0] = reference_keys(cam.ref[ms])
            blocks[0] = blocks[0][:, :, ATT]
            scales = [self.scale_x[ATT], *scales[1:]]
        factors, e = self._factors(keys, rows, blocks, scales, weigh, shift)
        return factors, weigh(e)

    def _focal_column_at(
        self, ms: np.ndarray, rows: Rows, blocks: list[np.ndarray], c: np.ndarray, shift
    ) -> np.ndarray:
        """``dr/df_e`` (n, 3) of camera ``rows`` at the point ``shift`` (graph units, per
        key) from theirs, the residual moved to first order by the other columns
        (:func:`diacube.factors.epsilon.focal_jacobian`). The column is the states' rotation
        between the two images, ~1e-4 rad on a stare: at a linearisation point that lags the
        estimate (a frozen or not yet relinearised keyframe) it carries the difference as
        information on ``f_e`` (docs/estimator_consistency.md §21)."""
        f = self.layout.f_e
        d = [s * sc for s, sc in zip(shift, self._scales_abc, strict=True)]
        d[2] = d[2].copy()
        d[2][:, f] = 0.0
        moved = rows.residual + sum(
            np.einsum("nmd,nd->nm", B, x) for B, x in zip(blocks, d, strict=True)
        )
        return focal_jacobian(moved, self.camera.theta_meas_c[ms], c[:, f])

    def shared_reference_factors(
        self,
        rs: np.ndarray,
        R_k: np.ndarray,
        G_r: np.ndarray,
        Jr_k: np.ndarray,
        Jr_r: np.ndarray,
    ) -> list[gtsam.JacobianFactor]:
        """The factors tying reference attitudes ``rs`` to their keyframes, on (x_k, reference)
        (:func:`diacube.factors.shared_reference.shared_reference_rows`).

        Args:
            rs: reference indices (n,).
            R_k, G_r: the keyframes' and the references' attitudes at the linearisation
                point (n, 3, 3).
            Jr_k, Jr_r: ``Jr(dtheta)`` of both (n, 3, 3).
        """
        cam = self.camera
        rows = shared_reference_rows(R_k, G_r, cam.ref_cov_c_rad2[rs], self.R_bc)
        A_k, A_r, _ = self.state_blocks(rows, Jr_k, Jr_r)
        keys = [state_keys(cam.ref_k[rs]), reference_keys(rs)]
        scales = [self.scale_x, self.scale_x[ATT]]
        return self._factors(keys, rows, [A_k, A_r[:, :, ATT]], scales)[0]

    def _camera_rows(
        self,
        ms: np.ndarray,
        R_i: np.ndarray,
        R_j: np.ndarray,
        c: np.ndarray,
        b_regressor: tuple[np.ndarray, np.ndarray],
    ) -> Rows:
        """Epsilon rows of measurements ``ms`` at (R_i, R_j, c), in the order of ``ms``."""
        lay, cam, n = self.layout, self.camera, len(ms)
        f_e = c[:, lay.f_e] if lay.focal else np.zeros(n)
        shift = self._latency(ms, c, b_regressor) if lay.time_offset else None
        parts, order = [], []
        cov = cam.own_cov_c_rad2 if self.shared_reference else cam.cov_c_rad2
        for fe in np.unique(f_e):
            g = np.flatnonzero(f_e == fe)
            meas = (cam.theta_meas_c[ms[g]], cov[ms[g]], fe, self.R_bc)
            if shift is None:
                parts.append(epsilon_rows(R_i[g], R_j[g], *meas))
            else:
                parts.append(shifted_epsilon_rows(R_i[g], R_j[g], *(a[g] for a in shift), *meas))
            order.append(g)
        return concatenate(parts).take(np.argsort(np.concatenate(order)))

    def _latency(
        self, ms: np.ndarray, c: np.ndarray, b_regressor: tuple[np.ndarray, np.ndarray]
    ) -> tuple[np.ndarray, ...]:
        """``(phi_i, phi_j, omega_i, omega_j)`` of measurements ``ms`` at their linearisation
        points ``c`` (n, n_c): corrected rotation over the latency before each image stamp,
        ``C(p) int omega_meas`` (:mod:`diacube.factors.time_offset`; the drift's share
        ``b_g tau`` is common to both images and left out), and the latency regressor
        ``C(p) mean(omega_meas) - b_g`` around the exposure with the drifts ``b_regressor``
        ((n, 3) each, docs/estimator_consistency.md §17). The regressor is an instrument
        held where it is evaluated: the column is not differentiated in ``b_g``, ``p`` or
        ``tau`` (second order in Gauss-Newton), and it replaces the held sample's noise,
        which the exact derivative of the residual would carry."""
        tau = c[:, self.layout.tau_c]
        M = correction_matrix(self.layout.p_of(c))
        t_kf, t = self.intervals.t_kf_s, self.gyro_t_s
        cam = self.camera
        out = []
        for k in (cam.i[ms], cam.j[ms]):
            phi = latency_rotation(t, self.gyro_angle, t_kf[k], tau)
            out.append(np.einsum("nij,nj->ni", M, phi))
        for k, b in zip((cam.i[ms], cam.j[ms]), b_regressor, strict=True):
            w = rate_instrument(
                t, self.gyro_omega_b, self.gyro_angle, self.gyro_angle_sq, t_kf[k] - tau,
                LATENCY_RATE_HALF_WINDOW_S, self.gyro_sample_var, self.gyro_steps_s,
            )  # fmt: skip
            out.append(np.einsum("nij,nj->ni", M, w) - b)
        self.drop_gyro_pages()
        return tuple(out)

    def prior_factors(
        self, R_0: np.ndarray, x_0: np.ndarray, c: np.ndarray, Jr_0: np.ndarray
    ) -> list[gtsam.JacobianFactor]:
        """Priors on x_0 (attitude about the prior attitude, drift) and on the constants."""
        x_rows = attitude_drift_prior_rows(self.R_prior, R_0, x_0[DRIFT], self.sigmas)
        fx, _ = self._factors(
            [state_keys(np.array([0]))],
            x_rows,
            self.state_blocks(x_rows, Jr_0[None])[:1],
            [self.scale_x],
        )
        c_rows = constants_prior_rows(c, self.scale_c)
        fc, _ = self._factors(
            [np.array([const_key(0)])], c_rows, [c_rows.jacobians[CONSTANTS]], [self.scale_c]
        )
        return fx + fc

    def const_keys(self, ks: np.ndarray) -> np.ndarray:
        """Constants keys of keyframes ``ks``."""
        return const_keys_of(self.block[ks])

    def const_link_factors(
        self, js: np.ndarray, c_j: np.ndarray, c_j1: np.ndarray
    ) -> list[gtsam.JacobianFactor]:
        """``c_j+1 - c_j ~ N(0, (rel sigma_prior)^2)`` between consecutive blocks (linear);
        the scale factors add a random walk ``q^2 T_block`` when
        ``noise.scale_factor_rw_ppm_per_rth`` is set (docs/design.md §3: constant or a slow
        random walk)."""
        sc, cfg = self.scale_c, self.config
        sig = cfg.const_link_sigma_rel * sc
        s = self.layout.s
        q_s = cfg.noise.scale_factor_density
        sig[s] = np.sqrt(sig[s] ** 2 + q_s**2 * cfg.const_block_s)
        rows = constants_walk_rows(c_j, c_j1, sig)
        keys = [const_keys_of(js), const_keys_of(js + 1)]
        blocks = [rows.jacobians[CONSTANTS], rows.jacobians[CONSTANTS_B]]
        return self._factors(keys, rows, blocks, [sc, sc])[0]
