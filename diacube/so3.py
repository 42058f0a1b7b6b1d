"""SO(3) calculus, the one home of Exp, Log and the right Jacobians (docs/design.md §2-3).

``Exp(phi) = I + (sin t / t) K + ((1 - cos t) / t^2) K^2`` (Rodrigues), ``K = [phi]x``,
``t = |phi|``, ``K^2 = phi phi^T - t^2 I``. Right Jacobian (Forster et al. 2017, eq. 8):
``Exp(phi + dphi) ~ Exp(phi) Exp(Jr(phi) dphi)``,
``Jr(phi) = I - ((1 - cos t) / t^2) K + ((t - sin t) / t^3) K^2``; its inverse
``Jr^-1(phi) = I + K / 2 + (1 / t^2 - (1 + cos t) / (2 t sin t)) K^2``. Series near zero.

Batched functions take stacks (..., 3) / (..., 3, 3); the ``*_one`` functions take ONE vector
or matrix and work on Python floats, for hot loops over single rotations (a batched call costs
20-100 us of numpy overhead). A batched call on a single rotation goes through the ``*_one``
function, so a constraint written once for stacks is also cheap in a filter's per-measurement
loop. Unit quaternions are scalar-first ``[w, x, y, z]``.
"""

import math

import numpy as np
from scipy.spatial.transform import Rotation

SMALL_ANGLE_RAD = 1e-4
"""Below this angle the Jacobians use their Taylor series."""

_EYE3 = np.eye(3)


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix ``[v]x`` with ``skew(a) @ b == cross(a, b)``, (3,) -> (3, 3)."""
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def skew_batch(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices of vectors (..., 3) -> (..., 3, 3)."""
    v = np.asarray(v, dtype=float)
    out = np.zeros((*v.shape, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def _series(phi: np.ndarray):
    """``K``, ``K^2``, ``t^2`` and a mask of small angles for a stack (..., 3)."""
    phi = np.asarray(phi, dtype=float)
    t2 = np.einsum("...i,...i->...", phi, phi)
    K = skew_batch(phi)
    K2 = phi[..., :, None] * phi[..., None, :] - t2[..., None, None] * _EYE3
    return K, K2, t2, np.sqrt(t2) < SMALL_ANGLE_RAD


def _single(x: np.ndarray, core_ndim: int) -> bool:
    """Whether the stack ``x`` holds exactly one element (shape core or (1, *core))."""
    return x.ndim == core_ndim or (x.ndim == core_ndim + 1 and x.shape[0] == 1)


def _as_stack(one: np.ndarray, x: np.ndarray, core_ndim: int) -> np.ndarray:
    """The result ``one`` of a single element, shaped like a stack when ``x`` was one."""
    return one if x.ndim == core_ndim else one[None]


def exp_and_right_jacobian(phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(Exp(phi), Jr(phi))`` sharing ``[phi]x`` (module doc): (..., 3) -> 2 x (..., 3, 3)."""
    phi = np.asarray(phi, dtype=float)
    if _single(phi, 1):
        E, J = exp_and_right_jacobian_one(phi.reshape(3))
        return _as_stack(E, phi, 1), _as_stack(J, phi, 1)
    K, K2, t2, small = _series(phi)
    ts = np.where(small, 1.0, np.sqrt(t2))
    sin_t, cos_t = np.sin(ts), np.cos(ts)
    a = np.where(small, 1.0 - t2 / 6.0, sin_t / ts)[..., None, None]
    b = np.where(small, 0.5 - t2 / 24.0, (1.0 - cos_t) / (ts * ts))[..., None, None]
    c = np.where(small, 1.0 / 6.0 - t2 / 120.0, (ts - sin_t) / ts**3)[..., None, None]
    bK2 = b * K2
    return _EYE3 + a * K + bK2, _EYE3 - b * K + c * K2


def exp(phi: np.ndarray) -> np.ndarray:
    """``Exp(phi)``: rotation vector(s) (..., 3) to rotation matrix(es) (..., 3, 3)."""
    phi = np.asarray(phi, dtype=float)
    if _single(phi, 1):
        return _as_stack(exp_one(phi.reshape(3)), phi, 1)
    return Rotation.from_rotvec(phi.reshape(-1, 3)).as_matrix().reshape((*phi.shape[:-1], 3, 3))


def log(R: np.ndarray) -> np.ndarray:
    """``Log(R)``: rotation matrix(es) (..., 3, 3) to rotation vector(s) (..., 3), angle <= pi."""
    R = np.asarray(R, dtype=float)
    if _single(R, 2):
        return _as_stack(log_one(R.reshape(3, 3)), R, 2)
    return _log_stack(R)


def _log_stack(R: np.ndarray) -> np.ndarray:
    return Rotation.from_matrix(R.reshape(-1, 3, 3)).as_rotvec().reshape((*R.shape[:-2], 3))


def right_jacobian(phi: np.ndarray) -> np.ndarray:
    """``Jr(phi)`` (module doc): (..., 3) -> (..., 3, 3)."""
    return exp_and_right_jacobian(phi)[1]


def right_jacobian_inv(phi: np.ndarray) -> np.ndarray:
    """``Jr(phi)^-1`` (module doc): (..., 3) -> (..., 3, 3)."""
    phi = np.asarray(phi, dtype=float)
    if _single(phi, 1):
        return _as_stack(right_jacobian_inv_one(phi.reshape(3)), phi, 1)
    K, K2, t2, small = _series(phi)
    ts = np.where(small, 1.0, np.sqrt(t2))
    c = np.where(
        small,
        1.0 / 12.0 + t2 / 720.0,
        1.0 / ts**2 - (1.0 + np.cos(ts)) / (2.0 * ts * np.sin(ts)),
    )
    return _EYE3 + 0.5 * K + c[..., None, None] * K2


def exp_one(phi: np.ndarray) -> np.ndarray:
    """``Exp(phi)`` of ONE rotation vector (3,) by Rodrigues' formula, (3, 3)."""
    x, y, z = np.asarray(phi, dtype=float).tolist()
    t2 = x * x + y * y + z * z
    if t2 < 1e-8:
        a, b = 1.0 - t2 / 6.0, 0.5 - t2 / 24.0
    else:
        t = math.sqrt(t2)
        a, b = math.sin(t) / t, (1.0 - math.cos(t)) / t2
    # I + a K + b K^2 written out (K^2 = phi phi^T - t^2 I).
    bxy, bxz, byz = b * x * y, b * x * z, b * y * z
    return np.array(
        [
            [1.0 - b * (y * y + z * z), bxy - a * z, bxz + a * y],
            [bxy + a * z, 1.0 - b * (x * x + z * z), byz - a * x],
            [bxz - a * y, byz + a * x, 1.0 - b * (x * x + y * y)],
        ]
    )


def log_one(R: np.ndarray) -> np.ndarray:
    """``Log(R)`` of ONE rotation matrix, rad, (3,); angles near pi go through :func:`log`."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = np.asarray(R, dtype=float).tolist()
    cos_t = 0.5 * (r00 + r11 + r22 - 1.0)
    if cos_t < -0.99:
        return _log_stack(np.asarray(R, dtype=float))
    t = math.acos(min(1.0, cos_t))
    k = 0.5 * (1.0 + t * t / 6.0 if t < SMALL_ANGLE_RAD else t / math.sin(t))
    return np.array([k * (r21 - r12), k * (r02 - r20), k * (r10 - r01)])


def exp_and_right_jacobian_one(phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(Exp(phi), Jr(phi))`` of ONE rotation vector (3,), sharing ``[phi]x``."""
    K = skew(phi)
    t = math.sqrt(float(np.dot(phi, phi)))
    K2 = K @ K
    if t < SMALL_ANGLE_RAD:
        a, b, c = 1.0 - t * t / 6.0, 0.5 - t * t / 24.0, 1.0 / 6.0 - t * t / 120.0
    else:
        sin_t, cos_t = math.sin(t), math.cos(t)
        a, b, c = sin_t / t, (1.0 - cos_t) / t**2, (t - sin_t) / t**3
    return _EYE3 + a * K + b * K2, _EYE3 - b * K + c * K2


def right_jacobian_inv_one(phi: np.ndarray) -> np.ndarray:
    """``Jr^-1(phi)`` of ONE rotation vector (3,): ``Exp(phi + Jr^-1 d) = Exp(phi) Exp(d)``
    to first order."""
    K = skew(phi)
    t = math.sqrt(float(np.dot(phi, phi)))
    if t < SMALL_ANGLE_RAD:
        c = 1.0 / 12.0 + t**2 / 720.0
    else:
        c = 1.0 / t**2 - (1.0 + math.cos(t)) / (2.0 * t * math.sin(t))
    return _EYE3 + 0.5 * K + c * (K @ K)


def cumulative_products(G: np.ndarray) -> np.ndarray:
    """Inclusive prefix products ``P_k = G_0 G_1 ... G_k`` (Hillis-Steele scan, log2(K) passes).

    Args:
        G: matrices, (K, 3, 3).

    Returns:
        (K, 3, 3) prefix products.
    """
    P = np.array(G, dtype=float, copy=True)
    step = 1
    while step < len(P):
        P[step:] = P[:-step] @ P[step:]
        step *= 2
    return P


def quat_multiply(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product ``p (x) q`` of quaternions [w, x, y, z] (..., 4); ``R(p q) = R(p) R(q)``."""
    pw, px, py, pz = np.moveaxis(p, -1, 0)
    qw, qx, qy, qz = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ],
        axis=-1,
    )


def quat_exp(theta: np.ndarray) -> np.ndarray:
    """Rotation vector(s) (..., 3) to unit quaternion(s) [w, x, y, z]: ``[cos(a/2), sin(a/2) u]``."""
    angle = np.linalg.norm(theta, axis=-1, keepdims=True)
    half = 0.5 * angle
    # sin(a/2)/a -> 1/2 - a^2/48 as a -> 0
    k = np.where(
        angle > 1e-8, np.sin(half) / np.where(angle > 1e-8, angle, 1.0), 0.5 - angle**2 / 48
    )
    return np.concatenate([np.cos(half), k * theta], axis=-1)


def quat_log(q: np.ndarray) -> np.ndarray:
    """Unit quaternion(s) (..., 4) to rotation vector(s) (..., 3), angle in [0, pi]."""
    q = np.where(q[..., :1] < 0.0, -q, q)
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, q[..., :1])
    k = np.where(s > 1e-12, angle / np.where(s > 1e-12, s, 1.0), 2.0 / q[..., :1])
    return k * v
