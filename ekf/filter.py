"""The patent's closed-loop error-state Kalman filter (EP 3403054 section D, figs. 4-6).

This module is the event loop. Error state with stochastic clones of the attitude error at
the camera reference times (:mod:`diacube.ekf.state`):
``x = [dtheta (3), ds (3), db_g (3), ds_h, db_h, df_e, y, dtau_c, dtau_h, c_1 (3), ...]``;
the update rows of the observations are built in :mod:`diacube.ekf.updates`. The camera
time offset ``tau_c`` is a state when the camera is used (``EkfConfig.
estimate_camera_time_offset``): the camera rows compare the attitudes at the exposure
times ``t - tau_c`` (:mod:`diacube.factors.time_offset`); the secondary's ``tau_h``
(``estimate_secondary_time_offset``) shifts the interval of the delta's secondary angle.

- Propagation at the gyro rate with the corrected rates (claim 14) or the recomposed triad
  (claim 16, fig. 6) and the Earth rate, in closed form per interval
  (:mod:`diacube.ekf.propagation`).
- Observations (claims 8-12): the integrated delta over each loop interval (``y`` is the
  exact accumulator of the primary-noise part), the camera relative rotation since the
  reference image against the clone taken at the reference time
  (:mod:`diacube.ekf.updates`); only accepted camera measurements, with their
  covariance (optionally a share of it carried by the reference clone:
  ``EkfConfig.camera_reference_share``). Several references may be open at once (up to
  ``max_clones``); a clone is marginalised after its last measurement.
- Closed loop (steps 212, 216; claim 17): at each loop instant the estimated errors are fed
  back into the corrected rates, the attitude and the clones, and the error state is reset
  (``P <- G P G^T``, ``G_att = Exp(-dtheta)`` per attitude and clone: the reset that maps the
  unobservable direction ``R^T u_ie`` of the old nominal exactly onto ``R'^T u_ie`` of the
  new one, docs/design.md §6; the usual first-order ``I - [dtheta/2]x`` does not, and
  every reset then hands the rotation about the Earth's spin axis a little of the
  perpendicular directions' information, 0.2 % of its sigma over 120 s).
- Fig. 4 estimates attitude, s and b_g only; s_h, b_h and f_e keep their prior and enter as
  Schmidt "consider" states (their prior uncertainty is carried in the covariance, their
  gain is zero). Fig. 5 and 6 estimate them.
"""

from dataclasses import dataclass

import numpy as np

from diacube import so3
from diacube.ekf.config import EkfConfig
from diacube.ekf.propagation import propagate_interval
from diacube.ekf.state import (
    BH,
    FE,
    N_BASE,
    SH,
    TAU,
    TAU_H,
    FilterState,
    KeyframeLog,
    initial_state,
)
from diacube.ekf.timeline import Timeline, build_timeline, running_integral
from diacube.ekf.updates import (
    UpdateRows,
    camera_rows,
    delta_rows,
    focal_observed,
    latency_observed,
    stack_rows,
)
from diacube.estimator_base import REFERENCE_NOT_CLONED
from diacube.factors.time_offset import angle_at, cumulative_angle, latency_rotation, rate_at
from diacube.frames import earth_rate_n
from diacube.fusion import fuse_secondary
from diacube.noise import data_sheet_drift_density
from diacube.relative_rotations import RelativeRotations
from diacube.results import KeyframeStates
from diacube.sensors import SensorSpec
from diacube.streams import gap_mask
from diacube.units import DPRH


@dataclass(frozen=True)
class FilterOptions:
    """Which parts of the filter run (the reference estimators switch parts off).

    Attributes:
        use_secondary: apply the delta observation.
        use_camera: apply the camera observation.
        estimate_secondary_and_focal: estimate s_h, b_h, f_e (fig. 5); else consider them.
        recompose: integrate the recomposed triad (fig. 6).
    """

    use_secondary: bool = True
    use_camera: bool = True
    estimate_secondary_and_focal: bool = False
    recompose: bool = False


@dataclass(frozen=True, eq=False)
class FilterOutput:
    """Filtered states at the loop instants and the full-rate outputs."""

    keyframes: KeyframeStates
    omega_corrected_b_radps: np.ndarray
    omega_fused_b_radps: np.ndarray
    R_nb_gyro: np.ndarray
    camera_used: int
    camera_rejected: dict[str, int]
    delta_updates: int
    warnings: tuple[str, ...]


def run_filter(
    t_gyro_s: np.ndarray,
    omega_meas_b_radps: np.ndarray,
    secondary: tuple[np.ndarray, np.ndarray] | None,
    rotations: RelativeRotations | None,
    spec: SensorSpec,
    R_nb0: np.ndarray,
    config: EkfConfig,
    options: FilterOptions,
) -> FilterOutput:
    """Run the closed-loop filter over one log (module doc).

    Args:
        t_gyro_s: primary sample times, s, (N,).
        omega_meas_b_radps: raw primary rates, rad/s, (N, 3).
        secondary: ``(t_s, omega_h_radps)`` of the secondary gyro, or None.
        rotations: the accepted camera measurements inside the primary span
            (:func:`diacube.estimator_base.select_camera`), or None.
        spec: sensor data sheets (overrides applied).
        R_nb0: initial attitude, (3, 3).
        config: filter options.
        options: which parts run.
    """
    warnings: list[str] = []
    a = spec.secondary_axis_b
    t0, t_end = float(t_gyro_s[0]), float(t_gyro_s[-1])
    sigma_p = spec.primary.arw_dprh * DPRH
    sigma_h = spec.secondary.arw_dprh * DPRH
    q_b = config.noise.drift_density(spec.primary) ** 2
    q_bh = data_sheet_drift_density(spec.secondary) ** 2
    q_s = config.noise.scale_factor_density**2
    q_rw = np.array([q_s] * 3 + [q_b] * 3 + [q_bh])

    # --- events -----------------------------------------------------------------------------
    loop_t = np.append(np.arange(t0, t_end, 1.0 / config.loop_rate_hz)[1:], t_end)
    meas = rotations if options.use_camera else None
    if config.loop_at_camera_frames and meas is not None:
        loop_t = np.union1d(loop_t, meas.t_test_s)
    ref_t = np.unique(meas.t_ref_s) if meas is not None else np.zeros(0)
    test_t = meas.t_test_s if meas is not None else np.zeros(0)
    tl = build_timeline(t_gyro_s, np.concatenate([loop_t, ref_t, test_t]))
    dt = tl.dt_s
    L = len(dt)
    omega_sub = omega_meas_b_radps[tl.sample_of_substep]
    cum_omega = np.concatenate([np.zeros((1, 3)), np.cumsum(omega_sub * dt[:, None], axis=0)])
    loop_idx = tl.boundary_index(loop_t)

    # --- secondary on the substeps ----------------------------------------------------------
    use_h = secondary if options.use_secondary else None
    omega_h_sub, covered, cum_h, gap_warnings = _secondary_on_substeps(use_h, tl)
    warnings += gap_warnings
    cum_cov = np.concatenate([[0], np.cumsum(~covered)])
    kappa = (covered & options.recompose).astype(float)

    est = np.ones(N_BASE + 3 * config.max_clones, dtype=bool)
    if not options.estimate_secondary_and_focal:
        est[[SH, BH, FE]] = False
    time_offset = meas is not None and config.estimate_camera_time_offset
    secondary_offset = (
        secondary is not None and options.use_secondary and config.estimate_secondary_time_offset
    )
    est[TAU], est[TAU_H] = time_offset, secondary_offset
    sigma_rate = sigma_p / np.sqrt(np.mean(np.diff(t_gyro_s)))
    st = initial_state(spec, R_nb0, time_offset, secondary_offset)
    if secondary_offset:
        t_h, w_h = secondary
        sec_angle = cumulative_angle(t_h, w_h[:, None])
    gyro_angle = cumulative_angle(t_gyro_s, omega_meas_b_radps)

    def latency(t_s: float):
        """Corrected rotation over ``[t - tau_c, t]`` and corrected rate at ``t - tau_c``."""
        t = np.array([t_s])
        phi = latency_rotation(t_gyro_s, gyro_angle, t, st.tau_c)[0]
        w = rate_at(t_gyro_s, omega_meas_b_radps, t - st.tau_c)[0]
        return (1.0 + st.s) * phi - st.b_g * st.tau_c, (1.0 + st.s) * w - st.b_g

    # --- outputs ----------------------------------------------------------------------------
    dR_tau = np.empty((L + 1, 3, 3))
    dR_tau[0] = np.eye(3)
    seg_start: list[int] = []
    seg_R: list[np.ndarray] = []
    omega_c_sub = np.empty((L, 3))
    omega_hc_sub = np.zeros(L)
    keyframes = KeyframeLog(time_offset, secondary_offset)
    keyframes.record(t0, st)

    w_ie = earth_rate_n(np.radians(spec.latitude_deg))

    share = config.camera_reference_share
    test_at, ref_at, remaining, ref_cov_c = _camera_schedule(meas, ref_t, tl)
    loop_set = {int(i) for i in loop_idx}
    events = sorted(loop_set | set(test_at) | set(ref_at) | {0})
    used = 0
    ekf_rejects: dict[str, int] = {}
    delta_updates = 0
    last_loop = 0
    R_bc = spec.R_bc

    earth_turn: dict[float, np.ndarray] = {}
    i_prev = 0
    for ev in events:
        if ev > i_prev:
            seg = slice(i_prev, ev)
            prop = propagate_interval(
                dt[seg],
                omega_sub[seg],
                omega_h_sub[seg],
                kappa[seg],
                st.s,
                st.b_g,
                st.s_h,
                st.b_h,
                a,
                sigma_p,
                sigma_h,
                _regressor_rates(omega_sub[seg], omega_h_sub[seg], covered[seg], st, a),
            )
            T = tl.tau_s[ev] - tl.tau_s[i_prev]
            seg_start.append(i_prev)
            seg_R.append(st.R_nb)
            dR_tau[i_prev : ev + 1] = prop.dR
            if T not in earth_turn:
                earth_turn[T] = so3.exp_one(-w_ie * T)
            st.R_nb = earth_turn[T] @ st.R_nb @ prop.dR[-1]
            omega_c_sub[seg] = prop.omega_c_b_radps
            omega_hc_sub[seg] = (1.0 + st.s_h) * omega_h_sub[seg] - st.b_h
            st.propagate(prop, q_rw * T)
            i_prev = ev

        rows_by_hold: dict[tuple[bool, bool], list[UpdateRows]] = {}
        finished = []
        for m in test_at.get(ev, []):
            key = float(meas.t_ref_s[m])
            remaining[key] -= 1
            if key not in st.clone_slot:
                ekf_rejects[REFERENCE_NOT_CLONED] = ekf_rejects.get(REFERENCE_NOT_CLONED, 0) + 1
                continue
            j = st.clone_slot[key]
            shift = None
            if time_offset:
                (phi_ref, w_ref), (phi_test, w_test) = latency(key), latency(meas.t_test_s[m])
                shift = (phi_ref, phi_test, w_ref, w_test)
            cam = camera_rows(
                st,
                j,
                meas.theta_meas_c[m],
                (1.0 - share) * meas.cov_c_rad2[m],
                R_bc,
                st.clone_R[key],
                shift,
            )
            hold = (
                est[FE] and not focal_observed(cam[0], st.P, st.f_e, config.focal_hold_sigma),
                time_offset
                and not latency_observed(cam[0], j, sigma_rate, config.latency_hold_sigma),
            )
            rows_by_hold.setdefault(hold, []).append(cam)
            used += 1
            if remaining[key] == 0:
                finished.append(key)

        is_loop = ev in loop_set
        if (
            is_loop
            and options.use_secondary
            and secondary is not None
            and cum_cov[ev] == cum_cov[last_loop]
        ):
            T = tl.tau_s[ev] - tl.tau_s[last_loop]
            H_h, dH = cum_h[ev] - cum_h[last_loop], None
            if secondary_offset:
                ends = tl.tau_s[[last_loop, ev]] + st.tau_h
                H_h = float(np.diff(angle_at(t_h, sec_angle, ends)[:, 0])[0])
                w_ends = rate_at(t_h, w_h[:, None], ends)[:, 0]
                dH = float(w_ends[1] - w_ends[0])
            rows_by_hold.setdefault((False, False), []).append(
                delta_rows(st, cum_omega[ev] - cum_omega[last_loop], H_h, T, a, sigma_h, dH)
            )
            delta_updates += 1
        for (hold_fe, hold_tau), group in rows_by_hold.items():
            mask = est.copy()
            mask[FE] &= not hold_fe
            mask[TAU] &= not hold_tau
            st.update(*stack_rows(group), mask)
        for key in finished:
            st.remove_clone(key)

        if is_loop:
            st.feedback()
            st.reset_accumulator()
            keyframes.record(float(tl.tau_s[ev]), st)
            last_loop = ev

        if ev in ref_at:
            key = ref_at[ev]
            if (
                remaining.get(key, 0) > 0
                and key not in st.clone_slot
                and len(st.clone_slot) < config.max_clones
            ):
                st.add_clone(key, share * R_bc @ ref_cov_c[key] @ R_bc.T)

    # --- full-rate outputs ------------------------------------------------------------------
    first_sub = np.minimum(tl.boundary_of_sample, L - 1)
    omega_c = omega_c_sub[first_sub]
    omega_c[-1] = (1.0 + st.s) * omega_meas_b_radps[-1] - st.b_g
    omega_fused = fuse_secondary(
        omega_c,
        omega_hc_sub[first_sub],
        a,
        sigma_p**2,
        sigma_h**2,
        valid=covered[first_sub],
    )
    return FilterOutput(
        keyframes=keyframes.states(),
        omega_corrected_b_radps=omega_c,
        omega_fused_b_radps=omega_fused,
        R_nb_gyro=_nominal_attitudes(tl, dR_tau, seg_start, seg_R, st.R_nb, w_ie)[
            tl.boundary_of_sample
        ],
        camera_used=used,
        camera_rejected=ekf_rejects,
        delta_updates=delta_updates,
        warnings=tuple(warnings),
    )


def _regressor_rates(
    omega_b: np.ndarray, omega_h: np.ndarray, covered: np.ndarray, st: FilterState, a: np.ndarray
) -> np.ndarray:
    """Raw primary rates (K, 3) for the scale-factor columns of the transition: the measured
    ones with the ``a_b`` component replaced by the secondary's where it covers the substep,
    ``omega_b + a_b ((1 + s_h) omega_h - b_h + a_b . b_g - a_b . omega_b)``
    (:mod:`diacube.ekf.propagation`: a noise-free regressor along ``a_b``)."""
    along_h = (1.0 + st.s_h) * omega_h - st.b_h + a @ st.b_g
    return omega_b + (covered * (along_h - omega_b @ a))[:, None] * a


def _secondary_on_substeps(
    secondary: tuple[np.ndarray, np.ndarray] | None, tl: Timeline
) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[str]]:
    """The secondary's exact mean rate on each substep, whether the substep is covered (inside
    the stream, no gap: :func:`diacube.streams.gap_mask`), its running integral from the
    first boundary and a warning about the uncovered time; zeros without a secondary."""
    L = len(tl.dt_s)
    if secondary is None:
        return np.zeros(L), np.zeros(L, dtype=bool), np.zeros(L + 1), []
    t_h, w_h = secondary
    C = running_integral(t_h, w_h, tl.tau_s)
    gaps = gap_mask(t_h)
    G = running_integral(t_h, np.append(gaps, False).astype(float), tl.tau_s)
    covered = (tl.tau_s[:-1] >= t_h[0]) & (tl.tau_s[1:] <= t_h[-1]) & (np.diff(G) <= 0.0)
    warnings = []
    if not covered.all():
        warnings.append(
            f"secondary gyro missing over {tl.dt_s[~covered].sum():.1f} s of the primary stream"
            f" ({int(gaps.sum())} gaps): no delta there"
        )
    return np.diff(C) / tl.dt_s, covered, C - C[0], warnings


def _camera_schedule(meas: RelativeRotations | None, ref_t: np.ndarray, tl: Timeline):
    """Where the camera events fall on the substep boundaries: the measurements tested at
    each boundary, the reference time cloned at each, the measurements left per reference
    and each reference's covariance (of its first measurement)."""
    test_at: dict[int, list[int]] = {}
    ref_at: dict[int, float] = {}
    remaining: dict[float, int] = {}
    ref_cov_c: dict[float, np.ndarray] = {}
    if meas is not None:
        for m, i in enumerate(tl.boundary_index(meas.t_test_s)):
            test_at.setdefault(int(i), []).append(m)
        for t_r, i in zip(ref_t, tl.boundary_index(ref_t), strict=True):
            ref_at[int(i)] = float(t_r)
        for t_r, cov in zip(meas.t_ref_s, meas.cov_c_rad2, strict=True):
            remaining[float(t_r)] = remaining.get(float(t_r), 0) + 1
            ref_cov_c.setdefault(float(t_r), cov)
    return test_at, ref_at, remaining, ref_cov_c


def _nominal_attitudes(
    tl, dR_tau: np.ndarray, seg_start: list, seg_R: list, R_end: np.ndarray, w_ie: np.ndarray
) -> np.ndarray:
    """``R_nb`` at every substep boundary from the per-interval increments, in one batch.

    ``R_nb(k) = Exp(-omega_ie_n (t_k - t_a)) R_nb(t_a) dR_k`` inside each interval starting at
    ``t_a`` (:mod:`diacube.ekf.propagation`); the boundary after the last interval is
    ``R_end``.
    """
    L = len(tl.tau_s) - 1
    starts = np.asarray(seg_start, dtype=int)
    seg_of = np.repeat(np.arange(len(starts)), np.diff(np.append(starts, L)))
    ang = (tl.tau_s[:L] - tl.tau_s[starts][seg_of])[:, None] * -w_ie
    E_n = so3.exp(ang)
    out = np.empty((L + 1, 3, 3))
    out[:L] = E_n @ np.asarray(seg_R)[seg_of] @ dR_tau[:L]
    out[L] = R_end
    return out
