"""Test and benchmark helpers shared by tests/ and benchmarks/. Never used on real logs.

:func:`truth_fed_rotations` stands in for the image frontend: it builds camera relative
rotations from a simulated log's TRUTH attitude, with the focal error applied and
realistic noise, so estimators can be tested independently of image processing.
"""

from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np

from diacube import so3
from diacube.errors import EstimationError
from diacube.frames import default_R_bc, rotation_interpolator
from diacube.metrics import attitude_error_n, average_nees_interval
from diacube.relative_rotations import RelativeRotations
from diacube.results import EstimationResult
from diacube.streams import Log
from diacube.units import DEG, PPM

TRUTH_FED_SIGMA_PERP_DEG = 0.01
"""Default 1-sigma about the two axes perpendicular to the optical axis (frontend class)."""
TRUTH_FED_SIGMA_AXIAL_DEG = 0.03
"""Default 1-sigma about the optical axis."""
OUTAGE_REASON = "camera_outage"
"""Rejection reason of a truth-fed measurement whose frame falls in a camera outage."""


def truth_attitude_at(log: Log, t_s: np.ndarray) -> np.ndarray:
    """Truth ``R_nb`` at arbitrary times (slerp between truth samples), shape (N, 3, 3)."""
    if log.truth is None:
        raise EstimationError("log has no truth streams", log.source, "/truth/attitude")
    return rotation_interpolator(log.truth.t_s, log.truth.R_nb)(t_s)


def truth_fed_rotations(
    log: Log,
    seed: int = 0,
    *,
    sigma_perp_deg: float = TRUTH_FED_SIGMA_PERP_DEG,
    sigma_axial_deg: float = TRUTH_FED_SIGMA_AXIAL_DEG,
    max_rotation_deg: float | None = None,
    max_reference_age_s: float = 30.0,
    t_frames_s: np.ndarray | None = None,
    outages_s: Sequence[tuple[float, float]] = (),
    shared_sigma_perp_deg: float = 0.0,
    shared_sigma_axial_deg: float = 0.0,
) -> RelativeRotations:
    """Camera relative rotations from the truth attitude (stand-in for the frontend).

    For each test frame j with reference frame i (docs/design.md §3, patent eq. 7-8):
    ``theta_true_c = Log(R_bc^T R_nb_i^T R_nb_j R_bc)``,
    ``theta_meas_c = diag(1 + f_e, 1 + f_e, 1)^-1 theta_true_c + noise`` with the truth
    focal error ``f_e`` and Gaussian noise of
    ``diag(sigma_perp, sigma_perp, sigma_axial)``. A frame stamped ``t`` is taken at the
    truth attitude of ``t - tau_c``, the truth camera latency (``diacube.truth``
    ``camera_time_offset_ms``); stamps whose exposure falls outside the truth are left
    out. The reference stays while the
    rotation from it is below ``max_rotation_deg`` (default: a quarter of the horizontal
    field of view) and younger than ``max_reference_age_s``; then the current frame
    becomes the reference, as the frontend does.

    Camera outages (a scenario's fog, lens cap, ...: ``Scenario.outage_windows_s``): a frame
    exposed inside an ``outages_s`` window gives a rejected measurement (reason
    :data:`OUTAGE_REASON`, counted by the estimators like the frontend's rejections) and is
    never a reference; the first usable frame after an outage becomes the reference, as
    the frontend restarts its tracks there.

    A shared reference error (``shared_sigma_*`` > 0, the frontend's structure:
    :func:`diacube.frontend.pipeline.for_estimators`): every measurement against one
    reference also gets that reference's error ``s ~ N(0, S)``, ``S = diag(shared_sigma_perp^2,
    shared_sigma_perp^2, shared_sigma_axial^2)``, drawn from a stream of its own (the other
    draws stay those of ``seed``); the covariances are then ``C + n S`` for the ``n``
    accepted measurements of the reference, with ``C`` and ``S`` handed along as
    ``own_cov_c_rad2`` and ``shared_cov_c_rad2``.

    Args:
        log: a simulated log with truth (and camera frames or a camera spec).
        seed: noise seed.
        sigma_perp_deg, sigma_axial_deg: noise 1-sigma, deg (0 gives noise-free values
            with a 1e-6 deg covariance floor).
        max_rotation_deg: reference-change threshold, deg.
        max_reference_age_s: reference-change age, s.
        t_frames_s: frame stamps; default the log's camera stamps, else the camera rate
            over the truth span (shifted by ``tau_c``).
        outages_s: ``[start, end)`` exposure-time windows, s, whose frames are unusable.
        shared_sigma_perp_deg, shared_sigma_axial_deg: 1-sigma of the shared reference
            error, deg (0: none).

    Returns:
        Every measurement accepted with confidence 1 but those of frames in an outage.
    """
    spec = log.sensors
    if log.truth is None:
        raise EstimationError("log has no truth streams", log.source, "/truth/attitude")
    errors = log.truth.errors
    tau_c = 0.0 if errors is None else errors.camera_time_offset_ms * 1e-3
    t0, t1 = log.truth.t_s[0], log.truth.t_s[-1]
    if t_frames_s is None:
        if log.camera is not None:
            t_frames_s = log.camera.t_s
        else:
            t_frames_s = np.arange(t0, t1 + 1e-9, 1.0 / spec.camera.rate_hz) + tau_c
    t_frames_s = np.asarray(t_frames_s, dtype=float)
    t_frames_s = t_frames_s[(t_frames_s - tau_c >= t0) & (t_frames_s - tau_c <= t1)]
    if max_rotation_deg is None:
        fov_deg = 2.0 * np.degrees(
            np.arctan(0.5 * spec.camera.width_px / spec.camera.focal_nominal_px)
        )
        max_rotation_deg = fov_deg / 4.0
    f_e = 0.0 if errors is None else errors.focal_error_ppm * PPM
    R_nc = truth_attitude_at(log, t_frames_s - tau_c) @ spec.R_bc
    rng = np.random.default_rng(seed)
    sigma = np.array([sigma_perp_deg, sigma_perp_deg, sigma_axial_deg]) * DEG
    cov = np.diag(np.maximum(sigma, 1e-6 * DEG) ** 2)
    unscale = np.array([1.0 / (1.0 + f_e), 1.0 / (1.0 + f_e), 1.0])

    usable = np.ones(len(t_frames_s), dtype=bool)
    for start, end in outages_s:
        usable &= ~((t_frames_s - tau_c >= start) & (t_frames_s - tau_c < end))

    t_ref, t_test, theta, accepted = [], [], [], []
    i, restart = 0, not usable[0]
    for j in range(1, len(t_frames_s)):
        if usable[j] and restart:
            i, restart = j, False
            continue
        theta_true = so3.log(R_nc[i].T @ R_nc[j])
        t_ref.append(t_frames_s[i])
        t_test.append(t_frames_s[j])
        theta.append(unscale * theta_true + sigma * rng.standard_normal(3))
        accepted.append(bool(usable[j]))
        restart |= not usable[j]
        too_far = np.linalg.norm(theta_true) > max_rotation_deg * DEG
        too_old = t_frames_s[j] - t_frames_s[i] >= max_reference_age_s
        if usable[j] and (too_far or too_old):
            i = j
    m = len(t_test)
    accepted = np.array(accepted, dtype=bool)
    rotations = RelativeRotations(
        t_ref_s=np.array(t_ref),
        t_test_s=np.array(t_test),
        theta_meas_c=np.array(theta).reshape(m, 3),
        cov_c_rad2=np.repeat(cov[None], m, axis=0),
        confidence=np.ones(m),
        accepted=accepted,
        reason=tuple("" if a else OUTAGE_REASON for a in accepted),
    )
    if shared_sigma_perp_deg <= 0.0 and shared_sigma_axial_deg <= 0.0:
        return rotations
    return _with_shared_reference_error(
        rotations, np.array([shared_sigma_perp_deg, shared_sigma_perp_deg, shared_sigma_axial_deg])
        * DEG, np.random.default_rng([seed, 1]),
    )  # fmt: skip


def _with_shared_reference_error(
    rotations: RelativeRotations, sigma_rad: np.ndarray, rng: np.random.Generator
) -> RelativeRotations:
    """``rotations`` with one error ``N(0, diag(sigma_rad^2))`` per reference added to its
    measurements, the covariances ``C + n S`` and ``C``, ``S`` handed along
    (:func:`truth_fed_rotations`)."""
    refs, index = np.unique(rotations.t_ref_s, return_inverse=True)
    shared = (sigma_rad * rng.standard_normal((len(refs), 3)))[index]
    counts = np.bincount(index[rotations.accepted], minlength=len(refs))
    n = np.where(rotations.accepted, counts[index], 0)
    S = np.repeat(np.diag(np.maximum(sigma_rad, 1e-6 * DEG) ** 2)[None], len(rotations), axis=0)
    return replace(
        rotations,
        theta_meas_c=rotations.theta_meas_c + shared,
        cov_c_rad2=rotations.cov_c_rad2 + n[:, None, None] * S,
        own_cov_c_rad2=rotations.cov_c_rad2,
        shared_cov_c_rad2=S,
    )


def scale_factor_trial(log: Log, keyframes) -> tuple[np.ndarray, float, float]:
    """One trial's end-of-log scale-factor error (ppm, (3,)), its NEES against the estimator's
    covariance, and the NEES of the drawn truth against the prior (what an estimator that
    rightly learns nothing about s gets)."""
    truth = log.truth.errors.scale_factor_ppm * PPM
    err = keyframes.s[-1] - truth
    prior = log.sensors.primary.scale_factor_sigma_ppm * PPM
    return err / PPM, float(err @ np.linalg.solve(keyframes.P_s[-1], err)), truth @ truth / prior**2


def rms(values) -> float:
    """Root mean square ``sqrt(mean(x^2))`` over all elements."""
    return float(np.sqrt(np.mean(np.square(values))))


def time_offset_trial(
    log: Log, result: EstimationResult
) -> tuple[tuple[float, float] | None, np.ndarray, float]:
    """One camera time-offset trial of an estimator on a simulated log with truth.

    Returns:
        ``(tau_c, sigma)`` of the last keyframe in ms (None when the offset is not
        estimated); final primary scale-factor errors, ppm (3,); attitude RMS error over
        the primary samples, deg.
    """
    kf = result.keyframes
    s_err_ppm = kf.s[-1] / PPM - log.truth.errors.scale_factor_ppm
    att_deg = np.linalg.norm(attitude_error_n(result.R_nb_gyro, log.truth.R_nb), axis=1) / DEG
    tau = None if kf.tau_c_s is None else (kf.tau_c_s[-1] * 1e3, np.sqrt(kf.var_tau_c[-1]) * 1e3)
    return tau, s_err_ppm, rms(att_deg)


def check_offset_trials(
    trials: list,
    seeds: tuple[int, ...],
    offset_ms: float,
    n_sigma: float,
    tol_ms: float,
    label: str = "",
) -> None:
    """Offsets of :func:`time_offset_trial` results, one per seed, against the truth
    ``offset_ms``: each within ``n_sigma`` sigma and ``tol_ms``; the average NEES
    ``mean(((tau - offset) / sigma)^2)`` over the seeds in its chi-square interval (1 dof)."""
    for seed, ((est, sigma), _, _) in zip(seeds, trials, strict=True):
        where = f"{label}{offset_ms} ms, seed {seed}: {est:.3f} +- {sigma:.3f} ms"
        assert abs(est - offset_ms) < n_sigma * sigma, where
        assert abs(est - offset_ms) < tol_ms, where
    nees = np.mean([((est - offset_ms) / sigma) ** 2 for (est, sigma), _, _ in trials])
    lo, hi = average_nees_interval(len(seeds), 1)
    assert lo <= nees <= hi, f"{offset_ms} ms: average NEES {nees:.3f} outside [{lo:.3f}, {hi:.3f}]"


def camera_pair_case(rng: np.random.Generator, angle_deg: float):
    """A random camera measurement between two attitudes ``angle_deg`` apart (random axis).

    ``theta_meas = diag(1 + f_e, 1 + f_e, 1)^-1 Log(R_bc^T R_ref^T R_test R_bc) + noise``
    (docs/design.md §3) with ``f_e`` of 1 % and 1e-4 rad noise.

    Returns:
        ``R_bc, R_ref, R_test, f_e, theta_meas``.
    """
    R_bc = default_R_bc()
    R_ref = so3.exp(rng.normal(0, 1.0, 3))
    R_test = R_ref @ so3.exp(np.radians(angle_deg) * rng.standard_normal(3))
    f_e = 0.01 * rng.standard_normal()
    theta_true = so3.log(R_bc.T @ R_ref.T @ R_test @ R_bc)
    theta_meas = theta_true / np.array([1 + f_e, 1 + f_e, 1.0]) + 1e-4 * rng.standard_normal(3)
    return R_bc, R_ref, R_test, f_e, theta_meas


def single_error_line(stderr: str, prefix: str = "error: ") -> str:
    """The one line of ``stderr``, checked to start with ``prefix`` (a CLI error renders
    ``error: <where>: <field>: <msg>``)."""
    err = stderr.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(prefix), err
    return err[0]


def assert_folder_holds(folder: Path, names: Sequence[str] = ()) -> None:
    """``folder`` holds exactly ``names`` (no temp files left behind)."""
    assert sorted(p.name for p in folder.iterdir()) == sorted(names)


def numerical_jacobian(
    f: Callable[[np.ndarray], np.ndarray], x: np.ndarray, eps: float = 1e-6
) -> np.ndarray:
    """Central-difference Jacobian ``d f / d x`` at ``x``: ``(f(x + eps e_j) - f(x - eps e_j)) / 2 eps``.

    Args:
        f: maps a vector (n,) to an array of any shape S.
        x: the point, (n,).
        eps: step, in the unit of ``x``.

    Returns:
        (*S, n): the derivative with respect to ``x[j]`` in the last axis.
    """
    x = np.asarray(x, dtype=float)
    cols = [
        (np.asarray(f(x + eps * e)) - np.asarray(f(x - eps * e))) / (2.0 * eps)
        for e in np.eye(len(x))
    ]
    return np.stack(cols, axis=-1)
