"""What every estimator shares, written once: input checks, initial attitude, camera selection,
timing, warnings and the unobservable-terms rule (the ``*_base.py`` pattern of GTSFM).

An estimator subclasses :class:`Estimator` and implements only :meth:`Estimator.solve`;
:meth:`Estimator.run` is the ``(log, rotations, config) -> EstimationResult`` entry point:

1. checks (after converting the gyro streams to the ``hold`` sample convention,
   :func:`diacube.streams.to_hold_convention`): the log has a primary stream of at least 2 samples with strictly increasing
   times, else :class:`~diacube.errors.EstimationError` (a secondary with fewer than 2
   samples counts as absent);
2. initial attitude: ``log.sensors.initial_q_nb_wxyz`` with ``initial_attitude_sigma_deg``;
   when the log gives none, identity with the config's ``unknown_attitude_sigma_deg`` and a
   warning (no levelling or gyrocompassing: without accelerometers the absolute attitude, and
   the Earth-rate compensation that depends on it, are then unreliable). The sigma in effect
   is written into ``Inputs.sensors.initial_attitude_sigma_deg``, so the solvers read one
   field;
3. camera selection: every measurement is either accepted here or counted under one
   reason of :data:`REJECTION_REASONS` (the frontend's own reason is kept for those it
   rejected); a solver may reject more (its reasons come back in :class:`Solved`);
4. timing: ``runtime_s`` is the wall-clock time of the whole ``run``, measured here only;
5. unobservable terms: :func:`diacube.results.unobservable_terms` of the terms the solve
   estimates (:attr:`Solved.estimated`) and the sensors it actually used (a delta applied
   at least once, a camera measurement used at least once), the same rule for every
   estimator; the measurement families used ('delta', 'epsilon') go into
   ``EstimationResult.measurements`` for :mod:`diacube.diagnostics`.
"""

import dataclasses
import time
from abc import ABC, abstractmethod
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from diacube.errors import EstimationError
from diacube.frames import matrix_from_quat_wxyz
from diacube.relative_rotations import RelativeRotations
from diacube.results import (
    ESTIMABLE_TERMS,
    CameraStats,
    EstimationResult,
    KeyframeStates,
    unobservable_terms,
)
from diacube.sensors import SensorSpec
from diacube.streams import (
    Log,
    PrimaryGyro,
    SecondaryGyro,
    strictly_increasing,
    to_hold_convention,
)

FRONTEND_REJECTED = "frontend_rejected"
OUTSIDE_PRIMARY_SPAN = "outside_primary_span"
REFERENCE_NOT_BEFORE_TEST = "reference_not_before_test"
CAMERA_NOT_USED = "camera_not_used"
NO_KEYFRAME = "no_keyframe"
REFERENCE_OUTSIDE_WINDOW = "reference_outside_window"
REFERENCE_NOT_CLONED = "reference_not_cloned"

REJECTION_REASONS = {
    FRONTEND_REJECTED: "rejected by the frontend without a reason of its own",
    OUTSIDE_PRIMARY_SPAN: "reference or test time outside the primary gyro stream",
    REFERENCE_NOT_BEFORE_TEST: "reference time not before the test time",
    CAMERA_NOT_USED: "the estimator does not use the camera",
    NO_KEYFRAME: "smoothers: no keyframe at the reference or test time",
    REFERENCE_OUTSIDE_WINDOW: "fixed-lag smoother: the reference left the window",
    REFERENCE_NOT_CLONED: "EKF: reference not cloned (ekf.max_clones references open)",
}
"""Estimator-side reasons a camera measurement is not used (``camera.rejected_by_reason``
keys besides the frontend's own, docs/summary_json.md)."""


@dataclass(frozen=True, eq=False)
class CameraSelection:
    """Camera measurements an estimator may use, and the counts of the others.

    Attributes:
        rotations: accepted measurements inside the primary span with ``t_ref < t_test``
            (a subset of the input), or None when there is none.
        total: measurements in the input.
        rejected_by_reason: counts of those left out, by reason.
    """

    rotations: RelativeRotations | None
    total: int
    rejected_by_reason: dict[str, int]

    @property
    def count(self) -> int:
        """Number of measurements offered to the solver."""
        return 0 if self.rotations is None else len(self.rotations)


@dataclass(frozen=True, eq=False)
class Inputs:
    """Checked inputs of a solve.

    Attributes:
        log: the log as given, gyro streams in the ``hold`` sample convention.
        sensors: ``log.sensors`` with the initial-attitude sigma in effect.
        primary: the primary stream (>= 2 samples, increasing times).
        secondary: the secondary stream, or None when absent, too short or not used.
        camera: the camera selection.
        R_nb0: initial attitude, (3, 3).
    """

    log: Log
    sensors: SensorSpec
    primary: PrimaryGyro
    secondary: SecondaryGyro | None
    camera: CameraSelection
    R_nb0: np.ndarray


@dataclass(frozen=True, eq=False)
class Solved:
    """What a solve returns; :meth:`Estimator.run` makes the result of it.

    Attributes:
        keyframes: final states at the keyframes.
        causal: filtered states, or None for a pure batch smoother.
        omega_corrected_b_radps, omega_fused_b_radps, R_nb_gyro: full-rate outputs at the
            primary sample times, (N, 3), (N, 3), (N, 3, 3).
        camera_used: camera measurements used.
        camera_rejected: further rejections by the solver, by reason (:data:`REJECTION_REASONS`).
        delta_used: at least one delta (secondary gyro) constraint was applied.
        warnings: the solver's own warnings.
        estimated: the error terms the solve estimates (of
            :data:`diacube.results.ESTIMABLE_TERMS`); the others stay at their priors.
    """

    keyframes: KeyframeStates
    causal: KeyframeStates | None
    omega_corrected_b_radps: np.ndarray
    omega_fused_b_radps: np.ndarray
    R_nb_gyro: np.ndarray
    camera_used: int
    delta_used: bool
    camera_rejected: dict[str, int] = field(default_factory=dict)
    warnings: tuple[str, ...] = ()
    estimated: tuple[str, ...] = ESTIMABLE_TERMS


class Estimator(ABC):
    """Base of every estimator: :meth:`run` does the shared work, :meth:`solve` the rest.

    Attributes:
        name: the estimator name as on the CLI.
        uses_secondary: the solve applies the delta constraint when a secondary is present.
        uses_camera: the solve uses camera measurements when there are some.
    """

    name: str = ""
    uses_secondary: bool = True
    uses_camera: bool = True

    @abstractmethod
    def solve(self, inputs: Inputs, config) -> Solved:
        """Estimate from checked inputs with the estimator's own config section."""

    def run(self, log: Log, rotations: RelativeRotations | None, config) -> EstimationResult:
        """Check the inputs, solve, and assemble the result (module doc)."""
        start = time.perf_counter()
        inputs, warnings = prepare_inputs(
            log,
            rotations,
            config.unknown_attitude_sigma_deg,
            use_secondary=self.uses_secondary,
            use_camera=self.uses_camera,
        )
        solved = self.solve(inputs, config)
        warnings += solved.warnings
        reasons = Counter(inputs.camera.rejected_by_reason)
        reasons.update(solved.camera_rejected)
        camera = CameraStats(
            measurements=inputs.camera.total,
            accepted=solved.camera_used,
            rejected=inputs.camera.total - solved.camera_used,
            rejected_by_reason={k: v for k, v in reasons.items() if v},
        )
        if camera.rejected:
            warnings.append(
                f"{camera.rejected} of {camera.measurements} camera measurements not used"
            )
        return EstimationResult(
            estimator=self.name,
            keyframes=solved.keyframes,
            causal=solved.causal,
            t_gyro_s=inputs.primary.t_s,
            omega_corrected_b_radps=solved.omega_corrected_b_radps,
            omega_fused_b_radps=solved.omega_fused_b_radps,
            R_nb_gyro=solved.R_nb_gyro,
            camera=camera,
            unobservable=unobservable_terms(
                solved.delta_used, camera.accepted > 0, solved.estimated
            ),
            warnings=tuple(dict.fromkeys(warnings)),
            runtime_s=time.perf_counter() - start,
            measurements=("delta",) * solved.delta_used + ("epsilon",) * (camera.accepted > 0),
        )


def check_primary(log: Log) -> PrimaryGyro:
    """The primary stream; EstimationError when it is missing, too short or not increasing
    (its steps read in blocks, a file-backed stream's pages dropped after: docs/design.md
    §9)."""
    where = log.source or None
    if log.primary is None or len(log.primary.t_s) < 2:
        raise EstimationError("log has no primary gyro samples", where, "primary")
    if not strictly_increasing(log.primary.t_s, log.drop_pages):
        raise EstimationError(
            "primary gyro times are not strictly increasing", where, "primary.t_s"
        )
    return log.primary


def initial_attitude(
    spec: SensorSpec, unknown_sigma_deg: float
) -> tuple[np.ndarray, SensorSpec, list[str]]:
    """``(R_nb0, spec with the sigma in effect, warnings)`` (module doc, step 2)."""
    if spec.initial_q_nb_wxyz is not None:
        return matrix_from_quat_wxyz(spec.initial_q_nb_wxyz), spec, []
    warning = (
        "log states no initial attitude (diacube.sensors.initial_q_nb_wxyz): starting from "
        f"identity with sigma {unknown_sigma_deg:g} deg; no levelling or gyrocompassing, so "
        "the absolute attitude and the Earth-rate compensation are unreliable"
    )
    spec = dataclasses.replace(spec, initial_attitude_sigma_deg=unknown_sigma_deg)
    return np.eye(3), spec, [warning]


def select_camera(
    rotations: RelativeRotations | None, t0_s: float, t1_s: float, use_camera: bool
) -> CameraSelection:
    """Accepted measurements with ``t0 <= t_ref < t_test <= t1``; the others counted by reason:
    the frontend's own (or :data:`FRONTEND_REJECTED`), :data:`OUTSIDE_PRIMARY_SPAN`,
    :data:`REFERENCE_NOT_BEFORE_TEST`, or :data:`CAMERA_NOT_USED` for all when ``use_camera``
    is False."""
    if rotations is None or len(rotations) == 0:
        return CameraSelection(None, 0, {})
    total = len(rotations)
    if not use_camera:
        return CameraSelection(None, total, {CAMERA_NOT_USED: total})
    accepted = np.asarray(rotations.accepted, dtype=bool)
    reasons: Counter[str] = Counter(
        r or FRONTEND_REJECTED for r, ok in zip(rotations.reason, accepted, strict=True) if not ok
    )
    inside = (rotations.t_ref_s >= t0_s) & (rotations.t_test_s <= t1_s)
    ordered = rotations.t_ref_s < rotations.t_test_s
    reasons[OUTSIDE_PRIMARY_SPAN] += int(np.sum(accepted & ~inside))
    reasons[REFERENCE_NOT_BEFORE_TEST] += int(np.sum(accepted & inside & ~ordered))
    keep = accepted & inside & ordered
    selected = rotations.subset(keep) if keep.any() else None
    return CameraSelection(selected, total, {k: v for k, v in reasons.items() if v})


def prepare_inputs(
    log: Log,
    rotations: RelativeRotations | None,
    unknown_attitude_sigma_deg: float,
    *,
    use_secondary: bool = True,
    use_camera: bool = True,
) -> tuple[Inputs, list[str]]:
    """Checked inputs and the warnings about them (module doc, steps 1-3), the gyro streams
    in the ``hold`` sample convention (:func:`diacube.streams.to_hold_convention`)."""
    log = to_hold_convention(log)
    primary = check_primary(log)
    R_nb0, spec, warnings = initial_attitude(log.sensors, unknown_attitude_sigma_deg)
    has_secondary = log.secondary is not None and len(log.secondary.t_s) >= 2
    t0_s, t1_s = float(primary.t_s[0]), float(primary.t_s[-1])
    log.drop_pages(primary.t_s)  # a file-backed stream maps a large page per stamp read
    camera = select_camera(rotations, t0_s, t1_s, use_camera)
    if use_secondary and not has_secondary:
        warnings.append("log has no secondary gyro: no delta constraint, secondary errors kept")
    if use_camera and camera.count == 0:
        if rotations is None and log.camera is not None:
            warnings.append("log has camera frames but no relative rotations: camera not used")
        else:
            warnings.append("no accepted camera measurements: camera not used")
    for reason in (OUTSIDE_PRIMARY_SPAN, REFERENCE_NOT_BEFORE_TEST):
        if camera.rejected_by_reason.get(reason):
            n = camera.rejected_by_reason[reason]
            warnings.append(f"{n} camera measurements skipped: {reason}")
    inputs = Inputs(
        log=log,
        sensors=spec,
        primary=primary,
        secondary=log.secondary if (has_secondary and use_secondary) else None,
        camera=camera,
        R_nb0=R_nb0,
    )
    return inputs, warnings
