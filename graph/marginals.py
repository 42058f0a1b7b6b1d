"""Marginal covariances of every variable of a Gaussian Bayes tree, in one top-down pass.

Each clique holds the whitened conditional ``R x_F + S x_S = d + e``, ``e ~ N(0, I)``, of
its frontal variables ``F`` given its separator ``S`` (QR elimination, docs/design.md §5).
Given the joint covariance ``Sigma_SS`` of the separator (a subset of the parent clique's
frontal and separator variables), with ``A = R^-1 S``:

    Sigma_FF = R^-1 R^-T + A Sigma_SS A^T,    Sigma_FS = -A Sigma_SS,

so visiting the cliques parents first (reverse elimination order) gives every marginal;
only the cliques on the paths from the wanted keys to the root are visited.
A clique's joint covariance over ``F + S`` is kept only until its last child has read it,
so memory is bounded by the tree's width, not the number of variables (GTSAM's
``marginalFactor`` caches a separator marginal in every clique it passes, a few kB each).
"""

import gtsam
import numpy as np
from scipy.linalg.lapack import dtrtri

from diacube.graph.layout import STATE_DIM


def _whitened(conditional: gtsam.GaussianConditional) -> tuple[np.ndarray, np.ndarray]:
    """``(R, S)`` of ``conditional`` with its noise model applied (unit sigmas after QR)."""
    R, S = np.array(conditional.R()), np.array(conditional.S())
    model = conditional.get_model()
    if model is not None:
        sigmas = np.asarray(model.sigmas(), dtype=float)
        R, S = R / sigmas[:, None], S / sigmas[:, None]
    return R, S


def tree_marginals(
    bayes_tree: gtsam.GaussianBayesTree,
    ordering: gtsam.Ordering,
    dims: dict[int, int],
    wanted: set[int],
) -> dict[int, np.ndarray]:
    """Marginal covariance of each key of ``wanted`` (module doc).

    Args:
        bayes_tree: the tree eliminated with ``ordering``.
        ordering: the elimination ordering (children's frontals come before their parent's).
        dims: dimension of every key of the tree.
        wanted: keys whose marginal covariance is returned.

    Returns:
        ``{key: (d, d) covariance}`` for the keys of ``wanted``.
    """
    needed: set[int] = set()  # first frontal key of each clique on a path to a wanted key
    for key in wanted:
        clique = bayes_tree[key]
        while clique is not None:
            first = clique.conditional().firstFrontalKey()
            if first in needed:
                break
            needed.add(first)
            clique = clique.parent()
    order = [ordering.at(i) for i in range(ordering.size())]
    cliques = []
    seen: set[int] = set()
    for key in reversed(order):
        clique = bayes_tree[key]
        first = clique.conditional().firstFrontalKey()
        if first in needed and first not in seen:
            seen.add(first)
            cliques.append(clique)
    parents = []
    children: dict[int, int] = {}
    for clique in cliques:
        parent = clique.parent()
        p = None if parent is None else parent.conditional().firstFrontalKey()
        parents.append(p)
        if p is not None:
            children[p] = children.get(p, 0) + 1
    joints: dict[int, tuple[dict[int, int], np.ndarray]] = {}
    out: dict[int, np.ndarray] = {}
    for clique, p in zip(cliques, parents, strict=True):
        cond = clique.conditional()
        keys = list(cond.keys())
        R, S = _whitened(cond)
        frontal_dim = R.shape[0]
        offsets, at, n_f = {}, 0, 0
        for key in keys:
            offsets[key] = at
            at += dims[key]
            n_f += at <= frontal_dim
        Rinv, _ = dtrtri(R)  # R is upper triangular
        joint = np.empty((at, at))
        joint[:frontal_dim, :frontal_dim] = Rinv @ Rinv.T
        if p is not None:
            p_offsets, p_joint = joints[p]
            idx = np.concatenate(
                [np.arange(p_offsets[k], p_offsets[k] + dims[k]) for k in keys[n_f:]]
            )
            sigma_ss = p_joint.take(idx, axis=0).take(idx, axis=1)
            A = Rinv @ S
            sigma_fs = -A @ sigma_ss
            joint[:frontal_dim, :frontal_dim] -= sigma_fs @ A.T
            joint[:frontal_dim, frontal_dim:] = sigma_fs
            joint[frontal_dim:, :frontal_dim] = sigma_fs.T
            joint[frontal_dim:, frontal_dim:] = sigma_ss
            children[p] -= 1
            if children[p] == 0:
                del joints[p]
        first = keys[0]
        if children.get(first, 0):
            joints[first] = (offsets, joint)
        for key in keys[:n_f]:
            if key in wanted:
                o = offsets[key]
                out[key] = joint[o : o + dims[key], o : o + dims[key]].copy()
    return out


def _ordering(keys: list[int]) -> gtsam.Ordering:
    out = gtsam.Ordering()
    for key in keys:
        out.push_back(key)
    return out


def marginal_factor(graph: gtsam.GaussianFactorGraph, eliminate: list[int], keep: list[int]):
    """``graph``'s marginal on ``keep`` as one ``JacobianFactor`` (a Schur complement):
    ``eliminate`` (the other keys) eliminated by multifrontal QR in a COLAMD ordering."""
    _, remaining = graph.eliminatePartialMultifrontal(eliminate, gtsam.EliminateQR)
    return gtsam.JacobianFactor(remaining, _ordering(keep))


class KeyDims(dict):
    """Dimension of the graph keys ``tree_marginals`` asks for (``dims``), filled as asked
    (a state key: ``STATE_DIM``, a constants key: ``n_c``), so it never lists the whole
    log's keys."""

    def __init__(self, n_c: int):
        super().__init__()
        self.n_c = n_c

    def __missing__(self, key: int) -> int:
        dim = STATE_DIM if gtsam.Symbol(key).chr() == ord("x") else self.n_c
        self[key] = dim
        return dim
