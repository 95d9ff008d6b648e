#!/usr/bin/env python3
"""flexblock vs VTK's ray casters, one run (a benchmark, not a test).

Peers (PyPI `vtk`, never a dependency of flexblock):
  * vtkFixedPointVolumeRayCastMapper (CPU, offscreen),
  * vtkGPUVolumeRayCastMapper (OpenGL; run this script under
    `xvfb-run -a -s "-screen 0 1024x1024x24"` so it gets Mesa's llvmpipe).
Same voxels on both sides (the raw volume), 512x512, shaded, step 1/2 voxel,
sample-distance auto-adjust off, opacity unit distance 1 voxel, the TF of
issue #9 in fractions of the data range, VTK's ResetCamera view (30 degrees,
bounding sphere filling the view) reproduced for flexblock. Frame time =
wall time of a steady-state frame with the image on the host: the median of
the frames after the first. flexblock is run as `flexblock render --frames N
--json` (interval_ms per frame: from the previous image on the host to
this one, with recording, passes and readback) at its defaults and on
the exact path (--no-skip).

Usage: benches/peers/vtk_side_by_side.py [--frames 6] [--flexblock target/release/flexblock]
Writes out/bench/vtk_peers.json and prints the table and the ratios.
"""
import argparse, gzip, json, math, os, statistics, subprocess, sys, tempfile, time

import numpy as np
import vtk
from vtk.util import numpy_support

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
TF = [(0.0, (0, 0, 0, 0)), (0.3, (.8, .5, .4, 0)), (0.4, (.9, .7, .6, .1)),
      (0.6, (1, 1, 1, .8)), (1.0, (1, 1, 1, .9))]


def load(name):
    d = os.path.join(ROOT, "data-cache")
    if name == "brainsmall":
        raw = open(os.path.join(d, "brainsmall.den"), "rb").read()[62:]
        a = np.frombuffer(raw, np.uint8).reshape(84, 128, 128)
        return a, (1.0, 1.0, 1.0), ["data-cache/brainsmall.den", "--dims", "128x128x84", "--voxel", "u8", "--offset", "62"]
    if name == "ch2":
        r = vtk.vtkNIFTIImageReader()
        r.SetFileName(os.path.join(d, "ch2.nii.gz"))
        r.Update()
        img = r.GetOutput()
        nx, ny, nz = img.GetDimensions()
        a = numpy_support.vtk_to_numpy(img.GetPointData().GetScalars()).reshape(nz, ny, nx)
        return np.ascontiguousarray(a), img.GetSpacing(), ["data-cache/ch2.nii.gz"]
    if name.startswith("demo"):
        # The demo shape at side N (1024: 1 GiB), raw as the lod bench's
        # `--child raw` writes it; flexblock renders its store (with levels).
        n = int(name[4:])
        raw = os.path.join(d, "lod", f"demo-{n}.raw")
        store = os.path.join(d, "lod", f"demo-{n}.store")
        if not (os.path.exists(raw) and os.path.isdir(store)):
            raise SystemExit(f"run `cargo bench -p flexblock-benches --bench lod` and "
                             f"`target/release/deps/lod-* --child raw {n} {raw}` first")
        a = np.fromfile(raw, np.uint8).reshape(n, n, n)
        return a, (1.0, 1.0, 1.0), ["--store", store]
    raise SystemExit(f"unknown volume {name}")


def vtk_image(a, spacing):
    img = vtk.vtkImageData()
    nz, ny, nx = a.shape
    img.SetDimensions(nx, ny, nz)
    img.SetSpacing(*spacing)
    arr = numpy_support.numpy_to_vtk(a.ravel(), deep=True, array_type=vtk.VTK_UNSIGNED_CHAR)
    img.GetPointData().SetScalars(arr)
    return img


def vtk_frames(a, spacing, mapper_kind, frames, size=512):
    lo, hi = float(a.min()), float(a.max())
    color, opacity = vtk.vtkColorTransferFunction(), vtk.vtkPiecewiseFunction()
    for f, (r, g, b, al) in TF:
        v = lo + f * (hi - lo)
        color.AddRGBPoint(v, r, g, b)
        opacity.AddPoint(v, al)
    prop = vtk.vtkVolumeProperty()
    prop.SetColor(color)
    prop.SetScalarOpacity(opacity)
    prop.SetScalarOpacityUnitDistance(min(spacing))
    prop.SetInterpolationTypeToLinear()
    prop.ShadeOn()
    prop.SetAmbient(0.3); prop.SetDiffuse(0.7); prop.SetSpecular(0.25); prop.SetSpecularPower(24)
    m = vtk.vtkFixedPointVolumeRayCastMapper() if mapper_kind == "fixed-point" else vtk.vtkGPUVolumeRayCastMapper()
    m.SetInputData(vtk_image(a, spacing))
    m.AutoAdjustSampleDistancesOff()
    m.SetSampleDistance(0.5 * min(spacing))
    if mapper_kind == "fixed-point":
        m.SetInteractiveSampleDistance(0.5 * min(spacing))
        m.SetImageSampleDistance(1.0)
        m.SetMinimumImageSampleDistance(1.0)
        m.SetMaximumImageSampleDistance(1.0)
    vol = vtk.vtkVolume(); vol.SetMapper(m); vol.SetProperty(prop)
    ren = vtk.vtkRenderer(); ren.AddVolume(vol); ren.SetBackground(0, 0, 0)
    win = vtk.vtkRenderWindow(); win.SetSize(size, size); win.AddRenderer(ren)
    if mapper_kind == "fixed-point":
        win.SetOffScreenRendering(1)
    ren.ResetCamera()
    cam = ren.GetActiveCamera()
    times = []
    for _ in range(frames):
        t = time.perf_counter()
        win.Render()
        px = vtk.vtkUnsignedCharArray()
        win.GetRGBACharPixelData(0, 0, size - 1, size - 1, 0, px)
        times.append((time.perf_counter() - t) * 1e3)
    info = {"view_angle": cam.GetViewAngle(), "distance": cam.GetDistance(),
            "renderer": win.ReportCapabilities().split("\n")[1:4] if mapper_kind == "gpu" else "cpu"}
    return times, info


def flexblock_frames(exe, args, a, spacing, distance, frames, extra):
    lo, hi = float(a.min()), float(a.max())
    tf = {"name": "issue-9", "points": [{"value": lo + f * (hi - lo), "rgba": list(c)} for f, c in TF]}
    with tempfile.TemporaryDirectory() as tmp:
        tfp = os.path.join(tmp, "tf.json")
        json.dump(tf, open(tfp, "w"))
        cmd = [exe, "render", *args, "--size", "512x512", "--shading", "--step", "0.5", "--tf", tfp,
               "--fov", "30", "--eye", f"0,0,{distance}", "--target", "0,0,0",
               "--frames", str(frames), "--orbit-deg", "0", "--json", "-o", os.path.join(tmp, "f.exr"), *extra]
        env = dict(os.environ, FLEXBLOCK_VALIDATION="0")
        out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, env=env)
        if out.returncode != 0:
            raise SystemExit(f"flexblock failed: {out.stderr}")
        lines = [json.loads(l) for l in out.stdout.splitlines()]
        stats = [l["stats"] for l in lines if "frame" in l]
    # Frames are pipelined (frame i + 1 is submitted before frame i is read
    # back): the steady-state frame time is the interval between images on
    # the host, not one frame's submit-to-host latency.
    return [s.get("interval_ms", s["frame_ms"]) for s in stats], stats[-1]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=6)
    ap.add_argument("--flexblock", default=os.path.join(ROOT, "target/release/flexblock"))
    ap.add_argument("--volumes", default="ch2,brainsmall")
    ap.add_argument("--skip-gpu", action="store_true", help="no vtkGPUVolumeRayCastMapper (no X server)")
    o = ap.parse_args()
    rows = []
    for name in o.volumes.split(","):
        a, spacing, args = load(name)
        med = lambda t: statistics.median(t[1:]) if len(t) > 1 else t[0]
        fp, info = vtk_frames(a, spacing, "fixed-point", o.frames)
        row = {"volume": name, "dims": list(a.shape[::-1]), "vtk_fixed_point_ms": med(fp), "vtk_camera": info}
        if not o.skip_gpu:
            g, ginfo = vtk_frames(a, spacing, "gpu", o.frames)
            row["vtk_gpu_ms"] = med(g)
            row["vtk_gpu_renderer"] = ginfo["renderer"]
        variants = [("flexblock_default", []), ("flexblock_exact", ["--exact"]),
                    ("flexblock_exact_no_skip", ["--exact", "--no-skip"])]
        if "--store" in args:
            # Level of detail from the store's pyramid: the default bias,
            # and level 0 everywhere (bias -30) for the cost of one pass.
            variants += [("flexblock_lod_auto", ["--lod", "auto"]),
                         ("flexblock_lod_auto_level0", ["--lod", "auto", "--lod-bias", "-30"])]
        for label, extra in variants:
            t, s = flexblock_frames(o.flexblock, args, a, spacing, info["distance"], o.frames, extra)
            row[label + "_ms"] = med(t)
            px = 512 * 512
            row[label] = {"samples_per_pixel": s["samples"] / px, "gpu_ms": s["gpu_ms"],
                          "ns_per_sample": (s["gpu_ms"] or 0) * 1e6 / max(s["samples"], 1),
                          "tiles_skipped": s.get("tiles_skipped"), "tiles_total": s.get("tiles_total"),
                          "passes": s.get("passes", 1), "converged": s.get("converged"),
                          "levels_sampled": s.get("levels_sampled")}
        rows.append(row)
        print(json.dumps(row), flush=True)
    print()
    print(f"{'volume':<11} {'VTK FP ms':>10} {'VTK GPU ms':>11} {'fb default':>11} {'fb exact':>9} {'fb no-skip':>11} {'vs FP':>7} {'vs GPU':>7}")
    for r in rows:
        if "flexblock_lod_auto_ms" in r:
            a = r["flexblock_lod_auto_ms"]
            print(f"{r['volume']}: --lod auto {a:.1f} ms ({a / r['vtk_fixed_point_ms']:.2f}x VTK fixed-point), "
                  f"level 0 in one pass {r['flexblock_lod_auto_level0_ms']:.1f} ms, --lod 0 multipass {r['flexblock_default_ms']:.1f} ms")
        f = r["flexblock_default_ms"]
        g = r.get("vtk_gpu_ms", float("nan"))
        print(f"{r['volume']:<11} {r['vtk_fixed_point_ms']:>10.1f} {g:>11.1f} {f:>11.1f} {r['flexblock_exact_ms']:>9.1f} "
              f"{r['flexblock_exact_no_skip_ms']:>11.1f} {f / r['vtk_fixed_point_ms']:>6.2f}x {f / g:>6.2f}x   (targets <= 0.5x, <= 0.25x)")
    os.makedirs(os.path.join(ROOT, "out/bench"), exist_ok=True)
    json.dump({"rows": rows, "frames": o.frames}, open(os.path.join(ROOT, "out/bench/vtk_peers.json"), "w"), indent=1)


if __name__ == "__main__":
    main()
