"""A log segment as a GTSAM nonlinear factor graph of diacube factors (docs/gtsam_factors.md).

:func:`gtsam_graph` (exported as ``diacube.factors.gtsam_graph``) builds, for one log
segment, the graph the diacube batch smoother solves (docs/design.md §3), but from nonlinear
:mod:`diacube.factors.gtsam_factors` and GTSAM's own ``PriorFactor*`` /
``BetweenFactorVector``, so a user can add factors and run any GTSAM optimizer.
Keys (``gtsam.symbol``):

- ``R(k)`` = :func:`attitude_key` ``(k)``: ``R_nb`` at keyframe k (``Rot3``);
- ``b(k)`` = :func:`drift_key` ``(k)``: primary drift over ``[t_k, t_k+1]``, deg/h (Vector 3);
- ``s0`` :data:`SCALE_FACTOR_KEY` (Vector 3, ppm), ``m0`` :data:`MISALIGNMENT_KEY` (Vector 6,
  urad, with ``estimate_misalignment``), ``h0`` :data:`SECONDARY_SCALE_FACTOR_KEY` (ppm)
  and ``d0`` :data:`SECONDARY_DRIFT_KEY` (deg/h) (Vector 1 each, with a secondary gyro and
  ``estimate_secondary_errors``), ``f0`` :data:`FOCAL_ERROR_KEY` (Vector 1, ppm, with
  camera measurements): constant over the segment.

Vector keys are in data-sheet units (:data:`diacube.factors.gtsam_factors.KEY_UNITS`).

Keyframe times are :attr:`GtsamSegment.t_kf_s` (the smoothers' grid,
:func:`diacube.factors.keyframes.build_intervals`). Without accelerometers, rotation about
the Earth's spin axis is observable only through the initial-attitude prior.
"""

import dataclasses
import warnings
from collections import Counter
from dataclasses import dataclass, field

import gtsam
import numpy as np
import scipy.sparse

from diacube.estimator_base import NO_KEYFRAME, prepare_inputs
from diacube.factors.gtsam_factors import (
    BG_UNIT,
    BH_UNIT,
    FE_UNIT,
    M_UNIT,
    S_UNIT,
    SH_UNIT,
    GyroInterval,
    PrimaryKeys,
    SecondaryKeys,
    epsilon_factor,
    gyro_delta_factor,
    gyro_factor,
)
from diacube.factors.gyro import Preintegrated, preintegrate
from diacube.factors.keyframes import Intervals, build_intervals, keyframe_index
from diacube.factors.priors import PriorSigmas, prior_sigmas
from diacube.factors.random_walk import drift_walk_rows
from diacube.factors.robust import LOSSES
from diacube.frames import earth_rate_n
from diacube.noise import ProcessNoise
from diacube.relative_rotations import RelativeRotations
from diacube.results import KeyframeStates
from diacube.streams import Log
from diacube.units import DEG, DPRH
from diacube.validation import bounded, check_fields

SCALE_FACTOR_KEY = gtsam.symbol("s", 0)
"""Primary scale-factor errors s (Vector 3, ppm)."""
MISALIGNMENT_KEY = gtsam.symbol("m", 0)
"""Primary misalignments ``[M01, M02, M10, M12, M20, M21]`` (Vector 6, urad)."""
SECONDARY_SCALE_FACTOR_KEY = gtsam.symbol("h", 0)
"""Secondary scale-factor error s_h (Vector 1, ppm)."""
SECONDARY_DRIFT_KEY = gtsam.symbol("d", 0)
"""Secondary drift b_h (Vector 1, deg/h)."""
FOCAL_ERROR_KEY = gtsam.symbol("f", 0)
"""Camera focal error f_e (Vector 1, ppm)."""
CHUNK = 2000
"""Intervals preintegrated per vectorised block."""
DRIFT_WALK_FLOOR = 1e-6
"""Smallest 1-sigma of a drift random-walk step, relative to the drift prior (as the
smoothers: keeps a zero density solvable)."""


def attitude_key(k: int) -> int:
    """Key of ``R_nb`` at keyframe k (``Rot3``)."""
    return gtsam.symbol("R", k)


def drift_key(k: int) -> int:
    """Key of the primary drift b_g over interval k (Vector 3, deg/h)."""
    return gtsam.symbol("b", k)


@dataclass(frozen=True)
class GtsamGraphConfig:
    """Options of :func:`gtsam_graph` (the same names and defaults as the smoother section).

    Attributes:
        keyframe_interval_s: keyframe spacing where there is no camera frame, s.
        robust_loss: camera-factor M-estimator, 'huber', 'cauchy' or 'none'.
        robust_threshold: its threshold on the whitened residual norm (sigmas).
        estimate_secondary_errors: add keys for the secondary's s_h and b_h (else zero).
        estimate_misalignment: add a key for the primaries' 6 misalignments (else zero).
        misalignment_prior_urad: misalignment prior when the data sheet gives none, urad.
        unknown_attitude_sigma_deg: initial-attitude prior sigma when the log gives none.
        noise: the drift random walk (:class:`diacube.noise.ProcessNoise`; its scale-factor
            random walk is not modelled here: one constant key per segment).
    """

    keyframe_interval_s: float = bounded(0.1, 0.001, 3600.0)
    robust_loss: str = bounded("huber", choices=LOSSES)
    robust_threshold: float = bounded(3.0, 0.0, None, lo_open=True)
    estimate_secondary_errors: bool = True
    estimate_misalignment: bool = False
    misalignment_prior_urad: float = bounded(1000.0, 0.0, None, lo_open=True)
    unknown_attitude_sigma_deg: float = bounded(10.0, 0.0, 180.0, lo_open=True)
    noise: ProcessNoise = field(default_factory=ProcessNoise)

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass(frozen=True, eq=False)
class GtsamSegment:
    """A log segment as a GTSAM graph.

    Attributes:
        graph: the factors (priors, gyro / gyro-delta, drift random walk, epsilon).
        values: initial values: primaries integrated from the prior attitude with zero
            errors (Earth rate included), errors zero.
        t_kf_s: keyframe times, s (K,): ``attitude_key(k)`` is ``R_nb`` at ``t_kf_s[k]``.
        camera_used: camera measurements in the graph.
        camera_rejected: measurements left out, by reason
            (:data:`diacube.estimator_base.REJECTION_REASONS` and the frontend's own).
        sigmas: the prior sigmas (SI; the priors in the graph are in key units).
        warnings: what the graph cannot observe or had to assume.
    """

    graph: gtsam.NonlinearFactorGraph
    values: gtsam.Values
    t_kf_s: np.ndarray
    camera_used: int
    camera_rejected: dict[str, int]
    sigmas: PriorSigmas
    warnings: tuple[str, ...]

    @property
    def K(self) -> int:
        return len(self.t_kf_s)


def gtsam_graph(
    log: Log, rotations: RelativeRotations | None, config: GtsamGraphConfig
) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
    """The graph and initial values of ``log`` (see :func:`gtsam_segment` for the rest)."""
    segment = gtsam_segment(log, rotations, config)
    for w in segment.warnings:
        warnings.warn(w, stacklevel=2)
    return segment.graph, segment.values


def gtsam_segment(
    log: Log, rotations: RelativeRotations | None, config: GtsamGraphConfig
) -> GtsamSegment:
    """Keyframe grid, factors and initial values of one log segment.

    Inputs are checked and camera measurements selected as for every estimator
    (:func:`diacube.estimator_base.prepare_inputs`); measurements without a keyframe are
    counted as ``no_keyframe``.
    """
    inputs, notes = prepare_inputs(log, rotations, config.unknown_attitude_sigma_deg)
    spec, secondary, selected = inputs.sensors, inputs.secondary, inputs.camera.rotations
    rejected = Counter(inputs.camera.rejected_by_reason)
    t_cam = (
        np.concatenate([selected.t_ref_s, selected.t_test_s])
        if selected is not None
        else np.zeros(0)
    )
    iv = build_intervals(inputs.primary, secondary, t_cam, config.keyframe_interval_s)
    camera = []
    if selected is not None:
        i = keyframe_index(iv.t_kf_s, selected.t_ref_s)
        j = keyframe_index(iv.t_kf_s, selected.t_test_s)
        ok = (i >= 0) & (j > i)
        rejected[NO_KEYFRAME] += int(np.sum(~ok))
        camera = [(int(i[m]), int(j[m]), m) for m in np.flatnonzero(ok)]
    sig = prior_sigmas(spec, config.misalignment_prior_urad)
    R_prior = inputs.R_nb0
    with_m = config.estimate_misalignment
    with_h = secondary is not None and config.estimate_secondary_errors
    sec_keys = SecondaryKeys(
        SECONDARY_SCALE_FACTOR_KEY if with_h else None, SECONDARY_DRIFT_KEY if with_h else None
    )
    f_key = FOCAL_ERROR_KEY if camera else None
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    _add_priors(graph, values, sig, R_prior, with_m, sec_keys, f_key)

    K = len(iv.t_kf_s)
    arw_p, arw_h = spec.primary.arw_dprh * DPRH, spec.secondary.arw_dprh * DPRH
    omega_ie_n = earth_rate_n(spec.latitude_deg * DEG)
    q = config.noise.drift_density(spec.primary)
    zero = np.zeros((iv.n_intervals, 3))
    walk = drift_walk_rows(zero, zero, iv.dT, q, DRIFT_WALK_FLOOR * sig.drift_radps)
    rw = np.sqrt(np.diagonal(walk.cov, axis1=1, axis2=2))
    R = R_prior
    values.insert(attitude_key(0), gtsam.Rot3(R))
    for k, interval in enumerate(_gyro_intervals(iv, arw_p, spec.secondary_axis_b, omega_ie_n)):
        pk = PrimaryKeys(SCALE_FACTOR_KEY, drift_key(k), MISALIGNMENT_KEY if with_m else None)
        a, b = attitude_key(k), attitude_key(k + 1)
        if secondary is not None and iv.has_h[k]:
            graph.add(
                gyro_delta_factor(a, b, pk, sec_keys, interval, spec.secondary_axis_b, arw_p, arw_h)
            )
        else:
            graph.add(gyro_factor(a, b, pk, interval))
        R = interval.earth_rotation().T @ R @ interval.pre.dR[0]
        values.insert(b, gtsam.Rot3(R))
        if k + 1 < K - 1:
            values.insert(drift_key(k + 1), np.zeros(3))
            graph.add(
                gtsam.BetweenFactorVector(
                    drift_key(k), drift_key(k + 1), np.zeros(3),
                    gtsam.noiseModel.Diagonal.Sigmas(rw[k] / BG_UNIT),
                )
            )  # fmt: skip
    for ki, kj, m in camera:
        graph.add(
            epsilon_factor(
                attitude_key(ki), attitude_key(kj), f_key,
                selected.theta_meas_c[m], selected.cov_c_rad2[m], spec.R_bc,
                config.robust_loss, config.robust_threshold,
            )
        )  # fmt: skip
    return GtsamSegment(
        graph=graph,
        values=values,
        t_kf_s=iv.t_kf_s,
        camera_used=len(camera),
        camera_rejected={k: v for k, v in rejected.items() if v},
        sigmas=sig,
        warnings=tuple(notes),
    )


class DenseMarginals:
    """Marginal covariances of every key by a dense inverse of the Jacobi-scaled information.

    ``gtsam.Marginals`` eliminates by Cholesky and declares these graphs indeterminate: the
    secondary gyro pins attitude increments along its axis to ~5e-8 rad per 0.1 s interval
    while the rotation about the Earth's spin axis has only the prior (1e-2 rad), a
    condition number of the information matrix of 1e12 to 1e16 (docs/gtsam_factors.md).
    Here ``Lambda = A^T A`` from GTSAM's linearisation (``sparseJacobian_``, whitened) is
    scaled to a unit diagonal, ``D Lambda D``, inverted by LU in numpy and scaled back:
    ``P = D (D Lambda D)^-1 D``. Dense: O(n^3) in the number of scalar variables n (60 s at
    0.1 s keyframes: n = 3,609, about 10 s). Same interface as ``gtsam.Marginals``.
    """

    def __init__(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values):
        self._slices: dict[int, slice] = {}
        tangent = values.zeroVectors()
        n = 0
        for key in sorted(values.keys()):  # the column order of sparseJacobian_
            self._slices[key] = slice(n, n + tangent.at(key).size)
            n = self._slices[key].stop
        triplets = graph.linearize(values).sparseJacobian_()
        rows, cols = triplets[0].astype(int) - 1, triplets[1].astype(int) - 1
        inside = cols < n  # the last column is the right-hand side
        A = scipy.sparse.csr_matrix(
            (triplets[2][inside], (rows[inside], cols[inside])), shape=(int(rows.max()) + 1, n)
        )
        info = (A.T @ A).toarray()
        d = 1.0 / np.sqrt(np.diag(info))
        self._P = np.linalg.inv(info * np.outer(d, d)) * np.outer(d, d)

    def marginalCovariance(self, key: int) -> np.ndarray:
        """Marginal covariance of ``key`` in its tangent space (key units)."""
        sl = self._slices[key]
        return self._P[sl, sl].copy()


def segment_states(
    segment: GtsamSegment, values: gtsam.Values, marginals: "gtsam.Marginals | DenseMarginals"
) -> KeyframeStates:
    """The estimate in ``values`` with ``marginals`` as SI :class:`KeyframeStates`.

    The last keyframe, which starts no interval, reports the drift of the last interval.
    Terms without a key (not estimated) keep their prior mean (zero) and variance.
    Attitude covariances are about ``R_nb`` (right perturbation, GTSAM's ``Rot3`` chart).
    """
    K = segment.K
    sig = segment.sigmas
    R = np.array([values.atRot3(attitude_key(k)).matrix() for k in range(K)])
    P_att = np.array([marginals.marginalCovariance(attitude_key(k)) for k in range(K)])
    kb = [min(k, K - 2) for k in range(K)]
    b = np.array([values.atVector(drift_key(k)) for k in kb]) * BG_UNIT
    P_b = np.array([marginals.marginalCovariance(drift_key(k)) for k in kb]) * BG_UNIT**2

    def constant(key, unit, prior_sigma):
        if not values.exists(key):
            return np.zeros(K), np.full(K, prior_sigma**2)
        x = float(values.atVector(key)[0]) * unit
        var = float(marginals.marginalCovariance(key)[0, 0]) * unit**2
        return np.full(K, x), np.full(K, var)

    s = np.asarray(values.atVector(SCALE_FACTOR_KEY)) * S_UNIT
    P_s = np.asarray(marginals.marginalCovariance(SCALE_FACTOR_KEY)) * S_UNIT**2
    s_h, var_s_h = constant(SECONDARY_SCALE_FACTOR_KEY, SH_UNIT, sig.secondary_scale_factor)
    b_h, var_b_h = constant(SECONDARY_DRIFT_KEY, BH_UNIT, sig.secondary_drift_radps)
    f_e, var_f_e = constant(FOCAL_ERROR_KEY, FE_UNIT, sig.focal_error)
    return KeyframeStates(
        t_s=segment.t_kf_s,
        R_nb=R,
        P_att_rad2=P_att,
        s=np.repeat(s[None], K, axis=0),
        P_s=np.repeat(P_s[None], K, axis=0),
        b_g_radps=b,
        P_bg=P_b,
        s_h=s_h,
        var_s_h=var_s_h,
        b_h_radps=b_h,
        var_b_h=var_b_h,
        f_e=f_e,
        var_f_e=var_f_e,
    )


def _add_priors(graph, values, sig: PriorSigmas, R_prior, with_m, sec_keys, f_key) -> None:
    """Zero-mean data-sheet priors (:mod:`diacube.factors.priors`, in key units) and zero
    initial values."""
    iso = gtsam.noiseModel.Isotropic.Sigma
    graph.add(gtsam.PriorFactorRot3(attitude_key(0), gtsam.Rot3(R_prior), iso(3, sig.attitude_rad)))
    vectors = [
        (drift_key(0), 3, sig.drift_radps / BG_UNIT),
        (SCALE_FACTOR_KEY, 3, sig.scale_factor / S_UNIT),
        (MISALIGNMENT_KEY if with_m else None, 6, sig.misalignment_rad / M_UNIT),
        (sec_keys.s_h, 1, sig.secondary_scale_factor / SH_UNIT),
        (sec_keys.b_h, 1, sig.secondary_drift_radps / BH_UNIT),
        (f_key, 1, sig.focal_error / FE_UNIT),
    ]
    for key, dim, sigma in vectors:
        if key is not None:
            graph.add(gtsam.PriorFactorVector(key, np.zeros(dim), iso(dim, sigma)))
            values.insert(key, np.zeros(dim))


def _gyro_intervals(
    iv: Intervals, arw_primary_radprs: float, axis_b: np.ndarray, omega_ie_n: np.ndarray
):
    """Every interval preintegrated at zero errors, in order (vectorised by chunks)."""
    for k0 in range(0, iv.n_intervals, CHUNK):
        k1 = min(k0 + CHUNK, iv.n_intervals)
        omega, dt = iv.padded(k0, k1)
        pre = preintegrate(
            omega, dt, np.zeros(9), np.zeros((k1 - k0, 3)), arw_primary_radprs, axis_b
        )
        for n in range(k1 - k0):
            one = Preintegrated(*(getattr(pre, f.name)[n : n + 1] for f in _PRE_FIELDS))
            yield GyroInterval(
                one, np.zeros(9), np.zeros(3), iv.W[k0 + n], float(iv.H[k0 + n]), omega_ie_n
            )


_PRE_FIELDS = dataclasses.fields(Preintegrated)
