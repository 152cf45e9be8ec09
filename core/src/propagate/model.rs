//! What propagation believes about a texel: soft per-label probabilities
//! ([`Probs`]) and per-label colour models ([`Appearance`]).

use image::RgbaImage;
use rayon::prelude::*;

use crate::labels::LabelMap;

/// Soft labels: per texel, a probability for each tracked label.
#[derive(Debug, Clone, PartialEq)]
pub struct Probs {
    /// Width in texels.
    pub width: u32,
    /// Height in texels.
    pub height: u32,
    /// The tracked labels, in channel order.
    pub labels: Vec<u8>,
    /// Texel-major probabilities: `data[i * labels.len() + k]`.
    pub data: Vec<f32>,
}

impl Probs {
    /// One-hot probabilities of a label map.
    #[must_use]
    pub fn one_hot(map: &LabelMap, labels: &[u8]) -> Self {
        let k = labels.len();
        let mut data = vec![0.0; map.ids.len() * k];
        for (i, &id) in map.ids.iter().enumerate() {
            if let Some(c) = labels.iter().position(|&l| l == id) {
                data[i * k + c] = 1.0;
            }
        }
        Self {
            width: map.width,
            height: map.height,
            labels: labels.to_vec(),
            data,
        }
    }

    /// The most probable label per texel.
    #[must_use]
    pub fn argmax(&self) -> LabelMap {
        let k = self.labels.len();
        let ids = self
            .data
            .par_chunks(k)
            .map(|p| self.labels[most_probable(p)])
            .collect();
        LabelMap {
            width: self.width,
            height: self.height,
            ids,
        }
    }
}

/// Per-label colour likelihoods over chromaticity and coarse brightness.
///
/// Baked lighting scales a texel's colour up and down from frame to frame;
/// its chromaticity (r, g over r + g + b) barely moves, so the models bin
/// finely in chromaticity and coarsely in brightness. Histograms carry a
/// count of one per bin, so no colour is impossible for any label.
#[derive(Debug, Clone, PartialEq)]
pub struct Appearance {
    labels: Vec<u8>,
    /// `log p(bin | label)`, label-major.
    loglik: Vec<f32>,
}

const CHROMA_BINS: usize = 24;
const LUMA_BINS: usize = 4;
const APP_BINS: usize = CHROMA_BINS * CHROMA_BINS * LUMA_BINS;

pub(super) fn bin(px: [u8; 4]) -> usize {
    let [r, g, b] = [px[0], px[1], px[2]].map(|v| f32::from(v) + 1.0);
    let sum = r + g + b;
    let q = |v: f32, n: usize| ((v * n as f32) as usize).min(n - 1);
    let l = q(sum / (3.0 * 256.0), LUMA_BINS);
    (q(r / sum, CHROMA_BINS) * CHROMA_BINS + q(g / sum, CHROMA_BINS)) * LUMA_BINS + l
}

impl Appearance {
    /// Learns the models from labelled top layers (texels with data only),
    /// pooled: every keyframe the artist painted adds its lighting.
    #[must_use]
    pub fn learn(examples: &[(&RgbaImage, &LabelMap)], set: &[u8]) -> Self {
        let mut counts = vec![1.0f32; set.len() * APP_BINS];
        for (top, labels) in examples {
            for (px, &id) in top.pixels().zip(&labels.ids) {
                if px.0[3] == 0 {
                    continue;
                }
                if let Some(k) = set.iter().position(|&l| l == id) {
                    counts[k * APP_BINS + bin(px.0)] += 1.0;
                }
            }
        }
        let loglik = counts
            .chunks(APP_BINS)
            .flat_map(|c| {
                let total: f32 = c.iter().sum();
                c.iter().map(move |v| (v / total).ln())
            })
            .collect();
        Self {
            labels: set.to_vec(),
            loglik,
        }
    }

    /// `log p(colour | label k)`.
    #[inline]
    #[must_use]
    pub fn get(&self, k: usize, px: [u8; 4]) -> f32 {
        self.loglik[k * APP_BINS + bin(px)]
    }
}

/// Index of the largest value (the first on ties).
pub(super) fn most_probable(p: &[f32]) -> usize {
    let mut best = 0;
    for c in 1..p.len() {
        if p[c] > p[best] {
            best = c;
        }
    }
    best
}
