"""Fixed-lag smoother: a bounded window solved in groups, the past as one Gaussian message
(docs/design.md §5).

The keyframes arrive in groups of ``Q = LEAVE_GROUP_FRACTION * fixed_lag_s`` seconds of
log. For each group the window (the keyframes still in it, the new ones and their constants
blocks) is solved by Gauss-Newton from a warm start: the previous estimates, dead reckoning
from the newest estimate for the new keyframes. Everything that left the window enters as
one linear factor ``m`` on the separator ``S`` (the keys of the window that factors of the
past touch): the Schur complement of the factors that left, computed like the forward
messages of the segment-wise batch smoother (:mod:`diacube.graph.segments`),

    m_new = marg_{S_new} (m + F_leaving),

``F_leaving`` the factors on a leaving key (:func:`diacube.graph.marginals.marginal_factor`).
Each variable has one linearisation point ``theta`` (graph units, attitude about a fixed
nominal ``R = R_nom Exp(dtheta)``) and the linear system is on the increments from it, as in
:mod:`diacube.graph.isam`. A Gauss-Newton pass eliminates the window (COLAMD, multifrontal
QR) and moves the estimate ``z = theta + delta``; a variable whose attitude (constants:
``p``, ``f_e``) left ``theta`` by more than its threshold (:data:`WINDOW_THRESHOLD` prior
sigmas, the constants ``CONSTANTS_THRESHOLD_RATIO`` times that;
:data:`diacube.graph.isam.FINAL_RELINEARIZE_THRESHOLD` for both in the last group) gets
``theta <- z``, and only the factors on such variables are linearised again (the others are
reused; a preintegration while within :data:`WINDOW_REPREINTEGRATE_SIGMA`), until nothing moves
(at most ``batch_max_iterations`` passes). So a keyframe is solved in about
``(fixed_lag_s + Q) / Q`` groups (two, ``Q = fixed_lag_s``) of one or two passes each, not
at every update.

Then the keyframes not used for ``fixed_lag_s`` leave: a keyframe is used by its own group
and, as a camera reference, by every measurement against it, so a reference stays while
measured against and the keyframes measured against it leave first (otherwise their
marginal joins them all into one dense clique: stare, one reference serves ~30 s), and the
window is the boolean mask :attr:`FixedLagWindow.in_window`; a constants block leaves with
its last keyframe. A keyframe stays more than ``fixed_lag_s`` and less than
``fixed_lag_s + Q`` after its last use; the last group reports every keyframe left. The past is marginalised only after the window
converged with it; the separator's keys keep their linearisation point from then on
(``frozen``), the one the message was computed at, so the message and the factors left on
them share one linearisation and the rotation about the Earth's spin axis keeps exactly its
prior information.

Outputs, from the last linear system of the group's solve (its Bayes tree,
:func:`diacube.graph.marginals.tree_marginals`): a keyframe's estimate and marginal
covariances when it leaves (lag-smoothed: data up to ``fixed_lag_s + Q`` after its last
use), and, as the causal solution, those of the group that added it (data up to ``Q``
after it). Camera factors are weighed by the robust loss at the current estimate, to first
order from their own rows (:meth:`diacube.graph.problem.Problem.camera_factors`), when they
are (re)linearised; the first ``robust_warmup_measurements`` get unit weight. Their ``f_e``
column, the states' rotation between the two images, is taken at the current estimate the
same way (``focal_at_shift``): a long-lived reference is frozen in the separator while its
estimate moves on by mrad, against a rotation of ~1e-4 rad on a stare, and at its
linearisation point the column claimed information on ``f_e`` the data do not carry
(docs/estimator_consistency.md §21). The latency regressor's drifts are the current
estimates. Camera measurements whose reference left the window are rejected and counted.
"""

import dataclasses

import gtsam
import numpy as np

from diacube import so3
from diacube.graph.isam import CONSTANTS_THRESHOLD_RATIO, FINAL_RELINEARIZE_THRESHOLD
from diacube.graph.keys import const_key, state_key
from diacube.graph.layout import ATT, DRIFT, STATE_DIM
from diacube.graph.marginals import KeyDims, marginal_factor, tree_marginals
from diacube.graph.preintegration import PreintegrationCache
from diacube.graph.problem import Problem
from diacube.graph.sliding import SlidingRows
from diacube.graph.solution import Solution, SolutionCollector

LEAVE_GROUP_FRACTION = 1.0
"""A group (solved together, leaving together) spans this fraction of the lag. 600 s,
40 s lag, seed 0, truth-fed, same runs: half the lag cost 1.24-1.53x batch per keyframe on
survey and 0.98-1.09x on stare, the whole lag 0.94-0.99x and 0.67-0.79x (each keyframe is
solved in two groups instead of three), and the end nearer batch (stare f_e 1.07 against
0.18 batch sigma from batch; from a 10 deg prior, 60 s, 20 s lag, seeds 0-1: f_e 0.51-0.75
against 0.17-0.36)."""
WINDOW_REPREINTEGRATE_SIGMA = 0.1
"""Prior sigmas of ``p`` and the drift: the window preintegrates an interval again only when
its linearisation point moved more than this since (the gyro factor's first-order correction
covers the rest; the batch smoother's 0.01 re-preintegrated most of the window at every
relinearisation). 600 s survey and stare, and the 10 deg prior cases: the ends identical to
three digits at 0.01, 0.1 and 1."""
WINDOW_THRESHOLD = 0.03
"""Prior sigmas: a group's Gauss-Newton passes relinearise the keyframes whose attitude moved
more than this, and the constants blocks whose ``p`` or ``f_e`` moved more than
``CONSTANTS_THRESHOLD_RATIO`` times this, until nothing does (the last group: both at
``FINAL_RELINEARIZE_THRESHOLD``). The constants enter nearly linearly
(:data:`diacube.graph.isam.CONSTANTS_THRESHOLD_RATIO`); at the attitude threshold they took
a third pass in most groups on stare (600 s: s swings 0.35 prior sigma and back), the end
as near batch (s 0.017 / 0.018, b_g 0.008 batch sigma)."""


class FixedLagWindow:
    """The window's variables, linear factors and message (module docstring).

    Graph units throughout (``Problem.scale_x``, ``Problem.scale_c``); ``theta_*`` are the
    linearisation points, ``z_*`` the current estimates, indexed by keyframe (6 per row) and
    constants block (n_c) but held only from the window's first keyframe (block, interval)
    to its newest (:class:`diacube.graph.sliding.SlidingRows`, like the preintegrations and
    the keyframes' last use), so they cost the window's span, not the log; the boolean
    masks are over the whole log (a byte per keyframe).
    """

    def __init__(self, problem: Problem):
        pb = self.problem = problem
        K, J, n_c = pb.K, pb.n_blocks, pb.layout.dim
        self.sx, self.sc = pb.scale_x, pb.scale_c
        self.t = pb.intervals.t_kf_s
        self.R_nom = SlidingRows((3, 3))
        self.theta_x, self.z_x = SlidingRows((STATE_DIM,)), SlidingRows((STATE_DIM,))
        self.theta_c, self.z_c = SlidingRows((n_c,)), SlidingRows((n_c,))
        self.frozen_x = np.zeros(K, dtype=bool)
        self.frozen_c = np.zeros(J, dtype=bool)
        self.in_window = np.zeros(K, dtype=bool)
        self.block_in = np.zeros(J, dtype=bool)
        self.last_use_s = SlidingRows()
        self.pre = PreintegrationCache(pb, WINDOW_REPREINTEGRATE_SIGMA)
        self.interval_in = np.zeros(max(K - 1, 0), dtype=bool)
        self.link_in = np.zeros(max(J - 1, 0), dtype=bool)
        self.gyro: dict[int, gtsam.JacobianFactor] = {}
        self.walk: dict[int, gtsam.JacobianFactor] = {}
        self.camera: dict[int, gtsam.JacobianFactor] = {}
        self.const_link: dict[int, gtsam.JacobianFactor] = {}
        self.prior: dict[str, gtsam.JacobianFactor] = {}
        self.cams = np.zeros(0, dtype=int)  # camera measurements in the window
        self.message: gtsam.JacobianFactor | None = None
        self.message_keys: set[int] = set()
        M = len(pb.camera.i)
        self.weights = np.ones(M)
        self.robust = np.zeros(M, dtype=bool)
        self.camera_added = 0
        self.rejected_outside_window = 0
        self.m_next = 0
        self.first = 0
        self.newest = 0
        self.reported = -1  # newest keyframe with a causal estimate
        lay = pb.layout
        cols = list(lay.p_active) + ([lay.f_e] if lay.focal else [])
        self.nonlinear_c = np.array(cols, dtype=int)
        self._extend(0)
        self.R_nom[0] = pb.R_prior
        self.in_window[0] = self.block_in[0] = True
        self._build_priors(("x", "c"))

    # -- storage ----------------------------------------------------------------------

    def _keyframe_rows(self) -> tuple[SlidingRows, ...]:
        return self.R_nom, self.theta_x, self.z_x, self.last_use_s

    def _extend(self, k1: int) -> None:
        """Rows for keyframes up to ``k1`` and their constants blocks."""
        k0 = self.last_use_s.hi
        for rows in self._keyframe_rows():
            rows.extend(k1 + 1)
        self.last_use_s[k0 : k1 + 1] = self.t[k0 : k1 + 1]
        for rows in (self.theta_c, self.z_c):
            rows.extend(int(self.problem.block[k1]) + 1)

    def _release(self) -> None:
        """Drop the rows before the window's first keyframe (and its interval and block)."""
        for rows in self._keyframe_rows():
            rows.release(self.first)
        self.pre.release(self.first)
        for rows in (self.theta_c, self.z_c):
            rows.release(int(self.problem.block[self.first]))

    # -- linearisation --------------------------------------------------------------

    def _lin(self, ks) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``R_nb``, ``x`` (SI) and ``Jr(dtheta)`` of keyframes ``ks`` at ``theta``."""
        x = self.theta_x[ks] * self.sx
        return self.R_nom[ks] @ so3.exp(x[..., ATT]), x, so3.right_jacobian(x[..., ATT])

    def _R_est(self, ks) -> np.ndarray:
        """Current attitude estimates ``R_nb`` of keyframes ``ks``."""
        return self.R_nom[ks] @ so3.exp(self.z_x[ks, ATT] * self.sx[ATT])

    def _build_priors(self, which) -> None:
        pb = self.problem
        if not which:
            return
        if "x" in which:
            R_0, x_0, Jr_0 = self._lin(0)
        else:  # keyframe 0 may have left: the constants prior does not depend on it
            R_0, x_0, Jr_0 = pb.R_prior, np.zeros(STATE_DIM), np.eye(3)
        f_x, f_c = pb.prior_factors(R_0, x_0, self.theta_c[0] * self.sc, Jr_0)
        for name, f in (("x", f_x), ("c", f_c)):
            if name in which:
                self.prior[name] = f

    def _build_gyro(self, ks: np.ndarray) -> None:
        """Gyro factors of intervals ``ks`` (runs of consecutive intervals of one block at
        once); the p-regressor of their measurement-space rows at the current estimate
        (:meth:`diacube.graph.problem.Problem.gyro_factors`)."""
        if len(ks) == 0:
            return
        pb, block = self.problem, self.problem.block
        cut = np.flatnonzero((np.diff(ks) != 1) | (np.diff(block[ks]) != 0)) + 1
        for run in np.split(ks, cut):
            k0, k1 = int(run[0]), int(run[-1]) + 1
            c = self.theta_c[block[k0]] * self.sc
            R, X, Jr = self._lin(np.arange(k0, k1 + 1))
            pre, p_pre, b_pre = self.pre.get(run, pb.layout.p_of(c), X[:-1, DRIFT])
            R_reg = None
            if not np.array_equal(self.z_x[k0 : k1 + 1, ATT], self.theta_x[k0 : k1 + 1, ATT]):
                R_est = self._R_est(np.arange(k0, k1 + 1))
                R_reg = (R_est[:-1], R_est[1:])
            C = np.repeat(c[None], len(run), axis=0)
            factors = pb.gyro_factors(
                run, pre, p_pre, b_pre, R[:-1], R[1:], X[:-1], C, Jr[:-1], Jr[1:], R_reg
            )
            self.gyro.update(zip(run.tolist(), factors, strict=True))

    def _build_walk(self, ks: np.ndarray) -> None:
        """Drift random-walk factors of intervals ``ks``."""
        if len(ks):
            X_k, X_k1 = self.theta_x[ks] * self.sx, self.theta_x[ks + 1] * self.sx
            factors = self.problem.link_factors(ks, X_k, X_k1)
            self.walk.update(zip(ks.tolist(), factors, strict=True))

    def _build_const_links(self, js: np.ndarray) -> None:
        if len(js):
            C_j, C_j1 = self.theta_c[js] * self.sc, self.theta_c[js + 1] * self.sc
            factors = self.problem.const_link_factors(js, C_j, C_j1)
            self.const_link.update(zip(js.tolist(), factors, strict=True))

    def _build_cameras(self, ms: np.ndarray) -> None:
        """Camera factors of measurements ``ms`` at ``theta``, robust ones weighed at the
        current estimate; the latency regressor with the current drifts."""
        pb, cam = self.problem, self.problem.camera
        sx, sc = self.sx, self.sc
        for robust in (False, True):
            sel = ms[self.robust[ms] == robust]
            if len(sel) == 0:
                continue
            i, j = cam.i[sel], cam.j[sel]
            blocks = pb.block[j]
            R_i, _, Jr_i = self._lin(i)
            R_j, _, Jr_j = self._lin(j)
            drifts = (self.z_x[i, DRIFT] * sx[DRIFT], self.z_x[j, DRIFT] * sx[DRIFT])
            shift = [
                self.z_x[i] - self.theta_x[i],
                self.z_x[j] - self.theta_x[j],
                self.z_c[blocks] - self.theta_c[blocks],
            ]
            factors, w = pb.camera_factors(
                sel, R_i, R_j, self.theta_c[blocks] * sc, Jr_i, Jr_j, drifts, robust, shift,
                focal_at_shift=True,
            )  # fmt: skip
            self.weights[sel] = w
            self.camera.update(zip(sel.tolist(), factors, strict=True))

    # -- the window -------------------------------------------------------------------

    def window_keyframes(self) -> np.ndarray:
        return self.first + np.flatnonzero(self.in_window[self.first : self.newest + 1])

    def add_group(self, k1: int) -> None:
        """Add keyframes ``newest + 1 .. k1`` (dead reckoning from the newest estimate),
        their factors and the camera measurements whose test keyframe is among them."""
        pb = self.problem
        block, lay, cam = pb.block, pb.layout, pb.camera
        k0 = self.newest
        self._extend(k1)
        j0 = int(block[k0])
        z_c = self.z_c[j0]
        z_0 = self.z_x[k0]
        b_0 = np.repeat(z_0[None, DRIFT] * self.sx[DRIFT], k1 - k0, axis=0)
        pre = self.pre.preintegrate(k0, k1, lay.p_of(z_c * self.sc), b_0)
        E_t = np.swapaxes(pb.earth_rotation(pre.dT), 1, 2)
        R = self._R_est(k0)
        for n, k in enumerate(range(k0 + 1, k1 + 1)):
            R = E_t[n] @ R @ pre.dR[n]
            self.R_nom[k] = R
        new = slice(k0 + 1, k1 + 1)
        self.theta_x[new] = 0.0
        self.theta_x[new, DRIFT] = z_0[DRIFT]
        self.z_x[new] = self.theta_x[new]
        self.in_window[new] = True
        blocks = np.arange(j0 + 1, int(block[k1]) + 1)
        self.theta_c[blocks] = self.z_c[blocks] = z_c
        self.block_in[blocks] = True
        self.link_in[blocks - 1] = True
        self.newest = k1
        intervals = np.arange(k0, k1)
        self.interval_in[intervals] = True
        self._build_gyro(intervals)
        self._build_walk(intervals)
        self._build_const_links(blocks - 1)
        m_end = int(np.searchsorted(cam.j, k1, side="right"))
        ms = np.arange(self.m_next, m_end)
        self.m_next = m_end
        ok = (cam.i[ms] > k0) | self.in_window[cam.i[ms]]
        self.rejected_outside_window += int(np.sum(~ok))
        ms = ms[ok]
        if len(ms) == 0:
            return
        order = self.camera_added + np.arange(len(ms))
        self.robust[ms] = order >= pb.config.robust_warmup_measurements
        self.camera_added += len(ms)
        i0 = int(cam.i[ms].min())
        last_use = self.last_use_s[i0 : k1 + 1]
        np.maximum.at(last_use, cam.i[ms] - i0, self.t[cam.j[ms]])
        self.last_use_s[i0 : k1 + 1] = last_use
        self.cams = np.concatenate([self.cams, ms])
        self._build_cameras(ms)

    def graph(self) -> gtsam.GaussianFactorGraph:
        g = gtsam.GaussianFactorGraph()
        for store in (self.gyro, self.walk, self.camera, self.const_link, self.prior):
            for f in store.values():
                g.add(f)
        if self.message is not None:
            g.add(self.message)
        return g

    def solve(
        self, threshold: float, threshold_c: float
    ) -> tuple[gtsam.GaussianBayesTree, gtsam.Ordering]:
        """Gauss-Newton passes until no attitude moves beyond ``threshold`` and no constant
        beyond ``threshold_c`` (at most ``batch_max_iterations``); the last pass's Bayes
        tree and ordering."""
        n_c = self.problem.layout.dim
        for _ in range(self.problem.config.batch_max_iterations):
            g = self.graph()
            ordering = gtsam.Ordering.ColamdGaussianFactorGraph(g)
            tree = g.eliminateMultifrontal(ordering, gtsam.EliminateQR)
            delta = tree.optimize().vector()  # keys in order: constants, then states
            js, ks = np.flatnonzero(self.block_in), self.window_keyframes()
            self.z_c[js] = self.theta_c[js] + delta[: len(js) * n_c].reshape(-1, n_c)
            self.z_x[ks] = self.theta_x[ks] + delta[len(js) * n_c :].reshape(-1, STATE_DIM)
            if not self.relinearize(threshold, threshold_c, js, ks):
                break
        return tree, ordering

    def relinearize(
        self, threshold: float, threshold_c: float, js: np.ndarray, ks: np.ndarray
    ) -> bool:
        """``theta <- z`` for the keyframes ``ks`` and constants blocks ``js`` that moved
        beyond their threshold (not frozen) and every factor on them linearised again;
        whether any did."""
        pb = self.problem
        cam, block = pb.camera, pb.block
        nl = self.nonlinear_c
        moved_x = np.max(np.abs(self.z_x[ks, ATT] - self.theta_x[ks, ATT]), axis=1) > threshold
        moved_c = np.max(np.abs(self.z_c[js][:, nl] - self.theta_c[js][:, nl]), axis=1)
        moved_c = moved_c > threshold_c
        moved_x &= ~self.frozen_x[ks]
        moved_c &= ~self.frozen_c[js]
        if not (moved_x.any() or moved_c.any()):
            return False
        mk, mj = ks[moved_x], js[moved_c]
        self.theta_x[mk] = self.z_x[mk]
        self.theta_c[mj] = self.z_c[mj]
        mx = np.zeros(pb.K, dtype=bool)
        mc = np.zeros(pb.n_blocks, dtype=bool)
        mx[mk], mc[mj] = True, True
        iv = np.arange(self.first, self.newest)
        iv = iv[self.interval_in[iv]]
        on_x = mx[iv] | mx[iv + 1]
        self._build_gyro(iv[on_x | mc[block[iv]]])
        self._build_walk(iv[on_x])
        c = self.cams
        self._build_cameras(c[mx[cam.i[c]] | mx[cam.j[c]] | mc[block[cam.j[c]]]])
        jl = np.flatnonzero(self.link_in)
        self._build_const_links(jl[mc[jl] | mc[jl + 1]])
        self._build_priors(
            [n for n, hit in (("x", mx[0]), ("c", mc[0])) if n in self.prior and hit]
        )
        return True

    def leaving(self) -> np.ndarray:
        """Keyframes in the window not used for ``fixed_lag_s`` before the newest."""
        ks = self.window_keyframes()
        old = self.last_use_s[ks] < self.t[self.newest] - self.problem.config.fixed_lag_s
        return ks[old]

    def marginalise(self, leaving: np.ndarray) -> None:
        """Replace the factors on the ``leaving`` keyframes (and on the constants blocks
        left without a keyframe) and the message by their marginal on the rest, the new
        message; its keys keep their linearisation point from now on."""
        pb = self.problem
        cam, block = pb.camera, pb.block
        gone_x = np.zeros(pb.K, dtype=bool)
        gone_x[leaving] = True
        self.in_window[leaving] = False
        newest_block = int(block[self.newest])
        gone_c = np.zeros(pb.n_blocks, dtype=bool)
        for j in np.unique(block[leaving]):
            lo, hi = np.searchsorted(block, [j, j + 1])
            gone_c[j] = j != newest_block and not self.in_window[lo:hi].any()
        self.block_in &= ~gone_c
        g = gtsam.GaussianFactorGraph()
        keys: set[int] = set(self.message_keys)
        iv = np.union1d(leaving, leaving - 1)
        iv = iv[(iv >= 0) & (iv < pb.K - 1)]
        iv = iv[self.interval_in[iv]]
        self.interval_in[iv] = False
        for k in iv.tolist():
            g.add(self.gyro.pop(k))
            g.add(self.walk.pop(k))
            keys |= {state_key(k), state_key(k + 1), const_key(int(block[k]))}
        c = self.cams
        out = gone_x[cam.i[c]] | gone_x[cam.j[c]]
        for m in c[out].tolist():
            g.add(self.camera.pop(m))
            keys |= {state_key(int(cam.i[m])), state_key(int(cam.j[m]))}
            keys.add(const_key(int(block[cam.j[m]])))
        self.cams = c[~out]
        jl = np.flatnonzero(self.link_in)
        jl = jl[gone_c[jl] | gone_c[jl + 1]]
        self.link_in[jl] = False
        for j in jl.tolist():
            g.add(self.const_link.pop(j))
            keys |= {const_key(j), const_key(j + 1)}
        for name, gone, key in (("x", gone_x[0], state_key(0)), ("c", gone_c[0], const_key(0))):
            if gone and name in self.prior:
                g.add(self.prior.pop(name))
                keys.add(key)
        if self.message is not None:
            g.add(self.message)
        eliminate = {state_key(int(k)) for k in leaving}
        eliminate |= {const_key(int(j)) for j in np.flatnonzero(gone_c)}
        keep = sorted(keys - eliminate)
        self.message = marginal_factor(g, sorted(eliminate & keys), keep)
        self.message_keys = set(keep)
        for key in keep:
            sym = gtsam.Symbol(key)
            (self.frozen_x if sym.chr() == ord("x") else self.frozen_c)[sym.index()] = True
        self.first += int(np.argmax(self.in_window[self.first : self.newest + 1]))
        self._release()

    def read(self, ks: np.ndarray, marginals: dict | None, out: SolutionCollector) -> None:
        """Put the current estimates (SI) of keyframes ``ks`` and their marginal
        covariances (zeros without ``marginals``) into ``out``."""
        if len(ks) == 0:
            return
        pb = self.problem
        blocks = pb.block[ks]
        x = self.z_x[ks] * self.sx
        R = self.R_nom[ks] @ so3.exp(x[:, ATT])
        c = self.z_c[blocks] * self.sc
        n_c = pb.layout.dim
        P = np.zeros((len(ks), STATE_DIM, STATE_DIM))
        P_c = np.zeros((len(ks), n_c, n_c))
        if marginals is not None:
            P = np.array([marginals[state_key(int(k))] for k in ks]) * np.outer(self.sx, self.sx)
            P_c = np.array([marginals[const_key(int(j))] for j in blocks])
            P_c *= np.outer(self.sc, self.sc)
        out.put(ks, R, x, P, c, P_c)

    def step(self, k1: int, final: SolutionCollector, causal: SolutionCollector) -> None:
        """One group: add keyframes up to ``k1``, solve the window, report the group's
        keyframes (causal) and those leaving (final), marginalise them. The last group
        (``k1 = K - 1``) is solved at the final threshold and every keyframe left reports."""
        pb = self.problem
        last = k1 == pb.K - 1
        new = np.arange(self.reported + 1, k1 + 1)
        self.reported = k1
        if k1 > self.newest:
            self.add_group(k1)
        leaving = self.window_keyframes() if last else self.leaving()
        want_cov = pb.config.causal_covariances
        ks = np.union1d(leaving, new) if want_cov else leaving
        wanted = {state_key(int(k)) for k in ks} | {const_key(int(j)) for j in pb.block[ks]}
        if last:
            tree, ordering = self.solve(FINAL_RELINEARIZE_THRESHOLD, FINAL_RELINEARIZE_THRESHOLD)
        else:
            tree, ordering = self.solve(
                WINDOW_THRESHOLD, CONSTANTS_THRESHOLD_RATIO * WINDOW_THRESHOLD
            )
        marginals = tree_marginals(tree, ordering, KeyDims(pb.layout.dim), wanted)
        del tree
        self.read(new, marginals if want_cov else None, causal)
        self.read(leaving, marginals, final)
        if not last and len(leaving):
            self.marginalise(leaving)


def group_ends(t_kf_s: np.ndarray, group_s: float) -> np.ndarray:
    """Last keyframe of each group: keyframes whose times fall in one multiple of
    ``group_s`` form a group (the last one ends the log)."""
    g = np.floor(t_kf_s / group_s)
    return np.flatnonzero(np.append(np.diff(g) != 0, True))


def solve_fixed_lag(problem: Problem) -> Solution:
    """Run the fixed-lag smoother over the log (causal solution in ``Solution.causal``)."""
    K, n_c = problem.K, problem.layout.dim
    final = SolutionCollector(K, n_c)
    causal = SolutionCollector(K, n_c)
    window = FixedLagWindow(problem)
    group_s = LEAVE_GROUP_FRACTION * problem.config.fixed_lag_s
    for k1 in group_ends(problem.intervals.t_kf_s, group_s):
        window.step(int(k1), final, causal)
    return dataclasses.replace(
        final.solution(window.weights),
        causal=causal.solution(window.weights),
        rejected_outside_window=window.rejected_outside_window,
    )
