//! Confidence of a flow: [`dis_flow`](super::dis_flow)'s landing test (does
//! the displaced texel land on valid data of `b`) and the forward-backward
//! check of [`flow_with_confidence`], which computes the flow both ways and
//! lowers each texel's confidence with the distance by which the backward
//! flow fails to bring it home, so that occluded or mismatched texels are
//! trusted less by the label propagation that reads it.

use rayon::prelude::*;

use super::sample::{min_rows, sample_flow};
use super::{Flow, FlowError, FlowParams, Gray, check_pair, compute_flow};

/// Forward flow plus confidence from forward-backward consistency: computes
/// flow a->b and b->a and sets confidence = exp(-|fwd(p) + bwd(p + fwd(p))|²
/// / (2 fb_sigma²)) (bilinear lookup of bwd), 0 where invalid.
///
/// "Invalid" is as in [`dis_flow`](super::dis_flow): `a` invalid at p, or p + fwd(p) outside
/// `b` or on an invalid texel of `b`.
pub fn flow_with_confidence(
    a: &Gray,
    a_valid: &[bool],
    b: &Gray,
    b_valid: &[bool],
    params: &FlowParams,
) -> Result<Flow, FlowError> {
    let (w, h) = check_pair(a, a_valid, b, b_valid)?;
    params.validate()?;
    let (mut fwd, bwd) = rayon::join(
        || compute_flow(&a.data, a_valid, &b.data, b_valid, w, h, params),
        || compute_flow(&b.data, b_valid, &a.data, a_valid, w, h, params),
    );
    let inv = 1.0 / (2.0 * params.fb_sigma * params.fb_sigma);
    fwd.confidence
        .par_chunks_mut(w)
        .zip(fwd.uv.par_chunks(w))
        .enumerate()
        .with_min_len(min_rows(w))
        .for_each(|(y, (conf, uv))| {
            for (x, (c, d)) in conf.iter_mut().zip(uv).enumerate() {
                if *c <= 0.0 {
                    continue;
                }
                let qx = x as f32 + d[0];
                let qy = y as f32 + d[1];
                let back = sample_flow(&bwd.uv, w, h, qx, qy);
                let ex = d[0] + back[0];
                let ey = d[1] + back[1];
                let fb = (-(ex * ex + ey * ey) * inv).exp();
                *c *= if fb.is_finite() { fb } else { 0.0 };
            }
        });
    Ok(fwd)
}

/// 1 where `a` is valid and the displaced texel lands inside the image on a
/// valid texel of `b` (nearest), else 0.
pub(super) fn landing_confidence(
    uv: &[[f32; 2]],
    av: &[bool],
    bv: &[bool],
    w: usize,
    h: usize,
) -> Vec<f32> {
    let b_clear = bv.par_iter().all(|&v| v);
    let (xmax, ymax) = ((w - 1) as f32, (h - 1) as f32);
    let mut conf = vec![0.0; w * h];
    conf.par_chunks_mut(w)
        .zip(uv.par_chunks(w).zip(av.par_chunks(w)))
        .enumerate()
        .with_min_len(min_rows(w))
        .for_each(|(y, (row, (uvr, avr)))| {
            let yf = y as f32;
            for (x, ((c, d), &ok)) in row.iter_mut().zip(uvr).zip(avr).enumerate() {
                let (qx, qy) = (x as f32 + d[0], yf + d[1]);
                let inside = ok && qx >= 0.0 && qy >= 0.0 && qx <= xmax && qy <= ymax;
                // With all of b valid the test is branch-free.
                let lands =
                    inside && (b_clear || bv[(qy + 0.5) as usize * w + (qx + 0.5) as usize]);
                *c = if lands { 1.0 } else { 0.0 };
            }
        });
    conf
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flow::test_support::{Texture, all, interior, translated};

    /// A square of `b` replaced by other content: texels of `a` that land
    /// deep inside it have no true match, and the forward-backward check
    /// should grade them down. It can only do so where the two flows
    /// disagree; when both directions settle on the same false match (the
    /// pasted texture resembling `a` somewhere nearby, after the patch
    /// normalisation), the square keeps a high confidence. Over 24 random
    /// pasted textures that happened about 1 time in 8 (mean confidence
    /// 0.4 to 0.95 there, flows 2 to 4 texels off), with the old test
    /// generator as with [`crate::rng::Rng`], so the test pastes 8
    /// textures and checks the mean.
    #[test]
    fn forward_backward_flags_pasted_square() {
        let d = [2.3, -1.7];
        let (a, b0, t) = translated(128, d, 1.0, 0.0);
        let n = 128 * 128;
        let inside = interior(&t, 4.0);
        let (s0, s1) = (48usize, 80usize);
        let mut pasted = Vec::new();
        for seed in 0..8 {
            let other = Texture::new(100 + seed);
            let mut b = b0.clone();
            for y in s0..s1 {
                for x in s0..s1 {
                    b.data[y * 128 + x] = other.at(x as f32 * 1.3, y as f32 * 0.9);
                }
            }
            let f = flow_with_confidence(&a, &all(n), &b, &all(n), &FlowParams::default())
                .expect("valid test input");
            let (mut good, mut ng, mut bad, mut nb) = (0.0, 0, 0.0, 0);
            for (i, c) in f.confidence.iter().enumerate() {
                let (x, y) = ((i % 128) as f32 + d[0], (i / 128) as f32 + d[1]);
                let dist = (s0 as f32 - x)
                    .max(x - s1 as f32)
                    .max(s0 as f32 - y)
                    .max(y - s1 as f32);
                if inside[i] && dist > 8.0 {
                    good += c;
                    ng += 1;
                } else if dist < -6.0 {
                    bad += c;
                    nb += 1;
                }
            }
            let (good, bad) = (good / ng as f32, bad / nb as f32);
            println!(
                "FB confidence, pasted texture {seed}: consistent {good:.3}, pasted square {bad:.3}"
            );
            assert!(good > 0.8, "texture {seed}: consistent {good}");
            assert!(f.confidence.iter().all(|c| (0.0..=1.0).contains(c)));
            pasted.push(bad);
        }
        let mean = pasted.iter().sum::<f32>() / pasted.len() as f32;
        assert!(
            mean < 0.4,
            "pasted squares: mean confidence {mean} ({pasted:?})"
        );
    }
}
