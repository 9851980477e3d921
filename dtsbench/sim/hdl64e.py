"""The real HDL-64E of KITTI, measured from its own scans: laser elevations, heights, reflectance.

The laser tables are the medians, over the 15 real scans in ``../shared/data``, of a least-squares fit of each
ring's cone z = d tan(e) + h (``tests/test_sim_to_real.py`` holds the fit); ``REFLECTANCE_QUANTILES`` matches
the simulator's intensity quantiles to KITTI's (on the same scans and sim-v2's train split).
"""
from __future__ import annotations

import numpy as np

ELEVATIONS_DEG = (
    1.937, 1.574, 1.305, 0.872, 0.579, 0.181, -0.089, -0.452, -0.803, -1.201, -1.494, -1.833,
    -2.208, -2.547, -2.874, -3.236, -3.539, -3.936, -4.215, -4.588, -4.914, -5.251, -5.611, -5.958,
    -6.329, -6.676, -6.999, -7.287, -7.679, -8.058, -8.310, -8.711, -9.026, -9.573, -10.062,
    -10.471, -10.957, -11.599, -12.115, -12.562, -13.041, -13.485, -14.048, -14.597, -15.187,
    -15.656, -16.176, -16.553, -17.187, -17.730, -18.323, -18.796, -19.319, -19.736, -20.222,
    -20.787, -21.318, -21.934, -22.437, -22.856, -23.322, -23.970, -24.505, -24.998,
)
"""(64,) laser elevations in degrees, top to bottom, measured from the real scans."""

HEIGHTS_M = (
    0.209, 0.209, 0.208, 0.208, 0.207, 0.207, 0.206, 0.206, 0.206, 0.205, 0.205, 0.204, 0.204,
    0.204, 0.203, 0.203, 0.202, 0.202, 0.202, 0.201, 0.201, 0.201, 0.200, 0.200, 0.200, 0.199,
    0.199, 0.199, 0.199, 0.198, 0.198, 0.198, 0.126, 0.125, 0.125, 0.125, 0.124, 0.124, 0.124,
    0.123, 0.123, 0.123, 0.122, 0.122, 0.121, 0.121, 0.121, 0.121, 0.120, 0.120, 0.120, 0.119,
    0.119, 0.119, 0.119, 0.118, 0.118, 0.117, 0.117, 0.117, 0.117, 0.117, 0.116, 0.116,
)
"""(64,) height (m) of each laser's origin above the point cloud's origin, measured likewise."""

REFLECTANCE_QUANTILES: tuple[tuple[float, ...], tuple[float, ...]] = (
    (0.0, 0.0543, 0.0898, 0.1517, 0.1743, 0.1865, 0.1958, 0.204, 0.2117, 0.2193, 0.2273, 0.2363,
     0.2473, 0.2623, 0.2846, 0.3169, 0.3704, 0.4257, 0.5029, 0.5865, 0.9883),
    (0.0, 0.0, 0.0, 0.04, 0.11, 0.16, 0.19, 0.22, 0.25, 0.27, 0.29, 0.3, 0.31, 0.32, 0.34, 0.36,
     0.38, 0.4, 0.45, 0.53, 0.99),
)
"""(simulated, real) intensity at the quantiles 0, 0.05, ..., 1: ``np.interp`` maps one onto
the other (``reflectance``)."""


def reflectance(intensity: np.ndarray) -> np.ndarray:
    """The simulator's intensity mapped onto KITTI's reflectance distribution (monotone)."""
    src, dst = REFLECTANCE_QUANTILES   # equal source quantiles at the bottom: keep np.interp monotone
    return np.interp(intensity, np.maximum.accumulate(np.asarray(src)), np.asarray(dst))
