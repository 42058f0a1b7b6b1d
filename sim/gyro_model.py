"""Gyro measurement models: primary triad and secondary gyro from a SensorSpec (docs/design.md §2).

Raw rates invert the correction model of :mod:`diacube.sensors` (patent eq. 2):

- primaries: ``omega_true_b = (I + diag(s) + M) omega_meas_b - b_g(t)``, so
  ``omega_meas_b = (I + diag(s) + M)^-1 (omega_true_b + b_g(t))``;
- secondary: ``a_b . omega_true_b = (1 + s_h) omega_meas_h - b_h(t)``, so
  ``omega_meas_h = (a_b . omega_true_b + b_h(t)) / (1 + s_h)``;

with the time-varying error ``b(t) = b_const + b_bi(t) + b_rrw(t) + n_arw(t)``:

- angle random walk: white, per-sample sigma ``ARW / sqrt(dt)`` on the interval-mean rate;
- bias instability B: flicker noise (the ADEV floor ``0.664 B`` of IEEE Std 952-1997,
  App. C, the one :func:`diacube.allan.fit_noise` inverts), approximated by a bank of
  independent first-order Gauss-Markov processes with correlation times
  ``T_i = T_c 10^(-i/2)``, i = 0 .. 2 BANK_DECADES (half-decade spacing, equal sigmas: a sum of
  Lorentzians spaced evenly in log T approximates 1/f). Each is
  ``b_i[k+1] = phi_i b_i[k] + w_i[k]``, ``phi_i = exp(-dt / T_i)``,
  ``var(w_i) = sigma^2 (1 - phi_i^2)``, started stationary. A first-order GM of sigma 1 has
  ``AVAR(tau) = (2 T / tau) [1 - T / (2 tau) (3 - 4 e^-x + e^-2x)]``, ``x = tau / T``
  (El-Sheimy, Hou, Niu 2008, IEEE Trans. Instrum. Meas. 57(1)); the bank's ADEV is flat to within 2 % for
  ``tau`` in about ``[2e-5 T_c, T_c / 6]`` at ``BANK_FLOOR_PER_SIGMA * sigma``
  (members with ``T_i`` below one sample interval are left out: they would only add white
  noise far below the ARW), so
  ``sigma = 0.664 B / BANK_FLOOR_PER_SIGMA``. ``T_c = bias_corr_time_s`` is the longest
  correlation time: beyond it the bias decorrelates and the ADEV falls again;
- rate random walk: ``b_rrw[k+1] = b_rrw[k] + N(0, K^2 dt)``, from zero;
- quantization (optional): the accumulated angle is quantized to the LSB ``q`` and
  differenced, ``omega[k] = (Q(theta[k+1]) - Q(theta[k])) / dt``, so the error does not
  accumulate.

Gyros sense the inertial rate: the true rate passed in includes the Earth rate.
"""

import dataclasses

import numpy as np
from scipy.signal import lfilter

from diacube.sensors import GyroSpec, SensorErrors, SensorSpec
from diacube.units import DPH, DPH_PER_RTH, DPRH, PPM

FLICKER_FLOOR = 0.664
"""Allan floor of bias instability B: ``min ADEV = 0.664 B`` (sqrt(2 ln 2 / pi))."""
BANK_DECADES = 6
"""Decades of correlation time spanned by the bias-instability Gauss-Markov bank."""


def gm_avar_per_sigma2(tau_s: np.ndarray, corr_time_s: float) -> np.ndarray:
    """Allan variance of a unit-sigma first-order Gauss-Markov process (module docstring)."""
    x = np.asarray(tau_s, dtype=float) / corr_time_s
    return (2.0 / x) * (1.0 - (3.0 - 4.0 * np.exp(-x) + np.exp(-2.0 * x)) / (2.0 * x))


def bank_corr_times_s(corr_time_s: float) -> np.ndarray:
    """Correlation times of the bias-instability bank, ``T_c 10^(-i/2)``, longest first."""
    return corr_time_s * 10.0 ** (-np.arange(2 * BANK_DECADES + 1) / 2.0)


def _bank_floor_per_sigma() -> float:
    taus = np.logspace(-BANK_DECADES, 0.0, 400)
    avar = sum(gm_avar_per_sigma2(taus, T) for T in bank_corr_times_s(1.0))
    return float(np.sqrt(avar.max()))


BANK_FLOOR_PER_SIGMA = _bank_floor_per_sigma()
"""Floor (max of the flat part) of the bank's ADEV per unit sigma of each member (1.097)."""


def bias_instability_sigma_radps(spec: GyroSpec) -> float:
    """Sigma (rad/s) of each bank member so that the ADEV floor is ``0.664 B``."""
    return FLICKER_FLOOR * spec.bias_instability_dph * DPH / BANK_FLOOR_PER_SIGMA


def noise_free_spec(spec: SensorSpec) -> SensorSpec:
    """Copy of ``spec`` with every noise density zero (ARW, bias instability, rate random
    walk, quantization, pixel noise); the constant-error priors are kept."""
    zero = {"arw_dprh": 0.0, "bias_instability_dph": 0.0, "rate_rw_dph_per_rth": 0.0}
    zero["quantization_rad"] = 0.0
    return dataclasses.replace(
        spec,
        primary=dataclasses.replace(spec.primary, **zero),
        secondary=dataclasses.replace(spec.secondary, **zero),
        camera=dataclasses.replace(spec.camera, pixel_noise_px=0.0),
    )


def draw_errors(
    spec: SensorSpec,
    rng: np.random.Generator,
    focal_error_ppm: float | None = None,
    *,
    camera_time_offset_ms: float | None = None,
    secondary_time_offset_ms: float | None = None,
) -> SensorErrors:
    """Constant sensor errors drawn from the data sheet's 1-sigma priors, the priors the
    estimators are handed.

    Scale factors, drifts (each primary axis), misalignments (off-diagonal, only when
    ``misalignment_sigma_urad > 0``), secondary scale factor and drift, the focal error
    ``f_e ~ N(0, camera.focal_error_sigma_ppm^2)``, then the latencies
    ``tau_c ~ N(0, camera.time_offset_sigma_ms^2)`` and
    ``tau_h ~ N(0, secondary.time_offset_sigma_ms^2)`` (docs/design.md §2), drawn in that
    order (a draw does not depend on the ones after it, so adding the latencies left every
    other error of a seed unchanged). ``focal_error_ppm``, ``camera_time_offset_ms`` and
    ``secondary_time_offset_ms`` fix that term instead; its draw is still made, so the
    other errors of a seed are the same either way.
    """
    p, s = spec.primary, spec.secondary
    misalignment = np.zeros((3, 3))
    if p.misalignment_sigma_urad > 0.0:
        off = ~np.eye(3, dtype=bool)
        misalignment[off] = rng.normal(0.0, p.misalignment_sigma_urad, 6)
    scale_factor_ppm = rng.normal(0.0, p.scale_factor_sigma_ppm, 3)
    drift_dph = rng.normal(0.0, p.bias_sigma_dph, 3)
    secondary_scale_factor_ppm = float(rng.normal(0.0, s.scale_factor_sigma_ppm))
    secondary_drift_dph = float(rng.normal(0.0, s.bias_sigma_dph))
    drawn = {
        "focal_error_ppm": (rng.normal(0.0, spec.camera.focal_error_sigma_ppm), focal_error_ppm),
        "camera_time_offset_ms": (
            rng.normal(0.0, spec.camera.time_offset_sigma_ms),
            camera_time_offset_ms,
        ),
        "secondary_time_offset_ms": (
            rng.normal(0.0, s.time_offset_sigma_ms),
            secondary_time_offset_ms,
        ),
    }
    return SensorErrors(
        scale_factor_ppm=scale_factor_ppm,
        drift_dph=drift_dph,
        misalignment_urad=misalignment,
        secondary_scale_factor_ppm=secondary_scale_factor_ppm,
        secondary_drift_dph=secondary_drift_dph,
        **{k: float(d if fixed is None else fixed) for k, (d, fixed) in drawn.items()},
    )


def correction_matrix(errors: SensorErrors) -> np.ndarray:
    """``I + diag(s) + M`` of the primary correction model (fractions), shape (3, 3)."""
    return np.eye(3) + np.diag(errors.scale_factor_ppm * PPM) + errors.misalignment_urad * 1e-6


def noise(
    spec: GyroSpec, n: int, axes: int, rng: np.random.Generator, *, noise_free: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Time-varying gyro error split into its white part ``n_arw`` and its bias part
    ``b_bi + b_rrw`` (rad/s), each shape (n, axes).

    Sampled at ``spec.rate_hz``; each sample is the mean over its interval (module
    docstring). The bias part is what a drift estimate follows (the truth's time-varying
    drift); zeros when ``noise_free``.
    """
    if noise_free:
        return np.zeros((n, axes)), np.zeros((n, axes))
    dt = 1.0 / spec.rate_hz
    white = rng.standard_normal((n, axes)) * (spec.arw_dprh * DPRH / np.sqrt(dt))
    bias = np.zeros((n, axes))
    sigma = bias_instability_sigma_radps(spec)
    if sigma > 0.0:
        corr_times = bank_corr_times_s(spec.bias_corr_time_s)
        for T in corr_times[corr_times >= dt]:
            phi = np.exp(-dt / T)
            w = rng.standard_normal((n, axes)) * (sigma * np.sqrt(1.0 - phi * phi))
            w[0] *= 1.0 / np.sqrt(1.0 - phi * phi)  # stationary start: b_i[0] ~ N(0, sigma^2)
            bias += lfilter([1.0], [1.0, -phi], w, axis=0)
    if spec.rate_rw_dph_per_rth > 0.0:
        step = rng.standard_normal((n, axes)) * (spec.rate_rw_dph_per_rth * DPH_PER_RTH)
        step[0] = 0.0
        bias += np.cumsum(step * np.sqrt(dt), axis=0)
    return white, bias


def quantize(omega: np.ndarray, quantization_rad: float, rate_hz: float) -> np.ndarray:
    """Angle quantization with carry (module docstring); identity when ``q == 0``."""
    if quantization_rad <= 0.0:
        return omega
    dt = 1.0 / rate_hz
    theta = np.cumsum(omega * dt, axis=0)
    counts = np.round(theta / quantization_rad)
    pad = np.zeros((1, *omega.shape[1:]))
    return np.diff(np.concatenate([pad, counts]), axis=0) * quantization_rad / dt


def primary_measurements(
    omega_true_b: np.ndarray,
    spec: GyroSpec,
    errors: SensorErrors,
    rng: np.random.Generator,
    *,
    noise_free: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Raw primary rates (rad/s), shape (N, 3), from true inertial rates (N, 3) (docstring),
    and the true drift of each sample ``b_g(t) = b_const + b_bi(t) + b_rrw(t)`` (N, 3) in
    the correction convention ``omega_true_b = (I + diag(s) + M) omega_meas_b - b_g``."""
    omega_true_b = np.asarray(omega_true_b, dtype=float)
    white, bias = noise(spec, len(omega_true_b), 3, rng, noise_free=noise_free)
    b_g = errors.drift_dph * DPH + bias
    A_inv = np.linalg.inv(correction_matrix(errors))
    omega_meas = (omega_true_b + b_g + white) @ A_inv.T
    if not noise_free:
        omega_meas = quantize(omega_meas, spec.quantization_rad, spec.rate_hz)
    return omega_meas, b_g


def secondary_measurements(
    omega_true_h: np.ndarray,
    spec: GyroSpec,
    errors: SensorErrors,
    rng: np.random.Generator,
    *,
    noise_free: bool = False,
) -> np.ndarray:
    """Raw secondary rate (rad/s), shape (N,), from the true rate about its axis (N,)."""
    omega_true_h = np.asarray(omega_true_h, dtype=float)
    white, bias = noise(spec, len(omega_true_h), 1, rng, noise_free=noise_free)
    b = errors.secondary_drift_dph * DPH + (white + bias)[:, 0]
    omega_meas = (omega_true_h + b) / (1.0 + errors.secondary_scale_factor_ppm * PPM)
    if noise_free:
        return omega_meas
    return quantize(omega_meas[:, None], spec.quantization_rad, spec.rate_hz)[:, 0]
