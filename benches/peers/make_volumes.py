#!/usr/bin/env python3
"""Hard prep inputs for the memory-budget benchmark (issue #14; a
benchmark helper, not a test; PyPI numpy installed by hand):

  deep  256 x 256 x 16384 u8: a tube winding down the whole depth (one
        region through every slab) over faint noise below the threshold;
  noisy 384^3 u8: 30 % of voxels set at random (millions of tiny
        components) plus a solid ball holding the seed at the centre.

Each is written slice by slice as RAW with a JSON sidecar RAW.json.
Usage: python3 benches/peers/make_volumes.py DIR
"""
import json
import os
import sys

import numpy as np


def write(path, dims, slices):
    with open(path, "wb") as f:
        for s in slices:
            f.write(s.astype(np.uint8).tobytes())
    with open(path + ".json", "w") as f:
        json.dump({"dims": dims, "voxel": "u8"}, f)


def deep(n=256, depth=16384):
    rng = np.random.default_rng(1)
    y, x = np.mgrid[0:n, 0:n]
    for z in range(depth):
        a = z / 300.0
        cx, cy = n / 2 + 0.3 * n * np.cos(a), n / 2 + 0.3 * n * np.sin(a)
        s = rng.integers(0, 40, size=(n, n))
        s[(x - cx) ** 2 + (y - cy) ** 2 < (0.08 * n) ** 2] = 200
        yield s


def noisy(n=384):
    rng = np.random.default_rng(2)
    y, x = np.mgrid[0:n, 0:n]
    for z in range(n):
        s = np.where(rng.random((n, n)) < 0.3, 150, 0)
        r2 = (x - n / 2) ** 2 + (y - n / 2) ** 2 + (z - n / 2) ** 2
        s[r2 < (0.2 * n) ** 2] = 220
        yield s


def main():
    d = sys.argv[1]
    os.makedirs(d, exist_ok=True)
    write(os.path.join(d, "deep.raw"), [256, 256, 16384], deep())
    write(os.path.join(d, "noisy.raw"), [384, 384, 384], noisy())


if __name__ == "__main__":
    main()
