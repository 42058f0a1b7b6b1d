"""The one result type every estimator returns (EKF, iSAM2, fixed-lag, batch, references).

Sensor errors follow the correction convention of :mod:`diacube.sensors`; covariances are
SI (rad^2, (rad/s)^2, fraction^2). The attitude covariance is of the right (body)
perturbation ``R_nb_true = R_nb_est Exp(dtheta_b)``. A term an estimator does not estimate
holds its prior value and prior variance and is named in ``unobservable`` when it
cannot be observed from the sensors present.
"""

from dataclasses import dataclass, field

import numpy as np

UNOBSERVABLE_TERMS = {
    "s": "primary scale factors",
    "b_g": "primary drifts, all axes",
    "b_g_perp_secondary_axis": "primary drifts perpendicular to the secondary axis",
    "s_h": "secondary scale factor",
    "b_h": "secondary drift",
    "f_e": "camera focal error",
}
"""Names of the error terms an estimator may report as unobservable (the same for all)."""


MISALIGNMENT_INDEX = np.array([(0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1)])
"""(row, column) in ``M`` of each entry of ``m`` (the order of ``diacube.factors.gyro``)."""

ESTIMABLE_TERMS = ("s", "b_g", "s_h", "b_h", "f_e")
"""The constant error terms an estimator may estimate."""


def unobservable_terms(
    secondary: bool, camera: bool, estimated: tuple[str, ...] = ESTIMABLE_TERMS
) -> tuple[str, ...]:
    """What stays at its prior: the terms of :data:`ESTIMABLE_TERMS` not ``estimated``, and
    what the sensors used cannot observe (docs/design.md §3, the patent's closing table).

    Primaries alone observe nothing; delta (secondary) observes the scale factors and the
    drift along ``a_b`` only; the camera observes the drifts and the focal error. Without
    the camera, the secondary's scale factor is common-mode with the primaries' along
    ``a_b``, so it stays at its prior.
    """
    terms: list[str] = [t for t in ESTIMABLE_TERMS if t not in estimated]
    if not secondary and not camera:
        terms += ["s", "b_g"]
    elif not camera:
        terms += ["b_g_perp_secondary_axis", "s_h"]
    if not secondary:
        terms += ["s_h", "b_h"]
    if not camera:
        terms.append("f_e")
    return tuple(t for t in UNOBSERVABLE_TERMS if t in terms)


@dataclass(frozen=True, eq=False)
class KeyframeStates:
    """States at K keyframe times.

    Attributes:
        t_s: keyframe times, (K,).
        R_nb: attitudes, (K, 3, 3).
        P_att_rad2: attitude covariances, (K, 3, 3).
        s: primary scale-factor errors (fraction), (K, 3); P_s: (K, 3, 3).
        b_g_radps: primary drifts, (K, 3); P_bg: (K, 3, 3).
        s_h: secondary scale-factor error, (K,); var_s_h: (K,).
        b_h_radps: secondary drift, (K,); var_b_h: (K,).
        f_e: camera focal error, (K,); var_f_e: (K,).
        m_rad: primary misalignments ``m = [M01, M02, M10, M12, M20, M21]`` of
            ``I + diag(s) + M`` (rad), (K, 6), and their covariance ``P_m`` (K, 6, 6); None
            when not estimated.
        tau_c_s: camera-to-primary time offset (latency, :mod:`diacube.sensors`), s, (K,),
            and its variance ``var_tau_c`` (K,); None when not estimated.
        tau_h_s: secondary-to-primary time offset, s, (K,), and ``var_tau_h``; None when
            not estimated.
    """

    t_s: np.ndarray
    R_nb: np.ndarray
    P_att_rad2: np.ndarray
    s: np.ndarray
    P_s: np.ndarray
    b_g_radps: np.ndarray
    P_bg: np.ndarray
    s_h: np.ndarray
    var_s_h: np.ndarray
    b_h_radps: np.ndarray
    var_b_h: np.ndarray
    f_e: np.ndarray
    var_f_e: np.ndarray
    m_rad: np.ndarray | None = None
    P_m: np.ndarray | None = None
    tau_c_s: np.ndarray | None = None
    var_tau_c: np.ndarray | None = None
    tau_h_s: np.ndarray | None = None
    var_tau_h: np.ndarray | None = None

    def __post_init__(self) -> None:
        k = len(self.t_s)
        shapes = {
            "t_s": (k,),
            "R_nb": (k, 3, 3),
            "P_att_rad2": (k, 3, 3),
            "s": (k, 3),
            "P_s": (k, 3, 3),
            "b_g_radps": (k, 3),
            "P_bg": (k, 3, 3),
            "s_h": (k,),
            "var_s_h": (k,),
            "b_h_radps": (k,),
            "var_b_h": (k,),
            "f_e": (k,),
            "var_f_e": (k,),
        }
        optional = {
            ("m_rad", "P_m"): ((k, 6), (k, 6, 6)),
            ("tau_c_s", "var_tau_c"): ((k,), (k,)),
            ("tau_h_s", "var_tau_h"): ((k,), (k,)),
        }
        for (name, cov), (shape, cov_shape) in optional.items():
            if (getattr(self, name) is None) != (getattr(self, cov) is None):
                raise ValueError(f"KeyframeStates.{name} and {cov}: give both or neither")
            if getattr(self, name) is not None:
                shapes[name], shapes[cov] = shape, cov_shape
        for name, shape in shapes.items():
            value = np.asarray(getattr(self, name), dtype=float)
            if value.shape != shape:
                raise ValueError(f"KeyframeStates.{name}: expected {shape}, got {value.shape}")
            object.__setattr__(self, name, value)

    def misalignment_matrix_rad(self, k: int = -1) -> np.ndarray | None:
        """Off-diagonal ``M`` (3, 3) at keyframe ``k``, rad; None when not estimated."""
        if self.m_rad is None:
            return None
        M = np.zeros((3, 3))
        M[MISALIGNMENT_INDEX[:, 0], MISALIGNMENT_INDEX[:, 1]] = self.m_rad[k]
        return M

    def misalignment_sigma_rad(self, k: int = -1) -> np.ndarray | None:
        """1-sigma of each entry of ``M`` (3, 3) at keyframe ``k`` (0 on the diagonal)."""
        if self.P_m is None:
            return None
        S = np.zeros((3, 3))
        sd = np.sqrt(np.clip(np.diag(self.P_m[k]), 0.0, None))
        S[MISALIGNMENT_INDEX[:, 0], MISALIGNMENT_INDEX[:, 1]] = sd
        return S


@dataclass(frozen=True)
class CameraStats:
    """How many camera measurements the estimator saw, used and rejected (with reasons)."""

    measurements: int = 0
    accepted: int = 0
    rejected: int = 0
    rejected_by_reason: dict[str, int] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class EstimationResult:
    """What an estimator returns.

    Attributes:
        estimator: estimator name as given on the CLI ('batch', 'ekf', ...).
        keyframes: final (smoothed, for smoothers) states at the keyframes.
        causal: filtered states (each keyframe estimated from data up to its time), or None
            when the estimator is a pure batch smoother.
        t_gyro_s: primary sample times, (N,), in the ``hold`` sample convention
            (:func:`diacube.streams.to_hold_convention`: restamped for ``previous`` logs).
        omega_corrected_b_radps: corrected primary rates over ``[t_k, t_k+1)``, (N, 3).
        omega_fused_b_radps: minimum-variance fusion of corrected primaries and corrected
            secondary, (N, 3).
        R_nb_gyro: attitude at every primary sample, (N, 3, 3).
        camera: camera measurement counts.
        unobservable: error terms kept at their priors: not estimated, or not observable
            with the sensors used (:func:`unobservable_terms`).
        warnings: one-line warnings for the user (missing sensors, skipped data, ...).
        runtime_s: wall-clock time of the estimation.
        measurements: the measurement families the estimator used: 'delta' (secondary gyro)
            and/or 'epsilon' (camera); the diagnostics test their residuals.
    """

    estimator: str
    keyframes: KeyframeStates
    t_gyro_s: np.ndarray
    omega_corrected_b_radps: np.ndarray
    omega_fused_b_radps: np.ndarray
    R_nb_gyro: np.ndarray
    causal: KeyframeStates | None = None
    camera: CameraStats = field(default_factory=CameraStats)
    unobservable: tuple[str, ...] = ()
    warnings: tuple[str, ...] = ()
    runtime_s: float = 0.0
    measurements: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        n = len(self.t_gyro_s)
        for name, shape in (
            ("omega_corrected_b_radps", (n, 3)),
            ("omega_fused_b_radps", (n, 3)),
            ("R_nb_gyro", (n, 3, 3)),
        ):
            value = np.asarray(getattr(self, name), dtype=float)
            if value.shape != shape:
                raise ValueError(f"EstimationResult.{name}: expected {shape}, got {value.shape}")
