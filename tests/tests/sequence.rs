//! The sequence service on the built-in sample: layer stacks built once
//! and then read from the cache, a cache that no longer fits rebuilt, label
//! grids of any size, and errors that name the frame.

use fvv_core::layers::LayerParams;
use fvv_core::sequence::{Sequence, SequenceError, SequenceParams, TopLayers};
use fvv_tests::small_sample;

#[test]
fn stacks_come_from_the_cache_when_it_fits() {
    let dir = tempfile::tempdir().expect("tempdir");
    small_sample(dir.path(), 2, false);
    let cache = dir.path().join("cache");
    let params = SequenceParams {
        cache: Some(cache.clone()),
        ..SequenceParams::default()
    };
    let seq = Sequence::open(dir.path(), params.clone()).expect("scene");
    assert!(!seq.is_cached(1, 64, 2));
    let built = seq.layer_stack(1, 64, 2).expect("built");
    assert_eq!(built, seq.build_stack(1, 64, 2).expect("uncached"));
    assert!(seq.is_cached(1, 64, 2));
    assert!(!seq.is_cached(0, 64, 2), "only frame 1 was asked for");
    assert!(!seq.is_cached(1, 64, 1), "another λ is another cache");

    // A second sequence on the same folder reads the files back exactly.
    let again = Sequence::open(dir.path(), params.clone()).expect("scene");
    assert!(again.is_cached(1, 64, 2));
    assert_eq!(again.layer_stack(1, 64, 2).expect("cached"), built);
    // Corrupt the cached layer: it is rebuilt, not trusted.
    let layer = cache.join("uv64-l2/frame_0001/layer_0.png");
    std::fs::write(&layer, b"not a png").expect("overwrite");
    assert_eq!(again.layer_stack(1, 64, 2).expect("rebuilt"), built);

    // Other builder parameters: the cache does not fit and is not used.
    let other = Sequence::open(
        dir.path(),
        SequenceParams {
            layer: LayerParams {
                min_cos: 0.3,
                ..LayerParams::default()
            },
            ..params
        },
    )
    .expect("scene");
    assert!(!other.is_cached(1, 64, 2));
    assert_ne!(other.layer_stack(1, 64, 2).expect("built"), built);

    // Clearing the cache removes the folder; the next request builds again.
    again.clear_cache().expect("cleared");
    assert!(!cache.exists());
    assert!(!again.is_cached(1, 64, 2));
    assert_eq!(again.layer_stack(1, 64, 2).expect("rebuilt"), built);
    assert!(again.is_cached(1, 64, 2));
}

#[test]
fn top_layers_on_any_grid_and_errors_name_the_frame() {
    let dir = tempfile::tempdir().expect("tempdir");
    small_sample(dir.path(), 2, false);
    let seq = Sequence::open(dir.path(), SequenceParams::default()).expect("scene");
    let square = seq.grid(64, 64).expect("grid");
    let wide = seq.grid(64, 32).expect("grid");
    assert_eq!(square.covered.len(), 64 * 64);
    assert_eq!(wide.covered.len(), 64 * 32);
    // The sample's atlas has seams and covers part of the square.
    let share = square.covered.iter().filter(|&&c| c).count() as f64 / square.len() as f64;
    assert!((0.2..0.95).contains(&share), "{share}");
    assert!(!square.seams.is_empty());
    let top = seq.top_layer(0, &square).expect("top");
    assert_eq!(top.dimensions(), (64, 64));
    assert_eq!(top, seq.top_layer_at(0, 64).expect("top"));
    // Some camera sees most chart texels.
    let covered = square.covered.iter().filter(|&&c| c).count();
    let seen = top
        .pixels()
        .zip(&square.covered)
        .filter(|(p, c)| **c && p.0[3] > 0)
        .count();
    assert!(seen * 10 >= covered * 8, "{seen} of {covered}");
    let narrow = seq.top_layer(0, &wide).expect("top");
    assert_eq!(narrow.dimensions(), (64, 32));
    assert!(matches!(
        seq.top_layer(5, &square),
        Err(SequenceError::FrameOutOfRange { frame: 5, last: 1 })
    ));
    assert!(matches!(
        seq.grid(0, 8),
        Err(SequenceError::EmptyGrid { .. })
    ));
}
