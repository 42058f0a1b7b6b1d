"""State of the patent's error-state filter: nominal values, error state, covariance, clones.

Error state (right attitude perturbation ``R_true = R_nom Exp(dtheta)``, true minus
estimated for the sensor errors), with stochastic clones of the attitude error at the
camera reference times appended (:mod:`diacube.ekf.filter`):
``x = [dtheta (3), ds (3), db_g (3), ds_h, db_h, df_e, y, dtau_c, dtau_h, c_1 (3), ...,
c_m (3)]``, ``tau_c`` and ``tau_h`` the camera and secondary latencies behind the primaries
(docs/design.md §3; constants, no process noise; zero prior variance when not estimated,
so they then change nothing).
"""

from dataclasses import dataclass

import numpy as np

from diacube import so3
from diacube.ekf.config import MAX_CLONES
from diacube.ekf.propagation import IntervalPropagation
from diacube.results import KeyframeStates
from diacube.sensors import SensorSpec
from diacube.units import DEG, DPH, PPM

ATT = slice(0, 3)
S = slice(3, 6)
BG = slice(6, 9)
SH, BH, FE, Y, TAU, TAU_H = 9, 10, 11, 12, 13, 14
E = slice(3, 11)
N_BASE = 15
_ATT_Y = np.ix_([0, 1, 2, Y], [0, 1, 2, Y])
_DIAG_RW = (np.r_[S, BG, BH], np.r_[S, BG, BH])
EYE = {n: np.eye(n) for n in range(N_BASE, N_BASE + 3 * MAX_CLONES + 1, 3)}
"""Identity matrices of every state size the filter can reach."""


def prior_variances(
    spec: SensorSpec, time_offset: bool = False, secondary_time_offset: bool = False
) -> np.ndarray:
    """Diagonal of the initial covariance of the base state (data-sheet sigmas, SI), (15,);
    a time offset's is zero unless it is estimated."""
    prior = np.zeros(N_BASE)
    prior[ATT] = (spec.initial_attitude_sigma_deg * DEG) ** 2
    prior[S] = (spec.primary.scale_factor_sigma_ppm * PPM) ** 2
    prior[BG] = (spec.primary.bias_sigma_dph * DPH) ** 2
    prior[SH] = (spec.secondary.scale_factor_sigma_ppm * PPM) ** 2
    prior[BH] = (spec.secondary.bias_sigma_dph * DPH) ** 2
    prior[FE] = (spec.camera.focal_error_sigma_ppm * PPM) ** 2
    if time_offset:
        prior[TAU] = (spec.camera.time_offset_sigma_ms * 1e-3) ** 2
    if secondary_time_offset:
        prior[TAU_H] = (spec.secondary.time_offset_sigma_ms * 1e-3) ** 2
    return prior


@dataclass
class FilterState:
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
    tau_c: float = 0.0
    tau_h: float = 0.0

    def feedback(self) -> None:
        """Inject the error state into the nominal values and reset it (steps 212, 216):
        ``P <- G P G^T`` with ``G_att = Exp(-dtheta)`` per attitude and clone, which maps the
        unobservable direction ``R^T u_ie`` onto the new nominal's ``R'^T u_ie`` exactly
        (:mod:`diacube.ekf.filter`, docs/design.md §6)."""
        x = self.x
        if not x.any():
            return
        G = EYE[len(x)].copy()
        self.R_nb = self.R_nb @ so3.exp_one(x[ATT])
        G[ATT, ATT] = so3.exp_one(-x[ATT])
        for key, i in self.clone_slot.items():
            self.clone_R[key] = self.clone_R[key] @ so3.exp_one(x[i : i + 3])
            G[i : i + 3, i : i + 3] = so3.exp_one(-x[i : i + 3])
        self.s = self.s + x[S]
        self.b_g = self.b_g + x[BG]
        self.s_h += x[SH]
        self.b_h += x[BH]
        self.f_e += x[FE]
        self.tau_c += x[TAU]
        self.tau_h += x[TAU_H]
        self.P = G @ self.P @ G.T
        self.x = np.zeros_like(x)

    def propagate(self, prop: IntervalPropagation, q_rw_dT: np.ndarray) -> None:
        """``x <- Phi x``, ``P <- Phi P Phi^T + Q`` over one interval: the attitude and ``y``
        rows of :mod:`diacube.ekf.propagation`, the random walks of s, b_g, b_h
        (``q_rw_dT``: variance increments, (7,)); the clones are constant."""
        n = len(self.x)
        Phi = EYE[n].copy()
        Phi[ATT, ATT] = prop.Phi_att
        Phi[ATT, E] = prop.Phi_att_e
        Phi[Y, E] = prop.Phi_y_e
        Q = np.zeros((n, n))
        Q[_ATT_Y] = prop.Q_att_y
        Q[_DIAG_RW] = q_rw_dT
        self.x = Phi @ self.x
        self.P = Phi @ self.P @ Phi.T + Q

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
        IKH = EYE[len(self.x)] - K @ H
        self.P = IKH @ self.P @ IKH.T + K @ R @ K.T


def initial_state(
    spec: SensorSpec,
    R_nb0: np.ndarray,
    time_offset: bool = False,
    secondary_time_offset: bool = False,
) -> FilterState:
    """Zero errors about ``R_nb0`` with the data-sheet prior covariance, no clones."""
    return FilterState(
        R_nb=np.asarray(R_nb0, dtype=float),
        s=np.zeros(3),
        b_g=np.zeros(3),
        s_h=0.0,
        b_h=0.0,
        f_e=0.0,
        x=np.zeros(N_BASE),
        P=np.diag(prior_variances(spec, time_offset, secondary_time_offset)),
        clone_R={},
        clone_slot={},
    )


class KeyframeLog:
    """Filtered states at the loop instants, collected as rows (with the time offsets the
    filter estimates)."""

    def __init__(self, time_offset: bool = False, secondary_time_offset: bool = False) -> None:
        self.rows: list[tuple] = []
        self.offsets: list[tuple[float, float, float, float]] = []
        self.time_offset = time_offset
        self.secondary_time_offset = secondary_time_offset

    def record(self, t_s: float, st: FilterState) -> None:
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
        self.offsets.append((st.tau_c, P[TAU, TAU], st.tau_h, P[TAU_H, TAU_H]))

    def states(self) -> KeyframeStates:
        cols = list(zip(*self.rows, strict=True))
        extra = {}
        tau, var, tau_h, var_h = (np.array(c) for c in zip(*self.offsets, strict=True))
        if self.time_offset:
            extra.update(tau_c_s=tau, var_tau_c=var)
        if self.secondary_time_offset:
            extra.update(tau_h_s=tau_h, var_tau_h=var_h)
        return KeyframeStates(*(np.array(c) for c in cols), **extra)
