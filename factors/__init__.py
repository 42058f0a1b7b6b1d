"""GTSAM factors of the diacube model: gyro preintegration, delta, epsilon, random walks.

``gtsam_graph(log, rotations, config)`` builds a log segment as a GTSAM nonlinear graph of
them (:mod:`diacube.factors.gtsam_builder`, docs/gtsam_factors.md).
"""

from diacube.factors.gtsam_builder import (
    GtsamGraphConfig,
    gtsam_graph,
    gtsam_segment,
    segment_states,
)

__all__ = ["GtsamGraphConfig", "gtsam_graph", "gtsam_segment", "segment_states"]
