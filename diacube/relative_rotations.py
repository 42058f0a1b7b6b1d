"""Camera relative-rotation measurements: the frontend's output, the estimators' input.

Convention (docs/design.md §3, patent eq. 7-8): for a reference image at ``t_ref`` and a test image at
``t_test``, ``theta_meas_c`` is the rotation vector of ``R_cref_ctest`` (test camera frame in
the reference camera frame), computed through the NOMINAL focal length. With the focal error
``f_e``: ``Exp(diag(1 + f_e, 1 + f_e, 1) theta_meas_c) = R_bc^T R_nb(t_ref)^T R_nb(t_test) R_bc``.
"""

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True, eq=False)
class RelativeRotations:
    """M measurements, one per test image (rejected ones included, flagged).

    Attributes:
        t_ref_s: reference image times, shape (M,).
        t_test_s: test image times, shape (M,).
        theta_meas_c: measured rotation vectors in the reference camera frame, rad, (M, 3).
        cov_c_rad2: measurement covariances, rad^2, (M, 3, 3).
        confidence: confidence index in [0, 1], (M,).
        accepted: whether the measurement passed the gate, (M,) bool.
        reason: why a measurement was rejected ('' when accepted), M strings.
        components: named confidence components (for example 'texture', 'residual',
            'inliers'), each (M,).
        own_cov_c_rad2: when ``cov_c_rad2`` includes an error shared per reference image
            (:func:`diacube.frontend.pipeline.for_estimators`), each measurement's own
            covariance without it, rad^2, (M, 3, 3); None otherwise.
        shared_cov_c_rad2: the covariance ``S`` of the error each measurement shares with
            every other one against the same reference, rad^2, (M, 3, 3) (equal within a
            reference); None when ``own_cov_c_rad2`` is.
    """

    t_ref_s: np.ndarray
    t_test_s: np.ndarray
    theta_meas_c: np.ndarray
    cov_c_rad2: np.ndarray
    confidence: np.ndarray
    accepted: np.ndarray
    reason: tuple[str, ...]
    components: dict[str, np.ndarray] = field(default_factory=dict)
    own_cov_c_rad2: np.ndarray | None = None
    shared_cov_c_rad2: np.ndarray | None = None

    def __post_init__(self) -> None:
        m = len(self.t_test_s)
        shapes = {
            "t_ref_s": (m,),
            "t_test_s": (m,),
            "theta_meas_c": (m, 3),
            "cov_c_rad2": (m, 3, 3),
            "confidence": (m,),
            "accepted": (m,),
        }
        for name, shape in shapes.items():
            value = np.asarray(getattr(self, name))
            if value.shape != shape:
                raise ValueError(f"RelativeRotations.{name}: expected {shape}, got {value.shape}")
        if len(self.reason) != m:
            raise ValueError("RelativeRotations.reason: length differs from t_test_s")
        if (self.own_cov_c_rad2 is None) != (self.shared_cov_c_rad2 is None):
            raise ValueError("RelativeRotations: own_cov_c_rad2 and shared_cov_c_rad2 go together")
        for name in ("own_cov_c_rad2", "shared_cov_c_rad2"):
            value = getattr(self, name)
            if value is not None and np.shape(value) != (m, 3, 3):
                raise ValueError(
                    f"RelativeRotations.{name}: expected {(m, 3, 3)}, got {np.shape(value)}"
                )

    def __len__(self) -> int:
        return len(self.t_test_s)

    def subset(self, mask: np.ndarray) -> "RelativeRotations":
        """The measurements where ``mask`` is true: ``self`` when it is true everywhere (the
        usual selection of a clean log), views of the rows when it keeps one run of
        consecutive rows (the diagnostics' selection inside the gyro span), a copy of
        them otherwise. No second copy of every row, and rows that are not read are not
        touched (file-backed rows stay out of memory, docs/design.md §9)."""
        idx = np.flatnonzero(mask)
        if len(idx) == len(self):
            return self
        if len(idx) and idx[-1] - idx[0] == len(idx) - 1:
            return self._taken(slice(int(idx[0]), int(idx[-1]) + 1))
        return self._taken(idx)

    def _taken(self, rows: slice | np.ndarray) -> "RelativeRotations":
        """The measurements ``rows`` (views for a slice, copies for indices)."""
        reason = (
            self.reason[rows] if isinstance(rows, slice) else tuple(self.reason[i] for i in rows)
        )
        return RelativeRotations(
            t_ref_s=self.t_ref_s[rows],
            t_test_s=self.t_test_s[rows],
            theta_meas_c=self.theta_meas_c[rows],
            cov_c_rad2=self.cov_c_rad2[rows],
            confidence=self.confidence[rows],
            accepted=self.accepted[rows],
            reason=reason,
            components={k: v[rows] for k, v in self.components.items()},
            own_cov_c_rad2=None if self.own_cov_c_rad2 is None else self.own_cov_c_rad2[rows],
            shared_cov_c_rad2=(
                None if self.shared_cov_c_rad2 is None else self.shared_cov_c_rad2[rows]
            ),
        )

    def with_shared_error(
        self, sigma_perp_rad: float, sigma_axial_rad: float
    ) -> "RelativeRotations":
        """Covariances for estimators that treat the measurements as independent.

        All measurements against one reference image share that image's error (its
        features, interpolation and compression), so their errors are correlated and
        independent use over-counts their information, most of all about the optical
        axis, where the camera and the secondary gyro together make the absolute attitude
        weakly observable through the Earth rate. Adding
        ``diag(sigma_perp^2, sigma_perp^2, sigma_axial^2)`` to every covariance keeps such
        estimators consistent (docs/frontend.md, "Shared reference error").
        """
        extra = np.diag([sigma_perp_rad**2, sigma_perp_rad**2, sigma_axial_rad**2])
        return RelativeRotations(
            t_ref_s=self.t_ref_s,
            t_test_s=self.t_test_s,
            theta_meas_c=self.theta_meas_c,
            cov_c_rad2=self.cov_c_rad2 + extra,
            confidence=self.confidence,
            accepted=self.accepted,
            reason=self.reason,
            components=self.components,
        )
