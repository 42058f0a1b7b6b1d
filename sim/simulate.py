"""Simulate a whole log: truth, primary and secondary gyros, camera frames (docs/design.md §2).

:func:`simulate_log` is the one entry point (``diacube simulate``, the demo, tests and
benchmarks). The truth is integrated on the grid of the faster gyro; primary and secondary
are each sampled at their own spec rate (the rates must divide each other), camera frames
at the camera rate on primary sample stamps.

Time offsets (latencies, :mod:`diacube.sensors`): a camera frame exposed at primary time
``t`` is stamped ``t + tau_c``, a secondary sample over ``[t, t + dt)`` is stamped
``t + tau_h``; both are exact restampings of the same measurements (a negative offset drops
the samples it would stamp before 0). The truth record carries ``tau_c`` and ``tau_h``.
``tau_c`` is drawn per seed from its prior ``camera.time_offset_sigma_ms`` (every estimator
that uses the camera estimates it by default). ``tau_h`` is 0 unless asked for: the
estimators' default configuration has no ``tau_h`` state, so they are told it is exactly 0
and a drawn value would be an error they cannot represent (drawn from the 20 ms prior and
not modelled, it takes the scale-factor ANEES to 25-29 on survey,
docs/estimator_consistency.md §12);
``secondary_time_offset_ms=None`` draws it from ``secondary.time_offset_sigma_ms``, for
estimators configured with the state.

Sample conventions (``GyroSpec.sample_convention``, :mod:`diacube.streams`): ``hold`` writes
the interval-equivalent rate at the interval start; ``previous`` the same rate stamped at the
interval end; ``instant`` the true instantaneous inertial rate at the stamp,
``omega_nb_b(t) + R_nb(t)^T omega_ie_n``, through the same error model.

Randomness: one ``numpy.random.SeedSequence(seed)`` is split into independent streams for
the constant errors, the primary noise, the secondary noise, the camera and the initial
attitude handed to the estimators, so the same seed gives an identical log and changing one
stream's spec leaves the others unchanged.

Initial attitude (docs/design.md §2): the log states the attitude the estimators start from,
``R0_given = Exp(e) R0_true`` with ``e ~ N(0, sigma^2 I)`` in NED, and that ``sigma``
(``sensors.initial_attitude_sigma_deg``); the truth stays the truth. ``sigma = 0`` hands
over the true initial attitude with the spec's stated sigma.
"""

import contextlib
import dataclasses

import numpy as np

from diacube import so3
from diacube.errors import ConfigError
from diacube.frames import (
    earth_rate_n,
    matrix_from_ypr,
    quat_wxyz_from_matrix,
    rotation_interpolator,
)
from diacube.progress import Progress
from diacube.sensors import GyroSpec, SensorErrors, SensorSpec
from diacube.sim.gyro_model import (
    draw_errors,
    noise_free_spec,
    primary_measurements,
    secondary_measurements,
)
from diacube.sim.scenarios import get_scenario
from diacube.sim.truth import inertial_rates, integrate_truth
from diacube.streams import Log, PrimaryGyro, SecondaryGyro, Truth
from diacube.units import DEG, PPM


def _ratio(base_hz: float, rate_hz: float, name: str) -> int:
    ratio = base_hz / rate_hz
    if rate_hz <= 0.0 or abs(ratio - round(ratio)) > 1e-9:
        raise ConfigError(
            f"rate {rate_hz} Hz must divide the faster gyro rate {base_hz} Hz", field=name
        )
    return round(ratio)


def frame_indices(n_samples: int, gyro_rate_hz: float, camera_rate_hz: float) -> np.ndarray:
    """Indices of the gyro samples that carry a camera frame: ``round(j rate_g / rate_c)``."""
    if camera_rate_hz <= 0.0:
        raise ConfigError("camera rate must be > 0", field="camera.rate_hz")
    j = np.arange(int(np.floor((n_samples - 1) * camera_rate_hz / gyro_rate_hz)) + 1)
    idx = np.unique(np.round(j * gyro_rate_hz / camera_rate_hz).astype(int))
    return idx[idx < n_samples]


def simulate_log(
    scenario: str,
    duration_s: float,
    seed: int = 0,
    *,
    images: bool = True,
    sensors: SensorSpec | None = None,
    errors: SensorErrors | None = None,
    noise_free: bool = False,
    panorama: np.ndarray | None = None,
    progress: bool = True,
    initial_ypr_deg: tuple[float, float, float] | None = None,
    camera_time_offset_ms: float | None = None,
    secondary_time_offset_ms: float | None = 0.0,
    initial_attitude_sigma_deg: float = 1.0,
    focal_error_ppm: float | None = None,
    stream_images: bool = False,
) -> Log:
    """Simulate ``duration_s`` of a named scenario.

    Args:
        scenario: a name of :func:`diacube.sim.scenarios.list_scenarios`.
        duration_s: log length, s (primary samples ``round(duration_s * rate_hz)``).
        seed: seed of every random draw (errors, gyro noise, image noise).
        images: render camera frames (slow); False leaves ``Log.camera`` None.
        sensors: data sheets, latitude, axes; default :class:`SensorSpec()`.
        errors: true constant errors; default drawn from ``sensors``' priors with the seed
            (:func:`diacube.sim.gyro_model.draw_errors`, the focal error included).
        noise_free: zero ARW, bias instability, rate random walk, quantization and image
            noise in the simulated measurements; constant errors are kept. ``Log.sensors``
            still carries the given noise densities (estimators need non-zero ones); use
            :func:`diacube.sim.gyro_model.noise_free_spec` for a spec with zero densities.
        panorama: equirectangular scene for the renderer; default procedural.
        progress: show the truth progress bar (subject to ``diacube.progress`` quiet/TTY);
            the renderer's bar follows ``diacube.progress.set_quiet`` only.
        initial_ypr_deg: initial TRUE heading/pitch/roll, deg; default the scenario's.
        camera_time_offset_ms: camera latency tau_c, ms, instead of that of ``errors``
            (default: drawn from ``camera.time_offset_sigma_ms`` when ``errors`` is drawn).
        secondary_time_offset_ms: secondary latency tau_h, ms (default 0, module docstring);
            None: that of ``errors`` (drawn from ``secondary.time_offset_sigma_ms`` when
            ``errors`` is drawn).
        initial_attitude_sigma_deg: 1-sigma per NED axis of the initial attitude handed to
            the estimators, deg (0: the true one, with ``sensors``' stated sigma).
        focal_error_ppm: the true focal error f_e, ppm, instead of its draw (the other
            drawn errors stay those of the seed); ignored when ``errors`` is given.
        stream_images: ``Log.camera.data`` renders the frames as it is iterated (a
            :class:`~diacube.sim.camera.RenderedFrames`, same bytes), so writing the log
            holds a few render batches instead of every frame (``diacube simulate``).

    Returns:
        The log, with ``truth`` (attitude, true inertial rates, errors),
        ``sensors.initial_q_nb_wxyz`` the drawn initial attitude ``Exp(e) R0_true`` and
        ``sensors.initial_attitude_sigma_deg`` its sigma.

    Raises:
        ConfigError: unknown scenario, non-positive duration, incompatible rates.
    """
    spec_scenario = get_scenario(scenario)
    if not duration_s > 0.0:
        raise ConfigError(f"duration must be > 0 s, got {duration_s}", field="duration")
    if not initial_attitude_sigma_deg >= 0.0:
        raise ConfigError(
            f"must be >= 0 deg, got {initial_attitude_sigma_deg}",
            field="initial_attitude_sigma_deg",
        )
    sensors = SensorSpec() if sensors is None else sensors
    streams = np.random.SeedSequence(seed).spawn(5)
    if errors is None:
        errors = draw_errors(sensors, np.random.default_rng(streams[0]), focal_error_ppm)
    offsets = {
        "camera_time_offset_ms": camera_time_offset_ms,
        "secondary_time_offset_ms": secondary_time_offset_ms,
    }
    errors = dataclasses.replace(errors, **{k: v for k, v in offsets.items() if v is not None})
    tau_c, tau_h = errors.camera_time_offset_ms * 1e-3, errors.secondary_time_offset_ms * 1e-3

    p_hz, s_hz = sensors.primary.rate_hz, sensors.secondary.rate_hz
    base_hz = max(p_hz, s_hz)
    r_p, r_s = _ratio(base_hz, p_hz, "primary.rate_hz"), _ratio(base_hz, s_hz, "secondary.rate_hz")
    n_p = max(2, round(duration_s * p_hz))
    n_base = n_p * r_p
    n_s = n_base // r_s

    ypr = spec_scenario.initial_ypr_deg if initial_ypr_deg is None else initial_ypr_deg
    R_nb0 = matrix_from_ypr(np.asarray(ypr, dtype=float) * DEG)
    omega_ie_n = earth_rate_n(sensors.latitude_deg * DEG)
    bar = Progress("simulating truth", total=n_base) if progress else contextlib.nullcontext()
    with bar:
        truth = integrate_truth(
            spec_scenario.profile,
            R_nb0,
            omega_ie_n,
            base_hz,
            n_base,
            on_chunk=bar.advance if progress else None,
        )
    R_p = truth.R_nb[::r_p]
    omega_p = truth.omega_b_radps if r_p == 1 else inertial_rates(R_p, omega_ie_n, 1.0 / p_hz)
    R_s = truth.R_nb[::r_s]
    omega_s = truth.omega_b_radps if r_s == 1 else inertial_rates(R_s, omega_ie_n, 1.0 / s_hz)
    t_p = np.arange(n_p) / p_hz
    t_sec = np.arange(n_s) / s_hz

    omega_meas_b, b_g_radps = primary_measurements(
        _written_rates(omega_p, R_p, t_p, spec_scenario.profile, omega_ie_n, sensors.primary),
        sensors.primary,
        errors,
        np.random.default_rng(streams[1]),
        noise_free=noise_free,
    )
    omega_meas_h = secondary_measurements(
        _written_rates(omega_s, R_s, t_sec, spec_scenario.profile, omega_ie_n, sensors.secondary)
        @ sensors.secondary_axis_b,
        sensors.secondary,
        errors,
        np.random.default_rng(streams[2]),
        noise_free=noise_free,
    )

    camera = None
    if images:
        camera = _render(
            spec_scenario.camera_effects(n_p / p_hz),
            t_p[frame_indices(n_p, p_hz, sensors.camera.rate_hz)],
            tau_c,
            rotation_interpolator(np.arange(n_p + 1) / p_hz, R_p),
            noise_free_spec(sensors) if noise_free else sensors,
            errors,
            int(streams[3].generate_state(1)[0]),
            panorama,
            noise_free,
            stream_images,
        )

    given = _initial_attitude(
        R_nb0, initial_attitude_sigma_deg, np.random.default_rng(streams[4]), sensors
    )
    return Log(
        sensors=given,
        primary=PrimaryGyro(t_s=_stamps(t_p, sensors.primary), omega_b_radps=omega_meas_b),
        secondary=_secondary(_stamps(t_sec, sensors.secondary) + tau_h, omega_meas_h),
        camera=camera,
        truth=Truth(
            t_s=t_p, R_nb=R_p[:-1], omega_b_radps=omega_p, errors=errors, b_g_radps=b_g_radps
        ),
        source=f"simulated:{scenario}:seed={seed}",
    )


def _written_rates(omega_hold, R_nb, t_s, profile, omega_ie_n, spec: GyroSpec) -> np.ndarray:
    """True rates as the writer's sample convention stamps them (module docstring), (N, 3)."""
    if spec.sample_convention != "instant":
        return omega_hold
    R = R_nb[: len(t_s)]
    return profile.rate(t_s) + np.einsum("nji,j->ni", R, omega_ie_n)


def _secondary(t_s: np.ndarray, omega_h: np.ndarray) -> SecondaryGyro:
    keep = t_s >= 0.0
    return SecondaryGyro(t_s=t_s[keep], omega_h_radps=omega_h[keep])


def _stamps(t_s: np.ndarray, spec: GyroSpec) -> np.ndarray:
    """Stamps of samples over ``[t_k, t_k + dt)``: the interval end for ``previous``."""
    return t_s + 1.0 / spec.rate_hz if spec.sample_convention == "previous" else t_s


def _initial_attitude(
    R_nb0: np.ndarray, sigma_deg: float, rng: np.random.Generator, sensors: SensorSpec
) -> SensorSpec:
    """``sensors`` stating ``R0_given = Exp(e) R0_true``, ``e ~ N(0, sigma^2 I)`` (NED), and
    ``sigma``; with ``sigma = 0`` the true attitude and the spec's own sigma."""
    if sigma_deg == 0.0:
        return dataclasses.replace(sensors, initial_q_nb_wxyz=quat_wxyz_from_matrix(R_nb0))
    e_n = sigma_deg * DEG * rng.standard_normal(3)
    return dataclasses.replace(
        sensors,
        initial_q_nb_wxyz=quat_wxyz_from_matrix(so3.exp(e_n) @ R_nb0),
        initial_attitude_sigma_deg=float(sigma_deg),
    )


def _render(
    effects, t_frames_s, tau_c, attitude_at, sensors, errors, seed, panorama, noise_free, lazy
):
    """Camera frames from :func:`diacube.sim.camera.render_camera` (imported on demand),
    exposed at ``t_frames_s`` and stamped ``tau_c`` later; the frames a negative ``tau_c``
    would stamp before 0 (a prefix: the times increase) are dropped unrendered."""
    from diacube.sim.camera import render_camera

    kwargs = {"image_noise_dn": 0.0} if noise_free else {}
    focal_error = errors.focal_error_ppm * PPM
    frames = render_camera(
        t_frames_s, attitude_at, sensors, focal_error, effects, seed, panorama, lazy=True, **kwargs
    )
    first = int(np.count_nonzero(frames.t_s + tau_c < 0.0))
    data = frames.data[first:]
    return dataclasses.replace(
        frames,
        t_s=frames.t_s[first:] + tau_c,
        data=data if lazy else tuple(data),
        format=frames.format[first:],
    )
