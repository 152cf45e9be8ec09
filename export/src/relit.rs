//! The relit export: a capture sequence into a package that a player
//! relights with Eq. 2. Per frame, the quantised positions (the player
//! derives the normals from them), the material map (KTX2 `r8_uint`, lossless, zlib) and the
//! detail map `k_D` (signed, stored as `(k_D / range + 1) / 2` in a linear
//! block-compressed format, zlib); once, the materials table (`k_d`, `i_s`,
//! ρ) estimated from the capture, as `fvv relight-eval` estimates them,
//! and the capture's lights. Texels a relighting never reads (no
//! material, or a material with ρ = 0) are one colour per block, so they
//! cost almost nothing; a package whose materials all have ρ = 0 holds no
//! detail maps.

use std::collections::HashMap;
use std::ops::Range;
use std::path::Path;
use std::time::Instant;

use glam::Vec3;

use fvv_core::progress::Progress;
use fvv_core::relight::{
    CaptureLight, EstimateParams, LabelSource, MaterialParams, RelightFrame, estimate_materials,
    frame_detail, load_labels, material_of,
};
use fvv_core::sequence::Sequence;
use fvv_core::shading::ShadowParams;
use fvv_package::format::max_mip_count;
use fvv_package::ktx2::{Supercompression, write_ktx2_with};
use fvv_package::manifest::{BlendParams, DefaultLights, Light, Material, Modes, Skipped};
use fvv_package::{ChunkKind, Manifest, PackageFile, TextureFormat};

use crate::camera::fill_unread;
use crate::layered::{ExportReport, GeometryWriter, runtime_camera};
use crate::{EncodeParams, ExportError, encode_rgba};

/// What [`export_relit`] writes.
#[derive(Debug, Clone, PartialEq)]
pub struct RelitParams {
    /// Side of the material and detail maps in texels (≤ 2048).
    pub uv_size: u32,
    /// Where the material labels come from.
    pub labels: LabelSource,
    /// Format of the detail map: a linear (unorm) colour format.
    pub detail_format: TextureFormat,
    /// Encoder effort.
    pub encode: EncodeParams,
    /// Material estimation and detail filter (σ).
    pub estimate: EstimateParams,
    /// Frames the materials are estimated from, spread over the export.
    pub estimate_frames: usize,
    /// Layers the estimate reads (λ ≥ 2 lets `i_s` be estimated).
    pub layers: usize,
    /// Shadow maps of the capture light (the estimate divides shading out).
    pub shadow: ShadowParams,
    /// Frames exported (None: all).
    pub frames: Option<Range<usize>>,
    /// Frames per second the player plays at.
    pub frame_rate: f32,
    /// `k_d`, `i_s` and ρ per material id that replace the estimate's (an
    /// artist's tuning in the studio).
    pub materials: std::collections::BTreeMap<u8, MaterialParams>,
    /// The lights the package starts with (None: the capture's).
    pub lighting: Option<fvv_core::relight::Lighting>,
}

impl Default for RelitParams {
    fn default() -> Self {
        Self {
            uv_size: 1024,
            labels: LabelSource::Scene,
            detail_format: TextureFormat::Astc8x8Unorm,
            encode: EncodeParams::default(),
            estimate: EstimateParams::default(),
            estimate_frames: 2,
            layers: 3,
            shadow: ShadowParams::default(),
            frames: None,
            frame_rate: 30.0,
            materials: std::collections::BTreeMap::new(),
            lighting: None,
        }
    }
}

impl RelitParams {
    /// A project's relit export at `uv_size`: its labels (painted and
    /// propagated), the artist's `k_d`, `i_s` and ρ over the estimate, its
    /// cutoff (σ is in texels of the project's label grid, scaled to the
    /// maps') and its lights as the package's defaults.
    #[must_use]
    pub fn from_project(p: &fvv_core::project::ProjectData, uv_size: u32) -> Self {
        let maps = p.labels.iter().map(|(&f, (m, _))| (f, m.clone())).collect();
        let mut params = Self {
            uv_size,
            labels: LabelSource::Maps(std::sync::Arc::new(maps)),
            materials: p.relight.materials.clone(),
            lighting: Some(p.relight.lighting.clone()),
            ..Self::default()
        };
        params.estimate.detail.sigma = p.relight.sigma * uv_size as f32 / p.uv_size.max(1) as f32;
        params
    }
}

/// Largest `|k_D|` the detail maps hold: the 99.9th percentile of the
/// texels' largest channel over the estimate frames (the albedo estimate
/// divides by the capture shading, so a few texels in deep shade reach
/// values far beyond the rest; coding the range for them would waste the
/// 8-bit code on everyone else), rounded up to a multiple of 1/32, within
/// [1/32, 1]: `k_D` is an albedo less its low-pass, both in [0, 1], so
/// anything beyond 1 is an estimation artefact. What lies beyond is
/// clipped and counted.
fn detail_range(details: &[Vec<Vec3>]) -> f32 {
    let mut v: Vec<f32> = details
        .iter()
        .flatten()
        .map(|d| d.abs().max_element())
        .filter(|v| v.is_finite())
        .collect();
    if v.is_empty() {
        return 1.0 / 32.0;
    }
    let k = ((v.len() - 1) as f64 * 0.999).round() as usize;
    let (_, p, _) = v.select_nth_unstable_by(k, f32::total_cmp);
    ((*p * 32.0).ceil() / 32.0).clamp(1.0 / 32.0, 1.0)
}

/// RGBA8 code of a detail value: `(d / range + 1) / 2` per channel.
fn detail_code(d: Vec3, range: f32) -> ([u8; 4], bool) {
    let v = (d / range + Vec3::ONE) * 0.5;
    let clipped = v.cmplt(Vec3::ZERO).any() || v.cmpgt(Vec3::ONE).any();
    let q = (v.clamp(Vec3::ZERO, Vec3::ONE) * 255.0).round();
    ([q.x as u8, q.y as u8, q.z as u8, 255], clipped)
}

/// The detail value an RGBA8 code stands for (what the player decodes).
#[must_use]
pub fn detail_value(code: [u8; 3], range: f32) -> Vec3 {
    (Vec3::new(f32::from(code[0]), f32::from(code[1]), f32::from(code[2])) / 255.0 * 2.0
        - Vec3::ONE)
        * range
}

/// Writes `seq`'s frames as a relit package at `out` (atomically, as the
/// layered export). Returns None when cancelled.
pub fn export_relit(
    seq: &Sequence,
    out: &Path,
    params: &RelitParams,
    progress: &Progress,
) -> Result<Option<ExportReport>, ExportError> {
    let start = Instant::now();
    let input = |e: &dyn std::fmt::Display| ExportError::Input(e.to_string());
    if params.detail_format.is_srgb() || !params.detail_format.is_block_compressed() {
        return Err(ExportError::Input(format!(
            "{:?}: detail maps are signed data in a linear block-compressed format",
            params.detail_format
        )));
    }
    let frames = params.frames.clone().unwrap_or(0..seq.frames());
    if frames.is_empty() || frames.end > seq.frames() {
        return Err(ExportError::Input(format!(
            "frames {frames:?} of a sequence of {}",
            seq.frames()
        )));
    }
    let scene = seq.scene();
    let Some(capture) = scene.file.lights.capture.clone() else {
        return Err(ExportError::Input(
            "the scene names no capture light (lights.capture): the materials cannot be estimated"
                .into(),
        ));
    };
    let l_cap = capture.direction();
    let strengths = match (capture.strength, capture.ambient) {
        (Some(d), Some(a)) => Some((a as f32, d as f32)),
        _ => None,
    };
    let size = params.uv_size;
    let centres: Vec<Vec3> = seq.cameras().iter().map(|c| c.centre()).collect();
    let load = |f: usize| -> Result<RelightFrame, ExportError> {
        let labels = load_labels(seq, &params.labels, f).map_err(|e| input(&e))?;
        RelightFrame::load(seq, &labels, f, size, params.layers, l_cap, params.shadow)
            .map_err(|e| input(&e))
    };
    progress.start(frames.len() + 2);
    // Materials from a few frames spread over the exported ones.
    let ne = params.estimate_frames.clamp(1, frames.len());
    let list: Vec<usize> = frames.clone().collect();
    let mut loaded = Vec::with_capacity(ne);
    for k in 0..ne {
        if progress.is_cancelled() {
            return Ok(None);
        }
        loaded.push(load(list[k * list.len() / ne])?);
    }
    let inputs: Vec<_> = loaded.iter().map(|f| f.input(&centres)).collect();
    let est = estimate_materials(
        &inputs,
        CaptureLight {
            direction: l_cap,
            strengths,
        },
        &params.estimate,
    )
    .map_err(|e| input(&e))?;
    let mut est = est;
    for (&id, m) in &params.materials {
        if let Some(slot) = est.materials.get_mut(usize::from(id)) {
            *slot = *m;
        }
    }
    // Detail of the texels a relighting reads (a material with ρ ≠ 0).
    let reads = |id: u8| material_of(&est.materials, id).rho != 0.0 && id != 0;
    let details: Vec<Vec<Vec3>> = inputs
        .iter()
        .map(|i| {
            frame_detail(i, &est, l_cap, &params.estimate).map(|s| {
                s.detail
                    .into_iter()
                    .zip(i.labels)
                    .filter(|&(_, &id)| reads(id))
                    .map(|(d, _)| d)
                    .collect()
            })
        })
        .collect::<Result<_, _>>()
        .map_err(|e| input(&e))?;
    drop(inputs);
    drop(loaded);
    let range = detail_range(&details);
    drop(details);
    progress.advance();

    let present: Vec<u8> = est.stats.iter().map(|s| s.id).collect();
    let with_detail: Vec<bool> = (0..=255u8)
        .map(|id| material_of(&est.materials, id).rho != 0.0 && present.contains(&id))
        .collect();
    let any_detail = with_detail.iter().any(|&d| d);

    let mut geometry = GeometryWriter::new(seq, frames.clone())?;
    let mut file = PackageFile::create(out)?;
    let mut by_kind: HashMap<&'static str, u64> = HashMap::new();
    let mut add = |what: &'static str, n: usize| *by_kind.entry(what).or_default() += n as u64;
    geometry.write_mesh(&mut file, &mut add)?;
    progress.advance();
    let topo = &scene.topology;
    let (mut plain_detail, mut stored_detail, mut clipped, mut texels) = (0u64, 0u64, 0u64, 0u64);
    for (j, f) in frames.clone().enumerate() {
        if progress.is_cancelled() {
            return Ok(None);
        }
        let frame = j as u32;
        geometry.write_frame(&mut file, j, &mut add)?;
        let fr = load(f)?;
        let labels = write_ktx2_with(
            TextureFormat::R8Uint,
            size,
            size,
            &[&fr.labels],
            Supercompression::Zlib,
        )?;
        add("material maps", labels.len());
        file.add_texture(ChunkKind::MaterialMap, Some(frame), None, &labels)?;
        if any_detail {
            let split = frame_detail(&fr.input(&centres), &est, l_cap, &params.estimate)
                .map_err(|e| input(&e))?;
            let mut rgba = Vec::with_capacity(split.detail.len() * 4);
            let mut read = Vec::with_capacity(split.detail.len());
            for (d, &id) in split.detail.iter().zip(&fr.labels) {
                let (code, clip) = detail_code(*d, range);
                let r = with_detail[id as usize];
                clipped += u64::from(clip && r);
                texels += u64::from(r);
                rgba.extend_from_slice(&code);
                read.push(u8::from(r));
            }
            // Texels without a material, or of one with ρ = 0: never read.
            fill_unread(
                &mut rgba,
                &read,
                size,
                size,
                params.detail_format.block_dims(),
            )?;
            let tex = encode_rgba(&rgba, size, size, params.detail_format, &params.encode)?;
            plain_detail += tex.to_ktx2()?.len() as u64;
            let ktx = tex.to_ktx2_with(Supercompression::Zlib)?;
            stored_detail += ktx.len() as u64;
            add("detail maps", ktx.len());
            file.add_texture(ChunkKind::DetailMap, Some(frame), None, &ktx)?;
        }
        progress.advance();
    }
    let nf = frames.len() as u64;
    let mut skipped = Vec::new();
    if !any_detail {
        skipped.push(Skipped {
            kind: "detail maps".into(),
            reason: "every material has ρ = 0".into(),
            bytes: nf * params.detail_format.level_bytes(size, size, 0),
        });
    } else {
        if plain_detail > stored_detail {
            skipped.push(Skipped {
                kind: "unread detail blocks".into(),
                reason: "texels of no material or of materials with ρ = 0: one colour per block, then zlib"
                    .into(),
                bytes: plain_detail - stored_detail,
            });
        }
        if !params.encode.mips {
            let chain: u64 = (1..max_mip_count(size, size))
                .map(|l| params.detail_format.level_bytes(size, size, l))
                .sum();
            skipped.push(Skipped {
                kind: "detail mips".into(),
                reason: "the player relights in texture space at the atlas's size and reads the base level only"
                    .into(),
                bytes: chain * nf,
            });
        }
    }
    let materials: Vec<Material> = est
        .stats
        .iter()
        .map(|s| {
            let m: MaterialParams = material_of(&est.materials, s.id);
            Material {
                id: s.id,
                name: format!("material {}", s.id),
                kd: m.kd.clamp(Vec3::ZERO, Vec3::ONE),
                i_s: m.is.max(0.0),
                rho: m.rho,
            }
        })
        .collect();
    let no_specular = materials.iter().filter(|m| m.i_s == 0.0).count();
    if no_specular > 0 {
        skipped.push(Skipped {
            kind: "specular terms".into(),
            reason: format!(
                "{no_specular} materials have i_s = 0: the shader skips their specular term"
            ),
            bytes: 0,
        });
    }
    let start_lights = params.lighting.as_ref().unwrap_or(&est.capture);
    let lights = DefaultLights {
        ambient: start_lights.ambient,
        diffuse: start_lights.diffuse,
        lights: start_lights
            .lights
            .iter()
            .map(|l| Light {
                direction: l.direction,
                strength: l.strength,
            })
            .collect(),
    };
    let manifest = Manifest {
        format_version: 0,
        frame_rate: params.frame_rate,
        frame_count: frames.len() as u32,
        cameras: seq.cameras().iter().map(runtime_camera).collect(),
        // The relit player draws the best camera (its relit texture) only.
        blend: BlendParams {
            k: 1,
            gamma: 0.7,
            rule: fvv_package::manifest::BlendRule::Paper,
        },
        layers: 0,
        modes: Modes {
            layered: false,
            relit: true,
        },
        materials,
        lights,
        detail_range: if any_detail { range } else { 0.0 },
        geometry: geometry.manifest_geometry(),
        texture_size: size,
        chunks: Vec::new(),
        skipped: skipped.clone(),
    };
    let path = file.finish(manifest)?;
    let bytes = std::fs::metadata(&path).map_err(|e| input(&e))?.len();
    let mut bytes_by_kind: Vec<(String, u64)> = by_kind
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect();
    bytes_by_kind.sort();
    Ok(Some(ExportReport {
        path,
        frames: frames.len(),
        layers: 0,
        format: format!("{:?}", params.detail_format),
        bytes,
        bytes_by_kind,
        bytes_per_10s: bytes as f64 / nf as f64 * f64::from(params.frame_rate) * 10.0,
        uncompressed_layer_bytes: 0,
        block_layer_bytes: 0,
        unread_texel_share: 1.0
            - texels as f64 / (nf * u64::from(size) * u64::from(size)).max(1) as f64,
        skipped,
        unused_cameras: Vec::new(),
        vertices: (geometry.mesh.source.len(), topo.vertex_count),
        position_error: geometry.bounds.max_error().to_array(),
        seconds: start.elapsed().as_secs_f64(),
        detail_clipped_share: clipped as f64 / texels.max(1) as f64,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn detail_codes_round_trip_within_half_a_step() {
        let range = 0.25;
        for d in [-0.25f32, -0.1, 0.0, 0.03, 0.2499] {
            let (code, clipped) = detail_code(Vec3::splat(d), range);
            assert!(!clipped);
            let back = detail_value([code[0], code[1], code[2]], range);
            assert!((back.x - d).abs() <= range / 255.0 + 1e-6, "{d} -> {back}");
        }
        let (code, clipped) = detail_code(Vec3::new(0.5, -0.5, 0.0), range);
        assert!(clipped);
        assert_eq!([code[0], code[1]], [255, 0]);
        assert_eq!(detail_range(&[vec![Vec3::new(0.1, -0.2, 0.0)]]), 7.0 / 32.0);
        assert_eq!(detail_range(&[vec![Vec3::ZERO]]), 1.0 / 32.0);
        // One outlier in 10 000 does not set the range.
        let mut many = vec![Vec3::splat(0.1); 9_999];
        many.push(Vec3::splat(3.0));
        assert_eq!(detail_range(&[many]), 4.0 / 32.0);
        assert_eq!(detail_range(&[vec![Vec3::splat(5.0)]]), 1.0);
    }
}
