//! The cell-tree across ranks (docs/algorithms.md §15): frames traced as
//! 2 and 4 ranks' parts, rays routed between them by hand through the wire
//! encoding in bulk-synchronous rounds. The ranks' tree parts, merged, are
//! the tree one process builds; each rank's fetches — under max-work, and
//! under the schedule planned from the previous frame's tree — equal this
//! file's own round-by-round simulation of its share on the single-process
//! tree; images and ray counts are the single-process frame's.

use flexblock_raytrace::cells::CellGrid;
use flexblock_raytrace::celltree::{CellTree, NodeId, ROOT};
use flexblock_raytrace::celltree_ranks::{
    fetches_per_rank, merge, plan_ranks, replay_ranks, PartTree,
};
use flexblock_raytrace::scene::SceneFile;
use flexblock_raytrace::schedule::{MaxWork, PlanShare, Scheduler};
use flexblock_raytrace::search::{beam_width, plan};
use flexblock_raytrace::test_scenes::{cloud, MIXED};
use flexblock_raytrace::tracer::{
    cell_owner, trace_parts, Frame, QueueTracer, RayCounts, TraceOptions,
};
use flexblock_raytrace::world::World;
use flexblock_raytrace::Camera;
use std::path::Path;

fn world(toml: &str) -> World {
    let s = SceneFile::parse(toml, "test.toml").expect("scene");
    World::build(&s, Path::new(".")).expect("world")
}

fn trace(
    t: &QueueTracer,
    cam: &Camera,
    schedulers: &mut [Box<dyn Scheduler>],
) -> (Vec<Frame>, Vec<PartTree>) {
    let p = trace_parts(t, cam, schedulers).expect("parts");
    (p.frames, p.trees)
}

/// The oracle: each rank `r` following `schedules[r]` on `tree`, round by
/// round, by rescanning every node for readiness. A node is ready to its
/// cell's owner when not processed and its parent is the root, or was
/// processed on the same rank, or on another rank in an earlier round. A
/// pick is the first unused entry of its schedule with a ready node in its
/// cell, else the cell with the most rays ready (ties: lowest cell); it
/// processes every ready node of that cell. Fetches with `capacity` cells
/// resident, least recently used evicted.
fn simulate(
    tree: &CellTree,
    schedules: &[Vec<u32>],
    owner: &dyn Fn(u32) -> usize,
    capacity: usize,
) -> Vec<u64> {
    let ranks = schedules.len();
    let n = tree.len() + 1;
    // (rank, round) a node was processed in.
    let mut done: Vec<Option<(usize, usize)>> = vec![None; n];
    done[0] = Some((usize::MAX, 0));
    let mut used: Vec<Vec<bool>> = schedules.iter().map(|s| vec![false; s.len()]).collect();
    let mut resident: Vec<Vec<u32>> = vec![Vec::new(); ranks];
    let mut fetches = vec![0u64; ranks];
    let mut round = 1;
    while done.iter().any(Option::is_none) {
        assert!(round < 10_000, "the simulation does not end");
        for r in 0..ranks {
            loop {
                let mut ready: Vec<(u32, NodeId, u64)> = Vec::new();
                for i in 1..n as NodeId {
                    let (cell, parent, rays, _) = tree.node(i);
                    if done[i as usize].is_some() || owner(cell) != r {
                        continue;
                    }
                    let ok = match done[parent as usize] {
                        None => false,
                        Some(_) if parent == ROOT => true,
                        Some((pr, pround)) => pr == r || pround < round,
                    };
                    if ok {
                        ready.push((cell, i, rays));
                    }
                }
                if ready.is_empty() {
                    break;
                }
                let has = |c: u32| ready.iter().any(|x| x.0 == c);
                let schedule = &schedules[r];
                let cell = match (0..schedule.len()).find(|&i| !used[r][i] && has(schedule[i])) {
                    Some(i) => {
                        used[r][i] = true;
                        schedule[i]
                    }
                    None => {
                        let mut best: Option<(u64, u32)> = None;
                        for &(c, _, _) in &ready {
                            let sum: u64 = ready.iter().filter(|x| x.0 == c).map(|x| x.2).sum();
                            let better = match best {
                                None => true,
                                Some((s, bc)) => sum > s || (sum == s && c < bc),
                            };
                            if better {
                                best = Some((sum, c));
                            }
                        }
                        best.expect("ready").1
                    }
                };
                for &(c, i, _) in &ready {
                    if c == cell {
                        done[i as usize] = Some((r, round));
                    }
                }
                let res = &mut resident[r];
                if let Some(k) = res.iter().position(|&x| x == cell) {
                    res.remove(k);
                } else {
                    fetches[r] += 1;
                    if res.len() == capacity {
                        res.remove(0);
                    }
                }
                res.push(cell);
            }
        }
        round += 1;
    }
    fetches
}

fn max_diff(frames: &[Frame], single: &Frame) -> f32 {
    let mut image = vec![[0.0f32; 4]; single.image.pixels.len()];
    for f in frames {
        for (a, b) in image.iter_mut().zip(&f.image.pixels) {
            for c in 0..4 {
                a[c] += b[c];
            }
        }
    }
    image
        .iter()
        .zip(&single.image.pixels)
        .flat_map(|(a, b)| (0..4).map(move |c| (a[c] - b[c]).abs()))
        .fold(0.0, f32::max)
}

fn schedulers(schedules: &[Vec<u32>]) -> Vec<Box<dyn Scheduler>> {
    schedules
        .iter()
        .map(|s| Box::new(PlanShare::new(s.clone())) as Box<dyn Scheduler>)
        .collect()
}

#[test]
fn ranks_build_the_one_process_tree_and_fetch_as_their_share_is_simulated() {
    let scenes = [
        ("mixed 2³", MIXED.to_string(), 2),
        ("mixed 3³", MIXED.to_string(), 3),
        ("cloud with volume shadows 3³", cloud(true, false, true), 3),
    ];
    for (name, text, n) in &scenes {
        let w = world(text);
        let g = CellGrid::new(w.bounds, [*n; 3]);
        let cells = g.len();
        let (cam0, cam1) = (w.camera(0, 20.0), w.camera(1, 20.0));
        for capacity in [1usize, 2] {
            let options = TraceOptions {
                capacity,
                ..Default::default()
            };
            let t = QueueTracer::new(&w, g, options);
            let single0 = t.trace(&cam0, &mut MaxWork).expect("trace");
            let single1 = t.trace(&cam1, &mut MaxWork).expect("trace");
            let shared = plan(&single0.tree, beam_width(&single0.tree), capacity).schedule;
            for ranks in [2usize, 4] {
                let owner = |c: u32| cell_owner(c, cells, ranks);
                let what = format!("{name}, capacity {capacity}, {ranks} ranks");
                // Frame 0 under max-work on every rank.
                let mut mw: Vec<Box<dyn Scheduler>> = (0..ranks)
                    .map(|_| Box::new(MaxWork) as Box<dyn Scheduler>)
                    .collect();
                let (frames, parts) = trace(&t, &cam0, &mut mw);
                let merged = merge(&parts).expect("merge");
                assert_eq!(
                    merged.signature(),
                    single0.tree.signature(),
                    "{what}: the merged tree is the one-process tree"
                );
                let none = vec![Vec::new(); ranks];
                let got: Vec<u64> = frames.iter().map(|f| f.fetches).collect();
                let want = simulate(&single0.tree, &none, &owner, capacity);
                assert_eq!(got, want, "{what}, max-work: fetches per rank");
                let lib = fetches_per_rank(&replay_ranks(&merged, &none, &owner), capacity);
                assert_eq!(lib, want, "{what}, max-work: replay_ranks");
                assert!(max_diff(&frames, &single0) < 1e-5, "{what}: frame 0 image");
                // Frame 1 under schedules planned from frame 0's tree: the
                // one-process plan shared, and plan_ranks' choice.
                let chosen = plan_ranks(&merged, &owner, ranks, capacity);
                let mw_fetches = fetches_per_rank(&replay_ranks(&merged, &none, &owner), capacity);
                let key = |f: &[u64]| (f.iter().max().copied(), f.iter().sum::<u64>());
                assert!(
                    key(&chosen.fetches) <= key(&mw_fetches),
                    "{what}: plan_ranks vs max-work"
                );
                for schedules in [vec![shared.clone(); ranks], chosen.schedules.clone()] {
                    let (frames, parts) = trace(&t, &cam1, &mut schedulers(&schedules));
                    let merged1 = merge(&parts).expect("merge");
                    assert_eq!(
                        merged1.signature(),
                        single1.tree.signature(),
                        "{what}: frame 1 tree"
                    );
                    let got: Vec<u64> = frames.iter().map(|f| f.fetches).collect();
                    let want = simulate(&single1.tree, &schedules, &owner, capacity);
                    assert_eq!(got, want, "{what}, planned: fetches per rank");
                    let lib =
                        fetches_per_rank(&replay_ranks(&merged1, &schedules, &owner), capacity);
                    assert_eq!(lib, want, "{what}, planned: replay_ranks");
                    let leftovers: Vec<u32> = frames.iter().map(|f| f.leftover_picks).collect();
                    let lib: Vec<u32> = replay_ranks(&merged1, &schedules, &owner)
                        .iter()
                        .map(|r| r.leftovers)
                        .collect();
                    assert_eq!(leftovers, lib, "{what}: leftover picks per rank");
                    let mut created = RayCounts::default();
                    for f in &frames {
                        created.merge(&f.created);
                    }
                    assert_eq!(created, single1.created, "{what}: ray counts");
                    assert!(max_diff(&frames, &single1) < 1e-5, "{what}: frame 1 image");
                }
                // The chosen schedules on the frame they were planned from:
                // the fetches plan_ranks replayed.
                let (frames, _) = trace(&t, &cam0, &mut schedulers(&chosen.schedules));
                let got: Vec<u64> = frames.iter().map(|f| f.fetches).collect();
                assert_eq!(got, chosen.fetches, "{what}: a plan on its own frame");
            }
        }
    }
}
