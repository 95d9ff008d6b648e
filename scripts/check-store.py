#!/usr/bin/env python3
"""Check a flexblock store directory against docs/store-format.md.

Usage: scripts/check-store.py STORE_DIR

Written from docs/store-format.md alone, with Python's standard library
only. For the generation the manifest names (§2), it checks:

- manifest.json (§3, §4): that it parses; the type and range of every
  field; `format` and `version` (1 to 3); dims, brick size, voxel type and
  `stats.input_bytes` against each other;
- pieces.bin (§6): every piece's rectangle and slice inside the volume,
  `len = area*bpv + ceil(area/8)`, `offset` contiguous and inside the
  file, the CRC-32, zero padding bits in the mask, the file's size against
  the pieces and `stats.stored_bytes`, and the set mask bits against
  `stats.nonempty_voxels`;
- sps.bin (§7): every slab's z range and box, `len = 4*area(bbox)`,
  contiguous offsets inside the file, the CRC-32, the file's size, slabs
  covering 0..nz, counts per column and their sum;
- base bricks and blocks (§3.5, §3.6): tiles and boxes inside the grid and
  the volume, counts, and the block and group indices;
- brick records of every level, bricks.bin and bricks.L<l>.bin (§8, §10):
  the level's number and dims, a renderable brick size, every record's
  tile (in the grid, once, in tile order), `offset = i*record_bytes`
  inside the file, its CRC-32, the file's size, and the record tiles
  against the data tiles the base bricks imply;
- ranges.bin and ranges.L<l>.bin (§9): the size against the manifest and
  the records, the CRC-32, and that every block range is well formed;
- the histogram (§11): 4096 bins, finite min <= max, and the counts'
  sum against `stats.nonempty_voxels`;
- ranges.cache (§12) and mosaic.png (§13) when present: their own
  checksums and structure;
- leftovers of another generation or of an interrupted run (§2, §15),
  which only give warnings.

It prints one line, `ok: ...`, and exits 0 when everything holds. For each
problem it prints a line that names the file and the manifest field, and
exits 1. Exit status 2: bad usage.
"""

import json
import math
import os
import struct
import sys
import zlib

FORMAT = "flexblock-store"
MIN_VERSION, VERSION = 1, 3
MAX_LEVELS = 31
APRON = 2
BLOCK = 8
HISTOGRAM_BINS = 4096
BPV = {"u8": 1, "u16": 2, "i16": 2, "f32": 4, "rgb8": 3, "rgba8": 4}
U32 = (1 << 32) - 1
U64 = (1 << 64) - 1
CHUNK = 16 << 20
MAX_ERRORS = 40


class Fatal(Exception):
    """A problem after which nothing further can be checked."""


class Checker:
    def __init__(self, store):
        self.store = store
        self.errors = []
        self.warnings = []
        self.verified = []  # what had a checksum verified, for the summary
        self.n_pieces = self.n_records = 0
        self.n_levels = 1
        self.slabs = []
        self.boxes = []

    # ---- reporting ---------------------------------------------------
    def error(self, where, what):
        self.errors.append(f"{where}: {what}")

    def warn(self, where, what):
        self.warnings.append(f"{where}: {what}")

    # ---- typed access to the manifest --------------------------------
    def _int(self, v, where, hi):
        if isinstance(v, bool) or not isinstance(v, int):
            raise Fatal(f"manifest.json: {where}: expected an integer, found {json.dumps(v)}")
        if not 0 <= v <= hi:
            raise Fatal(f"manifest.json: {where}: {v} is outside 0..{hi}")
        return v

    def u32(self, v, where):
        return self._int(v, where, U32)

    def u64(self, v, where):
        return self._int(v, where, U64)

    def f32(self, v, where):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise Fatal(f"manifest.json: {where}: expected a number, found {json.dumps(v)}")
        try:
            return struct.unpack("<f", struct.pack("<f", float(v)))[0]
        except OverflowError:
            raise Fatal(f"manifest.json: {where}: {v} does not fit an f32")

    def obj(self, v, where):
        if not isinstance(v, dict):
            raise Fatal(f"manifest.json: {where}: expected an object, found {type(v).__name__}")
        return v

    def arr(self, v, where, n=None):
        if not isinstance(v, list):
            raise Fatal(f"manifest.json: {where}: expected an array, found {type(v).__name__}")
        if n is not None and len(v) != n:
            raise Fatal(f"manifest.json: {where}: expected {n} entries, found {len(v)}")
        return v

    def string(self, v, where):
        if not isinstance(v, str):
            raise Fatal(f"manifest.json: {where}: expected a string, found {json.dumps(v)}")
        return v

    def field(self, o, key, where, default=KeyError):
        if key in o:
            return o[key]
        if default is KeyError:
            path = key if where == "manifest" else f"{where}.{key}"
            raise Fatal(f"manifest.json: {path}: missing")
        return default

    def u32x3(self, v, where):
        return [self.u32(x, f"{where}[{i}]") for i, x in enumerate(self.arr(v, where, 3))]

    def rect(self, v, where):
        o = self.obj(v, where)
        return tuple(self.u32(self.field(o, k, where), f"{where}.{k}") for k in ("x0", "y0", "x1", "y1"))

    def box(self, v, where):
        o = self.obj(v, where)
        return (self.u32x3(self.field(o, "lo", where), f"{where}.lo"),
                self.u32x3(self.field(o, "hi", where), f"{where}.hi"))

    # ---- files --------------------------------------------------------
    def name(self, base, level=0):
        """§2: level infix first, then the generation infix."""
        if level:
            stem, ext = base.rsplit(".", 1)
            base = f"{stem}.L{level}.{ext}"
        if self.generation:
            stem, ext = base.rsplit(".", 1)
            base = f"{stem}.{self.generation}.{ext}"
        return base

    def path(self, name):
        return os.path.join(self.store, name)

    def size(self, name):
        try:
            return os.stat(self.path(name)).st_size
        except FileNotFoundError:
            return None

    def crc_range(self, f, offset, length):
        f.seek(offset)
        crc, left = 0, length
        while left:
            b = f.read(min(left, CHUNK))
            if not b:
                return None
            crc = zlib.crc32(b, crc)
            left -= len(b)
        return crc

    def span(self, f, fname, size, w, off, ln, crc, desc, keep=False):
        """Bytes off..off+ln of fname (size bytes long) against the
        manifest's `w.crc32`: an error naming the field when they lie past
        the end or their checksum differs (None then); else the bytes when
        `keep`, True otherwise."""
        if off + ln > size:
            self.error(f"manifest.json: {w}.offset", f"bytes {off}..{off + ln} are past the "
                       f"end of {fname} ({size} bytes)")
            return None
        if keep:
            f.seek(off)
            buf = f.read(ln)
            got = zlib.crc32(buf)
        else:
            buf, got = True, self.crc_range(f, off, ln)
        if got != crc:
            self.error(desc, f"checksum mismatch: crc32 of the bytes is {got}, "
                       f"manifest {w}.crc32 is {crc}")
            return None
        return buf

    # ---- the checks -------------------------------------------------------
    def run(self):
        if not os.path.isdir(self.store):
            raise Fatal(f"{self.store}: no such store directory")
        mpath = self.path("manifest.json")
        if not os.path.isfile(mpath):
            raise Fatal(f"{self.store}: incomplete store: no manifest.json")
        with open(mpath, "rb") as f:
            self.manifest_bytes = f.read()

        def no_constant(c):
            raise ValueError(f"{c} is not JSON")

        try:
            m = json.loads(self.manifest_bytes.decode("utf-8"), parse_constant=no_constant)
        except (UnicodeDecodeError, ValueError) as e:
            raise Fatal(f"manifest.json: does not parse: {e}")
        m = self.obj(m, "manifest")
        self.m = m
        fmt = self.string(self.field(m, "format", "manifest"), "format")
        self.version = self.u32(self.field(m, "version", "manifest"), "version")
        if fmt != FORMAT or not MIN_VERSION <= self.version <= VERSION:
            raise Fatal(f"manifest.json: format: `{fmt}` version {self.version} "
                        f"(this checker reads `{FORMAT}` versions {MIN_VERSION} to {VERSION})")
        self.generation = self.u32(m.get("generation", 0), "generation")
        self.dims = self.u32x3(self.field(m, "dims", "manifest"), "dims")
        voxel = self.string(self.field(m, "voxel", "manifest"), "voxel")
        if voxel not in BPV:
            raise Fatal(f"manifest.json: voxel: unknown voxel type `{voxel}`")
        self.voxel, self.bpv = voxel, BPV[voxel]
        for i, s in enumerate(self.arr(self.field(m, "spacing", "manifest"), "spacing", 3)):
            self.f32(s, f"spacing[{i}]")
        self.string(self.field(m, "source", "manifest"), "source")
        self.string(self.field(m, "segmentation", "manifest"), "segmentation")
        self.P = self.u32(self.field(m, "brick_size", "manifest"), "brick_size")
        stats = self.obj(self.field(m, "stats", "manifest"), "stats")
        self.nonempty = self.u64(self.field(stats, "nonempty_voxels", "stats"), "stats.nonempty_voxels")
        input_bytes = self.u64(self.field(stats, "input_bytes", "stats"), "stats.input_bytes")
        self.stored = self.u64(self.field(stats, "stored_bytes", "stats"), "stats.stored_bytes")
        if 0 in self.dims or self.P == 0:
            raise Fatal(f"manifest.json: dims {self.dims} and brick_size {self.P} must be positive")
        nx, ny, nz = self.dims
        if nx * ny * nz * self.bpv != input_bytes:
            raise Fatal(f"manifest.json: stats.input_bytes: {input_bytes}, but dims {self.dims} "
                        f"of {voxel} make {nx * ny * nz * self.bpv} bytes")

        self.check_pieces()
        self.check_slabs()
        self.check_bricks()
        self.check_blocks()
        self.check_levels()
        self.check_histogram()
        self.check_cache()
        self.check_mosaic()
        self.check_leftovers()

    def check_pieces(self):
        nx, ny, nz = self.dims
        bpv = self.bpv
        pieces = self.arr(self.field(self.m, "pieces", "manifest"), "pieces")
        fname = self.name("pieces.bin")
        size = self.size(fname)
        missing = size is None
        if missing:
            self.error(fname, f"missing (manifest pieces lists {len(pieces)})")
            size = 0
        at, bits_set, good = 0, 0, 0
        f = open(self.path(fname), "rb") if os.path.exists(self.path(fname)) else None
        try:
            for i, p in enumerate(pieces):
                w = f"pieces[{i}]"
                p = self.obj(p, w)
                z = self.u32(self.field(p, "z", w), f"{w}.z")
                x0, y0, x1, y1 = self.rect(self.field(p, "rect", w), f"{w}.rect")
                off = self.u64(self.field(p, "offset", w), f"{w}.offset")
                ln = self.u64(self.field(p, "len", w), f"{w}.len")
                crc = self.u32(self.field(p, "crc32", w), f"{w}.crc32")
                desc = f"{fname}: piece {i} (z={z}, x {x0}..{x1}, y {y0}..{y1})"
                expect, at = at, at + ln
                if z >= nz or not (x0 < x1 <= nx and y0 < y1 <= ny):
                    self.error(f"manifest.json: {w}.rect", f"slice z={z} rectangle x {x0}..{x1}, "
                               f"y {y0}..{y1} is not inside {nx}x{ny}x{nz}")
                    continue
                area = (x1 - x0) * (y1 - y0)
                need = area * bpv + (area + 7) // 8
                at = expect + need
                if ln != need:
                    self.error(f"manifest.json: {w}.len", f"{ln} bytes, its rectangle needs {need}")
                    continue
                if off != expect:
                    self.error(f"manifest.json: {w}.offset", f"{off}, expected {expect} "
                               "(pieces are contiguous in manifest order)")
                if missing:
                    continue
                buf = self.span(f, fname, size, w, off, ln, crc, desc, keep=True)
                if buf is None:
                    continue
                mask = buf[area * bpv:]
                n = int.from_bytes(mask, "little")
                if n >> area:
                    self.error(desc, "padding bits after the last mask bit are not 0")
                bits_set += bin(n).count("1")
                good += 1
        finally:
            if f:
                f.close()
        total = sum(p.get("len", 0) for p in pieces if isinstance(p, dict)
                    and isinstance(p.get("len", 0), int))
        if size != total and not missing:
            self.error(fname, f"{size} bytes, the pieces listed in manifest.json add up to {total}")
        if size != self.stored and not missing:
            self.error("manifest.json: stats.stored_bytes", f"{self.stored}, but {fname} is {size} bytes")
        if good == len(pieces) and bits_set != self.nonempty:
            self.error("manifest.json: stats.nonempty_voxels",
                       f"{self.nonempty}, but the pieces' masks hold {bits_set} set bits")
        self.n_pieces = len(pieces)
        self.verified.append(f"{len(pieces)} pieces")

    def check_slabs(self):
        nx, ny, nz = self.dims
        slabs = self.arr(self.field(self.m, "slabs", "manifest"), "slabs")
        self.slabs = slabs
        fname = self.name("sps.bin")
        size = self.size(fname)
        missing = size is None
        if missing:
            self.error(fname, f"missing (manifest slabs lists {len(slabs)})")
            size = 0
        at, zat, total_len, counted = 0, 0, 0, 0
        f = open(self.path(fname), "rb") if os.path.exists(self.path(fname)) else None
        try:
            for i, s in enumerate(slabs):
                w = f"slabs[{i}]"
                s = self.obj(s, w)
                z0 = self.u32(self.field(s, "z0", w), f"{w}.z0")
                z1 = self.u32(self.field(s, "z1", w), f"{w}.z1")
                bbox = s.get("bbox")
                r = None if bbox is None else self.rect(bbox, f"{w}.bbox")
                off = self.u64(self.field(s, "offset", w), f"{w}.offset")
                ln = self.u64(self.field(s, "len", w), f"{w}.len")
                crc = self.u32(self.field(s, "crc32", w), f"{w}.crc32")
                total_len += ln
                if not z0 < z1 <= nz:
                    self.error(f"manifest.json: {w}", f"z {z0}..{z1} is not inside 0..{nz}")
                    continue
                if z0 != zat:
                    self.error(f"manifest.json: {w}.z0", f"{z0}, expected {zat} "
                               "(slabs are consecutive and cover 0..nz)")
                zat = z1
                if r is not None and not (r[0] < r[2] <= nx and r[1] < r[3] <= ny):
                    self.error(f"manifest.json: {w}.bbox", f"x {r[0]}..{r[2]}, y {r[1]}..{r[3]} "
                               f"is not inside {nx}x{ny}")
                    continue
                area = 0 if r is None else (r[2] - r[0]) * (r[3] - r[1])
                expect, at = at, at + 4 * area
                if ln != 4 * area:
                    self.error(f"manifest.json: {w}.len", f"{ln} bytes, its bbox of {area} "
                               f"columns needs {4 * area}")
                    continue
                if off != expect:
                    self.error(f"manifest.json: {w}.offset", f"{off}, expected {expect} "
                               "(slab projections are contiguous)")
                if missing:
                    continue
                buf = self.span(f, fname, size, w, off, ln, crc,
                                f"{fname}: slab {i} (z {z0}..{z1})", keep=True)
                if buf is None:
                    continue
                counts = struct.unpack(f"<{ln // 4}I", buf)
                if counts and max(counts) > z1 - z0:
                    self.error(f"{fname}: slab {i} (z {z0}..{z1})",
                               f"a column count of {max(counts)} exceeds the slab's {z1 - z0} slices")
                counted += sum(counts)
        finally:
            if f:
                f.close()
        if slabs and zat != nz and not any(e.startswith("manifest.json: slabs") for e in self.errors):
            self.error("manifest.json: slabs", f"the last slab ends at z={zat}, not at nz={nz}")
        if size != total_len and not missing:
            self.error(fname, f"{size} bytes, the slabs listed in manifest.json add up to {total_len}")
        if not any(e.startswith(("manifest.json: slabs", fname)) for e in self.errors) \
                and counted != self.nonempty:
            self.error(fname, f"the column counts add up to {counted}, "
                       f"manifest stats.nonempty_voxels is {self.nonempty}")
        self.verified.append(f"{len(slabs)} slabs")

    def check_bricks(self):
        P = self.P
        tiles = [-(-d // P) for d in self.dims]
        bricks = self.arr(self.field(self.m, "bricks", "manifest"), "bricks")
        self.boxes = []
        seen, total = set(), 0
        for i, b in enumerate(bricks):
            w = f"bricks[{i}]"
            b = self.obj(b, w)
            t = self.u32x3(self.field(b, "tile", w), f"{w}.tile")
            lo, hi = self.box(self.field(b, "bbox", w), f"{w}.bbox")
            count = self.u64(self.field(b, "count", w), f"{w}.count")
            inside = all(t[a] < tiles[a] and lo[a] < hi[a] <= self.dims[a]
                         and lo[a] >= t[a] * P and hi[a] <= (t[a] + 1) * P for a in range(3))
            if not inside:
                self.error(f"manifest.json: {w}", f"tile {t} or box {lo}..{hi} is not inside the "
                           f"volume and its tile")
                continue
            vol = (hi[0] - lo[0]) * (hi[1] - lo[1]) * (hi[2] - lo[2])
            if not 1 <= count <= vol:
                self.error(f"manifest.json: {w}.count", f"{count}, its box holds 1..{vol} voxels")
            if tuple(t) in seen:
                self.error(f"manifest.json: {w}.tile", f"tile {t} is listed twice")
            seen.add(tuple(t))
            total += count
            self.boxes.append((lo, hi))
        if total != self.nonempty and len(self.boxes) == len(bricks):
            self.error("manifest.json: bricks", f"the base bricks' counts add up to {total}, "
                       f"stats.nonempty_voxels is {self.nonempty}")

    def check_blocks(self):
        blocks = self.obj(self.m.get("blocks", {"blocks": [], "groups": []}), "blocks")
        bl = self.arr(blocks.get("blocks", []), "blocks.blocks")
        gr = self.arr(blocks.get("groups", []), "blocks.groups")
        for i, b in enumerate(bl):
            w = f"blocks.blocks[{i}]"
            b = self.obj(b, w)
            s = self.u32(self.field(b, "slab", w), f"{w}.slab")
            lo, hi = self.box(self.field(b, "bbox", w), f"{w}.bbox")
            self.u64(self.field(b, "count", w), f"{w}.count")
            if s >= len(self.slabs):
                self.error(f"manifest.json: {w}.slab", f"{s}, but there are {len(self.slabs)} slabs")
            if not all(lo[a] < hi[a] <= self.dims[a] for a in range(3)):
                self.error(f"manifest.json: {w}.bbox", f"{lo}..{hi} is not inside the volume")
        for i, g in enumerate(gr):
            w = f"blocks.groups[{i}]"
            g = self.obj(g, w)
            for k, j in enumerate(self.arr(self.field(g, "blocks", w), f"{w}.blocks")):
                j = self.u64(j, f"{w}.blocks[{k}]")
                if j >= len(bl):
                    self.error(f"manifest.json: {w}.blocks[{k}]", f"{j}, but there are {len(bl)} blocks")
            self.box(self.field(g, "bbox", w), f"{w}.bbox")

    @staticmethod
    def level_dims(dims, level):
        d = list(dims)
        for _ in range(level):
            d = [-(-v // 2) for v in d]
        return d

    def renderable(self):
        return self.P % BLOCK == 0 and BLOCK <= self.P <= 1024

    def data_tiles(self, dims, level):
        """§8/§10: the tiles whose apron-grown payload meets a base brick's box."""
        P = self.P
        T = [-(-d // P) for d in dims]
        want = set()
        for lo, hi in self.boxes:
            lo = [v >> level for v in lo]
            hi = [((v - 1) >> level) + 1 for v in hi]
            a = [max(lo[i] - APRON, 0) // P for i in range(3)]
            b = [min((hi[i] - 1 + APRON) // P, T[i] - 1) for i in range(3)]
            for z in range(a[2], b[2] + 1):
                for y in range(a[1], b[1] + 1):
                    for x in range(a[0], b[0] + 1):
                        want.add((z, y, x))
        return want

    def check_levels(self):
        m = self.m
        records = self.arr(m.get("records", []), "records")
        ranges = m.get("ranges")
        levels = self.arr(m.get("levels", []), "levels")
        if len(levels) > MAX_LEVELS:
            self.error("manifest.json: levels", f"{len(levels)} pyramid levels (at most {MAX_LEVELS})")
            levels = levels[:MAX_LEVELS]
        todo = []
        if records or ranges is not None:
            todo.append((0, self.dims, records, ranges, "records", "ranges"))
        for i, e in enumerate(levels):
            w = f"levels[{i}]"
            e = self.obj(e, w)
            lv = self.u32(self.field(e, "level", w), f"{w}.level")
            d = self.u32x3(self.field(e, "dims", w), f"{w}.dims")
            want = self.level_dims(self.dims, i + 1)
            if lv != i + 1 or d != want:
                self.error(f"manifest.json: {w}", f"is level {lv} of {d} voxels; level {i + 1} of this "
                           f"store is {want}")
                continue
            todo.append((i + 1, d, self.arr(self.field(e, "records", w), f"{w}.records"),
                         self.field(e, "ranges", w), f"{w}.records", f"{w}.ranges"))
        if todo and not self.renderable():
            self.error("manifest.json: brick_size", f"{self.P} is not a multiple of {BLOCK} from "
                       f"{BLOCK} to 1024, yet the manifest lists brick records or ranges")
            return
        if self.version >= 2 and self.renderable() and ranges is None:
            self.error("manifest.json: ranges", f"null in a version-{self.version} store with a "
                       "renderable brick size")
        self.n_levels = 1 + len(levels)
        for level, dims, recs, rng, rw, gw in todo:
            self.check_level(level, dims, recs, rng, rw, gw)
            self.n_records += len(recs)

    def check_level(self, level, dims, recs, rng, rw, gw):
        P, bpv = self.P, self.bpv
        S = P + 2 * APRON
        rb = S ** 3 * bpv
        T = [-(-d // P) for d in dims]
        fname = self.name("bricks.bin", level)
        size = self.size(fname)
        missing = size is None
        if missing:
            self.error(fname, f"missing (manifest {rw} lists {len(recs)})")
            size = 0
        elif size != len(recs) * rb:
            self.error(fname, f"{size} bytes, manifest {rw} lists {len(recs)} records of "
                       f"{rb} bytes = {len(recs) * rb}")
        tiles, prev = [], None
        f = open(self.path(fname), "rb") if os.path.exists(self.path(fname)) else None
        try:
            for i, r in enumerate(recs):
                w = f"{rw}[{i}]"
                r = self.obj(r, w)
                t = self.u32x3(self.field(r, "tile", w), f"{w}.tile")
                off = self.u64(self.field(r, "offset", w), f"{w}.offset")
                crc = self.u32(self.field(r, "crc32", w), f"{w}.crc32")
                tiles.append(tuple(t))
                if any(t[a] >= T[a] for a in range(3)):
                    self.error(f"manifest.json: {w}.tile", f"{t} is outside the level-{level} grid {T}")
                    continue
                key = (t[2], t[1], t[0])
                if prev is not None and key <= prev:
                    self.error(f"manifest.json: {w}.tile", f"{t} is out of tile order or repeated")
                prev = key
                if off != i * rb:
                    self.error(f"manifest.json: {w}.offset", f"{off}, expected {i * rb} "
                               f"(record {i} of {rb} bytes)")
                if missing:
                    continue
                self.span(f, fname, size, w, off, rb, crc,
                          f"{fname}: brick record {i} (tile {t}, offset {off})")
        finally:
            if f:
                f.close()
        want = self.data_tiles(dims, level)
        have = {(t[2], t[1], t[0]) for t in tiles}
        missing = sorted(want - have)
        extra = sorted(have - want)
        if missing:
            self.error(f"manifest.json: {rw}", f"{len(missing)} data tile(s) the base bricks imply "
                       f"have no record, e.g. tile {list(missing[0][::-1])}")
        if extra:
            self.error(f"manifest.json: {rw}", f"{len(extra)} record(s) for tiles the base bricks do "
                       f"not reach, e.g. tile {list(extra[0][::-1])}")

        # ranges
        rname = self.name("ranges.bin", level)
        if rng is None:
            self.error(f"manifest.json: {gw}", "null, but the level has brick records")
            return
        rng = self.obj(rng, gw)
        rlen = self.u64(self.field(rng, "len", gw), f"{gw}.len")
        rcrc = self.u32(self.field(rng, "crc32", gw), f"{gw}.crc32")
        B = P // BLOCK
        need = len(recs) * B ** 3 * 8
        if rlen != need:
            self.error(f"manifest.json: {gw}.len", f"{rlen}, but {len(recs)} records of {B ** 3} "
                       f"blocks need {need} bytes")
        try:
            with open(self.path(rname), "rb") as rf:
                data = rf.read()
        except FileNotFoundError:
            self.error(rname, "missing")
            return
        if len(data) != rlen:
            self.error(rname, f"{len(data)} bytes, manifest {gw}.len is {rlen}")
        got = zlib.crc32(data)
        if got != rcrc:
            self.error(rname, f"checksum mismatch: crc32 of the file is {got}, manifest {gw}.crc32 "
                       f"is {rcrc}")
            return
        if len(data) != need:
            return
        per = B ** 3 * 8
        for i, t in enumerate(tiles):
            bad = self.bad_block(data[i * per:(i + 1) * per], t, dims, B)
            if bad:
                self.error(f"{rname}: tile {list(t)} (record {i})", bad)
                break
        self.verified.append(f"{len(recs)} level-{level} records")

    def bad_block(self, chunk, t, dims, B):
        """§9: a block inside the volume is lo <= hi, neither NaN; one outside is {+inf, -inf}."""
        P = self.P
        k = 0
        for bz in range(B):
            for by in range(B):
                for bx in range(B):
                    lo, hi = struct.unpack_from("<ff", chunk, 8 * k)
                    k += 1
                    b = (bx, by, bz)
                    outside = any(t[a] * P + BLOCK * b[a] >= dims[a] for a in range(3))
                    if outside:
                        if not (lo == math.inf and hi == -math.inf):
                            return f"block {list(b)} lies outside the volume but is {{{lo}, {hi}}}, not empty"
                    elif math.isnan(lo) or math.isnan(hi) or lo > hi:
                        return f"block {list(b)} has the malformed range {{{lo}, {hi}}}"
        return None

    def check_histogram(self):
        h = self.m.get("histogram")
        if h is None:
            return
        h = self.obj(h, "histogram")
        lo = self.f32(self.field(h, "min", "histogram"), "histogram.min")
        hi = self.f32(self.field(h, "max", "histogram"), "histogram.max")
        bins = self.arr(self.field(h, "bins", "histogram"), "histogram.bins")
        nf = self.u64(h.get("non_finite", 0), "histogram.non_finite")
        if len(bins) != HISTOGRAM_BINS:
            self.error("manifest.json: histogram.bins", f"{len(bins)} bins, expected {HISTOGRAM_BINS}")
        if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
            self.error("manifest.json: histogram", f"min {lo} and max {hi} are not finite with min <= max")
        total = sum(self.u64(b, f"histogram.bins[{i}]") for i, b in enumerate(bins)) + nf
        if total != self.nonempty:
            self.error("manifest.json: histogram", f"bins + non_finite count {total} voxels, "
                       f"stats.nonempty_voxels is {self.nonempty}")

    def check_cache(self):
        cname = self.name("ranges.cache")
        p = self.path(cname)
        if not os.path.isfile(p):
            return
        with open(p, "rb") as f:
            data = f.read()
        if len(data) < 24 or zlib.crc32(data[:-4]) != struct.unpack("<I", data[-4:])[0]:
            self.error(cname, "damaged: its trailing CRC-32 does not match its contents")
            return
        if data[:8] != b"FBRCACH1":
            self.error(cname, f"bad magic {data[:8]!r}, expected b'FBRCACH1'")
            return
        key, n = struct.unpack_from("<IQ", data, 8)
        B = self.P // BLOCK if self.renderable() else 0
        if len(data) != 24 + 12 * n + 8 * n * B ** 3:
            self.error(cname, f"{len(data)} bytes do not fit {n} tiles")
            return
        if key != zlib.crc32(self.manifest_bytes):
            self.warn(cname, "stale (made for another manifest); the renderer recomputes it")
            return
        tiles = [struct.unpack_from("<3I", data, 20 + 12 * i) for i in range(n)]
        want = sorted(self.data_tiles(self.dims, 0))
        if [(t[2], t[1], t[0]) for t in tiles] != want:
            self.error(cname, f"its {n} tiles are not the {len(want)} data tiles of the base bricks "
                       "in tile order")
            return
        per = 8 * B ** 3
        base = 20 + 12 * n
        for i, t in enumerate(tiles):
            bad = self.bad_block(data[base + i * per:base + (i + 1) * per], t, self.dims, B)
            if bad:
                self.error(f"{cname}: tile {list(t)}", bad)
                return
        self.verified.append(cname)

    def check_mosaic(self):
        p = self.path("mosaic.png")
        if not os.path.isfile(p):
            return
        with open(p, "rb") as f:
            data = f.read()
        if data[:8] != b"\x89PNG\r\n\x1a\n":
            self.error("mosaic.png", "not a PNG (bad signature)")
            return
        at, types, idat, ihdr = 8, [], b"", None
        while at + 12 <= len(data):
            n, typ = struct.unpack_from(">I4s", data, at)
            if at + 12 + n > len(data):
                self.error("mosaic.png", f"chunk {typ!r} at byte {at} is cut short")
                return
            body = data[at + 8:at + 8 + n]
            crc = struct.unpack_from(">I", data, at + 8 + n)[0]
            if zlib.crc32(typ + body) != crc:
                self.error("mosaic.png", f"chunk {typ.decode('latin-1')} at byte {at}: CRC-32 mismatch")
                return
            types.append(typ)
            if typ == b"IHDR":
                ihdr = body
            elif typ == b"IDAT":
                idat += body
            at += 12 + n
        if not types or types[0] != b"IHDR" or types[-1] != b"IEND" or at != len(data):
            self.error("mosaic.png", "chunks are not IHDR ... IEND filling the file")
            return
        try:
            raw = zlib.decompress(idat)
        except zlib.error as e:
            self.error("mosaic.png", f"image data does not decompress: {e}")
            return
        w, h, depth, colour, _, _, interlace = struct.unpack(">IIBBBBB", ihdr)
        channels = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}.get(colour)
        if channels and interlace == 0:
            row = (w * channels * depth + 7) // 8
            if len(raw) != h * (1 + row):
                self.error("mosaic.png", f"image data is {len(raw)} bytes, {w}x{h} needs {h * (1 + row)}")
                return
        self.verified.append("mosaic.png")

    def check_leftovers(self):
        other = 1 if self.generation == 0 else 0
        names = ["pieces.bin", "sps.bin", "bricks.bin", "ranges.bin", "ranges.cache"]
        names += [f"{b}.L{l}.{e}" for l in range(1, MAX_LEVELS + 1)
                  for b, e in (("bricks", "bin"), ("ranges", "bin"))]
        present = set(os.listdir(self.store))
        saved = self.generation
        self.generation = other
        stray = sorted(n for n in (self.name(x) for x in names) if n in present)
        self.generation = saved
        if stray:
            self.warn(self.store, f"files of generation {other} are left over from an earlier or "
                      f"interrupted run: {', '.join(stray)}")
        tmp = sorted(n for n in present if n.endswith(".tmp"))
        if tmp:
            self.warn(self.store, f"temporary files of an interrupted run: {', '.join(tmp)}")
        levels = len(self.m.get("levels", []))
        extra = sorted(n for n in present for l in range(levels + 1, MAX_LEVELS + 1)
                       if n in (self.name("bricks.bin", l), self.name("ranges.bin", l)))
        if extra:
            self.warn(self.store, f"files of levels the manifest does not list: {', '.join(extra)}")


def main(argv):
    if len(argv) != 2 or argv[1] in ("-h", "--help"):
        print(__doc__.strip().splitlines()[0], file=sys.stderr)
        print("usage: check-store.py STORE_DIR", file=sys.stderr)
        return 2
    c = Checker(argv[1])
    try:
        c.run()
    except Fatal as e:
        c.errors.append(str(e))
    except OSError as e:
        c.errors.append(f"{e.filename or argv[1]}: {e.strerror or e}")
    for w in c.warnings:
        print(f"warning: {w}", file=sys.stderr)
    if c.errors:
        for e in c.errors[:MAX_ERRORS]:
            print(f"error: {e}")
        if len(c.errors) > MAX_ERRORS:
            print(f"error: … and {len(c.errors) - MAX_ERRORS} more")
        print(f"FAILED: {argv[1]}: {len(c.errors)} problem(s)")
        return 1
    lv = c.n_levels
    n = lambda k, what: f"{k} {what}" + ("" if k == 1 else "s")
    print(f"ok: {argv[1]}: version {c.version}, generation {c.generation}, "
          f"{'x'.join(map(str, c.dims))} {c.voxel}, {n(c.n_pieces, 'piece')}, "
          f"{n(len(c.slabs), 'slab')}, {n(c.n_records, 'brick')} in {n(lv, 'level')} "
          f"(0 to {lv - 1}), checksums verified")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
