"""Probe: where the frontend's motion-dependent systematic error comes from.

``python -m diacube.benchmarks.probe_frontend_systematic [--scenario vehicle] [--seeds 0 1]
[--duration 60] [--variants default true_prediction ...] [--batch]``

Per simulated log (rendered images) and per variant, the frontend runs one chain over the
log (``cv2.setNumThreads(1)``), its accepted rotations are compared with the truth
``theta_expected_c`` (:func:`diacube.app.frontend_evaluation.expected_theta_meas`, the
exposure times and the true focal error), and the probe prints:

- ``scale``: the diagonal of the 3x3 map ``A`` of the least-squares fit
  ``e = A theta_expected`` over the accepted rows, both sides demeaned per reference (the
  variation within a reference, docs/estimator_consistency.md §18), ppm: a scale excess of
  the measured rotation about each camera axis;
- the RMS error per camera axis (urad) and the ANEES of the frontend's own covariances;
- with ``--batch``: the shift of the batch smoother's final scale factors ``s`` (ppm) when
  it is given the frontend's rotations instead of the true ones ``theta_expected_c`` (same
  pairs, the same covariances with the shared-reference term of ``for_estimators``): the
  decomposition of §18, which isolates what the camera's errors do to ``s``; likewise the
  shift of the focal error ``f_e`` (ppm, with its batch sigma) and of the camera latency
  ``tau_c`` (ms), docs/estimator_consistency.md §19.

Variants (names of :data:`VARIANTS`): frontend options, oracles that replace one stage by
the truth (the prediction that starts KLT; the tracks themselves, projected through the
true camera), and renderer options (a supersampled render).
"""

import argparse
import dataclasses
import time
from collections.abc import Callable

import cv2
import numpy as np

from diacube import so3
from diacube.app import frontend_evaluation as evaluation
from diacube.frames import rotation_interpolator
from diacube.frontend import pipeline as fp
from diacube.frontend.bearings import CameraModel
from diacube.frontend.config import FrontendConfig
from diacube.units import PPM


@dataclasses.dataclass(frozen=True)
class Variant:
    """One probe configuration.

    Attributes:
        config: FrontendConfig overrides.
        oracle: '' (none), 'prediction' (KLT starts from the true rotation) or 'tracks'
            (KLT replaced by the reference corners projected through the true rotation and
            the true camera).
        render: keyword overrides of the simulated log's renderer (``simulate_log``).
    """

    config: dict = dataclasses.field(default_factory=dict)
    oracle: str = ""
    render: dict = dataclasses.field(default_factory=dict)


VARIANTS = {
    "default": Variant(),
    "reference_grid": Variant({"register_zoom": 0.0, "register_angle_deg": 4.0}),
    "zoom=0.01": Variant({"register_zoom": 0.01, "register_angle_deg": 4.0}),
    "zoom=0.01_every_frame": Variant({"register_zoom": 0.01, "register_angle_deg": 0.0}),
    "zoom=0.003": Variant({"register_zoom": 0.003, "register_angle_deg": 4.0}),
    "zoom=0.03": Variant({"register_zoom": 0.03, "register_angle_deg": 4.0}),
    "no_registration": Variant({"register_angle_deg": 180.0}),
    "klt_levels=2": Variant({"klt_levels": 2}),
    "klt_window=21": Variant({"klt_window_px": 21}),
    "refine=0.01": Variant({"refine_angle_deg": 0.01}),
    "true_prediction": Variant(oracle="prediction"),
    "zoom=0.01_true_prediction": Variant({"register_zoom": 0.01}, oracle="prediction"),
    "true_prediction_klt": Variant(oracle="prediction_klt"),
    "true_prediction_photometry": Variant(oracle="prediction_photometry"),
    "true_tracks": Variant(oracle="tracks"),
    "no_image_noise": Variant(render={"noise_free": True}),
}
"""``zoom=*``: the registration grid of docs/estimator_consistency.md §19, registered beyond
4 deg (``zoom=0.01_every_frame`` is the default); ``reference_grid``: the defaults before it
(the reference's own grid beyond 4 deg, the raw image below)."""


class _OracleFrontend(fp.Frontend):
    """The frontend with one stage given the truth (``Variant.oracle``)."""

    def __init__(self, camera, config, oracle: str, truth_rotation: Callable, f_true_px: float):
        super().__init__(camera, config)
        self.oracle = oracle
        self.truth_rotation = truth_rotation  # (t_ref, t_test) -> true R_cref_ctest
        self.f_true_px = f_true_px
        self._t_now = 0.0

    def process(self, index, t_s, img):
        self._t_now = t_s
        return super().process(index, t_s, img)

    def _expected_R(self) -> np.ndarray:
        """The rotation the nominal camera sees: ``Exp(theta_expected_c)``."""
        R = self.truth_rotation(self.reference.t_s, self._t_now)
        kappa = self.camera.focal_px / self.f_true_px
        return so3.exp_one(so3.log_one(R) / np.array([kappa, kappa, 1.0]))

    def _predict(self, t_s):
        if self.oracle == "prediction":
            return self._expected_R()
        return super()._predict(t_s)

    def _measure(self, index, t_s, frame):
        if self.oracle == "prediction_photometry":
            match = self.grid.match
            R_true = self._expected_R()
            self.grid.match = lambda values, image, R: match(values, image, R_true)
            try:
                return super()._measure(index, t_s, frame)
            finally:
                del self.grid.match
        return super()._measure(index, t_s, frame)

    def _track_and_fit(self, norm, R_pred, levels=None):
        if self.oracle == "prediction_klt":
            return super()._track_and_fit(norm, self._expected_R(), levels)
        if self.oracle != "tracks":
            return super()._track_and_fit(norm, R_pred, levels)
        ref, cam, cfg = self.reference, self.camera, self.config
        R = self.truth_rotation(ref.t_s, self._t_now)
        # True ray of each reference corner (true focal), rotated, projected by the true focal.
        f_ratio = self.f_true_px / cam.focal_px
        rays = ref.bearings / np.array([f_ratio, f_ratio, 1.0])
        rays_test = rays @ R
        xy = rays_test[:, :2] / rays_test[:, 2:3] * self.f_true_px
        pts = xy + cam.K[:2, 2]
        inside = (rays_test[:, 2] > 0) & fp.within_image(pts, cam, cfg.klt_window_px / 2 + 1)
        b_ref = ref.bearings[inside]
        b_test = cam.bearings(pts[inside].astype(np.float32))
        return self._fit(b_ref, b_test, R_pred), b_ref, b_test, len(b_ref)


def run_variant(log, variant: Variant):
    """Frontend rotations of ``log`` under ``variant`` (one chain) and the CPU seconds."""
    cv2.setNumThreads(1)
    truth, cam = log.truth, log.camera
    tau_c_s = _tau_c_s(log)
    attitude = rotation_interpolator(truth.t_s, truth.R_nb)
    R_bc = log.sensors.R_bc

    def truth_rotation(t_ref: float, t_test: float) -> np.ndarray:
        R = attitude(np.array([t_ref, t_test]) - tau_c_s) @ R_bc
        return R[0].T @ R[1]

    config = FrontendConfig(**variant.config)
    model = CameraModel.from_info(cam.info)
    f_true_px = model.focal_px / (1.0 + truth.errors.focal_error_ppm * PPM)
    if variant.oracle:
        fe = _OracleFrontend(model, config, variant.oracle, truth_rotation, f_true_px)
    else:
        fe = fp.Frontend(model, config)
    rows = []
    c0 = time.thread_time()
    for k, (t, img) in enumerate(zip(cam.t_s, (fp.decode(d) for d in cam.data), strict=True)):
        row = fe.process(k, float(t), img)
        if row is not None:
            rows.append((k, float(t), row))
    return fp.to_rotations(rows), time.thread_time() - c0


def _tau_c_s(log) -> float:
    tau_ms = log.truth.errors.camera_time_offset_ms
    return 1e-3 * tau_ms if np.isfinite(tau_ms) else 0.0


def expected(log, rot) -> np.ndarray:
    """``theta_expected_c`` of every row, rad (M, 3)."""
    return evaluation.expected_from_truth(rot, log)


def within_reference_map(rot, err: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """``A`` (3, 3) of the least-squares ``err = A theta`` over the accepted rows, both sides
    demeaned per reference."""
    acc = np.asarray(rot.accepted, bool)
    e, th, ref = err[acc].copy(), theta[acc].copy(), rot.t_ref_s[acc]
    for t in np.unique(ref):
        sel = ref == t
        e[sel] -= e[sel].mean(axis=0)
        th[sel] -= th[sel].mean(axis=0)
    return np.linalg.lstsq(th, e, rcond=None)[0].T


@dataclasses.dataclass(frozen=True)
class BatchShift:
    """Final batch estimates with the frontend's rotations minus with the true ones.

    Attributes:
        s_ppm: primary scale factors, ppm (3,).
        f_e_ppm: camera focal error, ppm.
        tau_c_ms: camera latency, ms (nan when the run does not estimate it).
        sigma_f_e_ppm: the batch sigma of f_e with the true rotations, ppm.
        f_e_true_fed_ppm: f_e estimated with the true rotations, ppm (prior mean 0): what
            the pairs, covariances and motion alone do to f_e. Not a bias-free reference
            where the camera barely turns: rows without error under a non-zero covariance
            pull f_e up there (docs/estimator_consistency.md §20).
        f_e_truth_ppm: the log's true focal error, ppm.
    """

    s_ppm: np.ndarray
    f_e_ppm: float
    tau_c_ms: float
    sigma_f_e_ppm: float
    f_e_true_fed_ppm: float
    f_e_truth_ppm: float


def batch_shift(log, rot, theta_true: np.ndarray) -> BatchShift:
    """The batch smoother run twice on the same pairs and covariances: the frontend's
    rotations against the true ones ``theta_expected_c`` (the §18 decomposition)."""
    from diacube.app.config import RunConfig
    from diacube.app.registry import get_estimator

    run = get_estimator("batch")
    config = RunConfig()
    handed = fp.for_estimators(rot, config.frontend)
    k_meas = run(log, handed, config).keyframes
    k_true = run(log, dataclasses.replace(handed, theta_meas_c=theta_true), config).keyframes
    tau_ms = (
        1e3 * (k_meas.tau_c_s[-1] - k_true.tau_c_s[-1])
        if k_meas.tau_c_s is not None and k_true.tau_c_s is not None
        else float("nan")
    )
    return BatchShift(
        s_ppm=(k_meas.s[-1] - k_true.s[-1]) / PPM,
        f_e_ppm=float(k_meas.f_e[-1] - k_true.f_e[-1]) / PPM,
        tau_c_ms=float(tau_ms),
        sigma_f_e_ppm=float(np.sqrt(k_true.var_f_e[-1])) / PPM,
        f_e_true_fed_ppm=float(k_true.f_e[-1]) / PPM,
        f_e_truth_ppm=float(log.truth.errors.focal_error_ppm),
    )


def probe(scenario: str, seeds, duration_s: float, variants, with_batch: bool) -> list[str]:
    """One line per (seed, variant): module docstring."""
    from diacube.sim.simulate import simulate_log

    lines = []
    logs: dict[tuple, object] = {}
    for seed in seeds:
        for name in variants:
            v = VARIANTS[name]
            key = tuple(sorted(v.render.items()))
            if (seed, key) not in logs:
                logs = {k: lg for k, lg in logs.items() if k[0] == seed}
                logs[(seed, key)] = simulate_log(
                    scenario, duration_s, seed, progress=False, **v.render
                )
            log = logs[(seed, key)]
            rot, cpu_s = run_variant(log, v)
            theta = expected(log, rot)
            err = rot.theta_meas_c - theta
            acc = np.asarray(rot.accepted, bool)
            A = within_reference_map(rot, err, theta)
            rms = 1e6 * np.sqrt(np.mean(err[acc] ** 2, axis=0))
            anees = float(evaluation.nees(rot.subset(acc), err[acc]).mean())
            line = (
                f"{scenario} seed {seed} {name:16s} acc {acc.sum()}/{len(acc)} "
                f"scale ppm {np.diag(A)[0] / PPM:+7.1f} {np.diag(A)[1] / PPM:+7.1f} "
                f"{np.diag(A)[2] / PPM:+7.1f} | rms urad {rms[0]:6.1f} {rms[1]:6.1f} "
                f"{rms[2]:6.1f} | ANEES {anees:5.2f} | cpu {cpu_s:5.1f} s"
            )
            if with_batch:
                d = batch_shift(log, rot, theta)
                line += (
                    f" | batch ds ppm {d.s_ppm[0]:+6.1f} {d.s_ppm[1]:+6.1f} {d.s_ppm[2]:+6.1f}"
                    f" df_e ppm {d.f_e_ppm:+8.1f} (sigma {d.sigma_f_e_ppm:.0f},"
                    f" true-fed f_e {d.f_e_true_fed_ppm:+.0f}, truth {d.f_e_truth_ppm:+.0f})"
                    f" dtau_c ms {d.tau_c_ms:+6.3f}"
                )
            print(line, flush=True)
            lines.append(line)
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="vehicle")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--variants", nargs="+", default=["default"], choices=sorted(VARIANTS))
    ap.add_argument("--batch", action="store_true")
    args = ap.parse_args()
    probe(args.scenario, args.seeds, args.duration, args.variants, args.batch)


if __name__ == "__main__":
    main()
