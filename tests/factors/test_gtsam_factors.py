"""The GTSAM CustomFactors of diacube: Jacobians, and the nonlinear graph as an oracle of the
batch smoother (docs/gtsam_factors.md)."""

import re
from pathlib import Path

import gtsam
import numpy as np
import pytest
from gtsam.utils.numerical_derivative import numericalDerivative11

from diacube.errors import ConfigError
from diacube.factors import GtsamGraphConfig, gtsam_graph, gtsam_segment, segment_states
from diacube.factors.gtsam_builder import DenseMarginals
from diacube.factors.gtsam_factors import (
    GyroInterval,
    PrimaryKeys,
    SecondaryKeys,
    delta_factor,
    epsilon_factor,
    gyro_delta_factor,
    gyro_factor,
)
from diacube.factors.gyro import preintegrate
from diacube.frames import default_R_bc
from diacube.graph.config import SmootherConfig
from diacube.graph.run import run_batch
from diacube.noise import ProcessNoise
from diacube.sim.simulate import simulate_log
from diacube.testing import truth_fed_rotations
from diacube.units import DEG, DPRH

REPO = Path(__file__).resolve().parents[2]
JAC_REL_TOL = 1e-5
"""Analytic vs central-difference Jacobian, relative to the block's largest entry."""
JAC_FLOOR_REL = 1e-9
"""Floor of that scale, relative to the factor's largest entry (near identity a block can be
1e-16 of the others, below the central difference's round-off)."""
STEP_ROT_RAD = 1e-6
"""Central-difference step of an attitude, rad."""
STEP_VECTOR = 1.0
"""Central-difference step of a vector key, key units (ppm, deg/h, urad)."""
AGREE_SIGMA = 0.01
"""LM estimate vs batch smoother, in batch 1-sigma per component."""
COV_REL_TOL = 0.01
"""Marginal covariances: every generalised eigenvalue of (P_gtsam, P_batch) within 1 +- this."""
DENSE_REL_TOL = 1e-6
"""gtsam.Marginals vs DenseMarginals where both work, relative to the largest variance."""
SEGMENT_S = 60.0
"""Oracle log length, s."""

R_, B_, S_, M_, H_, D_, F_ = (gtsam.symbol(c, 0) for c in "RbsmhdF")
R1_ = gtsam.symbol("R", 1)


def _lm_params() -> gtsam.LevenbergMarquardtParams:
    params = gtsam.LevenbergMarquardtParams()
    params.setLinearSolverType("MULTIFRONTAL_QR")
    params.setRelativeErrorTol(1e-10)
    params.setAbsoluteErrorTol(1e-10)
    return params


def _assert_jacobians(factor: gtsam.CustomFactor, values: gtsam.Values) -> None:
    """Whitened blocks of ``factor.linearize`` vs numerical derivatives of ``whitenedError``."""
    A, _ = factor.linearize(values).jacobian()
    col = 0
    for key in factor.keys():  # noqa: SIM118 (gtsam.KeyVector)
        is_rot = gtsam.Symbol(key).chr() == ord("R")
        x0 = values.atRot3(key) if is_rot else np.asarray(values.atVector(key))

        def h(x, key=key):
            v = gtsam.Values(values)
            v.update(key, x)
            return factor.whitenedError(v)

        N = numericalDerivative11(h, x0, STEP_ROT_RAD if is_rot else STEP_VECTOR)
        block = A[:, col : col + N.shape[1]]
        scale = max(np.abs(N).max(), JAC_FLOOR_REL * np.abs(A).max())
        np.testing.assert_allclose(
            block, N, rtol=0, atol=JAC_REL_TOL * scale, err_msg=gtsam.DefaultKeyFormatter(key)
        )
        col += N.shape[1]
    assert col == A.shape[1]


def _interval(rng, size: float) -> GyroInterval:
    """Random primary samples over 0.1 s (rates ~ size rad/s), preintegrated off zero."""
    L = 20
    omega = size * rng.standard_normal((1, L, 3))
    dt = np.full((1, L), 0.005)
    p_pre = np.concatenate([3e-3 * rng.standard_normal(3), 1e-3 * rng.standard_normal(6)])
    b_pre = 5e-5 * rng.standard_normal(3)
    axis = np.ones(3) / np.sqrt(3.0)
    pre = preintegrate(omega, dt, p_pre, b_pre[None], 0.2 * DPRH, axis)
    W = (omega * dt[..., None]).sum(axis=1)[0]
    H = float(axis @ W) + 1e-6 * rng.standard_normal()
    return GyroInterval(pre, p_pre, b_pre, W, H, 7.292115e-5 * np.array([0.7, 0.0, -0.7]))


def _values(rng, interval: GyroInterval, size: float) -> gtsam.Values:
    """Attitudes near the preintegrated motion (or near identity) and random errors."""
    v = gtsam.Values()
    R_k = gtsam.Rot3.Expmap(rng.standard_normal(3) * (1.0 if size > 1e-3 else 1e-7))
    R_k1 = (
        gtsam.Rot3(interval.earth_rotation().T @ R_k.matrix() @ interval.pre.dR[0])
        .compose(gtsam.Rot3.Expmap(max(size, 1e-7) * 0.1 * rng.standard_normal(3)))
    )  # fmt: skip
    v.insert(R_, R_k)
    v.insert(R1_, R_k1)
    v.insert(S_, 5000.0 * rng.standard_normal(3))
    v.insert(B_, 20.0 * rng.standard_normal(3))
    v.insert(M_, 1000.0 * rng.standard_normal(6))
    v.insert(H_, 10.0 * rng.standard_normal(1))
    v.insert(D_, 0.01 * rng.standard_normal(1))
    v.insert(F_, 1e4 * rng.standard_normal(1))
    return v


NOISE = (np.ones(3) / np.sqrt(3.0), 0.2 * DPRH, 0.002 * DPRH)
"""Secondary axis and ARWs (primary, secondary) of the delta factor tests."""


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("size", [1e-7, 0.5])
@pytest.mark.parametrize("with_m", [False, True])
def test_gyro_factor_jacobians(seed, size, with_m):
    rng = np.random.default_rng(seed)
    interval = _interval(rng, size)
    keys = PrimaryKeys(S_, B_, M_ if with_m else None)
    _assert_jacobians(gyro_factor(R_, R1_, keys, interval), _values(rng, interval, size))


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("size", [1e-7, 0.5])
def test_delta_and_gyro_delta_factor_jacobians(seed, size):
    rng = np.random.default_rng(seed)
    interval = _interval(rng, size)
    values = _values(rng, interval, size)
    pk, sk = PrimaryKeys(S_, B_, M_), SecondaryKeys(H_, D_)
    _assert_jacobians(delta_factor(pk, sk, interval, *NOISE), values)
    _assert_jacobians(gyro_delta_factor(R_, R1_, pk, sk, interval, *NOISE), values)
    held = SecondaryKeys(None, D_)  # s_h held at zero: its key is absent from the factor
    factor = gyro_delta_factor(R_, R1_, PrimaryKeys(S_, B_), held, interval, *NOISE)
    assert list(factor.keys()) == [R_, R1_, S_, B_, D_]
    _assert_jacobians(factor, values)


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("size", [1e-7, 0.3])
def test_epsilon_factor_jacobians(seed, size):
    rng = np.random.default_rng(seed)
    R_bc = default_R_bc()
    theta = size * rng.standard_normal(3)
    cov = np.diag([1e-8, 1e-8, 9e-8])
    v = gtsam.Values()
    R_i = gtsam.Rot3.Expmap(rng.standard_normal(3) * (1.0 if size > 1e-3 else 1e-7))
    R_j = gtsam.Rot3(R_i.matrix() @ R_bc @ gtsam.Rot3.Expmap(theta).matrix() @ R_bc.T)
    v.insert(R_, R_i)
    v.insert(R1_, R_j.compose(gtsam.Rot3.Expmap(1e-3 * rng.standard_normal(3))))
    v.insert(F_, 1e4 * rng.standard_normal(1))
    _assert_jacobians(epsilon_factor(R_, R1_, F_, theta, cov, R_bc), v)
    _assert_jacobians(epsilon_factor(R_, R1_, None, theta, cov, R_bc), v)


def test_epsilon_factor_robust_loss_and_bad_name():
    R_bc = default_R_bc()
    theta, cov = np.array([0.1, -0.05, 0.02]), np.diag([1e-8, 1e-8, 9e-8])
    v = gtsam.Values()
    v.insert(R_, gtsam.Rot3())
    v.insert(R1_, gtsam.Rot3(R_bc @ gtsam.Rot3.Expmap(theta).matrix() @ R_bc.T))
    v.insert(F_, np.array([0.0]))
    plain = epsilon_factor(R_, R1_, F_, theta, cov, R_bc)
    huber = epsilon_factor(R_, R1_, F_, theta, cov, R_bc, "huber", 3.0)
    assert plain.error(v) == pytest.approx(0.0, abs=1e-12)
    v.update(R1_, v.atRot3(R1_).compose(gtsam.Rot3.Expmap(np.array([1e-3, 0.0, 0.0]))))
    e = np.linalg.norm(plain.whitenedError(v))
    assert e > 3.0
    assert huber.error(v) == pytest.approx(3.0 * e - 4.5, rel=1e-9)  # Huber: k e - k^2 / 2
    with pytest.raises(ConfigError, match="robust_loss"):
        epsilon_factor(R_, R1_, F_, theta, cov, R_bc, "tukey")


@pytest.fixture(scope="module")
def survey():
    # no camera latency: the GTSAM factors have no time offset (the oracle needs data of
    # its model; with the seed's drawn 16 ms both solvers ignore it and part by 0.14 sigma)
    log = simulate_log(
        "survey", SEGMENT_S, 3, images=False, progress=False, camera_time_offset_ms=0.0
    )
    return log, truth_fed_rotations(log, 3)


def _z(a, b, P):
    """Largest |a - b| per component in sigmas of the diagonal of P."""
    d = np.reshape(np.asarray(a) - np.asarray(b), (len(a), -1))
    sig = np.sqrt(np.reshape(P, (len(a), d.shape[1], d.shape[1])).diagonal(axis1=1, axis2=2))
    return float(np.abs(d / sig).max())


def _cov_gap(P_g, P_b):
    """Largest |lambda - 1| over the generalised eigenvalues of (P_g, P_b), all keyframes."""
    P_g = np.reshape(P_g, (len(P_g), -1))
    n = round(np.sqrt(P_g.shape[1]))
    P_g, P_b = P_g.reshape(-1, n, n), np.reshape(P_b, (-1, n, n))
    Li = np.linalg.inv(np.linalg.cholesky(P_b))
    lam = np.linalg.eigvalsh(Li @ P_g @ np.swapaxes(Li, 1, 2))
    return float(np.abs(lam - 1.0).max())


@pytest.mark.slow
def test_levenberg_marquardt_over_gtsam_graph_equals_batch_smoother(survey):
    """Oracle of the fast path: same model, independent linearisation and solver.

    The batch smoother's default config without the camera time offset (not among the GTSAM
    factors); its constants blocks (10 s, linked at 1e-5 prior sigma) against one key per
    constant here, and its IRLS Huber against GTSAM's Huber M-estimator, change nothing at
    these tolerances.
    """
    log, rot = survey
    batch = run_batch(log, rot, SmootherConfig(estimate_camera_time_offset=False)).keyframes
    seg = gtsam_segment(log, rot, GtsamGraphConfig())
    assert np.array_equal(seg.t_kf_s, batch.t_s)
    assert seg.camera_used == len(rot) and not seg.camera_rejected
    est = gtsam.LevenbergMarquardtOptimizer(seg.graph, seg.values, _lm_params()).optimize()
    assert seg.graph.error(est) < 0.2 * seg.graph.error(seg.values)
    g = segment_states(seg, est, DenseMarginals(seg.graph, est))
    n = seg.K - 1  # the last keyframe starts no interval: no drift key
    d_att = np.array([gtsam.Rot3.Logmap(gtsam.Rot3(a).between(gtsam.Rot3(b)))
                      for a, b in zip(batch.R_nb, g.R_nb, strict=True)])  # fmt: skip
    assert _z(d_att, np.zeros_like(d_att), batch.P_att_rad2) < AGREE_SIGMA
    assert _z(g.b_g_radps[:n], batch.b_g_radps[:n], batch.P_bg[:n]) < AGREE_SIGMA
    assert _z(g.s[:1], batch.s[:1], batch.P_s[:1]) < AGREE_SIGMA
    for x, var in (("s_h", "var_s_h"), ("b_h_radps", "var_b_h"), ("f_e", "var_f_e")):
        assert _z(getattr(g, x)[:1], getattr(batch, x)[:1], getattr(batch, var)[:1]) < AGREE_SIGMA
    assert _cov_gap(g.P_att_rad2, batch.P_att_rad2) < COV_REL_TOL
    assert _cov_gap(g.P_bg[:n], batch.P_bg[:n]) < COV_REL_TOL
    assert _cov_gap(g.P_s[:1], batch.P_s[:1]) < COV_REL_TOL
    for var in ("var_s_h", "var_b_h", "var_f_e"):
        assert _cov_gap(getattr(g, var)[:1], getattr(batch, var)[:1]) < COV_REL_TOL


WANDERING_DRIFT = ProcessNoise(drift_rw_dph_per_rth=4.0)
"""A drift random walk (deg/h/sqrt(h)): the default data sheet's drifts are constant, whose
keyframe links (1e-6 of the drift prior) are as stiff to Cholesky as the secondary."""


def test_gtsam_marginals_cholesky_fails_on_the_secondary_gyro_graph():
    """Why the oracle uses :class:`DenseMarginals`: GTSAM's Cholesky sees the graph as
    indeterminate (docs/gtsam_factors.md); without the secondary, and with a wandering
    drift, it does not."""
    log = simulate_log("survey", 5.0, 0, images=False, progress=False)
    rot = truth_fed_rotations(log, 0)
    for config in (GtsamGraphConfig(), GtsamGraphConfig(noise=WANDERING_DRIFT)):
        graph, values = gtsam_graph(log, rot, config)
        with pytest.raises(RuntimeError, match="Indeterminate"):
            gtsam.Marginals(graph, values)
    no_h = simulate_log("survey", 5.0, 0, images=False, progress=False)
    object.__setattr__(no_h, "secondary", None)
    config = GtsamGraphConfig(noise=WANDERING_DRIFT)
    with pytest.warns(UserWarning, match="no secondary gyro"):
        graph, values = gtsam_graph(no_h, truth_fed_rotations(no_h, 0), config)
    P = gtsam.Marginals(graph, values).marginalCovariance(gtsam.symbol("s", 0))
    P_dense = DenseMarginals(graph, values).marginalCovariance(gtsam.symbol("s", 0))
    np.testing.assert_allclose(P, P_dense, rtol=0, atol=DENSE_REL_TOL * np.abs(P).max())


def test_segment_counts_unusable_camera_measurements():
    log = simulate_log("survey", 5.0, 0, images=False, progress=False)
    rot = truth_fed_rotations(log, 0)
    accepted = np.ones(len(rot), dtype=bool)
    accepted[:3] = False
    reason = ("low_confidence",) * 3 + rot.reason[3:]
    t_test = rot.t_test_s.copy()
    t_test[-1] = 99.0
    object.__setattr__(rot, "accepted", accepted)
    object.__setattr__(rot, "reason", reason)
    object.__setattr__(rot, "t_test_s", t_test)
    seg = gtsam_segment(log, rot, GtsamGraphConfig())
    assert seg.camera_rejected == {"low_confidence": 3, "outside_primary_span": 1}
    assert seg.camera_used == len(rot) - 4
    n_eps = sum(seg.graph.at(i).dim() == 3 and len(seg.graph.at(i).keys()) == 3
                for i in range(seg.graph.size()))  # fmt: skip
    assert n_eps == len(rot) - 4


def _doc_example() -> str:
    text = (REPO / "docs" / "gtsam_factors.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.DOTALL)
    assert len(blocks) == 1, "docs/gtsam_factors.md: exactly one python example"
    return blocks[0]


def test_docs_example_runs_and_the_users_factor_acts():
    """The example of docs/gtsam_factors.md, executed as written."""
    scope: dict = {}
    exec(compile(_doc_example(), "docs/gtsam_factors.md", "exec"), scope)  # noqa: S102 (our doc)
    sigma_before, sigma_after = scope["sigma_before_deg"], scope["sigma_after_deg"]
    fix_sigma_deg = scope["STAR_TRACKER_SIGMA_DEG"]
    assert sigma_after.max() <= fix_sigma_deg * 1.001
    assert sigma_before.max() > 10 * fix_sigma_deg
    err_deg = np.degrees(np.linalg.norm(scope["error_last_rad"]))
    assert err_deg < 3 * fix_sigma_deg * np.sqrt(3) + 1e-3 * DEG
