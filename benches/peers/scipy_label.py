#!/usr/bin/env python3
"""In-core peer of `flexblock prep` region growing (issue #14; a benchmark,
not a test): load a raw u8 volume whole, threshold it, label its
6-connected components with scipy.ndimage.label and keep the seed's. Prints
one JSON line: seconds to load, to label (threshold + label + pick), and
the process's peak RSS. Usage:
  python3 benches/peers/scipy_label.py RAW X Y Z LO HI SX SY SZ
"""
import json
import resource
import sys
import time

import numpy as np
from scipy import ndimage


def main():
    raw = sys.argv[1]
    nx, ny, nz, lo, hi, sx, sy, sz = map(int, sys.argv[2:10])
    t0 = time.perf_counter()
    v = np.fromfile(raw, dtype=np.uint8).reshape(nz, ny, nx)
    t1 = time.perf_counter()
    mask = (v >= lo) & (v <= hi)
    labels, n = ndimage.label(mask)  # default structure: 6-connectivity
    region = labels == labels[sz, sy, sx]
    count = int(region.sum())
    t2 = time.perf_counter()
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(json.dumps({
        "file": raw, "dims": [nx, ny, nz], "load_s": t1 - t0, "label_s": t2 - t1,
        "components": int(n), "region_voxels": count, "peak_rss_mib": rss,
        "mb_per_s_label": nx * ny * nz / 1e6 / (t2 - t1),
    }))


if __name__ == "__main__":
    main()
