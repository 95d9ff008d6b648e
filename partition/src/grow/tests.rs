//! Region growing against an in-core seeded flood fill written here,
//! independently of the slab algorithm.

use super::*;
use crate::{Volume, VoxelData};
use proptest::prelude::*;
use std::collections::VecDeque;

/// In-core oracle: BFS from every seed over qualifying voxels. With
/// `Bridge`, slices without a qualifying voxel are removed first and the
/// remaining ones are adjacent.
fn oracle(
    q: &[bool],
    dims: [usize; 3],
    seeds: &[[u32; 3]],
    conn: Connectivity,
    empty: EmptySlices,
) -> Vec<bool> {
    let [nx, ny, nz] = dims;
    let area = nx * ny;
    let keep: Vec<usize> = (0..nz)
        .filter(|&z| empty == EmptySlices::Break || q[z * area..(z + 1) * area].contains(&true))
        .collect();
    let mut pos = vec![usize::MAX; nz];
    for (k, &z) in keep.iter().enumerate() {
        pos[z] = k;
    }
    let mut mask = vec![false; q.len()];
    let mut queue = VecDeque::new();
    for s in seeds {
        let i = (s[2] as usize * ny + s[1] as usize) * nx + s[0] as usize;
        if q[i] && !mask[i] {
            mask[i] = true;
            queue.push_back((s[0] as i64, s[1] as i64, pos[s[2] as usize] as i64));
        }
    }
    let r: i64 = 1;
    while let Some((x, y, k)) = queue.pop_front() {
        for dz in -r..=r {
            for dy in -r..=r {
                for dx in -r..=r {
                    let manhattan = dx.abs() + dy.abs() + dz.abs();
                    if manhattan == 0 || (conn == Connectivity::Six && manhattan != 1) {
                        continue;
                    }
                    let (xx, yy, kk) = (x + dx, y + dy, k + dz);
                    if xx < 0
                        || yy < 0
                        || kk < 0
                        || xx >= nx as i64
                        || yy >= ny as i64
                        || kk >= keep.len() as i64
                    {
                        continue;
                    }
                    let j = (keep[kk as usize] * ny + yy as usize) * nx + xx as usize;
                    if q[j] && !mask[j] {
                        mask[j] = true;
                        queue.push_back((xx, yy, kk));
                    }
                }
            }
        }
    }
    mask
}

fn volume_of(q: &[bool], dims: [usize; 3]) -> Volume {
    let data = q.iter().map(|&b| if b { 200u8 } else { 10 }).collect();
    Volume::new(
        [dims[0] as u32, dims[1] as u32, dims[2] as u32],
        [1.0; 3],
        VoxelData::U8(data),
    )
    .expect("volume")
}

fn run(
    q: &[bool],
    dims: [usize; 3],
    seeds: &[[u32; 3]],
    conn: Connectivity,
    slab: u32,
    empty: EmptySlices,
) -> (Vec<bool>, GrowReport) {
    let v = volume_of(q, dims);
    let dir = tempfile::tempdir().expect("temp");
    let params = GrowParams {
        channel: Default::default(),
        lo: 100.0,
        hi: 255.0,
        seeds: seeds.to_vec(),
        connectivity: conn,
        slab,
        empty,
        temp_dir: dir.path().to_path_buf(),
    };
    let mut mask = vec![false; q.len()];
    let area = dims[0] * dims[1];
    let mut next = 0;
    let report = grow(&mut v.slices(), &params, None, &mut |z, m| {
        assert_eq!(z as usize, next, "slices come in z order");
        next += 1;
        mask[z as usize * area..(z as usize + 1) * area].copy_from_slice(m);
        Ok(())
    })
    .expect("grow");
    assert_eq!(next, dims[2], "every slice emitted once");
    assert_eq!(
        std::fs::read_dir(dir.path()).expect("ls").count(),
        0,
        "temporary files removed"
    );
    (mask, report)
}

fn check(
    name: &str,
    q: &[bool],
    dims: [usize; 3],
    seeds: &[[u32; 3]],
    conn: Connectivity,
    slab: u32,
    empty: EmptySlices,
) -> GrowReport {
    let (got, report) = run(q, dims, seeds, conn, slab, empty);
    let want = oracle(q, dims, seeds, conn, empty);
    let diff = got.iter().zip(&want).filter(|(a, b)| a != b).count();
    assert_eq!(
        diff, 0,
        "{name}: {diff} voxels differ from the in-core flood fill ({report:?})"
    );
    assert_eq!(
        report.mask_voxels,
        want.iter().filter(|&&b| b).count() as u64
    );
    report
}

struct Grid {
    q: Vec<bool>,
    dims: [usize; 3],
}

impl Grid {
    fn new(dims: [usize; 3]) -> Self {
        Self {
            q: vec![false; dims.iter().product()],
            dims,
        }
    }
    fn set(&mut self, x: usize, y: usize, z: usize) {
        self.q[(z * self.dims[1] + y) * self.dims[0] + x] = true;
    }
}

#[test]
fn u_shape_whose_arms_meet_in_a_later_slab() {
    let mut g = Grid::new([7, 3, 12]);
    for z in 0..11 {
        g.set(1, 1, z);
        g.set(5, 1, z);
    }
    for x in 1..=5 {
        g.set(x, 1, 11);
    }
    for slab in 1..=5 {
        let r = check(
            "U",
            &g.q,
            g.dims,
            &[[5, 1, 0]],
            Connectivity::Six,
            slab,
            EmptySlices::Break,
        );
        assert!(r.face_unions > 0);
    }
    // Seeded arm A alone gets B through the bend at the top.
    let (m, _) = run(
        &g.q,
        g.dims,
        &[[1, 1, 0]],
        Connectivity::Six,
        3,
        EmptySlices::Break,
    );
    // Voxel (5, 1, 0): index (z·3 + y)·7 + x.
    assert!(m[7 + 5], "the other arm's bottom is reached");
}

#[test]
fn helix_crossing_many_slabs() {
    let mut g = Grid::new([16, 16, 40]);
    for z in 0..40 {
        let a = z as f32 * 0.45;
        let (x, y) = (
            (8.0 + 5.0 * a.cos()).round() as usize,
            (8.0 + 5.0 * a.sin()).round() as usize,
        );
        g.set(x, y, z);
        g.set((x + 1).min(15), y, z);
        g.set(x, (y + 1).min(15), z);
    }
    for conn in [Connectivity::Six, Connectivity::TwentySix] {
        for slab in [1, 2, 3, 7] {
            let seed = g.q.iter().position(|&b| b).expect("voxel");
            let s = [(seed % 16) as u32, (seed / 16 % 16) as u32, 0];
            check("helix", &g.q, g.dims, &[s], conn, slab, EmptySlices::Break);
        }
    }
}

#[test]
fn fork_and_join_report_split_and_merge() {
    // Trunk z 0..4, two branches z 4..8, joined again z 8..12 (slab = 4).
    let mut g = Grid::new([8, 3, 12]);
    for z in 0..12 {
        if (4..8).contains(&z) {
            g.set(1, 1, z);
            g.set(6, 1, z);
        } else {
            for x in 1..=6 {
                g.set(x, 1, z);
            }
        }
    }
    let r = check(
        "fork-join",
        &g.q,
        g.dims,
        &[[3, 1, 0]],
        Connectivity::Six,
        4,
        EmptySlices::Break,
    );
    assert_eq!((r.splits, r.merges), (1, 1), "{r:?}");
}

#[test]
fn diagonal_contact_joins_only_under_26() {
    let mut g = Grid::new([4, 4, 4]);
    g.set(1, 1, 1);
    g.set(2, 2, 2);
    let (m6, _) = run(
        &g.q,
        g.dims,
        &[[1, 1, 1]],
        Connectivity::Six,
        2,
        EmptySlices::Break,
    );
    let (m26, _) = run(
        &g.q,
        g.dims,
        &[[1, 1, 1]],
        Connectivity::TwentySix,
        2,
        EmptySlices::Break,
    );
    let far = (2 * 4 + 2) * 4 + 2;
    assert!(!m6[far] && m26[far]);
    check(
        "diag6",
        &g.q,
        g.dims,
        &[[1, 1, 1]],
        Connectivity::Six,
        2,
        EmptySlices::Break,
    );
    check(
        "diag26",
        &g.q,
        g.dims,
        &[[1, 1, 1]],
        Connectivity::TwentySix,
        2,
        EmptySlices::Break,
    );
}

#[test]
fn empty_slices_break_or_bridge() {
    let mut g = Grid::new([3, 3, 9]);
    for z in (0..4).chain(6..9) {
        g.set(1, 1, z);
    }
    for slab in [1, 2, 3] {
        for empty in [EmptySlices::Break, EmptySlices::Bridge] {
            let r = check(
                "empty",
                &g.q,
                g.dims,
                &[[1, 1, 0]],
                Connectivity::Six,
                slab,
                empty,
            );
            assert_eq!(r.empty_slices, 2);
            let expect = if empty == EmptySlices::Break { 4 } else { 7 };
            assert_eq!(r.mask_voxels, expect, "{empty:?} slab {slab}");
        }
    }
}

#[test]
fn seeds_on_slab_boundaries() {
    let mut g = Grid::new([5, 5, 8]);
    for z in 0..8 {
        g.set(2, 2, z);
        if z % 3 == 0 {
            g.set(0, 0, z); // isolated dots on many slices
        }
    }
    for slab in 1..=4 {
        let seeds = [[2, 2, slab - 1], [2, 2, slab], [0, 0, 3]];
        check(
            "boundary seeds",
            &g.q,
            g.dims,
            &seeds,
            Connectivity::Six,
            slab,
            EmptySlices::Break,
        );
        check(
            "boundary seeds 26",
            &g.q,
            g.dims,
            &seeds,
            Connectivity::TwentySix,
            slab,
            EmptySlices::Break,
        );
    }
}

#[test]
fn bad_seeds_and_params_are_errors_naming_the_field() {
    let g = Grid::new([4, 4, 4]);
    let v = volume_of(&g.q, g.dims);
    let dir = tempfile::tempdir().expect("temp");
    let mut p = GrowParams {
        channel: Default::default(),
        lo: 100.0,
        hi: 255.0,
        seeds: vec![[9, 0, 0]],
        connectivity: Connectivity::Six,
        slab: 2,
        empty: EmptySlices::Break,
        temp_dir: dir.path().to_path_buf(),
    };
    let e = grow(&mut v.slices(), &p, None, &mut |_, _| Ok(()))
        .expect_err("outside")
        .to_string();
    assert!(e.contains("seed") && e.contains("outside"), "{e}");
    p.seeds = vec![[1, 1, 1]];
    let e = grow(&mut v.slices(), &p, None, &mut |_, _| Ok(()))
        .expect_err("not in range")
        .to_string();
    assert!(
        e.contains("seed") && e.contains("value 10") && e.contains("[100, 255]"),
        "{e}"
    );
    assert_eq!(
        std::fs::read_dir(dir.path()).expect("ls").count(),
        0,
        "temporary files removed on error"
    );
    p.slab = 0;
    assert!(grow(&mut v.slices(), &p, None, &mut |_, _| Ok(())).is_err());
}

#[test]
fn cancellation_removes_temporary_files() {
    let mut g = Grid::new([4, 4, 4]);
    g.set(1, 1, 1);
    let v = volume_of(&g.q, g.dims);
    let dir = tempfile::tempdir().expect("temp");
    let p = GrowParams {
        channel: Default::default(),
        lo: 100.0,
        hi: 255.0,
        seeds: vec![[1, 1, 1]],
        connectivity: Connectivity::Six,
        slab: 2,
        empty: EmptySlices::Break,
        temp_dir: dir.path().to_path_buf(),
    };
    let cancel = AtomicBool::new(true);
    let e = grow(&mut v.slices(), &p, Some(&cancel), &mut |_, _| Ok(())).expect_err("cancelled");
    assert!(e.to_string().contains("interrupted"));
    assert_eq!(std::fs::read_dir(dir.path()).expect("ls").count(), 0);
}

/// Random volumes near the percolation threshold, many slab sizes: the
/// result equals the oracle, and unions across slab faces really happen.
#[test]
fn random_volumes_near_percolation_equal_the_oracle() {
    use proptest::test_runner::{Config, TestRunner};
    let cases = std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(64);
    let mut runner = TestRunner::new(Config::with_cases(cases));
    let unions = std::cell::Cell::new(0u64);
    let strategy = (
        4usize..=32,
        4usize..=32,
        4usize..=32,
        1u32..=4,
        any::<bool>(),
        any::<bool>(),
        any::<u64>(),
        0.25f64..0.35,
    );
    runner
        .run(&strategy, |(nx, ny, nz, slab, c26, bridge, seed, fill)| {
            let mut rng = crate::test_data::XorShift(seed | 1);
            let mut rnd = || rng.unit();
            let dims = [nx, ny, nz];
            let q: Vec<bool> = (0..nx * ny * nz).map(|_| rnd() < fill).collect();
            let on: Vec<usize> = (0..q.len()).filter(|&i| q[i]).collect();
            prop_assume!(!on.is_empty());
            let seeds: Vec<[u32; 3]> = (0..3)
                .map(|_| {
                    let i = on[(rnd() * on.len() as f64) as usize % on.len()];
                    [
                        (i % nx) as u32,
                        (i / nx % ny) as u32,
                        (i / (nx * ny)) as u32,
                    ]
                })
                .collect();
            let conn = if c26 {
                Connectivity::TwentySix
            } else {
                Connectivity::Six
            };
            let empty = if bridge {
                EmptySlices::Bridge
            } else {
                EmptySlices::Break
            };
            let (got, report) = run(&q, dims, &seeds, conn, slab, empty);
            let want = oracle(&q, dims, &seeds, conn, empty);
            prop_assert!(
                got == want,
                "differs from oracle: {dims:?} slab {slab} {conn:?} {empty:?}"
            );
            unions.set(unions.get() + report.face_unions);
            Ok(())
        })
        .unwrap_or_else(|e| panic!("{e}"));
    assert!(unions.get() > 0, "no union across slab faces ever happened");
    println!(
        "{cases} random cases, {} unions across slab faces",
        unions.get()
    );
}

/// The real MRI volumes with a threshold range, seeded near the centre:
/// exact against the oracle for two slab sizes and both connectivities.
#[test]
fn real_mri_volumes_equal_the_oracle() {
    use crate::formats::open_source;
    use crate::test_data::real_data;
    let brain = crate::RawLayout {
        dims: [128, 128, 84],
        voxel: crate::VoxelType::U8,
        endian: crate::Endian::Little,
        offset: 62,
        spacing: [1.0; 3],
    };
    for (name, layout, lo, hi) in [
        ("brainsmall.den", Some(brain), 40.0, 255.0),
        ("ch2.nii.gz", None, 60.0, 255.0),
        ("ch2bet.nii.gz", None, 50.0, 120.0),
    ] {
        let v = Volume::load(
            open_source(&real_data(name), layout)
                .expect("open")
                .as_mut(),
        )
        .expect("load");
        let d = v.dims.map(|x| x as usize);
        let q: Vec<bool> = (0..v.data.voxel_count())
            .map(|i| {
                let x = qualify_value(&v.data, i);
                lo <= x && x <= hi
            })
            .collect();
        let centre = [d[0] / 2, d[1] / 2, d[2] / 2];
        let seed = (0..q.len())
            .filter(|&i| q[i])
            .min_by_key(|&i| {
                let p = [i % d[0], i / d[0] % d[1], i / (d[0] * d[1])];
                (0..3)
                    .map(|a| p[a].abs_diff(centre[a]).pow(2))
                    .sum::<usize>()
            })
            .expect("a qualifying voxel");
        let seeds = [[
            (seed % d[0]) as u32,
            (seed / d[0] % d[1]) as u32,
            (seed / (d[0] * d[1])) as u32,
        ]];
        for (conn, slab) in [(Connectivity::Six, 20), (Connectivity::TwentySix, 7)] {
            let dir = tempfile::tempdir().expect("temp");
            let params = GrowParams {
                channel: Default::default(),
                lo,
                hi,
                seeds: seeds.to_vec(),
                connectivity: conn,
                slab,
                empty: EmptySlices::Break,
                temp_dir: dir.path().to_path_buf(),
            };
            let area = d[0] * d[1];
            let mut got = vec![false; q.len()];
            let report = grow(&mut v.slices(), &params, None, &mut |z, m| {
                got[z as usize * area..(z as usize + 1) * area].copy_from_slice(m);
                Ok(())
            })
            .expect("grow");
            let want = oracle(&q, d, &seeds, conn, EmptySlices::Break);
            let diff = got.iter().zip(&want).filter(|(a, b)| a != b).count();
            println!(
                "{name} [{lo}, {hi}] {conn:?} slab {slab}: {} mask voxels, {} face unions, {} splits, {} merges, {diff} differ",
                report.mask_voxels, report.face_unions, report.splits, report.merges
            );
            assert_eq!(diff, 0, "{name}: differs from the in-core flood fill");
            assert!(
                report.mask_voxels > 1000 && report.face_unions > 0,
                "{name}: {report:?}"
            );
        }
    }
}

#[test]
fn multichannel_grows_on_the_chosen_channel() {
    // Red ramps along x, green is constant 200: thresholding red > 100 keeps
    // the right half, green keeps everything.
    let (nx, ny, nz) = (8usize, 4usize, 4usize);
    let mut rgb = Vec::new();
    for _z in 0..nz {
        for _y in 0..ny {
            for x in 0..nx {
                rgb.extend_from_slice(&[(x * 30) as u8, 200, 0]);
            }
        }
    }
    let v = Volume::new(
        [nx as u32, ny as u32, nz as u32],
        [1.0; 3],
        VoxelData::Rgb8(rgb),
    )
    .expect("rgb");
    let dir = tempfile::tempdir().expect("temp");
    let count = |channel: Channel| {
        let p = GrowParams {
            channel,
            lo: 101.0,
            hi: 255.0,
            seeds: vec![[7, 0, 0]],
            connectivity: Connectivity::Six,
            slab: 2,
            empty: EmptySlices::Break,
            temp_dir: dir.path().to_path_buf(),
        };
        grow(&mut v.slices(), &p, None, &mut |_, _| Ok(()))
            .expect("grow")
            .mask_voxels
    };
    assert_eq!(count(Channel::Index(0)), 4 * 4 * 4, "red > 100 at x = 4..8");
    assert_eq!(count(Channel::Index(1)), 8 * 4 * 4, "green everywhere");
    assert_eq!(
        channel_value(&v.data, 5, Channel::Luminance).round(),
        (0.2126f64 * 150.0 + 0.7152 * 200.0).round()
    );
}

#[test]
fn u8_qualify_range_is_the_threshold_test() {
    let edges = [
        f64::NEG_INFINITY,
        -3.0,
        -0.5,
        0.0,
        0.25,
        1.0,
        59.5,
        60.0,
        127.999,
        200.0,
        254.5,
        255.0,
        255.5,
        300.0,
        f64::INFINITY,
    ];
    for &lo in &edges {
        for &hi in &edges {
            let range = super::u8_range(lo, hi);
            for x in 0..=255u8 {
                let want = lo <= f64::from(x) && f64::from(x) <= hi;
                let got = range.is_some_and(|(a, span)| x.wrapping_sub(a) <= span);
                assert_eq!(got, want, "{x} in [{lo}, {hi}]");
            }
        }
    }
}

/// Runs of a random slice, each its own label (1, 2, …), slice-relative.
fn random_runs(r: &mut impl FnMut(u64) -> u64, nx: usize, ny: usize) -> Vec<LabelRun> {
    let density = 1 + r(99);
    let bits: Vec<bool> = (0..nx * ny).map(|_| r(100) < density).collect();
    let mut runs = Vec::new();
    for y in 0..ny {
        labels::for_runs(&bits[y * nx..(y + 1) * nx], |a, b| {
            let label = runs.len() as u32 + 1;
            runs.push(LabelRun {
                start: y * nx + a,
                len: (b - a) as u32,
                label,
            });
        });
    }
    runs
}

#[test]
fn run_pairs_across_a_face_equal_the_voxel_neighbours() {
    let mut r = crate::test_data::xorshift(0x0bad_cafe);
    for _ in 0..400 {
        let (nx, ny) = (1 + r(20) as usize, 1 + r(12) as usize);
        let (prev, cur) = (random_runs(&mut r, nx, ny), random_runs(&mut r, nx, ny));
        let dense = |runs: &[LabelRun]| {
            let mut d = vec![0u32; nx * ny];
            for run in runs {
                d[run.start..run.start + run.len as usize].fill(run.label);
            }
            d
        };
        let (p, c) = (dense(&prev), dense(&cur));
        for conn in [Connectivity::Six, Connectivity::TwentySix] {
            let w = usize::from(conn == Connectivity::TwentySix);
            let mut want = HashSet::new();
            for y in 0..ny {
                for x in 0..nx {
                    if c[y * nx + x] == 0 {
                        continue;
                    }
                    for yy in y.saturating_sub(w)..(y + w + 1).min(ny) {
                        for xx in x.saturating_sub(w)..(x + w + 1).min(nx) {
                            if p[yy * nx + xx] != 0 {
                                want.insert((p[yy * nx + xx], c[y * nx + x]));
                            }
                        }
                    }
                }
            }
            let mut got = HashSet::new();
            across_pairs(&prev, &cur, [nx, ny, 2], conn, |a, b| {
                got.insert((a, b));
            });
            assert_eq!(got, want, "{nx}x{ny} {conn:?}");
        }
    }
}
