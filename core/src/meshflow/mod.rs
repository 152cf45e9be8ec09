//! Motion of a texture in UV space parametrised by a triangle mesh: one
//! displacement per UV vertex, linear inside each triangle.
//!
//! On a tracked mesh the texture slides in UV space because the mesh's
//! vertices slide over the surface they track. Inside a triangle the
//! surface is nearly flat, so the texels of a triangle move by the affine
//! map that its three vertices' slides define: the motion field is
//! piecewise linear over the UV mesh, continuous inside a chart and free
//! across chart borders. Estimating that field rather than a free dense
//! flow gives a few unknowns per triangle instead of two per texel, so
//! textureless and shaded regions borrow their motion from where the
//! texture says something, and nothing moves where the mesh does not.
//!
//! The estimate minimises, over the vertex displacements `D`,
//!
//! ```text
//! E(D) = Σ_texels Σ_channels ρ(cur(p) − key(p + d(p)))
//!      + λ ∫ |∇d|² dA  +  μ ∫ |d − d₀|² dA
//! ```
//!
//! with `d(p)` the displacement interpolated at texel `p`, `ρ` Huber's
//! penalty, the membrane term integrated exactly over each triangle (the
//! linear-element stiffness matrix, so it does not depend on how finely
//! the mesh is cut), and a weak pull towards the starting field `d₀` (the
//! previous frame's, in tracking) that settles vertices no texel sees.
//! Gauss–Newton steps solve the sparse 2×2-block normal equations by
//! conjugate gradients, coarse to fine over a 2× pyramid of both images.
//!
//! Where no mesh is known, [`UvMotionMesh::lattice`] gives a regular
//! triangulated lattice: the same estimator as a smooth free-form warp.

mod solve;
#[cfg(test)]
mod tests;

use glam::Vec2;
use rayon::prelude::*;
use thiserror::Error;

use crate::raster::{NO_TRI, rasterize_uv};

/// Why motion could not be estimated.
#[derive(Debug, Error, PartialEq)]
pub enum MeshFlowError {
    /// The two images differ in size or channel count.
    #[error("images differ: {a:?} and {b:?} (width, height, channels)")]
    Mismatch {
        /// The key image's size and channels.
        a: (u32, u32, usize),
        /// The current image's.
        b: (u32, u32, usize),
    },
    /// An image's buffers do not match its size.
    #[error("an image's data does not match its {width}×{height}×{channels} size")]
    BadImage {
        /// Width.
        width: u32,
        /// Height.
        height: u32,
        /// Channels.
        channels: usize,
    },
    /// The starting displacements do not match the mesh.
    #[error("{given} starting displacements for {vertices} vertices")]
    Start {
        /// Displacements given.
        given: usize,
        /// Vertices of the mesh.
        vertices: usize,
    },
    /// A triangle names a vertex the mesh does not have.
    #[error("triangle {tri} names vertex {vertex}, past the mesh's {vertices}")]
    BadTriangle {
        /// The triangle.
        tri: usize,
        /// The vertex it names.
        vertex: u32,
        /// Vertices of the mesh.
        vertices: usize,
    },
    /// A parameter is out of range.
    #[error("invalid parameter: {0}")]
    Param(&'static str),
}

/// A multi-channel f32 image with a validity mask, row-major,
/// texel-major channels.
#[derive(Debug, Clone, PartialEq)]
pub struct Features {
    /// Width in texels.
    pub width: u32,
    /// Height in texels.
    pub height: u32,
    /// Channels per texel.
    pub channels: usize,
    /// `width * height * channels` values.
    pub data: Vec<f32>,
    /// Per texel: it has data.
    pub valid: Vec<bool>,
}

impl Features {
    fn check(&self) -> Result<(), MeshFlowError> {
        let n = self.width as usize * self.height as usize;
        if self.channels == 0
            || self.data.len() != n * self.channels
            || self.valid.len() != n
            || self.data.iter().any(|v| !v.is_finite())
        {
            return Err(MeshFlowError::BadImage {
                width: self.width,
                height: self.height,
                channels: self.channels,
            });
        }
        Ok(())
    }

    /// Half the size (rounded up): each texel averages the valid texels of
    /// its 2×2 block and is valid when at least two of them are.
    #[must_use]
    pub fn half(&self) -> Self {
        let (w, h, c) = (self.width as usize, self.height as usize, self.channels);
        let (w2, h2) = (w.div_ceil(2), h.div_ceil(2));
        let mut data = vec![0.0f32; w2 * h2 * c];
        let valid: Vec<bool> = data
            .par_chunks_mut(c)
            .enumerate()
            .map(|(o, out)| {
                let (x2, y2) = (o % w2, o / w2);
                let mut n = 0u32;
                for y in 2 * y2..(2 * y2 + 2).min(h) {
                    for x in 2 * x2..(2 * x2 + 2).min(w) {
                        let i = y * w + x;
                        if self.valid[i] {
                            n += 1;
                            for (a, v) in out.iter_mut().zip(&self.data[i * c..(i + 1) * c]) {
                                *a += v;
                            }
                        }
                    }
                }
                for a in out.iter_mut() {
                    *a /= n.max(1) as f32;
                }
                n >= 2
            })
            .collect();
        Self {
            width: w2 as u32,
            height: h2 as u32,
            channels: c,
            data,
            valid,
        }
    }
}

/// The mesh that parametrises the motion: texture coordinates (OBJ
/// convention, v up) and triangles over them.
#[derive(Debug, Clone, PartialEq)]
pub struct UvMotionMesh {
    /// Texture coordinates.
    pub uvs: Vec<Vec2>,
    /// Triangles as indices into `uvs`.
    pub tris: Vec<[u32; 3]>,
}

impl UvMotionMesh {
    /// A regular lattice over the UV square with `cells` × `cells` cells,
    /// each cut into two triangles: a smooth warp where no mesh is known.
    #[must_use]
    pub fn lattice(cells: u32) -> Self {
        let n = cells.max(1);
        let side = n + 1;
        let uvs = (0..side * side)
            .map(|i| Vec2::new((i % side) as f32 / n as f32, (i / side) as f32 / n as f32))
            .collect();
        let mut tris = Vec::with_capacity(2 * (n * n) as usize);
        for y in 0..n {
            for x in 0..n {
                let a = y * side + x;
                tris.push([a, a + 1, a + side + 1]);
                tris.push([a, a + side + 1, a + side]);
            }
        }
        Self { uvs, tris }
    }

    fn check(&self) -> Result<(), MeshFlowError> {
        let n = self.uvs.len();
        for (t, tri) in self.tris.iter().enumerate() {
            if let Some(&v) = tri.iter().find(|&&v| v as usize >= n) {
                return Err(MeshFlowError::BadTriangle {
                    tri: t,
                    vertex: v,
                    vertices: n,
                });
            }
        }
        Ok(())
    }
}

/// Parameters of [`mesh_flow`].
#[derive(Debug, Clone, PartialEq)]
pub struct MeshFlowParams {
    /// Pyramid levels below full resolution (coarse to fine).
    pub levels: u32,
    /// Gauss–Newton steps per level, coarsest first; the last entry is
    /// repeated for finer levels.
    pub iterations: Vec<u32>,
    /// Weight λ of the membrane energy ∫|∇d|², relative to the key
    /// image's mean squared gradient (so a texel of area in a typical
    /// textured place weighs 1 against λ × its squared motion gradient).
    pub smoothness: f32,
    /// Weight μ of the pull towards the starting field (per texel of
    /// area, relative to the key image's mean squared gradient), which
    /// decides vertices that no texel constrains.
    pub pull: f32,
    /// Huber threshold in units of the residuals' robust spread (MAD).
    pub huber: f32,
    /// Longest step of one vertex in one Gauss–Newton iteration (texels
    /// of the level), which keeps a bad linearisation from throwing it.
    pub max_step: f32,
    /// Conjugate-gradient iterations per step at most.
    pub cg_iterations: u32,
}

impl Default for MeshFlowParams {
    fn default() -> Self {
        Self {
            levels: 2,
            iterations: vec![4, 3, 2],
            smoothness: 0.3,
            pull: 0.01,
            huber: 1.5,
            max_step: 1.0,
            cg_iterations: 30,
        }
    }
}

impl MeshFlowParams {
    fn check(&self) -> Result<(), MeshFlowError> {
        let ok = |v: f32| v.is_finite() && v >= 0.0;
        if !ok(self.smoothness) || !ok(self.pull) {
            return Err(MeshFlowError::Param(
                "smoothness and pull must be finite and ≥ 0",
            ));
        }
        if !(self.huber.is_finite() && self.huber > 0.0) {
            return Err(MeshFlowError::Param("huber must be finite and > 0"));
        }
        if !(self.max_step.is_finite() && self.max_step > 0.0) {
            return Err(MeshFlowError::Param("max_step must be finite and > 0"));
        }
        if self.iterations.is_empty() {
            return Err(MeshFlowError::Param(
                "iterations must name at least one level",
            ));
        }
        if self.levels > 12 {
            return Err(MeshFlowError::Param("levels must be at most 12"));
        }
        Ok(())
    }

    fn iterations_at(&self, from_coarsest: usize) -> u32 {
        let last = self.iterations.len() - 1;
        self.iterations[from_coarsest.min(last)]
    }
}

/// The estimated motion: per vertex a displacement in texels of the full
/// resolution, and what it means per texel.
#[derive(Debug, Clone, PartialEq)]
pub struct MeshFlow {
    /// Displacement (dx, dy) in texels per mesh vertex: texel `p` of the
    /// current image shows what the key image shows at `p + d(p)`.
    pub displacements: Vec<[f32; 2]>,
    /// Per texel of the current image, the displacement interpolated
    /// from its triangle; `None` outside the mesh.
    pub field: Vec<Option<[f32; 2]>>,
    /// Per texel, the mean squared residual over the channels after the
    /// warp; `None` where either image has no data there.
    pub residual: Vec<Option<f32>>,
}

/// Where each texel of a grid lies on the mesh.
pub(crate) struct Coverage {
    pub(crate) width: usize,
    /// Per texel: its triangle (`NO_TRI` outside) and barycentrics.
    pub(crate) tri: Vec<u32>,
    pub(crate) bary: Vec<[f32; 3]>,
}

impl Coverage {
    pub(crate) fn of(mesh: &UvMotionMesh, width: u32, height: u32) -> Self {
        let vb = rasterize_uv(&mesh.uvs, &mesh.tris, width, height);
        let bary = (0..vb.tri.len()).map(|i| vb.bary3(i)).collect();
        Self {
            width: width as usize,
            tri: vb.tri,
            bary,
        }
    }

    /// The displacement at texel `i` from per-vertex `d`.
    pub(crate) fn at(&self, mesh: &UvMotionMesh, d: &[[f32; 2]], i: usize) -> Option<[f32; 2]> {
        let t = self.tri[i];
        if t == NO_TRI {
            return None;
        }
        let tri = mesh.tris[t as usize];
        let b = self.bary[i];
        let mut out = [0.0f32; 2];
        for (v, bw) in tri.iter().zip(b) {
            let dv = d[*v as usize];
            out[0] += bw * dv[0];
            out[1] += bw * dv[1];
        }
        Some(out)
    }
}

/// What the motion to one key image needs, prepared once and reused for
/// every image matched against it: the key's pyramid with its gradients,
/// where each texel lies on the mesh, and the mesh's stiffness and mass,
/// per level.
pub struct MeshFlowKey {
    mesh: UvMotionMesh,
    pattern: solve::Pattern,
    /// Finest first.
    levels: Vec<KeyLevel>,
}

struct KeyLevel {
    features: Features,
    grad: Vec<[f32; 2]>,
    cov: Coverage,
    stiffness: Vec<f32>,
    mass: Vec<f32>,
    energy: f32,
}

impl MeshFlowKey {
    /// Prepares `key` and `mesh` for [`mesh_flow_to`] with `params`' levels.
    pub fn new(
        key: &Features,
        mesh: &UvMotionMesh,
        params: &MeshFlowParams,
    ) -> Result<Self, MeshFlowError> {
        key.check()?;
        mesh.check()?;
        params.check()?;
        let pattern = solve::Pattern::of(mesh);
        let mut feats = vec![key.clone()];
        for _ in 0..params.levels {
            let Some(k) = feats.last() else { break };
            if k.width < 8 || k.height < 8 {
                break;
            }
            let k2 = k.half();
            feats.push(k2);
        }
        let levels = feats
            .into_iter()
            .map(|k| {
                let grad = solve::gradients(&k);
                KeyLevel {
                    cov: Coverage::of(mesh, k.width, k.height),
                    stiffness: solve::membrane(mesh, k.width, k.height, &pattern),
                    mass: solve::mass(mesh, k.width, k.height),
                    energy: solve::gradient_energy(&k, &grad),
                    grad,
                    features: k,
                }
            })
            .collect();
        Ok(Self {
            mesh: mesh.clone(),
            pattern,
            levels,
        })
    }

    /// The key image at full resolution.
    #[must_use]
    pub fn features(&self) -> &Features {
        &self.levels[0].features
    }

    /// The mesh the motion lives on.
    #[must_use]
    pub fn mesh(&self) -> &UvMotionMesh {
        &self.mesh
    }
}

/// Estimates the motion from `cur` to `key`: per texel `p` of `cur`, the
/// displacement `d(p)` such that `key(p + d(p))` matches `cur(p)`,
/// parametrised by `mesh` and started from `start` (per vertex, texels of
/// the full resolution; zero when `None`).
pub fn mesh_flow(
    key: &Features,
    cur: &Features,
    mesh: &UvMotionMesh,
    start: Option<&[[f32; 2]]>,
    params: &MeshFlowParams,
) -> Result<MeshFlow, MeshFlowError> {
    mesh_flow_to(&MeshFlowKey::new(key, mesh, params)?, cur, start, params)
}

/// [`mesh_flow`] against a prepared key (made with the same `params`).
pub fn mesh_flow_to(
    prepared: &MeshFlowKey,
    cur: &Features,
    start: Option<&[[f32; 2]]>,
    params: &MeshFlowParams,
) -> Result<MeshFlow, MeshFlowError> {
    cur.check()?;
    params.check()?;
    let mesh = &prepared.mesh;
    let key = &prepared.levels[0].features;
    if (key.width, key.height, key.channels) != (cur.width, cur.height, cur.channels) {
        return Err(MeshFlowError::Mismatch {
            a: (key.width, key.height, key.channels),
            b: (cur.width, cur.height, cur.channels),
        });
    }
    let nv = mesh.uvs.len();
    let mut d: Vec<[f32; 2]> = match start {
        Some(s) if s.len() == nv => s.to_vec(),
        Some(s) => {
            return Err(MeshFlowError::Start {
                given: s.len(),
                vertices: nv,
            });
        }
        None => vec![[0.0; 2]; nv],
    };
    let start_d = d.clone();
    // The current image's pyramid, finest first, as deep as the key's.
    let mut curs = vec![cur.clone()];
    while curs.len() < prepared.levels.len() {
        let Some(c) = curs.last() else { break };
        let c2 = c.half();
        curs.push(c2);
    }
    let (w0, h0) = (key.width as f32, key.height as f32);
    for (n, level) in (0..curs.len()).rev().enumerate() {
        let (kl, c) = (&prepared.levels[level], &curs[level]);
        let k = &kl.features;
        // Texels of this level per texel of the full resolution, per axis.
        let s = [k.width as f32 / w0, k.height as f32 / h0];
        let scale = |v: &[[f32; 2]]| -> Vec<[f32; 2]> {
            v.iter().map(|p| [p[0] * s[0], p[1] * s[1]]).collect()
        };
        let mut dl = scale(&d);
        let d0 = scale(&start_d);
        let lvl = solve::Level {
            key: k,
            grad: &kl.grad,
            cur: c,
            cov: &kl.cov,
            mesh,
            pattern: &prepared.pattern,
            stiffness: &kl.stiffness,
            mass: &kl.mass,
            energy: kl.energy,
        };
        // One Huber threshold per level, so energies compare across its
        // steps and each accepted step's energy is the next one's start.
        let huber = solve::threshold(&lvl, &dl, params);
        let mut before = solve::energy(&lvl, &dl, &d0, huber, params);
        for _ in 0..params.iterations_at(n) {
            let Some(step) = solve::gauss_newton_step(&lvl, &dl, &d0, huber, params) else {
                break;
            };
            // A step that raises the energy is halved (three times at
            // most), so a bad linearisation cannot throw the field away.
            let mut f = 1.0f32;
            let mut accepted = None;
            for _ in 0..4 {
                let trial: Vec<[f32; 2]> = dl
                    .iter()
                    .zip(&step)
                    .map(|(v, st)| {
                        let len = st[0].hypot(st[1]);
                        let g = f * if len > params.max_step {
                            params.max_step / len
                        } else {
                            1.0
                        };
                        [v[0] + g * st[0], v[1] + g * st[1]]
                    })
                    .collect();
                let e = solve::energy(&lvl, &trial, &d0, huber, params);
                if e <= before {
                    accepted = Some(trial);
                    before = e;
                    break;
                }
                f *= 0.5;
            }
            let Some(next) = accepted else { break };
            let largest = next
                .iter()
                .zip(&dl)
                .map(|(a, b)| (a[0] - b[0]).hypot(a[1] - b[1]))
                .fold(0.0f32, f32::max);
            dl = next;
            if largest < 1e-3 {
                break;
            }
        }
        d = dl.iter().map(|p| [p[0] / s[0], p[1] / s[1]]).collect();
    }
    // What the motion means per texel at full resolution.
    let cov = &prepared.levels[0].cov;
    let field: Vec<Option<[f32; 2]>> = (0..cov.tri.len())
        .into_par_iter()
        .map(|i| cov.at(mesh, &d, i))
        .collect();
    let c = key.channels;
    let w = key.width as usize;
    let residual = field
        .par_iter()
        .enumerate()
        .map_init(
            || vec![0.0f32; c],
            |v, (i, f)| {
                let f = (*f)?;
                let at = ((i % w) as f32 + f[0], (i / w) as f32 + f[1]);
                if !cur.valid[i] || !solve::residual_at(key, cur, i, at, v) {
                    return None;
                }
                Some(v.iter().map(|r| r * r).sum::<f32>() / c as f32)
            },
        )
        .collect();
    Ok(MeshFlow {
        displacements: d,
        field,
        residual,
    })
}
