#!/usr/bin/env python3
"""Render-node benchmark (issue #10; not a test): for ch2 and the uneven
generated volume of the partition benchmark, calibrate a cost profile, then
at N = 2, 4, 8, 16 per tree method: max/mean bytes and work, predicted and
measured parallel frame time (computed from per-node GPU times on one
device), composite GPU ms by chain and by tree, and duplicated bytes. Also
what re-partitioning after a transfer-function change gains.

Drives the release `flexblock` binary through its JSON output. Writes
out/bench/nodes.json and prints the tables. Validation off.
Usage: python3 benches/nodes.py [--quick]
"""

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BIN = ROOT / "target" / "release" / "flexblock"
OUT = ROOT / "out" / "bench"
WORK = ROOT / "target" / "bench-nodes"
QUICK = "--quick" in sys.argv
ENV = dict(os.environ, FLEXBLOCK_VALIDATION="0", RUST_LOG="warn")
METHODS = ["grid", "grid-3d", "kd", "slab-kd", "moving-walls"]


def run(args, json_out=True):
    p = subprocess.run([str(BIN)] + [str(a) for a in args], capture_output=True, text=True, env=ENV)
    if p.returncode != 0:
        raise SystemExit(f"flexblock {' '.join(map(str, args))} failed:\n{p.stderr}")
    if not json_out:
        return p.stderr
    lines = [l for l in p.stdout.splitlines() if l.strip()]
    try:
        return json.loads(p.stdout)
    except json.JSONDecodeError:
        return json.loads(lines[-1])


def run_frames(args):
    """Per-frame stats of a render with --frames and --json (mean over an orbit)."""
    p = subprocess.run([str(BIN)] + [str(a) for a in args], capture_output=True, text=True, env=ENV)
    if p.returncode != 0:
        raise SystemExit(f"flexblock {' '.join(map(str, args))} failed:\n{p.stderr}")
    lines = [json.loads(l) for l in p.stdout.splitlines() if l.startswith("{")]
    return [l["stats"] for l in lines if "frame" in l]


def uneven(n, path):
    """The partition benchmark's uneven volume: thin rods and three blobs."""
    import numpy as np

    s = float(n)
    z, y, x = np.meshgrid(*(np.arange(n, dtype=np.float32) / s,) * 3, indexing="ij")
    u, v, w = x, y, z

    def rod(a, b):
        return (np.abs(a) < 0.006) & (np.abs(b) < 0.006)

    def blob(c, r):
        return (u - c[0]) ** 2 + (v - c[1]) ** 2 + (w - c[2]) ** 2 < r * r

    m = rod(u - 0.1, v - 0.1) | rod(v - 0.9, w - 0.2) | rod(u - 0.5, w - 0.85) | rod(u - w, v - 0.5)
    m |= blob([0.75, 0.25, 0.7], 0.12) | blob([0.3, 0.7, 0.3], 0.08) | blob([0.8, 0.8, 0.15], 0.05)
    (m.astype(np.uint8) * 200).tofile(path)


def stores():
    WORK.mkdir(parents=True, exist_ok=True)
    out = {}
    ch2 = ROOT / "data-cache" / "ch2.nii.gz"
    if ch2.exists():
        s = WORK / "ch2.store"
        if not (s / "manifest.json").exists():
            run(["prep", ch2, "--out", s, "--nonzero"], json_out=False)
        out["ch2"] = s
    else:
        print("ch2 not fetched (scripts/fetch-data.sh): uneven volume only")
    n = 128 if QUICK else 256
    raw = WORK / f"uneven-{n}.raw"
    s = WORK / f"uneven-{n}.store"
    if not (s / "manifest.json").exists():
        uneven(n, raw)
        run(["prep", raw, "--dims", f"{n}x{n}x{n}", "--voxel", "u8", "--nonzero", "--brick", "16",
             "--out", s], json_out=False)
    out[f"uneven-{n}"] = s
    return out


def bench(name, store, nodes_list, size, views):
    profile = store / "cost-profile.json"
    cal = run(["partition", "--store", store, "--calibrate", "--calibrate-nodes", "27",
               "--views", views, "--size", size, "--profile", profile, "--json"])
    rows = []
    for n in nodes_list:
        for one_cell in (False, True):
            methods = METHODS if not one_cell else ["moving-walls"]
            if n & (n - 1):
                methods = [m for m in methods if m != "kd"]
            args = ["partition", "--store", store, "--nodes", n, "--method", ",".join(methods),
                    "--profile", profile, "--measure", "--views", views, "--size", size, "--json",
                    "--out", WORK / f"{name}-parts"]
            if one_cell:
                args.append("--one-cell-per-node")
            for r in run(args):
                r["one_cell_per_node"] = one_cell
                label = r["method"] + (" (1/node)" if one_cell else "")
                comp = {}
                for method in ("chain", "tree"):
                    part = WORK / f"{name}-parts" / f"{r['method']}-{n}.json"
                    out = run(["render", "--store", store, "--partition", part, "--composite", method,
                               "--size", size, "--frames", 3, "--orbit-deg", 40,
                               "-o", WORK / "nodes.exr", "--json"])
                    last = out["last_frame"]
                    comp[method] = last["composite"]["gpu_ms"]
                    r["duplicated_bytes"] = last["duplicated_bytes"]
                    r["images"] = last["images"]
                r["composite_chain_ms"] = comp["chain"]
                r["composite_tree_ms"] = comp["tree"]
                r["label"] = label
                rows.append(r)
    return {"calibration": cal, "rows": rows}


def tf_change(name, store, size, views):
    """Walls for TF A, rendered under TF B, against walls re-made for B."""
    out = {}
    profile = store / "cost-profile.json"
    parts = WORK / f"{name}-tf"
    for tf in ("default", "opaque"):
        run(["partition", "--store", store, "--nodes", 8, "--method", "moving-walls",
             "--one-cell-per-node", "--profile", profile, "--predictor", "samples", "--tf", tf,
             "--out", parts / tf, "--json"])
    for made_for in ("default", "opaque"):
        part = parts / made_for / "moving-walls-8.json"
        frames = run_frames(["render", "--store", store, "--partition", part, "--tf", "opaque",
                             "--size", size, "--frames", 8, "--orbit-deg", 45, "-o", WORK / "tf.exr",
                             "--json"])
        n = len(frames)
        out[f"made for {made_for}, rendered with opaque"] = {
            "parallel_gpu_ms": sum(f["parallel_gpu_ms"] for f in frames) / n,
            "serial_gpu_ms": sum(f["serial_gpu_ms"] for f in frames) / n,
            "frames": n,
        }
    return out


def main():
    if not BIN.exists():
        raise SystemExit("build first: cargo build --release -p flexblock")
    OUT.mkdir(parents=True, exist_ok=True)
    nodes_list = [2, 4] if QUICK else [2, 4, 8, 16]
    size, views = ("128x128", 4) if QUICK else ("256x256", 8)
    report = {}
    for name, store in stores().items():
        print(f"== {name}")
        b = bench(name, store, nodes_list, size, views)
        b["tf_change"] = tf_change(name, store, size, views)
        report[name] = b
        best = b["calibration"]["best"]
        print(f"calibration: kept {best['predictor']}, {best['per_image_ms']:.2f} ms/image + "
              f"{best['per_unit_ms']:.3e} ms/unit, held-out error {100 * best['held_out_error']:.1f}%")
        print(f"{'N':>3} {'method':<22} {'cells':>5} {'max/mean B':>10} {'max/mean W':>10} "
              f"{'pred ms':>8} {'meas ms':>8} {'err %':>6} {'chain ms':>8} {'tree ms':>8} {'dup MiB':>8}")
        for r in b["rows"]:
            err = 100 * (r["predicted_ms"] - r["parallel_ms_computed"]) / r["parallel_ms_computed"]
            print(f"{r['nodes']:>3} {r['label']:<22} {r['cells']:>5} {r['max_over_mean']:>10.3f} "
                  f"{r['max_over_mean_work']:>10.3f} {r['predicted_ms']:>8.1f} "
                  f"{r['parallel_ms_computed']:>8.1f} {err:>6.1f} {r['composite_chain_ms']:>8.2f} "
                  f"{r['composite_tree_ms']:>8.2f} {r['duplicated_bytes'] / 2**20:>8.2f}")
        for k, v in b["tf_change"].items():
            print(f"TF change: {k}: mean of {v['frames']} orbit frames: parallel {v['parallel_gpu_ms']:.1f} ms, serial {v['serial_gpu_ms']:.1f} ms")
    (OUT / "nodes.json").write_text(json.dumps(report, indent=1))
    print(f"wrote {OUT / 'nodes.json'}")


if __name__ == "__main__":
    main()
