//! Contrast-sensitive pair weights (the GrabCut / Boykov–Jolly term) for
//! callers building a [`GridProblem`](super::GridProblem): neighbours of
//! similar colour get nearly the full weight, so that label boundaries are
//! cheap only across colour edges and the cut snaps them there.

use super::GraphCutError;
use super::problem::texel_count;

/// Contrast-sensitive Potts weight between two colours: lambda * exp(-|c_p - c_q|² / (2 σ²)) (document; helper for callers).
///
/// Neighbours of similar colour get nearly `lambda`, so label boundaries
/// are cheap only across colour edges (the GrabCut/Boykov–Jolly term).
/// `sigma` is in the colours' units; a typical choice is the root mean
/// square neighbour difference of the image. For `sigma` ≤ 0 (or so small
/// that `2σ²` underflows) the limit is used: `lambda` for equal colours,
/// 0 otherwise. Finite inputs give a finite weight between 0 and `lambda`.
#[must_use]
pub fn contrast_weight(a: [f32; 3], b: [f32; 3], lambda: f32, sigma: f32) -> f32 {
    let d2: f32 = a.iter().zip(&b).map(|(x, y)| (x - y) * (x - y)).sum();
    let s2 = 2.0 * sigma * sigma;
    if sigma > 0.0 && s2 > 0.0 {
        lambda * (-d2 / s2).exp()
    } else if d2 == 0.0 {
        lambda
    } else {
        0.0
    }
}

/// The `right` and `down` weight arrays of [`GridProblem`](super::GridProblem) from a row-major
/// colour image by [`contrast_weight`]; entries of the last column
/// (`right`) and last row (`down`) are 0.
pub fn contrast_weights(
    width: u32,
    height: u32,
    colours: &[[f32; 3]],
    lambda: f32,
    sigma: f32,
) -> Result<(Vec<f32>, Vec<f32>), GraphCutError> {
    let w = width as usize;
    let n = texel_count(width, height)?;
    if colours.len() != n {
        return Err(GraphCutError::SizeMismatch {
            what: "colours",
            expected: n,
            found: colours.len(),
        });
    }
    let mut right = vec![0.0; n];
    let mut down = vec![0.0; n];
    for (p, &c) in colours.iter().enumerate() {
        if p % w + 1 < w {
            right[p] = contrast_weight(c, colours[p + 1], lambda, sigma);
        }
        if p + w < n {
            down[p] = contrast_weight(c, colours[p + w], lambda, sigma);
        }
    }
    Ok((right, down))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn contrast_weight_follows_the_gaussian() {
        let a = [0.2, 0.4, 0.6];
        assert_eq!(contrast_weight(a, a, 3.0, 0.1), 3.0);
        let b = [1.2, 0.4, 0.6];
        let w = contrast_weight(a, b, 2.0, 1.0);
        assert!((w - 2.0 * (-0.5f32).exp()).abs() < 1e-6, "{w}");
        // Degenerate sigma: the limit.
        assert_eq!(contrast_weight(a, a, 2.0, 0.0), 2.0);
        assert_eq!(contrast_weight(a, b, 2.0, 0.0), 0.0);
        assert_eq!(contrast_weight(a, b, 2.0, -1.0), 0.0);
        assert_eq!(contrast_weight(a, b, 2.0, 1e-30), 0.0);

        let colours = [[0.0; 3], [0.0; 3], [1.0, 0.0, 0.0], [0.0; 3]];
        let (right, down) = contrast_weights(2, 2, &colours, 1.0, 1.0).expect("sizes");
        let far = (-0.5f32).exp();
        assert_eq!(right, vec![1.0, 0.0, far, 0.0]);
        assert_eq!(down, vec![far, 1.0, 0.0, 0.0]);
        assert!(matches!(
            contrast_weights(2, 2, &colours[..3], 1.0, 1.0),
            Err(GraphCutError::SizeMismatch {
                what: "colours",
                ..
            })
        ));
    }
}
