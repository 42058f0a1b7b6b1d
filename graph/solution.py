"""The solution of a smoothing problem at the keyframes, what every graph solver returns."""

from dataclasses import dataclass

import numpy as np

from diacube.graph.layout import STATE_DIM
from diacube.logs.spill import evict


@dataclass(frozen=True, eq=False)
class Solution:
    """Estimate at the keyframes.

    Attributes:
        R_nb: attitudes (K, 3, 3).
        X: states ``[dtheta, b_g]`` (K, 6), dtheta about ``R_nb`` (zero for batch).
        P: covariances of x_k (K, 6, 6).
        c: constants (n_c,) per keyframe (K, n_c); P_c: (K, n_c, n_c).
        camera_weights: robust weights of the camera measurements at the solution.
        iterations: Gauss-Newton iterations (batch).
        causal: the causal (filtered) solution, for the incremental smoothers.
        rejected_outside_window: camera measurements whose reference left the window.
    """

    R_nb: np.ndarray
    X: np.ndarray
    P: np.ndarray
    c: np.ndarray
    P_c: np.ndarray
    camera_weights: np.ndarray
    iterations: int = 0
    causal: "Solution | None" = None
    rejected_outside_window: int = 0

    def drop_pages(self) -> None:
        """Drop the resident pages of the arrays a long log keeps in unlinked files
        (:func:`diacube.logs.spill.evict`; read back when next touched, docs/design.md §9)."""
        for array in (self.R_nb, self.X, self.P, self.c, self.P_c, self.camera_weights):
            evict(array)
        if self.causal is not None:
            self.causal.drop_pages()


class SolutionCollector:
    """Fills a :class:`Solution` keyframe by keyframe (incremental smoothers)."""

    def __init__(self, K: int, n_c: int):
        self.R = np.zeros((K, 3, 3))
        self.X = np.zeros((K, STATE_DIM))
        self.P = np.zeros((K, STATE_DIM, STATE_DIM))
        self.C = np.zeros((K, n_c))
        self.P_c = np.zeros((K, n_c, n_c))

    def put(self, k, R, x, P, c, P_c) -> None:
        self.R[k], self.X[k], self.P[k], self.C[k], self.P_c[k] = R, x, P, c, P_c

    def solution(self, weights) -> Solution:
        return Solution(self.R, self.X, self.P, self.C, self.P_c, weights)
