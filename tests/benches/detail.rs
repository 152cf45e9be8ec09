//! The detail split (`fvv_core::detail::split_detail`) of the sample's
//! exact 1024² albedo atlas (five materials), for the default recursive
//! filter and the FFT high-pass at two cutoffs σ, beside the direct 3σ
//! convolution at the smaller σ (the reference they replace; its cost grows
//! with σ, theirs should not) and the seam-aware gutter fill that callers
//! apply first. Throughput is texels of the atlas.

#![allow(
    missing_docs,
    reason = "criterion's macros generate undocumented items"
)]

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use glam::Vec3;

use fvv_core::detail::{DetailFilter, DetailParams, SeamFill, split_detail};

const SIZE: u32 = 1024;

fn split(c: &mut Criterion) {
    let truth = fvv_samples::surface_truth(SIZE);
    let labels = truth.labels.ids.clone();
    let image: Vec<Vec3> = truth
        .albedo
        .iter()
        .zip(&labels)
        .map(|(&a, &l)| if l == 0 { Vec3::ZERO } else { a })
        .collect();
    let mut g = c.benchmark_group("detail_split_1024");
    g.sample_size(10)
        .warm_up_time(std::time::Duration::from_millis(500))
        .measurement_time(std::time::Duration::from_secs(2));
    g.throughput(Throughput::Elements(u64::from(SIZE * SIZE)));
    let cases = [
        (DetailFilter::MaskedGaussian, "fast", 4.0f32),
        (DetailFilter::MaskedGaussian, "fast", 16.0),
        (DetailFilter::Fft, "fft", 4.0),
        (DetailFilter::Fft, "fft", 16.0),
        (DetailFilter::MaskedGaussianDirect, "direct", 4.0),
    ];
    for (filter, name, sigma) in cases {
        let params = DetailParams { filter, sigma };
        g.bench_with_input(BenchmarkId::new(name, sigma), &params, |b, p| {
            b.iter(|| split_detail(&image, &labels, SIZE, SIZE, p).expect("split"));
        });
    }
    let figure = fvv_samples::Figure::new();
    let fill = SeamFill::new(figure.topology(), SIZE, SIZE);
    g.bench_function("seam_fill_apply", |b| {
        let (mut img, mut lab) = (image.clone(), labels.clone());
        b.iter(|| fill.apply(&mut img, &mut lab).expect("fill"));
    });
    g.finish();
}

criterion_group!(benches, split);
criterion_main!(benches);
