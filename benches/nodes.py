#!/usr/bin/env python3
"""Render-node benchmark (issue #10; not a test): for ch2 and the uneven
generated volume of the partition benchmark, at N = 2, 4, 8, 16: calibrate
a cost profile (to choose partitions by), then per tree method and `--method
auto`, all timed together with a new calibration in interleaved rounds (the
host's speed drifts): max/mean bytes and
work, predicted frame time (the profile's, and the view predictor's over the
held-out views), the parallel frame time computed from per-node GPU times on
one device (median of 3 rounds per view, their CV beside), the view
prediction's error, the parallel time measured with each node on its own
thread and device where the cores allow (LP_NUM_THREADS=1), composite GPU ms
by chain and by tree, and duplicated bytes; then per N whether auto's pick
measures fastest. Also what re-partitioning after a transfer-function change
gains.

Drives the release `flexblock` binary through its JSON output. Writes
out/bench/nodes.json and prints the tables. Validation off.
Usage: python3 benches/nodes.py [--quick] [--no-extras]  (numpy needed:
a venv with numpy, e.g. python3 -m venv v && v/bin/pip install numpy;
--no-extras skips the composite renders and the TF-change study)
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
# One lavapipe thread per device everywhere: the profile is fitted on the
# device the partitions are measured on, and two nodes on their own
# threads then fit this machine's two cores (parallel_ms_measured).
ENV = dict(os.environ, FLEXBLOCK_VALIDATION="0", RUST_LOG="warn", LP_NUM_THREADS="1")
EXTRAS = "--no-extras" not in sys.argv
METHODS = ["grid", "grid-3d", "kd", "slab-kd", "moving-walls"]


def run(args, json_out=True, env=None):
    p = subprocess.run([str(BIN)] + [str(a) for a in args], capture_output=True, text=True, env=env or ENV)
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
    rows, cals = [], {}
    # A first calibration: the profile the partitions are chosen by (walls'
    # orientation, auto's pick) at every N.
    first = run(["partition", "--store", store, "--calibrate", "--calibrate-nodes", "2,8,27",
                 "--views", views, "--size", size, "--profile", profile, "--json"])
    for n in nodes_list:
        for one_cell in (False, True):
            # auto: every tree method, then the one predicted fastest. Each
            # command calibrates again in the same interleaved timing rounds
            # as its partitions (--calibrate --measure): this host's speed
            # drifts by tens of percent over minutes, and a fit made minutes
            # before would read that drift as prediction error. The fit
            # still sees only the 3D grids, on the even views.
            methods = ["auto"] if not one_cell else ["moving-walls"]
            args = ["partition", "--store", store, "--nodes", n, "--method", ",".join(methods),
                    "--profile", profile, "--measure", "--calibrate", "--calibrate-nodes", "2,8,27",
                    "--views", views, "--size", size, "--json", "--out", WORK / f"{name}-parts"]
            if one_cell:
                args.append("--one-cell-per-node")
            for r in run(args):
                r["one_cell_per_node"] = one_cell
                label = r["method"] + (" (1/node)" if one_cell else "")
                if r["method"] == "auto":
                    label = f"auto: {r['auto']['method']}"
                comp = {"chain": float("nan"), "tree": float("nan")}
                r["duplicated_bytes"], r["images"] = float("nan"), None
                for method in ("chain", "tree") if EXTRAS else ():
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
            key = f"{n}" + (" (1/node)" if one_cell else "")
            cals[key] = json.loads(profile.read_text())
    return {"calibration": first, "calibrations": cals, "rows": rows}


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
        b["tf_change"] = tf_change(name, store, size, views) if EXTRAS else {}
        report[name] = b
        best = b["calibration"]["best"]
        print(f"calibration: kept {best['predictor']}, {best['per_image_ms']:.2f} ms/image + "
              f"{best['per_unit_ms']:.3e} ms/unit, held-out error {100 * best['held_out_error']:.1f}%")
        for n, cal in b["calibrations"].items():
            view = cal.get("view") or {}
            if view:
                print(f"view fit beside N={n}: held-out image error {100 * view['held_out_error']:.1f}%, frames "
                      f"{100 * view['held_out_frame_error']:.1f}% (worst partition "
                      f"{100 * view['worst_partition_error']:.1f}%), rounds' CV {100 * view['held_out_cv']:.1f}%")
        print(f"{'N':>3} {'method':<22} {'cells':>5} {'max/mean B':>10} {'max/mean W':>10} "
              f"{'pred ms':>8} {'view ms':>8} {'meas ms':>8} {'view err':>8} {'CV %':>5} {'thr ms':>7} "
              f"{'chain ms':>8} {'tree ms':>8} {'dup MiB':>8}")
        for r in b["rows"]:
            meas = r["parallel_ms_computed"]
            ve = r.get("view_prediction_error")
            thr = r.get("parallel_ms_measured")
            print(f"{r['nodes']:>3} {r['label']:<22} {r['cells']:>5} {r['max_over_mean']:>10.3f} "
                  f"{r['max_over_mean_work']:>10.3f} {r['predicted_ms']:>8.1f} "
                  f"{r.get('predicted_held_out_ms', float('nan')):>8.1f} {meas:>8.1f} "
                  f"{100 * ve if ve is not None else float('nan'):>7.1f}% {100 * r.get('repeat_cv', 0):>5.1f} "
                  f"{thr if thr is not None else float('nan'):>7.1f} {r['composite_chain_ms']:>8.2f} "
                  f"{r['composite_tree_ms']:>8.2f} {r['duplicated_bytes'] / 2**20:>8.2f}")
        # Targets: auto's pick against the measured fastest; the DP against
        # the best baseline; the worst and median held-out view errors.
        for n in sorted({r["nodes"] for r in b["rows"]}):
            rs = [r for r in b["rows"] if r["nodes"] == n and not r["one_cell_per_node"]]
            auto = next((r for r in rs if r["method"] == "auto"), None)
            tree_rows = [r for r in rs if r["method"] != "auto"]
            if not auto or not tree_rows:
                continue
            fastest = min(tree_rows, key=lambda r: r["parallel_ms_computed"])
            base = [r for r in tree_rows if r["method"] in ("grid", "grid-3d", "kd", "slab-kd")]
            walls = next((r for r in tree_rows if r["method"] == "moving-walls"), None)
            best_base = min(base, key=lambda r: r["parallel_ms_computed"]) if base else None
            errs = sorted(abs(r["view_prediction_error"]) for r in tree_rows if "view_prediction_error" in r)
            gap = 100 * (auto["parallel_ms_computed"] / fastest["parallel_ms_computed"] - 1)
            line = (f"N={n}: auto picked {auto['auto']['method']} ({auto['parallel_ms_computed']:.1f} ms), "
                    f"measured fastest {fastest['method']} ({fastest['parallel_ms_computed']:.1f} ms): {gap:+.1f}%")
            if walls and best_base:
                line += (f"; walls {walls['parallel_ms_computed']:.1f} vs best baseline "
                         f"{best_base['method']} {best_base['parallel_ms_computed']:.1f} ms")
            if errs:
                line += f"; view error median {100 * errs[len(errs) // 2]:.1f}%, worst {100 * errs[-1]:.1f}%"
            print(line)
        # The Done-when bound: per partition, the median held-out error
        # within max(10 %, 2 x the rounds' CV).
        parts = [r for r in b["rows"] if r["method"] != "auto" and "view_prediction_error" in r]
        within = sum(abs(r["view_prediction_error"]) <= 0.10 for r in parts)
        bound = sum(abs(r["view_prediction_error"]) <= max(0.10, 2 * r.get("repeat_cv", 0)) for r in parts)
        print(f"partitions within 10 %: {within} of {len(parts)}; within max(10 %, 2 CV): {bound} of {len(parts)}")
        for k, v in b["tf_change"].items():
            print(f"TF change: {k}: mean of {v['frames']} orbit frames: parallel {v['parallel_gpu_ms']:.1f} ms, serial {v['serial_gpu_ms']:.1f} ms")
    (OUT / "nodes.json").write_text(json.dumps(report, indent=1))
    print(f"wrote {OUT / 'nodes.json'}")


if __name__ == "__main__":
    main()
