//! Phong shading as in Eq. 2 of the method, and a directional shadow map.
//!
//! Eq. 2: `I = (k_d + ρ·k_D)(i_a + i_d (L·N)) + i_s (R·V)^γ`, with γ = 2 in
//! the method. The caller passes the combined albedo `k_d + ρ·k_D`.

use glam::{Vec2, Vec3};
use rayon::prelude::*;

use crate::raster::for_each_pixel;

/// Lighting strengths and the specular exponent of Eq. 2.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PhongParams {
    /// Ambient strength `i_a`.
    pub ambient: f32,
    /// Diffuse strength `i_d`.
    pub diffuse: f32,
    /// Specular exponent γ (2 in the method).
    pub exponent: f32,
}

impl Default for PhongParams {
    fn default() -> Self {
        Self {
            ambient: 0.25,
            diffuse: 0.85,
            exponent: 2.0,
        }
    }
}

/// Eq. 2 for one point, in linear RGB. `n`, `l` (towards the light) and `v`
/// (towards the viewer) should be unit vectors; `lit` in [0, 1] scales the
/// direct terms (1 = fully lit, 0 = in shadow). Zero vectors give the
/// ambient term only.
#[must_use]
pub fn phong(
    albedo: Vec3,
    specular: f32,
    n: Vec3,
    l: Vec3,
    v: Vec3,
    lit: f32,
    p: &PhongParams,
) -> Vec3 {
    let ndl = n.dot(l).max(0.0);
    let r = 2.0 * n.dot(l) * n - l;
    let rdv = if ndl > 0.0 { r.dot(v).max(0.0) } else { 0.0 };
    let spec = specular * rdv.powf(p.exponent);
    albedo * (p.ambient + p.diffuse * ndl * lit) + Vec3::splat(spec * lit)
}

/// Parameters of [`ShadowMap::new`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShadowParams {
    /// Resolution of the square map in texels.
    pub resolution: u32,
    /// Depth bias in map texels, scaled by the slope of the surface.
    pub bias_texels: f32,
    /// Half-width of the percentage-closer filter kernel (1 = 3x3).
    pub pcf_radius: i32,
}

impl Default for ShadowParams {
    fn default() -> Self {
        Self {
            resolution: 1024,
            bias_texels: 1.5,
            pcf_radius: 1,
        }
    }
}

/// Orthographic depth map seen from a directional light.
#[derive(Debug, Clone)]
pub struct ShadowMap {
    dir: Vec3,
    right: Vec3,
    up: Vec3,
    origin: Vec2,
    scale: f32,
    res: u32,
    /// Height along the light direction of the surface nearest the light.
    height: Vec<f32>,
    params: ShadowParams,
}

/// The placement of a [`ShadowMap`] and its lookup parameters: what a GPU
/// needs, beside [`ShadowMap::heights`], to repeat [`ShadowMap::lit`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShadowFrame {
    /// Unit direction towards the light.
    pub dir: Vec3,
    /// Map x axis in world space.
    pub right: Vec3,
    /// Map y axis in world space.
    pub up: Vec3,
    /// World (right, up) coordinates of the map's corner.
    pub origin: Vec2,
    /// Texels per world unit.
    pub scale: f32,
    /// Width and height in texels.
    pub res: u32,
    /// Lookup parameters.
    pub params: ShadowParams,
}

impl ShadowMap {
    /// Where the map lies and how it is looked up.
    #[must_use]
    pub fn frame(&self) -> ShadowFrame {
        ShadowFrame {
            dir: self.dir,
            right: self.right,
            up: self.up,
            origin: self.origin,
            scale: self.scale,
            res: self.res,
            params: self.params,
        }
    }

    /// Height along the light direction of the surface nearest the light,
    /// per texel, row-major; `f32::NEG_INFINITY` where nothing is.
    #[must_use]
    pub fn heights(&self) -> &[f32] {
        &self.height
    }

    /// Builds the map of `positions`/`tris` lit from `dir_to_light`.
    #[must_use]
    pub fn new(
        positions: &[Vec3],
        tris: &[[u32; 3]],
        dir_to_light: Vec3,
        params: ShadowParams,
    ) -> Self {
        let dir = dir_to_light.try_normalize().unwrap_or(Vec3::Y);
        let helper = if dir.x.abs() < 0.9 { Vec3::X } else { Vec3::Z };
        let right = dir.cross(helper).normalize_or_zero();
        let up = right.cross(dir);
        let res = params.resolution.max(2);
        let mut min = Vec2::splat(f32::INFINITY);
        let mut max = Vec2::splat(f32::NEG_INFINITY);
        for p in positions.iter().filter(|p| p.is_finite()) {
            let q = Vec2::new(p.dot(right), p.dot(up));
            min = min.min(q);
            max = max.max(q);
        }
        if !min.is_finite() {
            min = Vec2::ZERO;
            max = Vec2::ONE;
        }
        let extent = (max - min).max_element().max(1e-6) * 1.02;
        let origin = (min + max) * 0.5 - Vec2::splat(extent * 0.5);
        let scale = res as f32 / extent;
        // Vertices in map coordinates and their height along the light.
        let proj: Vec<(Vec2, f32)> = positions
            .par_iter()
            .map(|p| {
                (
                    (Vec2::new(p.dot(right), p.dot(up)) - origin) * scale,
                    p.dot(dir),
                )
            })
            .collect();
        let tri_verts: Vec<[(Vec2, f32); 3]> = tris
            .iter()
            .filter_map(|t| {
                let v = |k: usize| proj.get(t[k] as usize).copied();
                Some([v(0)?, v(1)?, v(2)?])
            })
            .collect();
        // Bands of rows rasterised in parallel, each from the triangles
        // whose rows reach it (shifted to the band's first row).
        let band = res.div_ceil(4 * rayon::current_num_threads() as u32).max(1);
        let mut height = vec![f32::NEG_INFINITY; (res * res) as usize];
        height
            .par_chunks_mut((band * res) as usize)
            .enumerate()
            .for_each(|(b, rows)| {
                let y0 = b as u32 * band;
                let n = (rows.len() / res as usize) as u32;
                let (lo, hi) = (y0 as f32 - 1.0, (y0 + n) as f32 + 1.0);
                for v in &tri_verts {
                    let (ymin, ymax) = (
                        v[0].0.y.min(v[1].0.y).min(v[2].0.y),
                        v[0].0.y.max(v[1].0.y).max(v[2].0.y),
                    );
                    if ymax < lo || ymin > hi {
                        continue;
                    }
                    let shift = Vec2::new(0.0, y0 as f32);
                    let screen = [v[0].0 - shift, v[1].0 - shift, v[2].0 - shift];
                    let h = [v[0].1, v[1].1, v[2].1];
                    for_each_pixel(screen, res, n, |x, y, w| {
                        let d = w[0] * h[0] + w[1] * h[1] + w[2] * h[2];
                        let i = (y * res + x) as usize;
                        if d > rows[i] {
                            rows[i] = d;
                        }
                    });
                }
            });
        Self {
            dir,
            right,
            up,
            origin,
            scale,
            res,
            height,
            params,
        }
    }

    /// Fraction in [0, 1] of the filter kernel that sees `p` (normal `n`) lit.
    #[must_use]
    pub fn lit(&self, p: Vec3, n: Vec3) -> f32 {
        let cos = n.dot(self.dir).clamp(1e-3, 1.0);
        let tan = ((1.0 - cos * cos).max(0.0).sqrt() / cos).min(8.0);
        let texel = 1.0 / self.scale;
        let bias = self.params.bias_texels * texel * (1.0 + tan);
        let q = (Vec2::new(p.dot(self.right), p.dot(self.up)) - self.origin) * self.scale;
        let d = p.dot(self.dir) + bias;
        let (cx, cy) = (q.x.floor() as i64, q.y.floor() as i64);
        let r = self.params.pcf_radius as i64;
        let mut lit = 0u32;
        let mut total = 0u32;
        for y in cy - r..=cy + r {
            for x in cx - r..=cx + r {
                total += 1;
                if x < 0 || y < 0 || x >= self.res as i64 || y >= self.res as i64 {
                    lit += 1;
                    continue;
                }
                if self.height[(y as u32 * self.res + x as u32) as usize] <= d {
                    lit += 1;
                }
            }
        }
        lit as f32 / total as f32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn phong_terms() {
        let p = PhongParams::default();
        let n = Vec3::Y;
        // Light straight above, viewer straight above: full diffuse and specular.
        let c = phong(Vec3::splat(0.5), 0.2, n, Vec3::Y, Vec3::Y, 1.0, &p);
        let want = 0.5 * (p.ambient + p.diffuse) + 0.2;
        assert!((c - Vec3::splat(want)).abs().max_element() < 1e-6, "{c}");
        // Light below the surface: ambient only.
        let c = phong(Vec3::splat(0.5), 0.2, n, -Vec3::Y, Vec3::Y, 1.0, &p);
        assert!((c - Vec3::splat(0.5 * p.ambient)).abs().max_element() < 1e-6);
        // In shadow: ambient only.
        let c = phong(Vec3::splat(0.5), 0.2, n, Vec3::Y, Vec3::Y, 0.0, &p);
        assert!((c - Vec3::splat(0.5 * p.ambient)).abs().max_element() < 1e-6);
        // Degenerate normal: finite.
        assert!(phong(Vec3::ONE, 1.0, Vec3::ZERO, Vec3::Y, Vec3::Y, 1.0, &p).is_finite());
    }

    #[test]
    fn the_banded_map_equals_a_serial_rasterisation() {
        let mut rng = crate::rng::Rng::new(5);
        let pos: Vec<Vec3> = (0..600)
            .map(|_| Vec3::new(rng.gauss(), rng.gauss(), rng.gauss()))
            .collect();
        let tris: Vec<[u32; 3]> = (0..200)
            .map(|k| [3 * k, 3 * k + 1, 3 * k + 2])
            .chain([[0, 1, 9_999]]) // an index past the end is skipped
            .collect();
        let params = ShadowParams {
            resolution: 256,
            ..ShadowParams::default()
        };
        let dir = Vec3::new(0.3, 0.9, 0.2);
        let map = ShadowMap::new(&pos, &tris, dir, params);
        // The same map, one triangle after another over the whole grid.
        let res = map.res;
        let mut want = vec![f32::NEG_INFINITY; (res * res) as usize];
        for t in &tris[..200] {
            let v = t.map(|i| pos[i as usize]);
            let screen =
                v.map(|p| (Vec2::new(p.dot(map.right), p.dot(map.up)) - map.origin) * map.scale);
            let h = v.map(|p| p.dot(map.dir));
            for_each_pixel(screen, res, res, |x, y, b| {
                let d = b[0] * h[0] + b[1] * h[1] + b[2] * h[2];
                let i = (y * res + x) as usize;
                want[i] = want[i].max(d);
            });
        }
        let covered = want.iter().filter(|h| h.is_finite()).count();
        assert!(covered > 10_000, "{covered} texels covered");
        let (mut differ, mut worst) = (0usize, 0.0f32);
        for (a, b) in map.heights().iter().zip(&want) {
            if a.is_finite() != b.is_finite() {
                differ += 1;
            } else if a.is_finite() {
                worst = worst.max((a - b).abs());
            }
        }
        // Shifting a band's rows by a whole number can move a texel exactly
        // on an edge to the other triangle; nothing else differs.
        assert!(
            differ * 2000 < covered,
            "{differ} texels differ in coverage"
        );
        assert!(worst < 1e-4, "heights differ by {worst}");
    }

    #[test]
    fn occluder_casts_a_shadow_and_surfaces_do_not_shadow_themselves() {
        // Floor at y=0 (two triangles) and a small roof at y=1 over the origin.
        let pos = vec![
            Vec3::new(-2.0, 0.0, -2.0),
            Vec3::new(2.0, 0.0, -2.0),
            Vec3::new(2.0, 0.0, 2.0),
            Vec3::new(-2.0, 0.0, 2.0),
            Vec3::new(-0.5, 1.0, -0.5),
            Vec3::new(0.5, 1.0, -0.5),
            Vec3::new(0.5, 1.0, 0.5),
            Vec3::new(-0.5, 1.0, 0.5),
        ];
        let tris = [[0, 2, 1], [0, 3, 2], [4, 6, 5], [4, 7, 6]];
        let sm = ShadowMap::new(&pos, &tris, Vec3::Y, ShadowParams::default());
        assert_eq!(sm.lit(Vec3::ZERO, Vec3::Y), 0.0, "under the roof");
        assert_eq!(sm.lit(Vec3::new(1.5, 0.0, 1.5), Vec3::Y), 1.0, "open floor");
        assert_eq!(
            sm.lit(Vec3::new(0.1, 1.0, 0.1), Vec3::Y),
            1.0,
            "roof lights itself"
        );
    }
}
