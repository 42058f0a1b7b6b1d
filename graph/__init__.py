"""Factor-graph smoothers (iSAM2, fixed-lag, batch) of the diacube model (docs/design.md §3, §5).

Entry points: :func:`diacube.graph.run.run_batch`, :func:`~diacube.graph.run.run_isam2`,
:func:`~diacube.graph.run.run_fixed_lag`, each ``(log, rotations, config) ->
EstimationResult``.

Design (error state, built-in factors only): every factor (gyro preintegration, delta,
epsilon, drift random walk, constants links, priors) is linearised by pure numpy functions
of :mod:`diacube.factors` and enters GTSAM as a whitened built-in ``JacobianFactor`` on
per-keyframe vectors ``x_k = [dtheta, b_g]`` and per-block constants ``c_j = [s, m, s_h, b_h,
f_e]``; batch relinearises in its own Gauss-Newton loop, iSAM2 and the fixed-lag smoother
take the same factors as ``LinearContainerFactor``s linearised at the current estimate.
No Python callback runs inside GTSAM (a ``CustomFactor`` copies the Values on each call).
"""
