"""Measure KITTI's HDL-64E from the real scans in ../shared/data: per-laser elevation and origin
height (``dtsbench.sim.hdl64e.fit_lasers``, medians over the scans whose 64 rings were all found)
and the reflectance quantiles against sim-v2's train split; prints the tables that
``dtsbench/sim/hdl64e.py`` holds.

    python scripts/measure_hdl64e.py
"""
from __future__ import annotations

import glob
import sys
from pathlib import Path

import numpy as np

from dtsbench.sim.hdl64e import fit_lasers, rings

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"


def main() -> int:
    files = sorted(glob.glob(str(SHARED / "semantickitti/sequences/00/velodyne/*.bin")))
    files += sorted(glob.glob(str(SHARED / "kitti-raw-2011_09_26-unlabelled/velodyne_points/data/*.bin")))
    el, h, real_i = [], [], []
    for f in files:
        p = np.fromfile(f, np.float32).reshape(-1, 4)
        real_i.append(p[:, 3])
        if rings(p).max() + 1 != 64:
            print(f"{f}: {rings(p).max() + 1} rings found, not used for the laser table", file=sys.stderr)
            continue
        e, hh = fit_lasers(p)
        el.append(e)
        h.append(hh)
    E, H = np.nanmedian(el, 0), np.nanmedian(h, 0)
    print(f"# {len(el)} of {len(files)} scans; elevation spread (max over lasers of the std) "
          f"{np.nanstd(el, 0).max():.3f} deg, height spread {np.nanstd(h, 0).max():.3f} m")
    print("ELEVATIONS_DEG =", tuple(round(float(x), 3) for x in E))
    print("HEIGHTS_M =", tuple(round(float(x), 3) for x in H))
    from dtsbench import open_dataset
    from dtsbench.sim.benchmark import benchmark_path

    ds = open_dataset(benchmark_path("sim-v2", split="train"))
    sim_i = []
    for s in ds.sequences[:6]:
        seq = ds.sequence(s)
        sim_i += [seq.frame(i).scan.points[:, 3] for i in range(0, len(seq), 20)]
    q = np.linspace(0, 1, 21)
    print("REFLECTANCE_QUANTILES = (", tuple(round(float(x), 4) for x in np.quantile(np.concatenate(sim_i), q)),
          ",", tuple(round(float(x), 4) for x in np.quantile(np.concatenate(real_i), q)), ")")
    return 0


if __name__ == "__main__":
    sys.exit(main())
