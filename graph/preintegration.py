"""Preintegrations of the incremental smoothers, kept per interval (docs/design.md §5).

The iSAM2 and fixed-lag smoothers linearise a gyro factor again whenever one of its keys
moved; its preintegration is reused while the point it was done at (``p`` and the drift)
is within its tolerance (prior sigmas) of the new one (the gyro factor's
first-order correction covers the difference), else it is done again and stored. The store
holds the intervals from the first not released (:meth:`PreintegrationCache.release`, the
fixed-lag window's past) to the last preintegrated (:mod:`diacube.graph.sliding`).
"""

import numpy as np

from diacube.factors.gyro import N_PRIMARY_PARAMS, Preintegrated
from diacube.graph.batch import REPREINTEGRATE_SIGMA
from diacube.graph.layout import DRIFT
from diacube.graph.problem import Problem
from diacube.graph.sliding import SlidingRows


class PreintegrationCache:
    """The preintegration of each interval of a problem held and the point it was done at."""

    def __init__(self, problem: Problem, tolerance: float = REPREINTEGRATE_SIGMA):
        self.problem = problem
        self.tolerance = tolerance
        self.store = {
            "dR": SlidingRows((3, 3)),
            "J_b": SlidingRows((3, 3)),
            "J_p": SlidingRows((3, N_PRIMARY_PARAMS)),
            "cov": SlidingRows((3, 3)),
            "cross_h": SlidingRows((3,)),
            "dT": SlidingRows(),
        }
        self.p = SlidingRows((N_PRIMARY_PARAMS,), np.nan)
        self.b = SlidingRows((3,), np.nan)

    def _rows(self) -> list[SlidingRows]:
        return [*self.store.values(), self.p, self.b]

    def release(self, k: int) -> None:
        """Drop the intervals before ``k`` (not asked for again)."""
        for rows in self._rows():
            rows.release(k)

    def get(
        self, ks: np.ndarray, p: np.ndarray, b: np.ndarray
    ) -> tuple[Preintegrated, np.ndarray, np.ndarray]:
        """Preintegration of consecutive intervals ``ks`` for linearisation at ``p`` (9,)
        and drifts ``b`` (n, 3): the stored one of each interval while its point is within
        ``tolerance`` prior sigmas (default the batch smoother's
        :data:`diacube.graph.batch.REPREINTEGRATE_SIGMA`; the fixed-lag window's
        :data:`diacube.graph.fixed_lag.WINDOW_REPREINTEGRATE_SIGMA`), else preintegrated
        again at ``(p, b)``.

        Returns:
            The preintegration and the points it was done at, (n, 9) and (n, 3).
        """
        pb = self.problem
        for rows in self._rows():
            rows.extend(int(ks[-1]) + 1)
        act = pb.layout.p_active
        sc, sb = pb.scale_c[act], pb.scale_x[DRIFT]
        near_p = np.abs(self.p[ks][:, act] - p[act]) / sc <= self.tolerance
        near_b = np.abs(self.b[ks] - b) / sb <= self.tolerance
        idx = np.flatnonzero(~(near_p.all(axis=1) & near_b.all(axis=1)))
        for sub in np.split(idx, np.flatnonzero(np.diff(idx) != 1) + 1) if len(idx) else []:
            self.preintegrate(int(ks[sub[0]]), int(ks[sub[-1]]) + 1, p, b[sub])
        pre = Preintegrated(**{name: store[ks] for name, store in self.store.items()})
        return pre, self.p[ks], self.b[ks]

    def preintegrate(self, k0: int, k1: int, p: np.ndarray, b: np.ndarray) -> Preintegrated:
        """Preintegrate intervals ``k0..k1-1`` at ``p`` (9,), ``b`` (n, 3) and store it."""
        fresh = self.problem.preintegrate(k0, k1, p, b)
        for rows in self._rows():
            rows.extend(k1)
        for name, store in self.store.items():
            store[k0:k1] = getattr(fresh, name)
        self.p[k0:k1] = p
        self.b[k0:k1] = b
        return fresh
