//! Criterion benchmarks of the algorithms under label propagation, each at
//! several sizes with a baseline in the same run:
//!
//! - `dis_flow`: DIS optical flow at the UltraFast, Fast and Medium
//!   presets on a smooth texture under a known smooth warp; baseline: the
//!   same call inside a one-thread rayon pool.
//! - `maxflow`: Boykov–Kolmogorov max-flow on 4-connected grids with the
//!   noisy terminal links of a binary segmentation; baseline: Dinic's
//!   algorithm (`fvv_tests::reference::dinic_maxflow`, checked against BK
//!   in its unit tests and on every bench input below).
//! - `alpha_expansion`: noisy 4-label Voronoi segmentations with a
//!   contrast-sensitive Potts term, at the default stopping rule and at one
//!   cycle; baseline: iterated conditional modes, the simple greedy solver
//!   (`fvv_tests::reference::icm`; no simpler exact solver exists for
//!   multi-label Potts). ICM is faster but stops at a higher energy; the
//!   energies are printed once per size so the times can be read with them.
//!
//! Throughput is in texels (grid nodes). Inputs are seeded
//! (`fvv_core::rng::Rng`), so runs compare. Sample counts and times are
//! kept small so that `cargo bench -p fvv-tests --bench propagation --
//! --quick` stays well under two minutes on two cores.

#![allow(
    missing_docs,
    reason = "criterion's macros generate undocumented items"
)]

use std::time::Duration;

use criterion::{
    BenchmarkGroup, BenchmarkId, Criterion, SamplingMode, Throughput, criterion_group,
    criterion_main, measurement::WallTime,
};

use fvv_core::flow::{FlowParams, Preset, dis_flow};
use fvv_core::graphcut::{ExpansionParams, alpha_expansion, energy};
use fvv_tests::inputs::{flow_pair, grid_network, segmentation};
use fvv_tests::reference::{dinic_maxflow, icm};

/// Settings shared by the groups: few samples, short times. Every
/// benchmark here takes milliseconds per iteration, where flat sampling
/// (the same iteration count per sample) keeps the sample count honest.
fn configure(g: &mut BenchmarkGroup<'_, WallTime>) {
    g.sample_size(10)
        .warm_up_time(Duration::from_millis(300))
        .measurement_time(Duration::from_secs(1))
        .sampling_mode(SamplingMode::Flat);
}

fn one_thread() -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("one-thread pool")
}

fn texels(size: u32) -> Throughput {
    Throughput::Elements(u64::from(size) * u64::from(size))
}

fn flow(c: &mut Criterion) {
    let single = one_thread();
    let mut g = c.benchmark_group("dis_flow");
    configure(&mut g);
    for size in [128u32, 256, 512] {
        let p = flow_pair(size, 1);
        g.throughput(texels(size));
        for preset in [Preset::UltraFast, Preset::Fast, Preset::Medium] {
            let params = FlowParams::preset(preset);
            let run = || dis_flow(&p.a, &p.valid, &p.b, &p.valid, &params).expect("flow");
            g.bench_function(BenchmarkId::new(format!("{preset:?}"), size), |b| {
                b.iter(run)
            });
            g.bench_function(BenchmarkId::new(format!("{preset:?}_1thread"), size), |b| {
                b.iter(|| single.install(run))
            });
        }
    }
    g.finish();
}

fn maxflow(c: &mut Criterion) {
    let mut g = c.benchmark_group("maxflow");
    configure(&mut g);
    for size in [64u32, 128, 256] {
        let net = grid_network(size, 2);
        // A baseline that disagrees would time the wrong thing.
        let (bk, dinic) = (net.to_graph().maxflow(), dinic_maxflow(&net));
        assert!(
            (bk - dinic).abs() <= 1e-4 * dinic.max(1.0),
            "{size}²: bk {bk} dinic {dinic}"
        );
        g.throughput(texels(size));
        // Both include building the graph from the same edge list, as a
        // one-off cut would. `bk_rerun` solves a built graph again, as the
        // moves of alpha-expansion do (rows built once, capacities reloaded).
        g.bench_function(BenchmarkId::new("bk", size), |b| {
            b.iter(|| net.to_graph().maxflow())
        });
        let mut built = net.to_graph();
        g.bench_function(BenchmarkId::new("bk_rerun", size), |b| {
            b.iter(|| built.maxflow())
        });
        g.bench_function(BenchmarkId::new("dinic", size), |b| {
            b.iter(|| dinic_maxflow(&net))
        });
    }
    g.finish();
}

/// ICM's sweep limit, above what it needs: on these inputs its last change
/// comes in sweep 5, 9 and 10 at 64², 128² and 256², and it stops after
/// the next sweep, which changes nothing.
const ICM_SWEEPS: usize = 20;

fn expansion(c: &mut Criterion) {
    let mut g = c.benchmark_group("alpha_expansion");
    configure(&mut g);
    let one_cycle = ExpansionParams {
        max_cycles: 1,
        ..ExpansionParams::default()
    };
    for size in [64u32, 128, 256] {
        let s = segmentation(size, 4, 3);
        let p = s.problem();
        g.throughput(texels(size));
        let solve = |params: &ExpansionParams| {
            alpha_expansion(&p, &s.start, params).expect("valid problem")
        };
        eprintln!(
            "alpha_expansion {size}², 4 labels: energy {:.1} at the start, {:.1} by ICM, {:.1} after one cycle, {:.1} at the default",
            energy(&p, &s.start).expect("valid problem"),
            icm(&p, &s.start, ICM_SWEEPS).expect("valid problem").1,
            solve(&one_cycle).1,
            solve(&ExpansionParams::default()).1,
        );
        g.bench_function(BenchmarkId::new("default", size), |b| {
            b.iter(|| solve(&ExpansionParams::default()))
        });
        g.bench_function(BenchmarkId::new("one_cycle", size), |b| {
            b.iter(|| solve(&one_cycle))
        });
        g.bench_function(BenchmarkId::new("icm", size), |b| {
            b.iter(|| icm(&p, &s.start, ICM_SWEEPS).expect("valid problem"))
        });
    }
    g.finish();
}

// The propagation step that uses all three is benched in `propagate_step.rs`.

criterion_group!(benches, flow, maxflow, expansion);
criterion_main!(benches);
