"""The patent's closed-loop error-state Kalman filter (EP 3403054 section D, figs. 4-6).

Error state (right attitude perturbation ``R_true = R_nom Exp(dtheta)``, true minus
estimated for the sensor errors), with stochastic clones of the attitude error at the
camera reference times appended:
``x = [dtheta (3), ds (3), db_g (3), ds_h, db_h, df_e, y, c_1 (3), ..., c_m (3)]``.

- Propagation at the gyro rate with the corrected rates (claim 14) or the recomposed triad
  (claim 16, fig. 6) and the Earth rate, in closed form per interval
  (:mod:`diacube.ekf.propagation`).
- Observations (claims 8-12): the integrated delta over each loop interval (``y`` is the
  exact accumulator of the primary-noise part), the camera relative rotation since the
  reference image against the clone taken at the reference time
  (:mod:`diacube.ekf.observations`); only accepted camera measurements, with their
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

from diacube.ekf.config import EkfConfig
from diacube.ekf.observations import delta_observation, linearize_camera
from diacube.ekf.propagation import exp_and_right_jacobian, propagate_interval
from diacube.ekf.timeline import build_timeline, gap_mask, running_integral
from diacube.errors import ConfigError
from diacube.factors.random_walk import drift_rw_density
from diacube.frames import earth_rate_n, exp_one
from diacube.fusion import fuse_secondary
from diacube.relative_rotations import RelativeRotations
from diacube.results import CameraStats, KeyframeStates
from diacube.sensors import GyroSpec, SensorSpec
from diacube.units import DEG, DPH, DPRH, PPM

ATT = slice(0, 3)
S = slice(3, 6)
BG = slice(6, 9)
SH, BH, FE, Y = 9, 10, 11, 12
E = slice(3, 11)
N_BASE = 13
_ATT_Y = np.ix_([0, 1, 2, Y], [0, 1, 2, Y])
_DIAG_RW = (np.r_[S, BG, BH], np.r_[S, BG, BH])
NOT_CLONED = "reference not cloned (ekf.max_clones references open)"
MAX_CLONES = 32
"""Upper bound of ``EkfConfig.max_clones``."""
_EYE = {n: np.eye(n) for n in range(N_BASE, N_BASE + 3 * MAX_CLONES + 1, 3)}


def drift_psd(spec: GyroSpec, scale: float) -> float:
    """Random-walk density of a drift, (rad/s)^2/s, times ``scale``.

    The data sheet is read as the smoothers read it
    (:func:`diacube.factors.random_walk.drift_rw_density`: rate random walk plus the
    bias instability as a Gauss-Markov driving density ``2 B^2 / T``), so the EKF and the
    factor graphs compare on the same noise model.
    """
    return scale * drift_rw_density(spec) ** 2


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
    camera: CameraStats
    delta_updates: int
    warnings: tuple[str, ...]


@dataclass
class _State:
    """Mutable filter state (nominal values, error state, covariance, clones)."""

    R_nb: np.ndarray
    s: np.ndarray
    b_g: np.ndarray
    s_h: float
    b_h: float
    f_e: float
    x: np.ndarray
    P: np.ndarray
    clone_R: dict
    clone_slot: dict

    def feedback(self) -> None:
        """Inject the error state into the nominal values and reset it (steps 212, 216)."""
        x = self.x
        if not x.any():
            return
        G = _EYE[len(x)].copy()
        self.R_nb = self.R_nb @ exp_one(x[ATT])
        G[ATT, ATT] = exp_one(-x[ATT])
        for key, i in self.clone_slot.items():
            self.clone_R[key] = self.clone_R[key] @ exp_one(x[i : i + 3])
            G[i : i + 3, i : i + 3] = exp_one(-x[i : i + 3])
        self.s = self.s + x[S]
        self.b_g = self.b_g + x[BG]
        self.s_h += x[SH]
        self.b_h += x[BH]
        self.f_e += x[FE]
        self.P = G @ self.P @ G.T
        self.x = np.zeros_like(x)

    def reset_accumulator(self) -> None:
        """Start a new delta interval: ``y = 0`` exactly."""
        self.x[Y] = 0.0
        self.P[Y, :] = 0.0
        self.P[:, Y] = 0.0

    def add_clone(self, key: float, reference_cov_b: np.ndarray) -> None:
        """Stochastic clone of the attitude error (and nominal attitude) at a reference time.

        ``reference_cov_b`` (rad^2, body axes) is the reference image's own error, common to
        every measurement from it: it is added to the clone only, so those measurements are
        correlated through the clone instead of being taken as independent.
        """
        n = len(self.x)
        J = np.zeros((n + 3, n))
        J[:n, :n] = np.eye(n)
        J[n:, ATT] = np.eye(3)
        self.P = J @ self.P @ J.T
        self.P[n:, n:] += reference_cov_b
        self.x = J @ self.x
        self.clone_R[key] = self.R_nb.copy()
        self.clone_slot[key] = n

    def remove_clone(self, key: float) -> None:
        """Marginalise a clone whose measurements are all processed."""
        i = self.clone_slot.pop(key)
        del self.clone_R[key]
        keep = np.r_[0:i, i + 3 : len(self.x)]
        self.P = self.P[np.ix_(keep, keep)]
        self.x = self.x[keep]
        for k, j in self.clone_slot.items():
            if j > i:
                self.clone_slot[k] = j - 3

    def update(self, H: np.ndarray, innovation: np.ndarray, R: np.ndarray, gain_mask) -> None:
        """Schmidt-Kalman update (Joseph form): consider states (``gain_mask`` False) keep
        their estimate; their uncertainty stays in ``P`` and weighs the others' gains."""
        PHt = self.P @ H.T
        S_inv = np.linalg.inv(H @ PHt + R)
        K = PHt @ S_inv
        K[~gain_mask[: len(self.x)]] = 0.0
        nu = innovation - H @ self.x
        self.x = self.x + K @ nu
        IKH = _EYE[len(self.x)] - K @ H
        self.P = IKH @ self.P @ IKH.T + K @ R @ K.T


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
        rotations: camera relative rotations (all, rejected included), or None.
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
    q_b = drift_psd(spec.primary, config.drift_rw_scale)
    q_bh = drift_psd(spec.secondary, config.drift_rw_scale)
    q_s = (config.scale_factor_rw_ppm_per_rth * PPM / 60.0) ** 2
    q_rw = np.array([q_s] * 3 + [q_b] * 3 + [q_bh])

    # --- events -----------------------------------------------------------------------------
    if not config.loop_rate_hz > 0.0:
        raise ConfigError(f"must be > 0, got {config.loop_rate_hz}", field="ekf.loop_rate_hz")
    if not 0 <= config.max_clones <= MAX_CLONES:
        raise ConfigError(
            f"must be in [0, {MAX_CLONES}], got {config.max_clones}", field="ekf.max_clones"
        )
    loop_t = np.append(np.arange(t0, t_end, 1.0 / config.loop_rate_hz)[1:], t_end)
    cam = _select_camera(rotations, options.use_camera, t0, t_end)
    if config.loop_at_camera_frames and cam.meas is not None:
        loop_t = np.union1d(loop_t, cam.meas.t_test_s)
    ref_t = np.unique(cam.meas.t_ref_s) if cam.meas is not None else np.zeros(0)
    test_t = cam.meas.t_test_s if cam.meas is not None else np.zeros(0)
    tl = build_timeline(t_gyro_s, np.concatenate([loop_t, ref_t, test_t]))
    dt = tl.dt_s
    L = len(dt)
    omega_sub = omega_meas_b_radps[tl.sample_of_substep]
    cum_omega = np.concatenate([np.zeros((1, 3)), np.cumsum(omega_sub * dt[:, None], axis=0)])
    loop_idx = tl.boundary_index(loop_t)

    # --- secondary on the substeps ----------------------------------------------------------
    omega_h_sub = np.zeros(L)
    covered = np.zeros(L, dtype=bool)
    cum_h = np.zeros(L + 1)
    if secondary is not None and options.use_secondary:
        t_h, w_h = secondary
        C = running_integral(t_h, w_h, tl.tau_s)
        cum_h = C - C[0]
        omega_h_sub = np.diff(C) / dt
        gaps = gap_mask(t_h)
        G = running_integral(t_h, np.append(gaps, False).astype(float), tl.tau_s)
        covered = (tl.tau_s[:-1] >= t_h[0]) & (tl.tau_s[1:] <= t_h[-1]) & (np.diff(G) <= 0.0)
        if not covered.all():
            warnings.append(
                f"secondary gyro missing over {dt[~covered].sum():.1f} s of the primary stream"
                f" ({int(gaps.sum())} gaps): no delta there"
            )
    cum_cov = np.concatenate([[0], np.cumsum(~covered)])
    kappa = (covered & options.recompose).astype(float)

    # --- prior ------------------------------------------------------------------------------
    prior = np.zeros(N_BASE)
    prior[ATT] = (spec.initial_attitude_sigma_deg * DEG) ** 2
    prior[S] = (spec.primary.scale_factor_sigma_ppm * PPM) ** 2
    prior[BG] = (spec.primary.bias_sigma_dph * DPH) ** 2
    prior[SH] = (spec.secondary.scale_factor_sigma_ppm * PPM) ** 2
    prior[BH] = (spec.secondary.bias_sigma_dph * DPH) ** 2
    prior[FE] = (spec.camera.focal_error_sigma_ppm * PPM) ** 2
    est = np.ones(N_BASE + 3 * config.max_clones, dtype=bool)
    if not options.estimate_secondary_and_focal:
        est[[SH, BH, FE]] = False
    st = _State(
        R_nb=np.asarray(R_nb0, dtype=float),
        s=np.zeros(3),
        b_g=np.zeros(3),
        s_h=0.0,
        b_h=0.0,
        f_e=0.0,
        x=np.zeros(N_BASE),
        P=np.diag(prior),
        clone_R={},
        clone_slot={},
    )

    # --- outputs ----------------------------------------------------------------------------
    dR_tau = np.empty((L + 1, 3, 3))
    dR_tau[0] = np.eye(3)
    seg_start: list[int] = []
    seg_R: list[np.ndarray] = []
    omega_c_sub = np.empty((L, 3))
    omega_hc_sub = np.zeros(L)
    keyframes = _KeyframeLog()
    keyframes.record(t0, st)

    w_ie = earth_rate_n(np.radians(spec.latitude_deg))

    test_at: dict[int, list[int]] = {}
    ref_at: dict[int, float] = {}
    remaining: dict[float, int] = {}
    ref_cov_c: dict[float, np.ndarray] = {}
    share = config.camera_reference_share
    if not 0.0 <= share < 1.0:
        raise ConfigError(f"must be in [0, 1), got {share}", field="ekf.camera_reference_share")
    if cam.meas is not None:
        for m, i in enumerate(tl.boundary_index(cam.meas.t_test_s)):
            test_at.setdefault(int(i), []).append(m)
        for t_r, i in zip(ref_t, tl.boundary_index(ref_t), strict=True):
            ref_at[int(i)] = float(t_r)
        for t_r, cov in zip(cam.meas.t_ref_s, cam.meas.cov_c_rad2, strict=True):
            remaining[float(t_r)] = remaining.get(float(t_r), 0) + 1
            ref_cov_c.setdefault(float(t_r), cov)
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
            )
            T = tl.tau_s[ev] - tl.tau_s[i_prev]
            seg_start.append(i_prev)
            seg_R.append(st.R_nb)
            dR_tau[i_prev : ev + 1] = prop.dR
            if T not in earth_turn:
                earth_turn[T] = exp_one(-w_ie * T)
            st.R_nb = earth_turn[T] @ st.R_nb @ prop.dR[-1]
            omega_c_sub[seg] = prop.omega_c_b_radps
            omega_hc_sub[seg] = (1.0 + st.s_h) * omega_h_sub[seg] - st.b_h
            n = len(st.x)
            Phi = _EYE[n].copy()
            Phi[ATT, ATT] = prop.Phi_att
            Phi[ATT, E] = prop.Phi_att_e
            Phi[Y, E] = prop.Phi_y_e
            Q = np.zeros((n, n))
            Q[_ATT_Y] = prop.Q_att_y
            Q[_DIAG_RW] = q_rw * T
            st.x = Phi @ st.x
            st.P = Phi @ st.P @ Phi.T + Q
            i_prev = ev

        rows: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        n = len(st.x)
        finished = []
        for m in test_at.get(ev, []):
            key = float(cam.meas.t_ref_s[m])
            remaining[key] -= 1
            if key not in st.clone_slot:
                ekf_rejects[NOT_CLONED] = ekf_rejects.get(NOT_CLONED, 0) + 1
                continue
            lin = linearize_camera(
                cam.meas.theta_meas_c[m],
                (1.0 - share) * cam.meas.cov_c_rad2[m],
                R_bc,
                st.clone_R[key],
                st.R_nb,
                st.f_e,
            )
            H = np.zeros((3, n))
            H[:, ATT] = lin.J_att
            j = st.clone_slot[key]
            H[:, j : j + 3] = lin.J_clone
            H[:, FE] = lin.J_fe
            rows.append((H, -lin.r0, lin.R_noise))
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
            z, c_sh, c_bh = delta_observation(
                cum_omega[ev] - cum_omega[last_loop],
                cum_h[ev] - cum_h[last_loop],
                T,
                st.s,
                st.b_g,
                st.s_h,
                st.b_h,
                a,
            )
            H = np.zeros((1, n))
            H[0, Y], H[0, SH], H[0, BH] = 1.0, c_sh, c_bh
            rows.append((H, np.array([z]), np.array([[sigma_h**2 * T]])))
            delta_updates += 1
        if rows:
            st.update(*_stack(rows), est)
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

    camera = cam.stats(used, ekf_rejects)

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
        camera=camera,
        delta_updates=delta_updates,
        warnings=tuple(warnings + cam.warnings),
    )


def _stack(rows: list) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stack independent observations ``(H, innovation, R)`` into one (block-diagonal R)."""
    if len(rows) == 1:
        return rows[0]
    H = np.vstack([r[0] for r in rows])
    z = np.concatenate([r[1] for r in rows])
    R = np.zeros((len(z), len(z)))
    i = 0
    for r in rows:
        m = len(r[1])
        R[i : i + m, i : i + m] = r[2]
        i += m
    return H, z, R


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
    E_n = exp_and_right_jacobian(ang)[0]
    out = np.empty((L + 1, 3, 3))
    out[:L] = E_n @ np.asarray(seg_R)[seg_of] @ dR_tau[:L]
    out[L] = R_end
    return out


@dataclass
class _CameraSelection:
    """Accepted, in-range camera measurements and the counts of the others."""

    meas: RelativeRotations | None
    total: int
    rejected_by_reason: dict
    warnings: list

    def stats(self, used: int, filter_rejects: dict) -> CameraStats:
        reasons = dict(self.rejected_by_reason)
        for reason, count in filter_rejects.items():
            reasons[reason] = reasons.get(reason, 0) + count
        return CameraStats(
            measurements=self.total,
            accepted=used,
            rejected=self.total - used,
            rejected_by_reason=reasons,
        )


def _select_camera(
    rotations: RelativeRotations | None, use_camera: bool, t0: float, t_end: float
) -> _CameraSelection:
    if rotations is None or len(rotations) == 0:
        return _CameraSelection(None, 0, {}, [])
    total = len(rotations)
    if not use_camera:
        return _CameraSelection(None, total, {"camera not used by this estimator": total}, [])
    reasons: dict[str, int] = {}
    for r, ok in zip(rotations.reason, rotations.accepted, strict=True):
        if not ok:
            key = r or "rejected by the frontend"
            reasons[key] = reasons.get(key, 0) + 1
    accepted = np.asarray(rotations.accepted, dtype=bool)
    in_range = (rotations.t_ref_s >= t0) & (rotations.t_test_s <= t_end)
    ordered = rotations.t_ref_s < rotations.t_test_s
    warnings = []
    for mask, reason in (
        (accepted & ~in_range, "outside the primary gyro stream"),
        (accepted & in_range & ~ordered, "reference not before test"),
    ):
        if mask.any():
            reasons[reason] = int(mask.sum())
            warnings.append(f"{int(mask.sum())} camera measurements skipped: {reason}")
    keep = accepted & in_range & ordered
    meas = rotations.subset(keep) if keep.any() else None
    return _CameraSelection(meas, total, reasons, warnings)


class _KeyframeLog:
    """Filtered states at the loop instants, collected as rows."""

    def __init__(self) -> None:
        self.rows: list[tuple] = []

    def record(self, t_s: float, st: _State) -> None:
        P = st.P
        self.rows.append(
            (
                t_s,
                st.R_nb.copy(),
                P[ATT, ATT].copy(),
                st.s.copy(),
                P[S, S].copy(),
                st.b_g.copy(),
                P[BG, BG].copy(),
                st.s_h,
                P[SH, SH],
                st.b_h,
                P[BH, BH],
                st.f_e,
                P[FE, FE],
            )
        )

    def states(self) -> KeyframeStates:
        cols = list(zip(*self.rows, strict=True))
        return KeyframeStates(*(np.array(c) for c in cols))
