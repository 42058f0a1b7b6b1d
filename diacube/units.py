"""Unit constants: multiply a data-sheet value by the constant to get SI, divide to go back.

Internal code is SI (s, rad, rad/s); user-facing values carry their unit in the name
(``bias_dph``, ``arw_dprh``, ``scale_factor_ppm``). Convert only at the edges.
"""

import math

DEG = math.pi / 180.0
"""1 deg in rad."""
DPH = DEG / 3600.0
"""1 deg/h in rad/s."""
DPRH = DEG / 60.0
"""1 deg/sqrt(h) in rad/sqrt(s) (angle random walk)."""
DPH_PER_RTH = DPH / 60.0
"""1 deg/h/sqrt(h) in rad/s/sqrt(s) (rate random walk)."""
PPM = 1e-6
"""1 ppm as a fraction."""
HOUR = 3600.0
"""1 h in s."""
NS = 1e-9
"""1 ns in s."""
