#!/usr/bin/env python3
"""Hard prep inputs for the memory-budget benchmark (issue #14; a
benchmark helper, not a test; PyPI numpy installed by hand):

  deep  256 x 256 x 16384 u8: a tube winding down the whole depth (one
        region through every slab) over faint noise below the threshold;
  noisy 384^3 u8: 30 % of voxels set at random (millions of tiny
        components) plus a solid ball holding the seed at the centre.

and, for the out-of-core render benchmark (issue #9):

  blobs N^3 u8 (`blobs N`, e.g. 2048 for 8 GiB): four soft blobs of
        different sizes in empty space, values 40..250 rising inwards.

Each is written slice by slice as RAW with a JSON sidecar RAW.json.
Usage: python3 benches/peers/make_volumes.py DIR [blobs N]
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


def blobs(n):
    """Slices of four blobs: centre (fractions of n) and radius (of n)."""
    spec = [((0.30, 0.35, 0.30), 0.16), ((0.68, 0.62, 0.40), 0.12),
            ((0.45, 0.70, 0.72), 0.10), ((0.72, 0.30, 0.70), 0.07)]
    y, x = np.mgrid[0:n, 0:n].astype(np.float32)
    for z in range(n):
        s = np.zeros((n, n), np.float32)
        for (cx, cy, cz), r in spec:
            dz2 = (z - cz * n) ** 2
            if dz2 >= (r * n) ** 2:
                continue
            d = np.sqrt((x - cx * n) ** 2 + (y - cy * n) ** 2 + dz2) / (r * n)
            s = np.maximum(s, np.where(d < 1.0, 40.0 + 210.0 * (1.0 - d), 0.0))
        yield s


def main():
    d = sys.argv[1]
    os.makedirs(d, exist_ok=True)
    if len(sys.argv) > 2 and sys.argv[2] == "blobs":
        n = int(sys.argv[3])
        write(os.path.join(d, f"blobs{n}.raw"), [n, n, n], blobs(n))
        return
    write(os.path.join(d, "deep.raw"), [256, 256, 16384], deep())
    write(os.path.join(d, "noisy.raw"), [384, 384, 384], noisy())


if __name__ == "__main__":
    main()
