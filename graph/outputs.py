"""Full-rate outputs of a smoother solution.

- corrected primary rates ``omega_c = (I + diag(s) + M) omega_meas - b_g`` at every primary
  sample, with the states of the keyframe interval the sample falls in;
- fused body rate (:mod:`diacube.fusion`), primaries' white noise ``sigma_p^2 / dt_p`` and
  secondary's ``sigma_h^2 / dt_h``;
- attitude at every primary sample: the corrected rates integrated from each keyframe
  attitude (docs/design.md §2 kinematics, Earth rate included), so it meets the next keyframe.
"""

import numpy as np

from diacube import so3
from diacube.factors.gyro import correction_matrix
from diacube.fusion import fuse_secondary
from diacube.graph.layout import ATT, DRIFT
from diacube.graph.problem import Problem
from diacube.graph.segments import row_blocks
from diacube.logs import spill
from diacube.results import KeyframeStates, prior_constant
from diacube.streams import Log, median_step
from diacube.units import DPRH

CHUNK = 2000
"""Intervals per vectorised block."""

FUSE_CHUNK = 65536
"""Samples fused per block."""


def keyframe_states(problem: Problem, R, X, P, C, P_c) -> KeyframeStates:
    """:class:`KeyframeStates` from attitudes, states, constants and their covariances.

    Args:
        R: (K, 3, 3); X: ``[dtheta, b_g]`` (K, 6); P: (K, 6, 6); C: constants per keyframe
            (K, n_c); P_c: (K, n_c, n_c).

    The attitude covariance is mapped to the right perturbation about ``R``
    (``Jr(dtheta) P Jr(dtheta)^T``); terms not estimated keep prior mean and variance.
    """
    lay, sig = problem.layout, problem.sigmas
    K = len(R)
    P_att = attitude_covariance(X, P)

    def scalar(idx, prior_sigma):
        if idx is None:
            return prior_constant(K, prior_sigma)
        return C[:, idx], P_c[:, idx, idx]

    s_h, var_s_h = scalar(lay.s_h, sig.secondary_scale_factor)
    b_h, var_b_h = scalar(lay.b_h, sig.secondary_drift_radps)
    f_e, var_f_e = scalar(lay.f_e, sig.focal_error)
    return KeyframeStates(
        t_s=problem.intervals.t_kf_s[:K],
        R_nb=R,
        P_att_rad2=P_att,
        s=C[:, lay.s],
        P_s=P_c[:, lay.s, lay.s],
        b_g_radps=X[:, DRIFT],
        P_bg=P[:, DRIFT, DRIFT],
        s_h=s_h,
        var_s_h=var_s_h,
        b_h_radps=b_h,
        var_b_h=var_b_h,
        f_e=f_e,
        var_f_e=var_f_e,
        m_rad=C[:, lay.m] if lay.misalignment else None,
        P_m=P_c[:, lay.m, lay.m] if lay.misalignment else None,
        tau_c_s=C[:, lay.tau_c] if lay.time_offset else None,
        var_tau_c=P_c[:, lay.tau_c, lay.tau_c] if lay.time_offset else None,
        tau_h_s=C[:, lay.tau_h] if lay.secondary_time_offset else None,
        var_tau_h=P_c[:, lay.tau_h, lay.tau_h] if lay.secondary_time_offset else None,
    )


def attitude_covariance(X: np.ndarray, P: np.ndarray) -> np.ndarray:
    """``Jr(dtheta) P_att Jr(dtheta)^T`` per keyframe (K, 3, 3), block by block
    (:func:`diacube.graph.segments.row_blocks`) into an array a long log keeps in an
    unlinked file (:func:`diacube.logs.spill.empty`), the pages of each block dropped once
    written: the same operations on every row as on the whole arrays (docs/design.md §9)."""
    out = spill.empty((len(X), 3, 3))
    for a, b in row_blocks(len(X)):
        Jr = so3.right_jacobian(X[a:b, ATT])
        out[a:b] = Jr @ P[a:b, ATT, ATT] @ np.swapaxes(Jr, 1, 2)
        for array in (out, X, P):
            spill.evict(array, a, b)
    return out


def _interval_of(t_kf_s: np.ndarray, t_s: np.ndarray) -> np.ndarray:
    """Keyframe interval of each time: the last keyframe at or before it (K-2 from the last
    keyframe on)."""
    return np.clip(np.searchsorted(t_kf_s, t_s, side="right") - 1, 0, len(t_kf_s) - 2)


def full_rate(problem: Problem, log: Log, states: KeyframeStates, C: np.ndarray):
    """Corrected rates, fused rates and attitudes at every primary sample, block by block
    into arrays that a long log keeps in unlinked files (:func:`diacube.logs.spill.empty`),
    the pages of what each block wrote and read (samples, interval segments, keyframe
    states) dropped after it (:func:`_drop_pages`, docs/design.md §9); each block finds its samples' keyframe intervals and the stamp
    steps are read block by block (:func:`diacube.streams.median_step`), so nothing per
    sample is held whole.

    Returns:
        t_s (N,), omega_corrected (N, 3), omega_fused (N, 3), R_nb (N, 3, 3).
    """
    iv, lay = problem.intervals, problem.layout
    t_p, omega_p = log.primary.t_s, log.primary.omega_b_radps
    N = len(t_p)
    K = len(iv.t_kf_s)
    n_inner = int(np.searchsorted(t_p, iv.t_kf_s[-1]))
    omega_c = spill.empty((N, 3))
    R_out = spill.empty((N, 3, 3))
    R_out[n_inner:] = states.R_nb[-1]
    read = (omega_p, t_p, iv.seg_omega_b, iv.seg_dt_s, iv.sample_seg, C)
    _drop_pages(states, R_out, *read)  # and what the stages before left mapped
    for k0 in range(0, K - 1, CHUNK):
        k1 = min(k0 + CHUNK, K - 1)
        a = int(np.searchsorted(t_p, iv.t_kf_s[k0])) if k0 else 0
        b = N if k1 == K - 1 else int(np.searchsorted(t_p, iv.t_kf_s[k1]))
        kidx = _interval_of(iv.t_kf_s, t_p[a:b])
        om, dt = iv.padded(k0, k1)
        omega_c[a:b], w = _corrected(lay.p_of(C[k0:k1]), omega_p[a:b], kidx - k0, om)
        omega_c[a:b] -= states.b_g_radps[kidx]
        w -= states.b_g_radps[k0:k1, None, :]
        E = so3.exp(w * dt[..., None])
        tau = np.cumsum(dt, axis=1) - dt
        cur = states.R_nb[k0:k1].copy()
        R_seg = np.empty((*dt.shape, 3, 3))
        for i in range(dt.shape[1]):
            R_seg[:, i] = cur
            cur = cur @ E[:, i]
        R_seg = np.swapaxes(so3.exp(tau[..., None] * problem.omega_ie_n), -1, -2) @ R_seg
        b = min(b, n_inner)
        first = iv.seg_first[k0:k1]
        seg = iv.sample_seg[a:b]
        kk = np.searchsorted(first, seg, side="right") - 1
        R_out[a:b] = R_seg[kk, seg - first[kk]]
        _drop_pages(states, R_out, omega_c, *read)
    omega_f = omega_c
    sec = log.secondary
    if sec is not None and len(sec.t_s) > 1 and problem.use_delta:
        dt_p = median_step(t_p, spill.evict) if N > 1 else 1.0
        dt_h = median_step(sec.t_s, spill.evict)
        P_var = max(problem.arw_primary, 1e-12 * DPRH) ** 2 / dt_p
        R_var = max(problem.arw_secondary, 1e-12 * DPRH) ** 2 / dt_h
        omega_f = spill.empty((N, 3))
        for a in range(0, N, FUSE_CHUNK):
            b = a + FUSE_CHUNK
            j = np.searchsorted(sec.t_s, t_p[a:b], side="right") - 1
            ok = (j >= 0) & (j < len(sec.t_s) - 1)
            j = np.clip(j, 0, len(sec.t_s) - 2)
            k = _interval_of(iv.t_kf_s, t_p[a:b])
            y = (1.0 + states.s_h[k]) * sec.omega_h_radps[j] - states.b_h_radps[k]
            omega_f[a:b] = fuse_secondary(omega_c[a:b], y, problem.axis_b, P_var, R_var, valid=ok)
            _drop_pages(states, omega_f, omega_c, t_p, sec.t_s, sec.omega_h_radps)
    return t_p, omega_c, omega_f, R_out


def _corrected(
    p: np.ndarray, omega_b_radps: np.ndarray, interval: np.ndarray, seg_omega_b_radps: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``C(p_k) omega`` (docs/design.md §2) for a block of samples and of interval segments,
    with each keyframe interval's own constants ``p`` (n, 9): the samples' interval
    ``interval`` (into ``p``), the segments ``(n, L, 3)`` of the n intervals. A fixed-lag
    solution's constants change along the log; where the block's are all equal (batch, iSAM2)
    one matrix serves."""
    if np.all(p == p[0]):
        M = correction_matrix(p[0])
        return omega_b_radps @ M.T, seg_omega_b_radps @ M.T
    M = correction_matrix(p)
    return (
        np.einsum("nij,nj->ni", M[interval], omega_b_radps),
        np.einsum("kij,klj->kli", M, seg_omega_b_radps),
    )


def _drop_pages(states: KeyframeStates, *arrays: np.ndarray) -> None:
    """Drop every resident page of the file-backed ``arrays`` and keyframe ``states`` after a
    block of :func:`full_rate`: whole arrays, not the block's rows, since a read maps the
    cached pages around it (up to a large folio, beyond the kernel's 64 KiB fault-around),
    the padding of :meth:`Intervals.padded` reads the first segment in every block and a
    search maps pages all over a stream (docs/design.md §9). Pages read again are mapped
    again from the page cache."""
    spill.evict_fields(states)
    for array in arrays:
        spill.evict(array)
