"""diacube: gyro attitude maintenance with a redundant high-grade gyro and a camera.

Sub-packages (one concept each): ``diacube.sim`` (scenario simulator), ``diacube.logs``
(MCAP logs), ``diacube.factors`` (GTSAM factors), ``diacube.graph`` (smoothers),
``diacube.frontend`` (image relative rotations), ``diacube.ekf`` (the patent's filter),
``diacube.benchmarks``.
"""

__version__ = "0.1.0"
