//! Blend weights: how much each capture camera contributes to a rendered
//! pixel, by three rules.
//!
//! - [`BlendRule::Paper`], the method's Eq. 1: the k cameras nearest the
//!   viewer as seen from the mesh centroid, weighted `exp(−angle²/γ²)`
//!   (with the minus sign the printed formula lacks: nearer cameras weigh
//!   more) times `N·D_c` per pixel. A capture view is never reproduced (its
//!   neighbours keep a share) and the weights jump where the set of k
//!   changes.
//! - [`BlendRule::Ulr`], unstructured-lumigraph weights (Buehler et al.
//!   2001) per pixel: the angle at the surface point between the viewing
//!   ray and the direction to each camera that has data there; the k
//!   nearest weigh `(1 − θ/θ_k+1) / θ`, relative to the (k+1)-th nearest.
//!   A camera the viewer coincides with gets all the weight, and a camera
//!   reaches weight zero exactly where it leaves the k, so for k ≥ 2 the
//!   weights are continuous in the viewpoint (k = 1 is the nearest camera
//!   alone, which jumps where the nearest changes).
//! - [`BlendRule::Natural`], natural-neighbour (Sibson) coordinates of the
//!   viewing direction among the capture cameras' directions, as seen from
//!   the mesh centroid, in a stereographic map of the rig
//!   ([`natural_weights`], spade's Delaunay triangulation). They
//!   reproduce a capture view, vary continuously, and reach every camera
//!   around a view from above the rig. Per pixel they are multiplied by
//!   `N·D_c`, Eq. 1's foreshortening term (a camera that sees the surface
//!   obliquely has stretched, less reliable texels; at a capture camera the
//!   weight stays all its), cameras without data are dropped and the rest
//!   renormalised.

use glam::{Vec2, Vec3};
use serde::Serialize;
use spade::{DelaunayTriangulation, HasPosition, Point2, Triangulation};

/// How the cameras are weighed; see the module documentation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum BlendRule {
    /// Eq. 1 of the method.
    Paper,
    /// Unstructured-lumigraph weights, per pixel.
    Ulr,
    /// Natural-neighbour weights over the camera directions: the default,
    /// the best held-out PSNR of the three on the path-traced captures and
    /// within 0.2 dB of the best on the built-in sample.
    #[default]
    Natural,
}

impl BlendRule {
    /// Every rule, in a fixed order (reports iterate over it).
    pub const ALL: [BlendRule; 3] = [BlendRule::Paper, BlendRule::Ulr, BlendRule::Natural];

    /// The rule's name as the command line and reports spell it.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            BlendRule::Paper => "paper",
            BlendRule::Ulr => "ulr",
            BlendRule::Natural => "natural",
        }
    }

    /// The rule named `s` (as [`BlendRule::name`] spells it).
    #[must_use]
    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|r| r.name() == s)
    }

    /// Whether the rule gives a capture camera all the weight when the
    /// viewer stands at it.
    #[must_use]
    pub fn reproduces_capture_views(self) -> bool {
        !matches!(self, BlendRule::Paper)
    }
}

impl std::fmt::Display for BlendRule {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// The k capture cameras nearest the viewer with their Eq. 1 angular
/// weights `exp(−angle²/γ²)`, nearest first.
#[must_use]
pub fn nearest_cameras(
    eye: Vec3,
    target: Vec3,
    cameras: &[crate::camera::Camera],
    k: usize,
    gamma: f32,
) -> Vec<(usize, f32)> {
    let mut by_angle: Vec<(usize, f32)> = cameras
        .iter()
        .enumerate()
        .map(|(i, c)| (i, crate::camera::view_angle(eye, c.centre(), target)))
        .collect();
    by_angle.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
    by_angle.truncate(k);
    // The minus sign: see the module documentation.
    by_angle
        .into_iter()
        .map(|(i, a)| (i, (-(a * a) / (gamma * gamma)).exp()))
        .collect()
}

/// Normalises raw weights in place so they sum to one (α of Eq. 1);
/// non-finite and negative weights count as zero. Returns `false`, leaving
/// all weights zero, when nothing contributes.
pub fn normalise_weights(w: &mut [f32]) -> bool {
    for v in w.iter_mut() {
        if !(v.is_finite() && *v > 0.0) {
            *v = 0.0;
        }
    }
    let alpha: f32 = w.iter().sum();
    if !(alpha > 0.0 && alpha.is_finite()) {
        w.fill(0.0);
        return false;
    }
    for v in w.iter_mut() {
        *v /= alpha;
    }
    true
}

/// Below this angle (radians) the viewer stands at a camera: it alone is
/// used, instead of dividing by an angle that rounds to zero.
pub const AT_CAMERA: f32 = 1e-6;

/// Unstructured-lumigraph weights, normalised, for cameras at angular
/// penalties `theta` (any order; the renderer's is [`ulr_penalty`]) from
/// the viewing ray: the `k` nearest weigh `(1 − θ/θ_t) / θ` with θ_t the
/// (k+1)-th smallest, or π when there are at most k cameras; the others
/// weigh zero. Where the nearest tie with θ_t (coincident cameras at the
/// edge of the set) and so every weight is zero, the tied nearest share
/// equally. Writes `w` (as long as `theta`) and returns `false`, all zero,
/// when no angle is finite.
pub fn ulr_weights(theta: &[f32], k: usize, w: &mut [f32]) -> bool {
    let w = &mut w[..theta.len()];
    let finite = |t: f32| t.is_finite() && t >= 0.0;
    // The viewer at a camera: all of it (the nearest such camera).
    if let Some((i, _)) = theta
        .iter()
        .enumerate()
        .filter(|(_, t)| finite(**t) && **t < AT_CAMERA)
        .min_by(|a, b| a.1.total_cmp(b.1))
    {
        w.fill(0.0);
        w[i] = 1.0;
        return true;
    }
    let thresh = kth_smallest(theta, k).unwrap_or(std::f32::consts::PI);
    for (wi, &t) in w.iter_mut().zip(theta) {
        *wi = if finite(t) && t < thresh {
            (1.0 - t / thresh) / t
        } else {
            0.0
        };
    }
    if normalise_weights(w) {
        return true;
    }
    // The nearest cameras tie with the (k+1)-th (coincident cameras at the
    // edge of the set), so every weight above is zero. Approached from
    // below, the normalised weights of a tied group become equal: share.
    let Some(nearest) = theta
        .iter()
        .copied()
        .filter(|&t| finite(t))
        .min_by(f32::total_cmp)
    else {
        return false;
    };
    for (wi, &t) in w.iter_mut().zip(theta) {
        *wi = if finite(t) && t == nearest { 1.0 } else { 0.0 };
    }
    normalise_weights(w)
}

/// The (k+1)-th smallest finite value (index k when sorted), if there are
/// more than k. Without allocating for up to 32 values: it runs per pixel.
fn kth_smallest(v: &[f32], k: usize) -> Option<f32> {
    let mut buf = [0.0f32; 32];
    let mut heap = Vec::new();
    let s: &mut [f32] = if v.len() <= buf.len() {
        let mut n = 0;
        for &t in v {
            if t.is_finite() && t >= 0.0 {
                buf[n] = t;
                n += 1;
            }
        }
        &mut buf[..n]
    } else {
        heap.extend(v.iter().copied().filter(|t| t.is_finite() && *t >= 0.0));
        &mut heap
    };
    if s.len() <= k {
        return None;
    }
    s.select_nth_unstable_by(k, f32::total_cmp);
    Some(s[k])
}

/// The unstructured-lumigraph penalty between two unit directions: their
/// chord, 2·sin(θ/2), monotone in the angle θ and within 1% of it below
/// 28°, at one square root.
#[inline]
#[must_use]
pub fn ulr_penalty(a: Vec3, b: Vec3) -> f32 {
    (a - b).length()
}

/// The axis of a rig: the mean of its camera directions, or where they
/// cancel (a full sphere, or a ring exactly at the target's height) the
/// direction along which they spread least, turned to the side more of
/// them lie on.
#[must_use]
pub fn rig_axis(dirs: &[Vec3]) -> Vec3 {
    let mean: Vec3 =
        dirs.iter().map(|d| d.normalize_or_zero()).sum::<Vec3>() / dirs.len().max(1) as f32;
    if mean.length() > 0.05 {
        return mean.normalize();
    }
    // Smallest-variance direction: power iteration on (tr·I − C), whose
    // largest eigenvector is C's smallest.
    let mut c = glam::Mat3::ZERO;
    for d in dirs {
        let d = d.normalize_or_zero();
        c += glam::Mat3::from_cols(d * d.x, d * d.y, d * d.z);
    }
    let m = glam::Mat3::IDENTITY * (c.x_axis.x + c.y_axis.y + c.z_axis.z) - c;
    let mut v = Vec3::new(0.3, 0.9, 0.2).normalize();
    for _ in 0..64 {
        v = (m * v).normalize_or_zero();
        if v == Vec3::ZERO {
            return Vec3::Y;
        }
    }
    if mean.dot(v) < 0.0 { -v } else { v }
}

/// A direction's position in the natural-neighbour map: stereographic
/// projection from the pole opposite `axis` onto the plane spanned by
/// `e1`, `e2` (circles stay circles; only the pole itself is lost, and is
/// sent far away).
#[inline]
fn stereographic(d: Vec3, axis: Vec3, e1: Vec3, e2: Vec3) -> Vec2 {
    Vec2::new(d.dot(e1), d.dot(e2)) / (1.0 + d.dot(axis)).max(1e-6)
}

/// A camera direction's position in the natural-neighbour map.
struct Site {
    p: Point2<f64>,
}

impl HasPosition for Site {
    type Scalar = f64;
    fn position(&self) -> Point2<f64> {
        self.p
    }
}

/// Natural-neighbour weights of the viewing direction `view` among the
/// camera directions `dirs` (directions from the same point), as (camera
/// index, weight) with the weights summing to one.
///
/// Directions are mapped to the plane by the stereographic projection from
/// the pole opposite the rig's axis ([`rig_axis`]): fixed for a rig, so the
/// cameras' sites stay put and only the viewer moves. Inside the cameras'
/// convex hull the weights are Sibson's coordinates; outside it (a viewer
/// below a ring, or between two cameras of a ring, just outside their
/// chord) the viewer is projected onto the nearest point of the hull and
/// the two cameras of that edge are interpolated linearly, which is what
/// Sibson's coordinates become on the hull, so the weights are continuous
/// everywhere but at the pole. Coincident cameras share their weight
/// equally. Empty only when `dirs` is.
#[must_use]
pub fn natural_weights(view: Vec3, dirs: &[Vec3]) -> Vec<(usize, f32)> {
    let axis = rig_axis(dirs);
    let (e1, e2) = axis.any_orthonormal_pair();
    let origin = stereographic(view.normalize_or_zero(), axis, e1, e2);
    // Map positions relative to the viewer, coincident cameras grouped.
    let mut sites: Vec<(Vec2, Vec<usize>)> = Vec::with_capacity(dirs.len());
    for (i, d) in dirs.iter().enumerate() {
        let d = d.normalize_or_zero();
        if d == Vec3::ZERO {
            continue;
        }
        let q = stereographic(d, axis, e1, e2) - origin;
        if !q.is_finite() {
            continue;
        }
        match sites.iter_mut().find(|s| s.0 == q) {
            Some(s) => s.1.push(i),
            None => sites.push((q, vec![i])),
        }
    }
    if sites.is_empty() {
        return Vec::new();
    }
    let points: Vec<Vec2> = sites.iter().map(|s| s.0).collect();
    let per_site = sibson(&points).unwrap_or_else(|| hull_fallback(&points));
    let mut out = Vec::new();
    for (s, w) in per_site {
        let cams = &sites[s].1;
        out.extend(cams.iter().map(|&c| (c, w / cams.len() as f32)));
    }
    out
}

/// Sibson coordinates of the origin among distinct `points`, as (point
/// index, weight); `None` outside the hull or for a collinear set.
fn sibson(points: &[Vec2]) -> Option<Vec<(usize, f32)>> {
    let mut tri: DelaunayTriangulation<Site> = DelaunayTriangulation::new();
    // Vertex handle index → point index.
    let mut owner: Vec<usize> = vec![usize::MAX; points.len()];
    for (i, q) in points.iter().enumerate() {
        let h = tri
            .insert(Site {
                p: Point2::new(f64::from(q.x), f64::from(q.y)),
            })
            .ok()?;
        *owner.get_mut(h.index())? = i;
    }
    if tri.num_inner_faces() == 0 {
        return None;
    }
    let mut raw = Vec::new();
    tri.natural_neighbor()
        .get_weights(Point2::new(0.0, 0.0), &mut raw);
    let sum: f64 = raw.iter().map(|p| p.1).sum();
    if raw.is_empty() || !(sum > 0.0 && sum.is_finite()) {
        return None;
    }
    raw.into_iter()
        .map(|(h, w)| Some((*owner.get(h.index())?, (w / sum) as f32)))
        .collect()
}

/// Linear interpolation along the segment between two points nearest the
/// origin (a hull edge when the origin is outside the hull; the shorter
/// segment among equally near ones), or the nearest point alone.
fn hull_fallback(points: &[Vec2]) -> Vec<(usize, f32)> {
    // (distance², segment length², a, b, weight of b)
    let mut best = (f32::INFINITY, f32::INFINITY, 0, 0, 0.0);
    for (a, &pa) in points.iter().enumerate() {
        let mut consider = |d2: f32, len2: f32, b: usize, t: f32| {
            if d2 < best.0 - 1e-12 || (d2 <= best.0 + 1e-12 && len2 < best.1) {
                best = (d2, len2, a, b, t);
            }
        };
        consider(pa.length_squared(), 0.0, a, 0.0);
        for (b, &pb) in points.iter().enumerate().skip(a + 1) {
            let ab = pb - pa;
            let len2 = ab.length_squared();
            let t = (-pa.dot(ab) / len2).clamp(0.0, 1.0);
            consider((pa + ab * t).length_squared(), len2, b, t);
        }
    }
    let (_, _, a, b, t) = best;
    if a == b || t <= 0.0 {
        vec![(a, 1.0)]
    } else if t >= 1.0 {
        vec![(b, 1.0)]
    } else {
        vec![(a, 1.0 - t), (b, t)]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn ring_dirs(n: usize, elevation: f32) -> Vec<Vec3> {
        (0..n)
            .map(|i| {
                let a = i as f32 * std::f32::consts::TAU / n as f32;
                Vec3::new(
                    a.sin() * elevation.cos(),
                    elevation.sin(),
                    a.cos() * elevation.cos(),
                )
            })
            .collect()
    }

    fn dir(azimuth: f32, elevation: f32) -> Vec3 {
        Vec3::new(
            azimuth.sin() * elevation.cos(),
            elevation.sin(),
            azimuth.cos() * elevation.cos(),
        )
    }

    fn dense(w: &[(usize, f32)], n: usize) -> Vec<f32> {
        let mut d = vec![0.0; n];
        for &(i, v) in w {
            d[i] += v;
        }
        d
    }

    #[test]
    fn rules_round_trip_their_names() {
        for r in BlendRule::ALL {
            assert_eq!(BlendRule::parse(r.name()), Some(r));
        }
        assert_eq!(BlendRule::parse("eq1"), None);
    }

    #[test]
    fn ulr_shares_between_cameras_tied_at_the_threshold() {
        // Two coincident cameras, k = 1: the nearest ties with the second,
        // which is the threshold, so the formula gives both zero.
        let mut w = [0.0; 3];
        assert!(ulr_weights(&[0.5, 0.5, 1.0], 1, &mut w));
        assert_eq!(w, [0.5, 0.5, 0.0]);
        // Nothing finite: nothing.
        assert!(!ulr_weights(&[f32::NAN, f32::INFINITY, -1.0], 1, &mut w));
        assert_eq!(w, [0.0; 3]);
    }

    #[test]
    fn ulr_gives_a_coincident_camera_everything() {
        let mut w = [0.0; 4];
        assert!(ulr_weights(&[0.5, 0.0, 0.2, 0.9], 3, &mut w));
        assert_eq!(w, [0.0, 1.0, 0.0, 0.0]);
    }

    #[test]
    fn ulr_drops_the_k_plus_first_and_favours_the_nearest() {
        let mut w = [0.0; 4];
        assert!(ulr_weights(&[0.4, 0.1, 0.2, 0.3], 2, &mut w));
        // Threshold 0.3 (third smallest): 0.3 and 0.4 get nothing.
        assert_eq!(w[0], 0.0);
        assert_eq!(w[3], 0.0);
        let (a, b) = ((1.0 - 0.1 / 0.3) / 0.1, (1.0 - 0.2 / 0.3) / 0.2);
        assert!((w[1] - a / (a + b)).abs() < 1e-6, "{w:?}");
        assert!((w[2] - b / (a + b)).abs() < 1e-6, "{w:?}");
    }

    #[test]
    fn ulr_with_nothing_finite_gives_nothing() {
        let mut w = [1.0; 2];
        assert!(!ulr_weights(&[f32::NAN, f32::INFINITY], 3, &mut w));
        assert_eq!(w, [0.0, 0.0]);
        let mut w: [f32; 0] = [];
        assert!(!ulr_weights(&[], 3, &mut w));
    }

    #[test]
    fn natural_reproduces_a_capture_direction() {
        let dirs = ring_dirs(8, 0.15);
        for (i, &d) in dirs.iter().enumerate() {
            let w = dense(&natural_weights(d, &dirs), 8);
            assert!((w[i] - 1.0).abs() < 1e-4, "{i}: {w:?}");
        }
    }

    #[test]
    fn natural_between_two_ring_cameras_uses_those_two() {
        let dirs = ring_dirs(8, 0.15);
        // Halfway between cameras 1 and 2 at the ring's height.
        let v = dir(1.5 * std::f32::consts::TAU / 8.0, 0.15);
        let w = dense(&natural_weights(v, &dirs), 8);
        assert!(
            (w[1] - 0.5).abs() < 0.02 && (w[2] - 0.5).abs() < 0.02,
            "{w:?}"
        );
        assert!((w.iter().sum::<f32>() - 1.0).abs() < 1e-5);
    }

    #[test]
    fn natural_reaches_every_camera_from_above() {
        let dirs = ring_dirs(8, 0.15);
        let w = dense(&natural_weights(Vec3::Y, &dirs), 8);
        for v in &w {
            assert!((v - 0.125).abs() < 0.01, "{w:?}");
        }
    }

    #[test]
    fn natural_handles_coincident_and_single_cameras() {
        let d = dir(0.3, 0.1);
        let w = dense(&natural_weights(dir(0.5, 0.1), &[d, d]), 2);
        assert!(
            (w[0] - 0.5).abs() < 1e-5 && (w[1] - 0.5).abs() < 1e-5,
            "{w:?}"
        );
        assert_eq!(natural_weights(Vec3::X, &[Vec3::Z]), vec![(0, 1.0)]);
        assert!(natural_weights(Vec3::X, &[]).is_empty());
    }

    fn ulr_at(view: Vec3, dirs: &[Vec3], k: usize) -> Vec<f32> {
        let theta: Vec<f32> = dirs.iter().map(|d| ulr_penalty(view, *d)).collect();
        let mut w = vec![0.0; dirs.len()];
        ulr_weights(&theta, k, &mut w);
        w
    }

    /// Largest change of any weight between two viewing directions 1 mrad
    /// apart, over a ring: the stated continuity bound of both rules.
    const STEP: f32 = 1e-3;
    const MAX_JUMP: f32 = 0.05;

    proptest! {
        #[test]
        fn weights_are_normalised_and_continuous(
            az in 0.0f32..std::f32::consts::TAU,
            el in -1.2f32..1.4,
            turn in 0.0f32..std::f32::consts::TAU,
            n in 2usize..12,
            // k = 1 is the nearest camera alone, which jumps where the
            // nearest changes; from k = 2 the weights are continuous.
            k in 2usize..5,
        ) {
            let dirs = ring_dirs(n, 0.15);
            let v = dir(az, el);
            // A nearby direction, STEP away.
            let (e1, e2) = v.any_orthonormal_pair();
            let v2 = (v + (e1 * turn.cos() + e2 * turn.sin()) * STEP).normalize();
            let nat = dense(&natural_weights(v, &dirs), n);
            let nat2 = dense(&natural_weights(v2, &dirs), n);
            let ulr = ulr_at(v, &dirs, k);
            let ulr2 = ulr_at(v2, &dirs, k);
            for w in [&nat, &ulr] {
                prop_assert!(w.iter().all(|x| x.is_finite() && *x >= 0.0), "{w:?}");
                prop_assert!((w.iter().sum::<f32>() - 1.0).abs() < 1e-4, "{w:?}");
            }
            for (a, b) in nat.iter().zip(&nat2).chain(ulr.iter().zip(&ulr2)) {
                prop_assert!((a - b).abs() <= MAX_JUMP, "{nat:?} {nat2:?} {ulr:?} {ulr2:?}");
            }
        }

        #[test]
        fn ulr_weights_are_finite_for_any_angles(
            theta in prop::collection::vec(prop_oneof![0.0f32..4.0, Just(0.0), Just(f32::NAN), Just(1e-30)], 1..12),
            k in 1usize..6,
        ) {
            let mut w = vec![0.0; theta.len()];
            let ok = ulr_weights(&theta, k, &mut w);
            prop_assert!(w.iter().all(|v| v.is_finite() && *v >= 0.0));
            if ok {
                prop_assert!((w.iter().sum::<f32>() - 1.0).abs() < 1e-4);
                prop_assert!(w.iter().filter(|v| **v > 0.0).count() <= k.max(1));
            }
        }
    }
}
