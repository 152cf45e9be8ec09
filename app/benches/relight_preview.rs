//! What each edit of the studio's relit preview costs on the CPU at the
//! default 1024² atlas of the sample's figure (the path a machine without
//! a hardware GPU takes; `fvv-player`'s `relight` bench times the WGSL
//! pass). Every case is one edit as the studio handles it:
//! - `full`: a fresh source, Eq. 2 from nothing (the baseline);
//! - `slider`: a k_d, i_s or ρ change, on the cached shading factors;
//! - `light_strength`: a light's strength, on the same cached factors
//!   (strengths enter only when shading);
//! - `light_moved`: a light's direction: its shadow map and its factors
//!   (`light_moved_shadow_map` and `light_moved_factors` time the two
//!   halves apart);
//! - `cutoff`: σ, the detail job's filter (off the UI thread).

#![allow(
    missing_docs,
    reason = "criterion's macros generate undocumented items"
)]

use std::time::Duration;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use glam::Vec3;

use fvv_app::studio::{CpuRelit, InputIds, RelitSource};
use fvv_core::detail::{DetailParams, split_detail};
use fvv_core::layers::UvAtlas;
use fvv_core::relight::{
    Light, Lighting, MaterialParams, RelightInput, SurfaceTexels, default_sigma,
};
use fvv_core::shading::{ShadowMap, ShadowParams};

const SIZE: u32 = 1024;

fn materials(is: f32) -> Vec<MaterialParams> {
    let mut m = vec![MaterialParams::default(); 256];
    for (id, p) in m.iter_mut().enumerate().take(6).skip(1) {
        *p = MaterialParams {
            kd: Vec3::new(0.2 + 0.1 * id as f32, 0.5, 0.4),
            is,
            rho: 1.0,
        };
    }
    m
}

fn lighting(dir: Vec3, strength: f32) -> Lighting {
    Lighting {
        ambient: 0.25,
        diffuse: 0.75,
        lights: vec![Light {
            direction: dir.normalize(),
            strength,
        }],
    }
}

fn preview(c: &mut Criterion) {
    let figure = fvv_samples::Figure::new();
    let topo = figure.topology();
    let positions = figure.positions(0, 1);
    let atlas = UvAtlas::new(topo, SIZE, 2).expect("atlas");
    let surface = SurfaceTexels::new(&atlas, topo, &positions).expect("surface");
    let truth = fvv_samples::surface_truth(SIZE);
    let labels = truth.labels.ids.clone();
    let albedo: Vec<Vec3> = truth
        .albedo
        .iter()
        .zip(&labels)
        .map(|(&a, &l)| if l == 0 { Vec3::ZERO } else { a })
        .collect();
    let sigma = default_sigma(SIZE);
    let detail = split_detail(
        &albedo,
        &labels,
        SIZE,
        SIZE,
        &DetailParams {
            sigma,
            ..DetailParams::default()
        },
    )
    .expect("split")
    .detail;
    let dirs = [Vec3::new(0.5, 0.7, 0.6), Vec3::new(-0.6, 0.5, 0.5)];
    let shadow = |d: Vec3| {
        ShadowMap::new(
            &positions,
            &topo.tris,
            d.normalize(),
            ShadowParams::default(),
        )
    };
    let shadows = [vec![shadow(dirs[0])], vec![shadow(dirs[1])]];
    let lights = [lighting(dirs[0], 1.0), lighting(dirs[0], 0.6)];
    let mats = [materials(0.1), materials(0.3)];
    let eye = Vec3::new(0.3, 1.2, 3.0);
    let ids = |shadows: u64| InputIds {
        surface: 1,
        detail: 1,
        shadows,
    };

    let mut g = c.benchmark_group("studio_preview_1024");
    g.sample_size(10)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(3));
    g.throughput(Throughput::Elements(u64::from(SIZE * SIZE)));
    let at = |m: usize, l: usize, s: usize| RelightInput {
        surface: &surface,
        labels: &labels,
        detail: &detail,
        materials: &mats[m],
        lighting: &lights[l],
        shadows: &shadows[s],
        eye,
    };
    g.bench_function("full", |b| {
        b.iter(|| {
            CpuRelit::default()
                .relit(&at(0, 0, 0), ids(1))
                .expect("relit")
        });
    });
    let mut cpu = CpuRelit::default();
    let mut k = 0usize;
    g.bench_function("slider", |b| {
        b.iter(|| {
            k += 1;
            cpu.relit(&at(k % 2, 0, 0), ids(1)).expect("relit")
        });
    });
    g.bench_function("light_strength", |b| {
        b.iter(|| {
            k += 1;
            cpu.relit(&at(0, k % 2, 0), ids(1)).expect("relit")
        });
    });
    g.bench_function("light_moved", |b| {
        b.iter(|| {
            k += 1;
            let s = vec![shadow(dirs[k % 2])];
            let lit = lighting(dirs[k % 2], 1.0);
            let input = RelightInput {
                lighting: &lit,
                shadows: &s,
                ..at(0, 0, 0)
            };
            cpu.relit(&input, ids(10 + k as u64)).expect("relit")
        });
    });
    // The two halves of `light_moved`: the shadow map alone, and the
    // factors and shading with shadow maps made beforehand.
    g.bench_function("light_moved_shadow_map", |b| {
        b.iter(|| {
            k += 1;
            shadow(dirs[k % 2])
        });
    });
    g.bench_function("light_moved_factors", |b| {
        b.iter(|| {
            k += 1;
            let lit = lighting(dirs[k % 2], 1.0);
            let input = RelightInput {
                lighting: &lit,
                shadows: &shadows[k % 2],
                ..at(0, 0, 0)
            };
            cpu.relit(&input, ids(10 + k as u64)).expect("relit")
        });
    });
    g.bench_function("cutoff", |b| {
        b.iter(|| {
            k += 1;
            let p = DetailParams {
                sigma: if k.is_multiple_of(2) {
                    sigma
                } else {
                    sigma / 2.0
                },
                ..DetailParams::default()
            };
            split_detail(&albedo, &labels, SIZE, SIZE, &p).expect("split")
        });
    });
    g.finish();
}

criterion_group!(benches, preview);
criterion_main!(benches);
