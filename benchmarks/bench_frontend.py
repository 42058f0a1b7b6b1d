"""Image frontend: speed vs JPEG decode, accuracy, and alternative methods side by side.

One rendered 640x480 sequence (survey-like rotations, focal error 0.5 %, default noise), in
one process:

- JPEG decode time per frame and the frontend's time per frame without decoding, both
  timed frame by frame inside ``run_frontend`` (``FrontendTiming``: the two parts see the
  same machine load), and their ratio (target <= 3 on wall time, i.e. throughput; the
  process CPU-time ratio is reported beside it), from the fastest of REPEATS runs; the
  decode back to back (warm caches) for reference;
- the frontend's median errors vs truth (perpendicular / axial, targets 0.01 / 0.03 deg)
  and NEES mean (3 when the covariance is consistent);
- alternatives on the same (reference, test) pairs the frontend chose:
  ``klt_kabsch``: plain pyramidal KLT from the reference (no registration, no focal fit)
  with the same RANSAC + Gauss-Newton rotation; ``essential``: the same tracks through
  OpenCV ``findEssentialMat`` + ``recoverPose`` (the essential-matrix-only route); ``ecc``:
  ECC homography alignment (``cv2.findTransformECC``) of the reference onto the test image,
  rotation ``R = orth(K^-1 H K)^T``, initialised from the previous pair. Each with its time
  per frame and median errors.

:func:`scenario_table` (``python -m diacube.benchmarks.bench_frontend --scenarios``) compares
frontend configurations side by side on simulated logs with images (survey, stare, vehicle,
degraded, several seeds): every configuration runs on the same log right after the others
(one chain, ``cv2.setNumThreads(1)`` as in the segment workers), giving the accepted and
two-view counts, the RMS error of the accepted relative rotations vs truth perpendicular to
and about the optical axis, their average NEES with its chi-square interval (the frontend's
own covariances, before the shared-reference term of ``for_estimators``) and the thread CPU
per frame.
"""

import time

import cv2
import numpy as np

from diacube import metrics, so3
from diacube.app import frontend_evaluation as evaluation
from diacube.benchmarks.rows import BenchRow
from diacube.frontend.bearings import CameraModel
from diacube.frontend.config import FrontendConfig
from diacube.frontend.pipeline import FrontendTiming, decode, run_frontend
from diacube.frontend.rotation import fit_rotation, kabsch
from diacube.units import DEG

FRONTEND_DECODE_RATIO_TARGET = 3.0
"""Target: frontend time per frame <= 3x the JPEG decode time."""
PERP_TARGET_DEG = 0.01
AXIAL_TARGET_DEG = 0.03
DURATION_S = {True: 10.0, False: 40.0}
"""Sequence length (quick, full)."""
REPEATS = 3
"""Frontend runs; the fastest is reported."""
ALT_PAIRS = {True: 20, False: 60}
"""Pairs measured by the alternative methods."""
BENCH = "frontend"


def _medians(err_rad: np.ndarray) -> tuple[float, float]:
    return (
        float(np.median(np.abs(err_rad[:, :2])) / DEG),
        float(np.median(np.abs(err_rad[:, 2])) / DEG),
    )


def _klt_tracks(img_ref, img_test, cfg: FrontendConfig):
    p0 = cv2.goodFeaturesToTrack(
        img_ref, cfg.max_corners, cfg.corner_quality, cfg.min_corner_distance_px, blockSize=7
    )
    lk = {"winSize": (21, 21), "maxLevel": 4}
    p1, st, _ = cv2.calcOpticalFlowPyrLK(img_ref, img_test, p0, None, **lk)
    p0b, st2, _ = cv2.calcOpticalFlowPyrLK(img_test, img_ref, p1, None, **lk)
    ok = (st.ravel() == 1) & (st2.ravel() == 1)
    ok &= np.linalg.norm((p0b - p0).reshape(-1, 2), axis=1) < cfg.fb_max_px
    return p0.reshape(-1, 2)[ok], p1.reshape(-1, 2)[ok]


def _alternatives(run: evaluation.RenderedRun, n_pairs: int) -> dict[str, tuple]:
    cam = run.camera
    model = CameraModel.from_info(cam.info)
    K = model.K
    cfg = FrontendConfig()
    rot = run.rotations
    idx_of = {round(t * 1e6): k for k, t in enumerate(cam.t_s)}
    images = [decode(d) for d in cam.data]
    pairs = [i for i in range(len(rot)) if rot.accepted[i]][:n_pairs]
    expected = rot.theta_meas_c - run.errors_rad
    rng = np.random.default_rng(0)
    out = {}
    # klt_kabsch and essential share the tracks (tracking time counted in both).
    errs_k, errs_e, t_track, t_k, t_e = [], [], 0.0, 0.0, 0.0
    for i in pairs:
        a = images[idx_of[round(rot.t_ref_s[i] * 1e6)]]
        b = images[idx_of[round(rot.t_test_s[i] * 1e6)]]
        s = time.perf_counter()
        p0, p1 = _klt_tracks(a, b, cfg)
        t_track += time.perf_counter() - s
        s = time.perf_counter()
        fit = fit_rotation(
            model.bearings(p0),
            model.bearings(p1),
            model.focal_px,
            cfg.ransac_threshold_px,
            cfg.ransac_iterations,
            rng,
        )
        t_k += time.perf_counter() - s
        errs_k.append(so3.log(fit.R_cref_ctest) - expected[i])
        s = time.perf_counter()
        E, _ = cv2.findEssentialMat(p0, p1, K, cv2.RANSAC, 0.999, cfg.ransac_threshold_px)
        _, R21, _, _ = cv2.recoverPose(E[:3], p0, p1, K)
        t_e += time.perf_counter() - s
        errs_e.append(so3.log(R21.T) - expected[i])
    n = len(pairs)
    out["klt_kabsch"] = ((t_track + t_k) / n, np.array(errs_k))
    out["essential"] = ((t_track + t_e) / n, np.array(errs_e))
    # ECC: homography of the reference onto the test image, warm-started from the last pair.
    errs, t_ecc = [], 0.0
    H = np.eye(3, dtype=np.float32)
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-5)
    last_ref = None
    for i in pairs:
        a = images[idx_of[round(rot.t_ref_s[i] * 1e6)]]
        b = images[idx_of[round(rot.t_test_s[i] * 1e6)]]
        if last_ref != rot.t_ref_s[i]:
            H = np.eye(3, dtype=np.float32)
            last_ref = rot.t_ref_s[i]
        s = time.perf_counter()
        try:
            _, H = cv2.findTransformECC(
                cv2.pyrDown(a), cv2.pyrDown(b), H, cv2.MOTION_HOMOGRAPHY, criteria, None, 5
            )
        except cv2.error:
            H = np.eye(3, dtype=np.float32)
        t_ecc += time.perf_counter() - s
        S = np.diag([0.5, 0.5, 1.0])
        S[:2, 2] = -0.25
        H_full = np.linalg.inv(S) @ H.astype(float) @ S  # test px -> reference px
        M = np.linalg.inv(K) @ H_full @ K  # ~ R_cref_ctest^T up to scale
        R = kabsch(M.T[None], np.eye(3)[None])[0].T  # nearest rotation to M, transposed
        errs.append(so3.log(R) - expected[i])
    out["ecc"] = (t_ecc / n, np.array(errs))
    return out


def run(quick: bool = False) -> list[BenchRow]:
    """Measure the frontend and the alternatives on one rendered sequence."""
    seq = evaluation.render_and_run(DURATION_S[quick])
    cam, rot = seq.camera, seq.rotations
    n = len(cam.data)
    # Decode alone, back to back (caches warm: the fastest decode can be).
    s = time.perf_counter()
    for d in cam.data:
        decode(d)
    decode_alone_s = (time.perf_counter() - s) / n
    # The frontend times its decode and its processing frame by frame, so both parts see
    # the same machine load; the fastest of REPEATS runs.
    runs = []
    for _ in range(REPEATS):
        timing = FrontendTiming()
        run_frontend(cam, FrontendConfig(), progress=False, timing=timing)
        runs.append(timing)
    best = min(runs, key=lambda r: r.decode_s + r.process_s)
    decode_s, frontend_s = best.decode_s / n, best.process_s / n
    decode_cpu, frontend_cpu = best.decode_cpu_s / n, best.process_cpu_s / n
    total_s = decode_s + frontend_s
    perp, axial = _medians(seq.errors_rad[rot.accepted])
    acc = rot.accepted
    nees = evaluation.nees(rot.subset(acc), seq.errors_rad[acc])
    note = f"{len(cam.data)} frames 640x480 JPEG q90, rendered survey-like rotations"
    rows = [
        BenchRow(BENCH, "decode_ms_per_frame", decode_s * 1e3, "ms", note=note + ", in the run"),
        BenchRow(
            BENCH,
            "decode_alone_ms_per_frame",
            decode_alone_s * 1e3,
            "ms",
            note=note + ", back to back (warm caches)",
        ),
        BenchRow(BENCH, "frontend_ms_per_frame_excl_decode", frontend_s * 1e3, "ms", note=note),
        BenchRow(BENCH, "frontend_fps_incl_decode", 1.0 / total_s, "frames/s", note=note),
        BenchRow(
            BENCH,
            "frontend_over_decode",
            frontend_s / decode_s,
            "ratio",
            target=FRONTEND_DECODE_RATIO_TARGET,
            note=note + ", wall time",
        ),
        BenchRow(
            BENCH,
            "frontend_over_decode_cpu",
            frontend_cpu / decode_cpu,
            "ratio",
            note=note + ", process CPU time: OpenCV runs KLT and warps on every core, the "
            "decode on one (the target is on throughput, the wall-time ratio)",
        ),
        BenchRow(
            BENCH,
            "median_error_perp_deg",
            perp,
            "deg",
            "accuracy",
            PERP_TARGET_DEG,
            note="frontend",
        ),
        BenchRow(
            BENCH,
            "median_error_axial_deg",
            axial,
            "deg",
            "accuracy",
            AXIAL_TARGET_DEG,
            note="frontend",
        ),
        BenchRow(BENCH, "nees_mean", float(nees.mean()), "1", "accuracy", note="3 when consistent"),
        BenchRow(BENCH, "accepted_fraction", float(acc.mean()), "1", "accuracy"),
    ]
    for name, (sec, err) in _alternatives(seq, ALT_PAIRS[quick]).items():
        p, a = _medians(err)
        alt = f"alternative {name}, {len(err)} pairs"
        rows += [
            BenchRow(BENCH, f"{name}_ms_per_frame_excl_decode", sec * 1e3, "ms", note=alt),
            BenchRow(BENCH, f"{name}_median_error_perp_deg", p, "deg", "accuracy", note=alt),
            BenchRow(BENCH, f"{name}_median_error_axial_deg", a, "deg", "accuracy", note=alt),
        ]
    for r in rows:
        print(f"{r.name:42s} {r.value:10.4f} {r.unit:8s} {r.note}")
    return rows


SCENARIO_VARIANTS = {"default": {}, "residual_check_frames=1": {"residual_check_frames": 1}}
"""Configurations compared by :func:`scenario_table` (FrontendConfig overrides)."""
SCENARIOS = ("survey", "stare", "vehicle", "degraded")
SCENARIO_SEEDS = (0, 1, 2)
SCENARIO_DURATION_S = 45.0


def _scenario_run(log, config: FrontendConfig) -> dict:
    """One frontend run on a simulated log: counts, errors vs truth, NEES sum, CPU/frame."""

    timing = FrontendTiming()
    rot = run_frontend(log.camera, config, progress=False, timing=timing)
    expected = evaluation.expected_from_truth(rot, log)
    acc = rot.accepted
    err = evaluation.rotation_errors(rot, expected)[acc]
    return {
        "rows": len(rot),
        "accepted": int(acc.sum()),
        "two_view": int(rot.components["two_view"][acc].sum()),
        "sq_perp": float(np.sum(err[:, :2] ** 2)),
        "sq_axial": float(np.sum(err[:, 2] ** 2)),
        "nees_sum": float(evaluation.nees(rot.subset(acc), err).sum()),
        "cpu_s": timing.process_cpu_s,
        "frames": timing.frames,
    }


def scenario_table(
    variants: dict[str, dict] = SCENARIO_VARIANTS,
    scenarios: tuple[str, ...] = SCENARIOS,
    seeds: tuple[int, ...] = SCENARIO_SEEDS,
    duration_s: float = SCENARIO_DURATION_S,
) -> list[str]:
    """Markdown rows, one per (scenario, variant), pooled over ``seeds`` (module docstring)."""
    from diacube.sim.simulate import simulate_log

    cv2.setNumThreads(1)
    runs: dict[tuple[str, str], list[dict]] = {}
    for scenario in scenarios:
        for seed in seeds:
            log = simulate_log(scenario, duration_s, seed, progress=False)
            for name, overrides in variants.items():
                runs.setdefault((scenario, name), []).append(
                    _scenario_run(log, FrontendConfig(**overrides))
                )
    lines = [
        f"{len(seeds)} seeds x {duration_s:.0f} s per scenario",
        "| scenario | config | accepted | two-view | RMS perp / axial mdeg | ANEES [95 %] | CPU ms/frame |",
        "|---|---|---|---|---|---|---|",
    ]  # fmt: skip
    for (scenario, name), rs in runs.items():
        m = sum(r["accepted"] for r in rs)
        lo, hi = metrics.average_nees_interval(max(m, 1), 3)
        perp = 1e3 * np.sqrt(sum(r["sq_perp"] for r in rs) / max(2 * m, 1)) / DEG
        axial = 1e3 * np.sqrt(sum(r["sq_axial"] for r in rs) / max(m, 1)) / DEG
        cpu = 1e3 * sum(r["cpu_s"] for r in rs) / sum(r["frames"] for r in rs)
        lines.append(
            f"| {scenario} | {name} | {m}/{sum(r['rows'] for r in rs)} | "
            f"{sum(r['two_view'] for r in rs)} | {perp:.2f} / {axial:.2f} | "
            f"{sum(r['nees_sum'] for r in rs) / max(m, 1):.2f} [{lo:.2f}, {hi:.2f}] | {cpu:.2f} |"
        )
    return lines


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", action="store_true", help="only the scenario table")
    if parser.parse_args().scenarios:
        print("\n".join(scenario_table()))
    else:
        run(quick=True)
