//! Determinism: the same inputs give bit-identical layers, propagated
//! labels (with their confidence and doubt) and packages on one thread
//! and on two. Work split over rayon must not change a result: every
//! reduction is ordered, every texel written by one task.

use std::collections::BTreeMap;

use fvv_core::progress::Progress;
use fvv_core::propagate::{PropagateParams, PropagateRequest, propagate};
use fvv_core::sequence::{Sequence, SequenceParams};
use fvv_export::{LayeredParams, export_layered};

const UV: u32 = 128;

fn in_pool<T: Send>(threads: usize, f: impl FnOnce() -> T + Send) -> T {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("thread pool")
        .install(f)
}

fn sample(dir: &std::path::Path) -> Sequence {
    let params = fvv_samples::SampleParams {
        frames: 4,
        image_size: 128,
        uv_size: UV,
        proxy: true,
        drift: 2.0,
        ..Default::default()
    };
    fvv_samples::write_sample(dir, &params, &|_, _| {}).expect("sample");
    Sequence::open(dir, SequenceParams::default()).expect("sequence")
}

#[test]
fn one_and_two_threads_agree_bit_for_bit() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let seq = sample(&tmp.path().join("scene"));

    // Layers: every byte of every layer of two frames.
    let layers = |threads| {
        in_pool(threads, || {
            (0..2)
                .map(|f| {
                    let s = seq.layer_stack(f, UV, 4).expect("layers");
                    s.layers
                        .iter()
                        .map(|l| l.as_raw().clone())
                        .collect::<Vec<_>>()
                })
                .collect::<Vec<_>>()
        })
    };
    let one = layers(1);
    assert!(
        one.iter().flatten().flatten().any(|&b| b != 0),
        "layers are empty"
    );
    assert!(one == layers(2), "layers differ between 1 and 2 threads");

    // Propagation: labels, confidence, expected mIoU and doubt per frame.
    let key = seq
        .scene()
        .load_labels(0)
        .expect("labels")
        .expect("frame 0 labels");
    let keyframes = BTreeMap::from([(0, key)]);
    let grid = seq.grid(UV, UV).expect("grid");
    let params = PropagateParams::default();
    let labels = |threads| {
        in_pool(threads, || {
            propagate(
                &PropagateRequest {
                    sequence: &seq,
                    grid: &grid,
                    range: 0..seq.frames(),
                    keyframes: &keyframes,
                    params: &params,
                    on_frame: None,
                },
                &Progress::new(),
            )
            .expect("propagates")
            .into_iter()
            .map(|r| {
                (
                    r.labels.ids,
                    r.confidence.to_bits(),
                    r.expected_miou.to_bits(),
                    r.doubt,
                )
            })
            .collect::<Vec<_>>()
        })
    };
    let one = labels(1);
    assert_eq!(one.len(), 4);
    assert!(
        !one[3].3.is_empty(),
        "nothing in doubt: the drift is too small to test"
    );
    assert!(
        one == labels(2),
        "propagation differs between 1 and 2 threads"
    );

    // Packages: the files, byte for byte.
    let package = |threads: usize| {
        let out = tmp.path().join(format!("take{threads}.fvvpkg"));
        let p = LayeredParams {
            uv_size: UV,
            layers: 2,
            ..LayeredParams::default()
        };
        in_pool(threads, || {
            export_layered(&seq, &out, &p, &Progress::new())
                .expect("export")
                .expect("not cancelled")
        });
        std::fs::read(&out).expect("package")
    };
    let one = package(1);
    assert!(one.len() > 1000);
    assert!(one == package(2), "packages differ between 1 and 2 threads");
}
