//! The animated mannequin: 13 rigid capsule-like parts on a bone hierarchy,
//! its mesh with a packed UV atlas, its motion, and the sliding "tracked
//! proxy" used by the `--proxy` variant.
//!
//! Every part is a closed parametric surface over (s, t) ∈ [0, 1]²: s goes
//! around the bone, t along it. The UV chart of a part maps (s, t) linearly,
//! so any point of the mesh knows its exact surface parameters, which is what
//! makes the label maps exact ground truth.

use std::f32::consts::{PI, TAU};
use std::sync::OnceLock;

use glam::{Affine3A, Quat, Vec2, Vec3};

use fvv_core::mesh::Topology;
use rayon::prelude::*;

/// What a part is; decides its materials.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Kind {
    Torso,
    Neck,
    Head,
    UpperArm,
    Forearm,
    Thigh,
    Shin,
    Foot,
}

/// The rest-pose description of one part (world coordinates, metres).
#[derive(Debug, Clone, Copy)]
pub(crate) struct PartDef {
    pub(crate) name: &'static str,
    pub(crate) kind: Kind,
    /// Index of the parent part; parents come before children.
    pub(crate) parent: Option<usize>,
    /// The end at t = 0, where the profile closes.
    pub(crate) p0: [f32; 3],
    /// The end at t = 1.
    pub(crate) p1: [f32; 3],
    /// Direction the cross-section's first axis should point to (s = 0).
    pub(crate) u_hint: [f32; 3],
    /// Cross-section half-axis along u at t = 0 and t = 1 (before the profile).
    pub(crate) ra: [f32; 2],
    /// Cross-section half-axis along w at t = 0 and t = 1.
    pub(crate) rb: [f32; 2],
    /// Extra half-axis (along u, along w) at mid-length, fading to 0 at the ends.
    pub(crate) bulge: [f32; 2],
    /// Superellipse exponent of the end profile: 2 is an ellipsoid, larger is flatter.
    pub(crate) q: f32,
    /// The joint the part rotates about.
    pub(crate) pivot: [f32; 3],
    /// Vertices around.
    pub(crate) ns: u32,
    /// Vertex rings along (the two poles come on top).
    pub(crate) nt: u32,
}

/// The figure's left side is +X (it faces +Z); the right side mirrors it.
const fn mirror(d: PartDef, name: &'static str, parent: Option<usize>) -> PartDef {
    PartDef {
        name,
        parent,
        p0: [-d.p0[0], d.p0[1], d.p0[2]],
        p1: [-d.p1[0], d.p1[1], d.p1[2]],
        pivot: [-d.pivot[0], d.pivot[1], d.pivot[2]],
        ..d
    }
}

const UPPER_ARM_L: PartDef = PartDef {
    name: "upper_arm_l",
    kind: Kind::UpperArm,
    parent: Some(0),
    p0: [0.205, 1.475, 0.0],
    p1: [0.225, 1.095, 0.0],
    u_hint: [1.0, 0.0, 0.0],
    ra: [0.050, 0.039],
    rb: [0.046, 0.037],
    bulge: [0.004, 0.004],
    q: 3.5,
    pivot: [0.205, 1.42, 0.0],
    ns: 24,
    nt: 14,
};

const FOREARM_L: PartDef = PartDef {
    name: "forearm_l",
    kind: Kind::Forearm,
    parent: Some(3),
    p0: [0.225, 1.16, 0.0],
    p1: [0.246, 0.705, 0.0],
    u_hint: [1.0, 0.0, 0.0],
    // Narrows towards the wrist, then the hand is flat across X.
    ra: [0.039, 0.022],
    rb: [0.037, 0.036],
    bulge: [0.002, 0.0],
    q: 3.0,
    pivot: [0.225, 1.13, 0.0],
    ns: 24,
    nt: 16,
};

const THIGH_L: PartDef = PartDef {
    name: "thigh_l",
    kind: Kind::Thigh,
    parent: Some(0),
    p0: [0.095, 0.975, 0.0],
    p1: [0.10, 0.465, 0.0],
    u_hint: [1.0, 0.0, 0.0],
    ra: [0.083, 0.055],
    rb: [0.085, 0.057],
    bulge: [0.004, 0.004],
    q: 3.5,
    pivot: [0.095, 0.92, 0.0],
    ns: 24,
    nt: 16,
};

const SHIN_L: PartDef = PartDef {
    name: "shin_l",
    kind: Kind::Shin,
    parent: Some(7),
    p0: [0.10, 0.535, 0.0],
    p1: [0.10, 0.055, 0.0],
    u_hint: [1.0, 0.0, 0.0],
    ra: [0.054, 0.038],
    rb: [0.057, 0.040],
    // The calf.
    bulge: [0.006, 0.011],
    q: 3.5,
    pivot: [0.10, 0.50, 0.0],
    ns: 24,
    nt: 16,
};

const FOOT_L: PartDef = PartDef {
    name: "foot_l",
    kind: Kind::Foot,
    parent: Some(9),
    p0: [0.10, 0.045, -0.07],
    p1: [0.105, 0.040, 0.195],
    u_hint: [1.0, 0.0, 0.0],
    // Width (x) and height (y, w points down for the feet): a flat, forward capsule.
    ra: [0.043, 0.047],
    rb: [0.045, 0.030],
    bulge: [0.004, 0.0],
    q: 3.0,
    pivot: [0.10, 0.085, 0.0],
    ns: 24,
    nt: 12,
};

/// The 13 parts, parents first.
pub(crate) const PARTS: [PartDef; 13] = [
    PartDef {
        name: "torso",
        kind: Kind::Torso,
        parent: None,
        p0: [0.0, 0.84, 0.0],
        p1: [0.0, 1.53, 0.0],
        u_hint: [1.0, 0.0, 0.0],
        ra: [0.150, 0.178],
        rb: [0.100, 0.102],
        bulge: [0.0, 0.012],
        q: 4.0,
        pivot: [0.0, 0.95, 0.0],
        ns: 40,
        nt: 22,
    },
    PartDef {
        name: "neck",
        kind: Kind::Neck,
        parent: Some(0),
        p0: [0.0, 1.44, 0.0],
        p1: [0.0, 1.62, 0.0],
        u_hint: [1.0, 0.0, 0.0],
        ra: [0.053, 0.046],
        rb: [0.053, 0.046],
        bulge: [0.0, 0.0],
        q: 3.0,
        pivot: [0.0, 1.50, 0.0],
        ns: 20,
        nt: 8,
    },
    PartDef {
        name: "head",
        kind: Kind::Head,
        parent: Some(1),
        p0: [0.0, 1.535, 0.01],
        p1: [0.0, 1.755, 0.0],
        u_hint: [1.0, 0.0, 0.0],
        ra: [0.070, 0.080],
        rb: [0.088, 0.097],
        bulge: [0.004, 0.004],
        q: 2.3,
        pivot: [0.0, 1.58, 0.0],
        ns: 32,
        nt: 20,
    },
    UPPER_ARM_L,
    mirror(UPPER_ARM_L, "upper_arm_r", Some(0)),
    FOREARM_L,
    mirror(FOREARM_L, "forearm_r", Some(4)),
    THIGH_L,
    mirror(THIGH_L, "thigh_r", Some(0)),
    SHIN_L,
    mirror(SHIN_L, "shin_r", Some(8)),
    FOOT_L,
    mirror(FOOT_L, "foot_r", Some(10)),
];

/// Ring spacing: rings crowd towards the ends, where the profile bends fastest.
const RING_CLUSTERING: f32 = 0.6;

/// Approximate perimeter of an ellipse (Ramanujan's first formula).
fn ellipse_perimeter(a: f32, b: f32) -> f32 {
    PI * (3.0 * (a + b) - ((3.0 * a + b) * (a + 3.0 * b)).max(0.0).sqrt())
}

/// A part's rest-pose frame, derived from its [`PartDef`].
#[derive(Debug, Clone, Copy)]
pub(crate) struct Part {
    pub(crate) def: &'static PartDef,
    /// The t = 0 end.
    pub(crate) origin: Vec3,
    /// Unit bone direction (t grows along it).
    pub(crate) d: Vec3,
    /// Cross-section axis at s = 0.
    pub(crate) u: Vec3,
    /// Cross-section axis at s = 1/4 (`u × d`).
    pub(crate) w: Vec3,
    /// Distance between the two ends.
    pub(crate) len: f32,
}

impl Part {
    fn new(def: &'static PartDef) -> Self {
        let p0 = Vec3::from_array(def.p0);
        let p1 = Vec3::from_array(def.p1);
        let d = (p1 - p0).normalize_or_zero();
        let hint = Vec3::from_array(def.u_hint);
        let u = (hint - d * d.dot(hint)).normalize_or_zero();
        Self {
            def,
            origin: p0,
            d,
            u,
            w: u.cross(d),
            len: (p1 - p0).length(),
        }
    }

    /// Half-axes (along u, along w) at t, before the end profile.
    fn radii(&self, t: f32) -> (f32, f32) {
        let def = self.def;
        let bump = (PI * t).sin();
        (
            def.ra[0] + (def.ra[1] - def.ra[0]) * t + def.bulge[0] * bump,
            def.rb[0] + (def.rb[1] - def.rb[0]) * t + def.bulge[1] * bump,
        )
    }

    /// Superellipse end profile: 1 in the middle, closing to 0 at both ends.
    fn profile(&self, t: f32) -> f32 {
        let x = (2.0 * t - 1.0).abs().min(1.0);
        (1.0 - x.powf(self.def.q)).max(0.0).powf(1.0 / self.def.q)
    }

    /// Rest-pose point at surface parameters (s, t); periodic in s.
    pub(crate) fn point(&self, s: f32, t: f32) -> Vec3 {
        let (a, b) = self.radii(t);
        let p = self.profile(t);
        let (sin, cos) = (TAU * s).sin_cos();
        self.origin + self.d * (t * self.len) + self.u * (a * p * cos) + self.w * (b * p * sin)
    }

    /// Outward normal of the cross-section ellipse at angle s (ignores the
    /// taper, which is enough to push the proxy off the surface).
    fn section_normal(&self, s: f32, t: f32) -> Vec3 {
        let (a, b) = self.radii(t);
        let (sin, cos) = (TAU * s).sin_cos();
        (self.u * (cos / a.max(1e-4)) + self.w * (sin / b.max(1e-4))).normalize_or_zero()
    }

    /// Closest point on the bone's axis line.
    pub(crate) fn axis_point(&self, p: Vec3) -> Vec3 {
        self.origin + self.d * (p - self.origin).dot(self.d)
    }

    /// Circumference at mid-length: the metric scale of s for patterns.
    pub(crate) fn circumference(&self) -> f32 {
        let (a, b) = self.radii(0.5);
        ellipse_perimeter(a, b)
    }

    /// (meridian length, surface area), integrated numerically.
    fn extent(&self) -> (f32, f32) {
        const STEPS: usize = 256;
        let mut meridian = 0.0;
        let mut area = 0.0;
        let mut prev = Vec2::new(0.0, 0.0);
        for k in 1..=STEPS {
            let t = k as f32 / STEPS as f32;
            let (a, b) = self.radii(t);
            let p = self.profile(t);
            let cur = Vec2::new(t * self.len, 0.5 * (a + b) * p);
            let dl = (cur - prev).length();
            let tm = (k as f32 - 0.5) / STEPS as f32;
            let (am, bm) = self.radii(tm);
            let pm = self.profile(tm);
            meridian += dl;
            area += dl * ellipse_perimeter(am * pm, bm * pm);
            prev = cur;
        }
        (meridian, area)
    }
}

/// The parts of the figure, in [`PARTS`] order.
pub(crate) fn parts() -> [Part; 13] {
    std::array::from_fn(|i| Part::new(&PARTS[i]))
}

/// The frame of part `i`, computed once.
pub(crate) fn part_geom(i: usize) -> Option<&'static Part> {
    static GEOM: OnceLock<[Part; 13]> = OnceLock::new();
    GEOM.get_or_init(parts).get(i)
}

/// t of ring `j` of `nt` interior rings.
fn ring_t(j: u32, nt: u32) -> f32 {
    let tau = j as f32 / (nt + 1) as f32;
    tau - RING_CLUSTERING * (TAU * tau).sin() / TAU
}

/// One part's rectangle in the UV atlas (OBJ convention, v up).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Chart {
    pub(crate) x0: f32,
    pub(crate) y0: f32,
    pub(crate) w: f32,
    pub(crate) h: f32,
}

impl Chart {
    /// UV of surface parameters (s, t).
    pub(crate) fn uv(&self, st: Vec2) -> Vec2 {
        Vec2::new(self.x0 + st.x * self.w, self.y0 + st.y * self.h)
    }
}

/// Gap between charts and around the atlas, in UV units (6 texels at 1024²).
pub(crate) const CHART_MARGIN: f32 = 6.0 / 1024.0;

/// Shelf-packs rectangles of `sizes` (w, h) scaled by `k`; `None` if they do not fit.
fn shelf_pack(sizes: &[(f32, f32)], order: &[usize], k: f32) -> Option<Vec<Chart>> {
    let m = CHART_MARGIN;
    let mut out = vec![
        Chart {
            x0: 0.0,
            y0: 0.0,
            w: 0.0,
            h: 0.0
        };
        sizes.len()
    ];
    let (mut x, mut y, mut shelf) = (m, m, 0.0f32);
    for &i in order {
        let (w, h) = (sizes[i].0 * k, sizes[i].1 * k);
        if w + 2.0 * m > 1.0 {
            return None;
        }
        if x + w + m > 1.0 {
            y += shelf + m;
            x = m;
            shelf = 0.0;
        }
        out[i] = Chart { x0: x, y0: y, w, h };
        x += w + m;
        shelf = shelf.max(h);
    }
    (y + shelf + m <= 1.0).then_some(out)
}

/// Charts sized by mean circumference × meridian length, so texel density
/// is about the same on every part, scaled as large as the atlas allows.
fn pack_atlas(parts: &[Part]) -> Vec<Chart> {
    let sizes: Vec<(f32, f32)> = parts
        .iter()
        .map(|p| {
            let (meridian, area) = p.extent();
            (area / meridian.max(1e-6), meridian)
        })
        .collect();
    let mut order: Vec<usize> = (0..parts.len()).collect();
    // Tallest first; ties by index keep the packing deterministic.
    order.sort_by(|&a, &b| sizes[b].1.total_cmp(&sizes[a].1).then(a.cmp(&b)));
    let (mut lo, mut hi) = (0.0f32, 10.0f32);
    for _ in 0..50 {
        let mid = 0.5 * (lo + hi);
        if shelf_pack(&sizes, &order, mid).is_some() {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    // `lo` always packs: it starts at 0 and only moves to scales that did.
    shelf_pack(&sizes, &order, lo).unwrap_or_default()
}

/// Time-varying tracking error of the proxy: how far it has slid, in
/// surface parameters, by frame `frame`.
///
/// Every function takes the drift `scale` (1 = the sample's own drift). It
/// multiplies both the rate and the saturation limits, so the offsets are
/// `scale` times those at scale 1, at every frame, and the field keeps its
/// shape: smooth, and fold-free while [`max_scale`] allows the scale.
pub(crate) mod drift {
    use super::*;
    use glam::Mat2;

    /// Drift speed in chart fractions per frame: about 0.03 after 60 frames.
    pub(crate) const RATE: f32 = 0.0005;
    /// The s drift saturates here, so very long sequences never fold the proxy.
    pub(crate) const MAX_S: f32 = 0.08;
    /// The t drift saturates here (and vanishes at the poles).
    pub(crate) const MAX_T: f32 = 0.05;
    /// Peak offset along the normal, metres (not scaled: it moves no label).
    pub(crate) const NOISE: f32 = 0.003;
    /// Smallest eigenvalue [`max_scale`] leaves the symmetric part of the
    /// warp's Jacobian: the warp stretches or shrinks any direction by at
    /// most this much less than the identity, so it stays well clear of a
    /// fold (and the grid [`max_scale`] samples cannot miss one).
    pub(crate) const MIN_EIGENVALUE: f32 = 0.1;
    /// Samples per side of each part's (s, t) square where [`max_scale`]
    /// looks for the warp's strongest compression.
    const BOUND_GRID: usize = 96;

    /// Grows linearly with the frame index, then saturates smoothly at
    /// `max`; rate and limit both grow with `scale`.
    fn amplitude(frame: usize, max: f32, scale: f32) -> f32 {
        // At scale 1 both products are exact, so the offsets are those of
        // the unscaled field bit for bit.
        let (rate, max) = (RATE * scale, max * scale);
        max * (rate * frame as f32 / max).tanh()
    }

    /// The (s, t) amplitudes at `frame`.
    fn amplitudes(frame: usize, scale: f32) -> Vec2 {
        Vec2::new(
            amplitude(frame, MAX_S, scale),
            amplitude(frame, MAX_T, scale),
        )
    }

    /// Parameter offset (δs, δt) of the proxy at surface point (s, t) of `part`.
    pub(crate) fn offset(part: usize, st: Vec2, frame: usize, scale: f32) -> Vec2 {
        if frame == 0 {
            return Vec2::ZERO;
        }
        let p = part as f32;
        let th = TAU * st.x;
        let t = st.y;
        // Low frequencies only: the drift must stay a smooth, fold-free warp.
        let gs = 0.65 * (th + 1.3 * p).sin() * (1.2 * PI * t + 0.7 * p).cos()
            + 0.35 * (2.0 * th + 0.5 + 2.1 * p).cos();
        let gt = (0.6 * (th + 2.3 * p).cos() + 0.4 * (TAU * t + p).sin()) * (PI * t).sin();
        Vec2::new(
            amplitude(frame, MAX_S, scale) * gs,
            amplitude(frame, MAX_T, scale) * gt,
        )
    }

    /// Jacobian of [`offset`] with respect to (s, t): columns ∂/∂s and ∂/∂t.
    pub(crate) fn jacobian(part: usize, st: Vec2, frame: usize, scale: f32) -> Mat2 {
        if frame == 0 {
            return Mat2::ZERO;
        }
        let a = amplitudes(frame, scale);
        let g = shape_gradient(part, st);
        Mat2::from_cols(
            Vec2::new(a.x * g.x_axis.x, a.y * g.x_axis.y),
            Vec2::new(a.x * g.y_axis.x, a.y * g.y_axis.y),
        )
    }

    /// Jacobian of the field's shape (gs, gt) before the amplitudes.
    fn shape_gradient(part: usize, st: Vec2) -> Mat2 {
        let p = part as f32;
        let th = TAU * st.x;
        let t = st.y;
        let (sa, ca) = (th + 1.3 * p).sin_cos();
        let (sb, cb) = (1.2 * PI * t + 0.7 * p).sin_cos();
        let sc = (2.0 * th + 0.5 + 2.1 * p).sin();
        let (sd, cd) = (th + 2.3 * p).sin_cos();
        let (se, ce) = (TAU * t + p).sin_cos();
        let (sp, cp) = (PI * t).sin_cos();
        let gs_s = TAU * (0.65 * ca * cb - 0.7 * sc);
        let gs_t = -0.65 * 1.2 * PI * sa * sb;
        let gt_s = -0.6 * TAU * sd * sp;
        let gt_t = 0.4 * TAU * ce * sp + (0.6 * cd + 0.4 * se) * PI * cp;
        Mat2::from_cols(Vec2::new(gs_s, gt_s), Vec2::new(gs_t, gt_t))
    }

    /// Smallest eigenvalue of the symmetric part of `m`.
    pub(crate) fn min_sym_eigenvalue(m: Mat2) -> f32 {
        let (a, d) = (m.x_axis.x, m.y_axis.y);
        let b = 0.5 * (m.x_axis.y + m.y_axis.x);
        0.5 * (a + d) - (0.25 * (a - d) * (a - d) + b * b).sqrt()
    }

    /// The largest drift scale whose warp `st ↦ st + offset(st)` stays
    /// fold-free up to frame `last`.
    ///
    /// The bound: the symmetric part of the warp's Jacobian `I + ∂offset`
    /// stays positive-definite, with smallest eigenvalue at least
    /// [`MIN_EIGENVALUE`], at every (s, t) of every part. On the strip
    /// (s unwrapped, t ∈ [0, 1], a convex set, the field periodic in s) a
    /// map whose Jacobian has a positive-definite symmetric part is
    /// one-to-one (Gale–Nikaido) and keeps its orientation: no fold, no
    /// texel of the proxy lands on two surface points. The offsets grow
    /// monotonically with the frame, and linearly with the scale, so the
    /// last frame decides and the bound is `(1 − MIN_EIGENVALUE) / c` with
    /// `c` the field's strongest compression at scale 1 there.
    #[must_use]
    pub(crate) fn max_scale(last: usize) -> f32 {
        let worst = (0..PARTS.len())
            .into_par_iter()
            .map(|part| {
                let mut worst = 0.0f32;
                for j in 0..=BOUND_GRID {
                    for i in 0..BOUND_GRID {
                        let st =
                            Vec2::new(i as f32 / BOUND_GRID as f32, j as f32 / BOUND_GRID as f32);
                        let e = min_sym_eigenvalue(jacobian(part, st, last, 1.0));
                        worst = worst.max(-e);
                    }
                }
                worst
            })
            .reduce(|| 0.0, f32::max);
        if worst <= 0.0 {
            f32::INFINITY
        } else {
            (1.0 - MIN_EIGENVALUE) / worst
        }
    }

    /// The (s, t) a point of the proxy's texture that shows surface point
    /// `seen` at frame `frame` has: solves `st + offset(st) = seen` by
    /// Newton's method (the warp is one-to-one, and its Jacobian close to
    /// the identity, while the scale is within [`max_scale`]).
    pub(crate) fn invert(part: usize, seen: Vec2, frame: usize, scale: f32) -> Vec2 {
        let mut st = seen - offset(part, seen, frame, scale);
        for _ in 0..16 {
            let r = st + offset(part, st, frame, scale) - seen;
            if r.length_squared() < 1e-14 {
                break;
            }
            let j = Mat2::IDENTITY + jacobian(part, st, frame, scale);
            let det = j.determinant();
            if !det.is_finite() || det.abs() < 1e-6 {
                break;
            }
            st -= j.inverse() * r;
        }
        st
    }

    /// Offset along the normal, smooth in (s, t) and time, zero at frame 0.
    pub(crate) fn noise(part: usize, st: Vec2, frame: usize) -> f32 {
        let p = part as f32;
        let phase = TAU * 2.0 * st.x + 3.0 * PI * st.y + 1.9 * p;
        let h = |f: usize| (phase + 0.13 * f as f32).sin();
        NOISE * (PI * st.y).sin() * 0.5 * (h(frame) - h(0))
    }
}

/// The animated humanoid of the built-in sample.
#[derive(Debug, Clone)]
pub struct Figure {
    parts: [Part; 13],
    charts: Vec<Chart>,
    topology: Topology,
    rest: Vec<Vec3>,
    vert_part: Vec<u8>,
    vert_st: Vec<Vec2>,
    uv_part: Vec<u8>,
    uv_st: Vec<Vec2>,
    tri_part: Vec<u8>,
    /// Scale of the proxy's drift field (1 = the sample's own).
    drift: f32,
    /// Yaw of the whole figure at the last frame, degrees.
    turn_degrees: f32,
}

impl Default for Figure {
    fn default() -> Self {
        Self::new()
    }
}

/// Mesh under construction.
struct Builder<'a> {
    parts: &'a [Part; 13],
    rest: Vec<Vec3>,
    vert_part: Vec<u8>,
    vert_st: Vec<Vec2>,
    uv_part: Vec<u8>,
    uv_st: Vec<Vec2>,
    tris: Vec<[u32; 3]>,
    tri_uvs: Vec<[u32; 3]>,
    tri_part: Vec<u8>,
}

impl Builder<'_> {
    fn vertex(&mut self, part: usize, st: Vec2) -> u32 {
        self.rest.push(self.parts[part].point(st.x, st.y));
        self.vert_part.push(part as u8);
        self.vert_st.push(st);
        (self.rest.len() - 1) as u32
    }

    fn uv(&mut self, part: usize, st: Vec2) -> u32 {
        self.uv_part.push(part as u8);
        self.uv_st.push(st);
        (self.uv_st.len() - 1) as u32
    }

    /// Adds a triangle, wound counter-clockwise seen from outside whatever
    /// order the corners came in.
    fn tri(&mut self, part: usize, mut v: [u32; 3], mut t: [u32; 3]) {
        let [a, b, c] = v.map(|i| self.rest[i as usize]);
        let n = (b - a).cross(c - a);
        let centroid = (a + b + c) / 3.0;
        let outward = centroid - self.parts[part].axis_point(centroid);
        if n.dot(outward) < 0.0 {
            v.swap(1, 2);
            t.swap(1, 2);
        }
        self.tris.push(v);
        self.tri_uvs.push(t);
        self.tri_part.push(part as u8);
    }

    fn add_part(&mut self, pi: usize) {
        let def = self.parts[pi].def;
        let (ns, nt) = (def.ns, def.nt);
        let ts: Vec<f32> = (1..=nt).map(|j| ring_t(j, nt)).collect();
        let v0 = self.rest.len() as u32;
        for &t in &ts {
            for i in 0..ns {
                self.vertex(pi, Vec2::new(i as f32 / ns as f32, t));
            }
        }
        let pole0 = self.vertex(pi, Vec2::new(0.0, 0.0));
        let pole1 = self.vertex(pi, Vec2::new(0.0, 1.0));
        let u0 = self.uv_st.len() as u32;
        for &t in &ts {
            // ns + 1 per ring: the seam's positions are shared, its uvs are not.
            for i in 0..=ns {
                self.uv(pi, Vec2::new(i as f32 / ns as f32, t));
            }
        }
        // One pole uv per fan triangle, at the middle of its s-range, so the
        // chart's end is not pinched into one texel.
        let pu0 = self.uv_st.len() as u32;
        for i in 0..ns {
            self.uv(pi, Vec2::new((i as f32 + 0.5) / ns as f32, 0.0));
        }
        let pu1 = self.uv_st.len() as u32;
        for i in 0..ns {
            self.uv(pi, Vec2::new((i as f32 + 0.5) / ns as f32, 1.0));
        }
        let vi = |j: u32, i: u32| v0 + j * ns + (i % ns);
        let ui = |j: u32, i: u32| u0 + j * (ns + 1) + i;
        for j in 0..nt - 1 {
            for i in 0..ns {
                let (a, b, c, d) = (vi(j, i), vi(j, i + 1), vi(j + 1, i + 1), vi(j + 1, i));
                let (ta, tb, tc, td) = (ui(j, i), ui(j, i + 1), ui(j + 1, i + 1), ui(j + 1, i));
                self.tri(pi, [a, b, c], [ta, tb, tc]);
                self.tri(pi, [a, c, d], [ta, tc, td]);
            }
        }
        for i in 0..ns {
            self.tri(
                pi,
                [pole0, vi(0, i + 1), vi(0, i)],
                [pu0 + i, ui(0, i + 1), ui(0, i)],
            );
            let l = nt - 1;
            self.tri(
                pi,
                [pole1, vi(l, i), vi(l, i + 1)],
                [pu1 + i, ui(l, i), ui(l, i + 1)],
            );
        }
    }
}

impl Figure {
    /// Builds the mesh and UV atlas (deterministic; a few milliseconds).
    #[must_use]
    pub fn new() -> Self {
        let parts = parts();
        let charts = pack_atlas(&parts);
        let mut b = Builder {
            parts: &parts,
            rest: Vec::new(),
            vert_part: Vec::new(),
            vert_st: Vec::new(),
            uv_part: Vec::new(),
            uv_st: Vec::new(),
            tris: Vec::new(),
            tri_uvs: Vec::new(),
            tri_part: Vec::new(),
        };
        for pi in 0..parts.len() {
            b.add_part(pi);
        }
        let uvs = b
            .uv_st
            .iter()
            .zip(&b.uv_part)
            .map(|(&st, &p)| charts[p as usize].uv(st))
            .collect();
        let topology = Topology {
            vertex_count: b.rest.len(),
            tris: b.tris,
            uvs,
            tri_uvs: b.tri_uvs,
        };
        Self {
            parts,
            charts,
            topology,
            rest: b.rest,
            vert_part: b.vert_part,
            vert_st: b.vert_st,
            uv_part: b.uv_part,
            uv_st: b.uv_st,
            tri_part: b.tri_part,
            drift: 1.0,
            turn_degrees: 0.0,
        }
    }

    /// The figure of a sample with `params`: its drift scale and turn,
    /// refused when the drift could fold the proxy over `params.frames`
    /// (see [`crate::max_drift_scale`]) or the turn is not finite.
    pub fn for_sample(params: &crate::SampleParams) -> Result<Self, crate::SampleError> {
        let max = crate::max_drift_scale(params.frames);
        let d = params.drift;
        if !(d.is_finite() && d > 0.0 && d <= max) {
            return Err(crate::SampleError::Drift {
                scale: d,
                frames: params.frames,
                max,
            });
        }
        if !params.turn_degrees.is_finite() {
            return Err(crate::SampleError::Invalid(format!(
                "turn {} degrees is not a finite angle",
                params.turn_degrees
            )));
        }
        Ok(Self {
            drift: d,
            turn_degrees: params.turn_degrees,
            ..Self::new()
        })
    }

    /// Scale of the proxy's drift field (1 = the sample's own).
    #[must_use]
    pub fn drift_scale(&self) -> f32 {
        self.drift
    }

    /// Faces and texture coordinates, the same in every frame.
    #[must_use]
    pub fn topology(&self) -> &Topology {
        &self.topology
    }

    /// Surface parameters (s, t) of each texture coordinate; seam copies
    /// have s = 1, so interpolating them over a triangle never wraps.
    pub(crate) fn uv_st(&self) -> &[Vec2] {
        &self.uv_st
    }

    /// The derived part frames.
    #[cfg(test)]
    pub(crate) fn parts(&self) -> &[Part; 13] {
        &self.parts
    }

    /// The UV chart of each part.
    #[cfg(test)]
    pub(crate) fn charts(&self) -> &[Chart] {
        &self.charts
    }

    /// Name of part `part` (an index into [`Figure::triangle_parts`]):
    /// `torso`, `neck`, `head`, `upper_arm_l`, … `foot_r`.
    #[must_use]
    pub fn part_name(part: usize) -> Option<&'static str> {
        PARTS.get(part).map(|p| p.name)
    }

    /// The rigid part each triangle belongs to.
    #[must_use]
    pub fn triangle_parts(&self) -> &[u8] {
        &self.tri_part
    }

    /// Rigid transform of each part at `frame` of a `frames`-long loop.
    pub(crate) fn pose(&self, frame: usize, frames: usize) -> [Affine3A; 13] {
        // One period over the whole sequence: the last frame flows into the first.
        let phi = TAU * frame as f32 / frames.max(1) as f32;
        let (sp, cp) = phi.sin_cos();
        let deg = f32::to_radians;
        // Per part: rotation about its pivot (in the parent's frame) and an extra translation.
        let mut local = [(Quat::IDENTITY, Vec3::ZERO); 13];
        local[0] = (
            Quat::from_rotation_y(deg(25.0) * sp),
            Vec3::new(0.0, 0.012 * (2.0 * phi).sin(), 0.0),
        );
        local[1] = (
            Quat::from_rotation_x(deg(5.0) * (phi + 0.5).sin()),
            Vec3::ZERO,
        );
        local[2] = (
            Quat::from_rotation_y(deg(20.0) * (phi + 1.0).sin())
                * Quat::from_rotation_x(deg(6.0) * cp),
            Vec3::ZERO,
        );
        // Arms swing opposite to the legs of the same side; a slight abduction
        // keeps the hands off the hips. Rotation about +X by a negative angle
        // swings a hanging limb forward (+Z).
        for (side, sign) in [(0usize, 1.0f32), (1, -1.0)] {
            let swing = -sign * deg(35.0) * sp;
            local[3 + side] = (
                Quat::from_rotation_z(sign * deg(6.0)) * Quat::from_rotation_x(swing),
                Vec3::ZERO,
            );
            let elbow = deg(30.0 + 20.0 * (phi + 0.6 + side as f32 * PI).sin());
            local[5 + side] = (Quat::from_rotation_x(-elbow), Vec3::ZERO);
            let hip = sign * deg(20.0) * sp;
            local[7 + side] = (Quat::from_rotation_x(hip), Vec3::ZERO);
            // Bends most while the leg swings forward; nearly straight when planted.
            let knee = deg(3.0 + 22.0 * (0.5 - 0.5 * sign * sp).powi(2));
            local[9 + side] = (Quat::from_rotation_x(knee), Vec3::ZERO);
            // Keep the feet roughly level.
            local[11 + side] = (Quat::from_rotation_x(-0.7 * (hip + knee)), Vec3::ZERO);
        }
        let mut global = [Affine3A::IDENTITY; 13];
        for (i, part) in self.parts.iter().enumerate() {
            let pivot = Vec3::from_array(part.def.pivot);
            let (rot, shift) = local[i];
            let l = Affine3A::from_translation(pivot + shift)
                * Affine3A::from_quat(rot)
                * Affine3A::from_translation(-pivot);
            global[i] = match part.def.parent {
                Some(p) => global[p] * l,
                None => self.turn(frame, frames) * l,
            };
        }
        global
    }

    /// The whole figure's yaw at `frame`: about the vertical axis through
    /// the root's pivot, growing linearly from none at frame 0 to
    /// `turn_degrees` at the last frame. Cameras and light stay, so the
    /// figure turns under the capture light.
    fn turn(&self, frame: usize, frames: usize) -> Affine3A {
        if self.turn_degrees == 0.0 || frames < 2 {
            // Exactly the identity: composing with a rotation by 0 about a
            // shifted axis would round the untouched poses.
            return Affine3A::IDENTITY;
        }
        let yaw = (self.turn_degrees * frame as f32 / (frames - 1) as f32).to_radians();
        let p = Vec3::from_array(PARTS[0].pivot);
        let axis = Vec3::new(p.x, 0.0, p.z);
        Affine3A::from_translation(axis)
            * Affine3A::from_rotation_y(yaw)
            * Affine3A::from_translation(-axis)
    }

    /// Vertex positions of the true surface at `frame` of a `frames`-long loop.
    #[must_use]
    pub fn positions(&self, frame: usize, frames: usize) -> Vec<Vec3> {
        let pose = self.pose(frame, frames);
        self.rest
            .iter()
            .zip(&self.vert_part)
            .map(|(&p, &part)| pose[part as usize].transform_point3(p))
            .collect()
    }

    /// Vertex positions of the imperfectly tracked proxy: each vertex sits
    /// on the true surface, but at slid parameters, plus a little normal noise.
    #[must_use]
    pub fn proxy_positions(&self, frame: usize, frames: usize) -> Vec<Vec3> {
        let pose = self.pose(frame, frames);
        self.vert_st
            .iter()
            .zip(&self.vert_part)
            .map(|(&st, &part)| {
                let pi = part as usize;
                let p = &self.parts[pi];
                let slid = st + drift::offset(pi, st, frame, self.drift);
                let n = drift::noise(pi, st, frame);
                let q = p.point(slid.x, slid.y) + p.section_normal(slid.x, slid.y) * n;
                pose[pi].transform_point3(q)
            })
            .collect()
    }

    /// Surface parameters the proxy's texture coordinates really land on at
    /// `frame` (unwrapped in s, like [`Figure::uv_st`]).
    pub(crate) fn proxy_uv_st(&self, frame: usize) -> Vec<Vec2> {
        self.uv_st
            .iter()
            .zip(&self.uv_part)
            .map(|(&st, &part)| {
                // The seam copy at s = 1 drifts like its vertex at s = 0: the field is periodic.
                st + drift::offset(part as usize, st, frame, self.drift)
            })
            .collect()
    }

    /// The true motion of the proxy's texture in UV space between two
    /// frames, on a `size`² texel grid: for every texel of frame `from`, the
    /// displacement (dx, dy) in texels to the texel of frame `to` that shows
    /// the same surface point (the [`fvv_core::flow::Flow`] convention).
    /// `None` outside the charts and where the point leaves its chart
    /// (across the s seam or past a pole). Zero everywhere for the exact
    /// mesh, whose texture never slides.
    #[must_use]
    pub fn proxy_uv_flow(&self, from: usize, to: usize, size: u32) -> Vec<Option<[f32; 2]>> {
        let topo = &self.topology;
        let vb = fvv_core::raster::rasterize_uv(&topo.uvs, &topo.tri_uvs, size, size);
        (0..vb.tri.len())
            .into_par_iter()
            .map(|i| {
                let ti = vb.tri[i];
                if ti == fvv_core::raster::NO_TRI {
                    return None;
                }
                let part = self.tri_part[ti as usize] as usize;
                let b = vb.bary3(i);
                let tu = topo.tri_uvs[ti as usize];
                // Surface parameters of the texel's texture coordinate.
                let st = self.uv_st[tu[0] as usize] * b[0]
                    + self.uv_st[tu[1] as usize] * b[1]
                    + self.uv_st[tu[2] as usize] * b[2];
                let seen = st + drift::offset(part, st, from, self.drift);
                // Solve st' + offset(st', to) = seen.
                let st2 = drift::invert(part, seen, to, self.drift);
                if !(0.0..=1.0).contains(&st2.x) || !(0.0..=1.0).contains(&st2.y) {
                    return None;
                }
                let chart = self.charts[part];
                let t0 = fvv_core::raster::uv_to_texel(chart.uv(st), size, size);
                let t1 = fvv_core::raster::uv_to_texel(chart.uv(st2), size, size);
                Some([t1.x - t0.x, t1.y - t0.y])
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    #[test]
    fn parts_are_named_and_ordered() {
        for (i, p) in PARTS.iter().enumerate() {
            if let Some(parent) = p.parent {
                assert!(parent < i, "{} comes before its parent", p.name);
            }
        }
        let names: Vec<&str> = (0..13).filter_map(Figure::part_name).collect();
        assert_eq!(names.len(), 13);
        assert_eq!(Figure::part_name(13), None);
        assert_eq!(names[4], "upper_arm_r");
        assert_eq!(names[12], "foot_r");
        assert!(PARTS[12].p0[0] < 0.0 && PARTS[11].p0[0] > 0.0);
    }

    #[test]
    fn topology_is_valid_closed_and_outward() {
        let fig = Figure::new();
        let topo = fig.topology();
        let nv = topo.vertex_count as u32;
        let nu = topo.uvs.len() as u32;
        assert_eq!(fig.positions(0, 60).len(), nv as usize);
        assert!(
            (3000..=12000).contains(&topo.tris.len()),
            "{} triangles",
            topo.tris.len()
        );
        let mut edges: HashMap<(u32, u32), i32> = HashMap::new();
        let mut directed: HashMap<(u32, u32), u32> = HashMap::new();
        for (ti, (t, tu)) in topo.tris.iter().zip(&topo.tri_uvs).enumerate() {
            assert!(t.iter().all(|&i| i < nv) && tu.iter().all(|&i| i < nu));
            let [a, b, c] = t.map(|i| fig.rest[i as usize]);
            let n = (b - a).cross(c - a);
            assert!(n.length() > 1e-9, "triangle {ti} is degenerate");
            let centroid = (a + b + c) / 3.0;
            let part = &fig.parts[fig.tri_part[ti] as usize];
            let out = centroid - part.axis_point(centroid);
            assert!(n.dot(out) > 0.0, "triangle {ti} faces inwards");
            for k in 0..3 {
                let (i, j) = (t[k], t[(k + 1) % 3]);
                *edges.entry((i.min(j), i.max(j))).or_default() += 1;
                *directed.entry((i, j)).or_default() += 1;
            }
        }
        assert!(
            edges.values().all(|&c| c == 2),
            "every edge must join exactly two triangles"
        );
        // Consistent orientation: each edge is walked once each way.
        assert!(directed.values().all(|&c| c == 1));
        assert!(
            directed
                .keys()
                .all(|&(i, j)| directed.contains_key(&(j, i)))
        );
    }

    #[test]
    fn seams_duplicate_uvs_but_share_positions() {
        let fig = Figure::new();
        let topo = fig.topology();
        let mut uvs_of: HashMap<u32, Vec<u32>> = HashMap::new();
        for (t, tu) in topo.tris.iter().zip(&topo.tri_uvs) {
            for k in 0..3 {
                let e = uvs_of.entry(t[k]).or_default();
                if !e.contains(&tu[k]) {
                    e.push(tu[k]);
                }
            }
        }
        let mut seam_vertices = 0;
        for (v, list) in &uvs_of {
            let st = fig.vert_st[*v as usize];
            if st.x == 0.0 && st.y > 0.0 && st.y < 1.0 {
                seam_vertices += 1;
                let us: Vec<f32> = list.iter().map(|&u| topo.uvs[u as usize].x).collect();
                let spread = us.iter().copied().fold(f32::MIN, f32::max)
                    - us.iter().copied().fold(f32::MAX, f32::min);
                assert_eq!(list.len(), 2, "seam vertex {v} has uvs {list:?}");
                // The two copies sit at the chart's left and right edges.
                let chart = fig.charts[fig.vert_part[*v as usize] as usize];
                assert!((spread - chart.w).abs() < 1e-5, "{spread} vs {}", chart.w);
            } else if st.y > 0.0 && st.y < 1.0 {
                assert_eq!(list.len(), 1, "interior vertex {v} has uvs {list:?}");
            }
        }
        let rings: u32 = PARTS.iter().map(|p| p.nt).sum();
        assert_eq!(seam_vertices, rings as usize);
    }

    #[test]
    fn charts_are_inside_and_apart() {
        let fig = Figure::new();
        let m = 4.0 / 1024.0;
        let charts = fig.charts();
        let mut used = 0.0;
        for (i, a) in charts.iter().enumerate() {
            assert!(a.w > 0.05 && a.h > 0.05, "chart {i} {a:?}");
            assert!(a.x0 >= m && a.y0 >= m && a.x0 + a.w <= 1.0 - m && a.y0 + a.h <= 1.0 - m);
            used += a.w * a.h;
            for b in &charts[..i] {
                let apart = a.x0 >= b.x0 + b.w + m
                    || b.x0 >= a.x0 + a.w + m
                    || a.y0 >= b.y0 + b.h + m
                    || b.y0 >= a.y0 + a.h + m;
                assert!(apart, "{a:?} and {b:?} closer than 4 texels");
            }
        }
        assert!(used > 0.5, "atlas use {used}");
        // Texel density within a factor of two between parts.
        let dens: Vec<f32> = fig
            .parts()
            .iter()
            .zip(charts)
            .map(|(p, c)| c.w * c.h / p.extent().1)
            .collect();
        let (lo, hi) = dens
            .iter()
            .fold((f32::MAX, f32::MIN), |(l, h), &d| (l.min(d), h.max(d)));
        assert!(hi / lo < 1.05, "{dens:?}");
    }

    #[test]
    fn figure_has_human_proportions_and_moves() {
        let fig = Figure::new();
        let p = fig.positions(0, 60);
        let (min, max) = p
            .iter()
            .fold((Vec3::MAX, Vec3::MIN), |(a, b), &q| (a.min(q), b.max(q)));
        assert!((max.y - 1.75).abs() < 0.03, "height {}", max.y);
        assert!(min.y.abs() < 0.015, "feet at {}", min.y);
        let q = fig.positions(15, 60);
        let moved = p
            .iter()
            .zip(&q)
            .map(|(a, b)| (*a - *b).length())
            .fold(0.0f32, f32::max);
        assert!(moved > 0.2, "hands and feet swing ({moved})");
        // The loop closes: frame 60 of 60 is frame 0.
        let r = fig.positions(60, 60);
        assert!(p.iter().zip(&r).all(|(a, b)| (*a - *b).length() < 1e-4));
    }

    /// The drift field as it was before it took a scale, verbatim.
    fn offset_before_scaling(part: usize, st: Vec2, frame: usize) -> Vec2 {
        fn amplitude(frame: usize, max: f32) -> f32 {
            max * (drift::RATE * frame as f32 / max).tanh()
        }
        if frame == 0 {
            return Vec2::ZERO;
        }
        let p = part as f32;
        let th = TAU * st.x;
        let t = st.y;
        let gs = 0.65 * (th + 1.3 * p).sin() * (1.2 * PI * t + 0.7 * p).cos()
            + 0.35 * (2.0 * th + 0.5 + 2.1 * p).cos();
        let gt = (0.6 * (th + 2.3 * p).cos() + 0.4 * (TAU * t + p).sin()) * (PI * t).sin();
        Vec2::new(
            amplitude(frame, drift::MAX_S) * gs,
            amplitude(frame, drift::MAX_T) * gt,
        )
    }

    /// Points of every part's (s, t) square on a grid that does not line
    /// up with the one `max_scale` searches.
    fn probe_points() -> impl Iterator<Item = (usize, Vec2)> {
        (0..13).flat_map(|part| {
            (0..=73).flat_map(move |j| {
                (0..131).map(move |i| (part, Vec2::new(i as f32 / 131.0, j as f32 / 73.0)))
            })
        })
    }

    #[test]
    fn drift_scale_one_is_the_unscaled_field_bit_for_bit() {
        let fig = Figure::new();
        for frame in [0, 1, 7, 59, 119, 200, 10_000] {
            for (part, st) in probe_points().step_by(7) {
                let a = drift::offset(part, st, frame, 1.0);
                let b = offset_before_scaling(part, st, frame);
                assert_eq!(
                    (a.x.to_bits(), a.y.to_bits()),
                    (b.x.to_bits(), b.y.to_bits()),
                    "part {part} at {st} frame {frame}"
                );
            }
            // So the proxy and its labels are today's too.
            let want: Vec<Vec2> = fig
                .uv_st
                .iter()
                .zip(&fig.uv_part)
                .map(|(&st, &p)| st + offset_before_scaling(p as usize, st, frame))
                .collect();
            assert_eq!(fig.proxy_uv_st(frame), want);
        }
    }

    #[test]
    fn drift_grows_with_the_scale_and_saturates_in_proportion() {
        for &k in &[0.25f32, 2.0, 2.3] {
            let mut peak = Vec2::ZERO;
            for frame in [1, 60, 119, 1000, 100_000] {
                for (part, st) in probe_points().step_by(11) {
                    let one = drift::offset(part, st, frame, 1.0);
                    let scaled = drift::offset(part, st, frame, k);
                    let err = (scaled - one * k).abs().max_element();
                    assert!(
                        err <= 1e-6 * k.max(1.0),
                        "scale {k} frame {frame}: {scaled} vs {k} × {one}"
                    );
                    if frame == 100_000 {
                        peak = peak.max(scaled.abs());
                    }
                }
            }
            // Saturated, the offsets reach (nearly) the scaled limits and never pass them.
            let limit = Vec2::new(drift::MAX_S, drift::MAX_T) * k;
            assert!(peak.cmple(limit * 1.0001).all(), "{peak} over {limit}");
            assert!(peak.cmpge(limit * 0.8).all(), "{peak} far below {limit}");
        }
        // Linear growth at first: frame 2 slides twice as far as frame 1.
        let st = Vec2::new(0.3, 0.4);
        let (a, b) = (drift::offset(0, st, 1, 2.0), drift::offset(0, st, 2, 2.0));
        assert!((b - 2.0 * a).length() < 1e-3 * b.length(), "{a} {b}");
    }

    #[test]
    fn drift_jacobian_matches_finite_differences() {
        let h = 1e-3f32;
        for (part, st) in probe_points().step_by(37) {
            if st.y < h || st.y > 1.0 - h {
                continue;
            }
            let j = drift::jacobian(part, st, 90, 2.0);
            let f = |d: Vec2| drift::offset(part, st + d, 90, 2.0);
            let ds = (f(Vec2::new(h, 0.0)) - f(Vec2::new(-h, 0.0))) / (2.0 * h);
            let dt = (f(Vec2::new(0.0, h)) - f(Vec2::new(0.0, -h))) / (2.0 * h);
            assert!((j.x_axis - ds).abs().max_element() < 2e-3, "{j} vs {ds}");
            assert!((j.y_axis - dt).abs().max_element() < 2e-3, "{j} vs {dt}");
        }
        assert_eq!(
            drift::jacobian(3, Vec2::splat(0.5), 0, 2.0),
            glam::Mat2::ZERO
        );
    }

    /// The smallest eigenvalue of the symmetric part of the warp's
    /// Jacobian and the smallest Jacobian determinant over the probes.
    fn warp_extremes(last: usize, scale: f32) -> (f32, f32) {
        probe_points().fold((f32::MAX, f32::MAX), |(e, d), (part, st)| {
            let j = glam::Mat2::IDENTITY + drift::jacobian(part, st, last, scale);
            (e.min(drift::min_sym_eigenvalue(j)), d.min(j.determinant()))
        })
    }

    /// Triangles of the proxy's texture whose slid (s, t) turned over.
    fn flipped_triangles(fig: &Figure, frame: usize) -> usize {
        let slid = fig.proxy_uv_st(frame);
        let area = |st: &[Vec2], t: [u32; 3]| {
            let [a, b, c] = t.map(|i| st[i as usize]);
            (b - a).perp_dot(c - a)
        };
        fig.topology
            .tri_uvs
            .iter()
            .filter(|&&t| area(&fig.uv_st, t) * area(&slid, t) <= 0.0)
            .count()
    }

    #[test]
    fn the_largest_drift_scale_keeps_the_warp_fold_free() {
        let frames = 120;
        let max = crate::max_drift_scale(frames);
        assert!((1.5..4.0).contains(&max), "max scale {max} for 120 frames");
        // Longer sequences allow less, down to the saturated bound.
        let long = crate::max_drift_scale(100_000);
        assert!(long < max && long > 1.0, "{long}");
        assert!(crate::max_drift_scale(60) > max);
        assert_eq!(crate::max_drift_scale(1), f32::INFINITY);
        // The scale 1 drift is fold-free for any length.
        assert!(long > 1.2, "{long}");

        // At the bound the warp's Jacobian stays positive-definite, with the
        // margin stated, on points the bound's search never looked at.
        let (eig, det) = warp_extremes(frames - 1, max);
        assert!(eig > 0.9 * drift::MIN_EIGENVALUE, "eigenvalue {eig}");
        assert!(det > 0.0, "determinant {det}");
        let fig = |drift: f32| {
            Figure::for_sample(&crate::SampleParams {
                frames,
                drift,
                proxy: true,
                ..Default::default()
            })
        };
        let at_max = fig(max).expect("the bound itself is allowed");
        assert_eq!(flipped_triangles(&at_max, frames - 1), 0);
        // The bound is not idle: well past it the warp does fold.
        let (eig, det) = warp_extremes(frames - 1, 2.5 * max);
        assert!(eig < 0.0 && det < 0.0, "{eig} {det}");
        let folded = Figure {
            drift: 2.5 * max,
            ..Figure::new()
        };
        assert!(flipped_triangles(&folded, frames - 1) > 0);
        // Scales out of range are refused by the typed error.
        for bad in [0.0, -1.0, f32::NAN, f32::INFINITY, max * 1.01] {
            let e = fig(bad).expect_err("refused");
            assert!(
                matches!(e, crate::SampleError::Drift { frames: 120, .. }),
                "{bad}: {e}"
            );
        }
    }

    #[test]
    fn inverting_the_drift_finds_the_point_at_large_scales() {
        let scale = crate::max_drift_scale(120);
        for (part, st) in probe_points().step_by(5) {
            let seen = st + drift::offset(part, st, 119, scale);
            let back = drift::invert(part, seen, 119, scale);
            assert!(
                (back - st).abs().max_element() < 2e-5,
                "part {part}: {st} -> {seen} -> {back}"
            );
        }
    }

    fn turning(turn_degrees: f32, frames: usize) -> Figure {
        Figure::for_sample(&crate::SampleParams {
            frames,
            turn_degrees,
            ..Default::default()
        })
        .expect("valid")
    }

    #[test]
    fn no_turn_leaves_every_pose_as_it_was() {
        let (plain, zero) = (Figure::new(), turning(0.0, 60));
        for f in [0, 1, 30, 59] {
            let (a, b) = (plain.pose(f, 60), zero.pose(f, 60));
            for (x, y) in a.iter().zip(&b) {
                assert_eq!(x.to_cols_array(), y.to_cols_array(), "frame {f}");
            }
        }
    }

    #[test]
    fn the_turn_yaws_the_root_linearly_to_its_angle() {
        let (frames, theta) = (60, 90.0f32);
        let (plain, turned) = (Figure::new(), turning(theta, frames));
        let yaw_at = |f: usize| {
            let (a, b) = (plain.pose(f, frames), turned.pose(f, frames));
            // The turn is applied after the walk: turned = yaw · plain.
            let yaw = b[0] * a[0].inverse();
            // Every part turns with the root.
            for (x, y) in a.iter().zip(&b) {
                let d = (yaw * *x).to_cols_array();
                let e = y.to_cols_array();
                assert!(d.iter().zip(&e).all(|(p, q)| (p - q).abs() < 1e-5));
            }
            yaw
        };
        assert!(yaw_at(0).abs_diff_eq(Affine3A::IDENTITY, 1e-6));
        for (f, want) in [(frames - 1, theta), (20, theta * 20.0 / 59.0)] {
            let yaw = yaw_at(f);
            let rot = Affine3A::from_rotation_y(want.to_radians());
            assert!(
                yaw.matrix3.abs_diff_eq(rot.matrix3, 1e-5),
                "frame {f}: {yaw:?}"
            );
            // About the vertical axis through the root's pivot: points on it stay.
            let pivot = Vec3::from_array(PARTS[0].pivot);
            for y in [0.0, 0.95, 2.0] {
                let p = Vec3::new(pivot.x, y, pivot.z);
                assert!((yaw.transform_point3(p) - p).length() < 1e-5);
            }
        }
        // The surface turns with it, the light does not: a front point faces
        // the side at the last frame.
        let n = |fig: &Figure| {
            let p = fig.positions(frames - 1, frames);
            p.iter().copied().sum::<Vec3>() / p.len() as f32
        };
        let (a, b) = (n(&plain), n(&turned));
        assert!((a.y - b.y).abs() < 1e-4, "height stays");
        let rotated = Quat::from_rotation_y(theta.to_radians()) * Vec3::new(a.x, 0.0, a.z);
        assert!((rotated - Vec3::new(b.x, 0.0, b.z)).length() < 1e-4);
        assert!(
            Figure::for_sample(&crate::SampleParams {
                turn_degrees: f32::NAN,
                ..Default::default()
            })
            .is_err()
        );
    }

    #[test]
    fn proxy_slides_on_the_surface() {
        let fig = Figure::new();
        let truth = fig.positions(0, 60);
        assert_eq!(fig.proxy_positions(0, 60), truth, "no drift at frame 0");
        assert_eq!(fig.proxy_uv_st(0), fig.uv_st);
        let f = 59;
        let truth = fig.positions(f, 60);
        let proxy = fig.proxy_positions(f, 60);
        let d: Vec<f32> = truth
            .iter()
            .zip(&proxy)
            .map(|(a, b)| (*a - *b).length())
            .collect();
        let max = d.iter().copied().fold(0.0, f32::max);
        let mean = d.iter().sum::<f32>() / d.len() as f32;
        assert!(max > 0.005 && max < 0.06, "max slide {max}");
        assert!(mean > 0.002, "mean slide {mean}");
        let slid = fig.proxy_uv_st(f);
        let ds = slid
            .iter()
            .zip(&fig.uv_st)
            .map(|(a, b)| (a.x - b.x).abs())
            .fold(0.0, f32::max);
        assert!(ds > 0.02 && ds < 0.04, "s drift {ds}");
        assert!(slid.iter().all(|st| st.y >= 0.0 && st.y <= 1.0));
        // Longer sequences drift further.
        let later = fig.proxy_uv_st(200);
        let ds2 = later
            .iter()
            .zip(&fig.uv_st)
            .map(|(a, b)| (a.x - b.x).abs())
            .fold(0.0, f32::max);
        assert!(ds2 > 2.0 * ds, "{ds2} vs {ds}");
    }
}
