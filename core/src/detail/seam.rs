//! Seam-aware gutter fill: colour and label for the texels just outside the
//! UV charts, taken from where the surface really continues.
//!
//! Along a UV seam (a mesh edge shared by two triangles whose texture
//! coordinate indices differ) the surface goes on in another chart, or
//! elsewhere in the same one. A gutter texel beyond such an edge is mapped
//! through it: its position along the edge and its distance outside (scaled
//! by the ratio of the edge's two lengths in the atlas) give a point the
//! same distance inside the other side, sampled bilinearly from that
//! chart's texels. Gutter texels beyond an open edge (or where that point
//! falls off the other chart) copy their nearest chart texel, as
//! [`crate::layers::UvAtlas`]'s gutter does. Filled before
//! [`super::split_detail`], the mask-normalised filter then sees the
//! surface continue across seams instead of stopping at the chart edge.

use std::collections::HashMap;

use glam::{Vec2, Vec3};

use super::DetailError;
use crate::mesh::{Topology, uv_charts};
use crate::raster::{NO_TRI, rasterize_uv, uv_to_texel};

/// Parameters of [`SeamFill`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct SeamFillParams {
    /// Width of the gutter in texels (8-connected rings around the charts):
    /// at least the filter's reach that matters near an edge, about 2σ.
    pub width: u32,
}

impl Default for SeamFillParams {
    fn default() -> Self {
        Self { width: 8 }
    }
}

/// Where one gutter texel takes its colour and label from.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Fill {
    /// The gutter texel.
    dst: u32,
    /// Chart texels and their bilinear weights (summing to one; unused
    /// taps have weight zero).
    taps: [(u32, f32); 4],
    /// The chart texel whose label it takes.
    label: u32,
    /// Mapped through a seam (else: nearest chart texel).
    across: bool,
}

/// A gutter fill plan for one topology on one texel grid (see the module
/// docs). Build once per atlas size; [`SeamFill::apply`] it to every map.
#[derive(Debug, Clone, PartialEq)]
pub struct SeamFill {
    width: u32,
    height: u32,
    fills: Vec<Fill>,
}

/// One side of a seam edge in texel space: the edge `a → b` of a triangle
/// whose third corner is on side `inside` (±1 of the cross product).
#[derive(Debug, Clone, Copy)]
struct Side {
    a: Vec2,
    b: Vec2,
    inside: f32,
    chart: u32,
}

impl Side {
    fn new(a: Vec2, b: Vec2, c: Vec2, chart: u32) -> Option<Self> {
        let e = b - a;
        let turn = e.perp_dot(c - a);
        (e.length_squared() > 1e-12 && turn.abs() > 1e-12).then(|| Self {
            a,
            b,
            inside: turn.signum(),
            chart,
        })
    }
}

/// A gutter texel's best seam so far: distance to the edge, seam index,
/// direction, position along the edge, distance outside it.
type Candidate = (f32, usize, bool, f32, f32);

impl SeamFill {
    /// The plan for `topo`'s charts on a `width × height` grid with the
    /// default gutter width.
    #[must_use]
    pub fn new(topo: &Topology, width: u32, height: u32) -> SeamFill {
        Self::with_params(topo, width, height, &SeamFillParams::default())
    }

    /// The plan with explicit parameters.
    #[must_use]
    pub fn with_params(
        topo: &Topology,
        width: u32,
        height: u32,
        params: &SeamFillParams,
    ) -> SeamFill {
        let (w, h) = (width as usize, height as usize);
        let vb = rasterize_uv(&topo.uvs, &topo.tri_uvs, width, height);
        let tri_chart = uv_charts(&topo.tri_uvs);
        let chart = |i: usize| -> Option<u32> {
            let t = *vb.tri.get(i)?;
            (t != NO_TRI)
                .then(|| tri_chart.get(t as usize).copied())
                .flatten()
        };
        let nearest = nearest_chart_texels(&vb.tri, w, h, params.width);
        let sides = seam_sides(topo, &tri_chart, width, height);
        // Per gutter texel, the nearest seam edge of its own chart that it
        // lies beyond.
        let mut best: HashMap<u32, Candidate> = HashMap::new();
        let reach = params.width as f32 + 1.0;
        for (si, pair) in sides.iter().enumerate() {
            for (dir, (from, _)) in [(false, (pair.0, pair.1)), (true, (pair.1, pair.0))] {
                let e = from.b - from.a;
                let lo = from.a.min(from.b) - Vec2::splat(reach);
                let hi = from.a.max(from.b) + Vec2::splat(reach);
                let (x0, y0) = (
                    lo.x.floor().max(0.0) as usize,
                    lo.y.floor().max(0.0) as usize,
                );
                let (x1, y1) = (
                    (hi.x.ceil().max(0.0) as usize).min(w),
                    (hi.y.ceil().max(0.0) as usize).min(h),
                );
                for y in y0..y1 {
                    for x in x0..x1 {
                        let i = y * w + x;
                        let Some(&(src, _)) = nearest.get(&(i as u32)) else {
                            continue;
                        };
                        if chart(src as usize) != Some(from.chart) {
                            continue;
                        }
                        let p = Vec2::new(x as f32 + 0.5, y as f32 + 0.5);
                        let s = (p - from.a).dot(e) / e.length_squared();
                        let out = -from.inside * e.perp_dot(p - from.a) / e.length();
                        if !(-0.02..=1.02).contains(&s) || out < -0.5 || out > reach {
                            continue;
                        }
                        let s = s.clamp(0.0, 1.0);
                        let dist = (p - from.a.lerp(from.b, s)).length();
                        // The seam must be (about) the nearest chart boundary,
                        // not an open edge closer by.
                        let (sx, sy) = ((src as usize % w) as f32, (src as usize / w) as f32);
                        let to_chart = (p - Vec2::new(sx + 0.5, sy + 0.5)).length();
                        if dist > to_chart + 0.75 {
                            continue;
                        }
                        let better = best.get(&(i as u32)).is_none_or(|b| dist < b.0);
                        if better {
                            best.insert(i as u32, (dist, si, dir, s, out.max(0.0)));
                        }
                    }
                }
            }
        }
        let mut fills: Vec<Fill> = nearest
            .iter()
            .map(|(&dst, &(src, _))| {
                let across = best.get(&dst).and_then(|&(_, si, dir, s, out)| {
                    let (from, to) = if dir {
                        (sides[si].1, sides[si].0)
                    } else {
                        (sides[si].0, sides[si].1)
                    };
                    let (ea, eb) = (from.b - from.a, to.b - to.a);
                    let q = to.a + eb * s + eb.perp() * (to.inside * out / ea.length());
                    bilinear_in_chart(q, to.chart, w, h, &chart)
                });
                match across {
                    Some((taps, label)) => Fill {
                        dst,
                        taps,
                        label,
                        across: true,
                    },
                    None => Fill {
                        dst,
                        taps: [(src, 1.0), (src, 0.0), (src, 0.0), (src, 0.0)],
                        label: src,
                        across: false,
                    },
                }
            })
            .collect();
        fills.sort_unstable_by_key(|f| f.dst);
        SeamFill {
            width,
            height,
            fills,
        }
    }

    /// Number of gutter texels the plan fills.
    #[must_use]
    pub fn len(&self) -> usize {
        self.fills.len()
    }

    /// The plan fills nothing (no charts, or a zero width).
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.fills.is_empty()
    }

    /// Number of gutter texels filled from across a seam.
    #[must_use]
    pub fn across_seams(&self) -> usize {
        self.fills.iter().filter(|f| f.across).count()
    }

    /// Fills the gutter of `image` and `labels` (row-major, the plan's
    /// size): colour and label from across the seam or the nearest chart
    /// texel. Reads chart texels only, so the order of fills is free and
    /// applying twice changes nothing.
    pub fn apply(&self, image: &mut [Vec3], labels: &mut [u8]) -> Result<(), DetailError> {
        super::check_sizes(
            self.width,
            self.height,
            &[("image", image.len()), ("label map", labels.len())],
        )?;
        for f in &self.fills {
            let c = f
                .taps
                .iter()
                .map(|&(i, wt)| image[i as usize] * wt)
                .sum::<Vec3>();
            image[f.dst as usize] = c;
            labels[f.dst as usize] = labels[f.label as usize];
        }
        Ok(())
    }
}

/// Per gutter texel within `width` 8-connected rings of the charts: the
/// nearest chart texel found by the rings (among the sources of the
/// texels that reach it in the same ring, the closest in Euclidean
/// distance) and the ring number.
fn nearest_chart_texels(tri: &[u32], w: usize, h: usize, width: u32) -> HashMap<u32, (u32, u32)> {
    let mut src: Vec<u32> = tri
        .iter()
        .enumerate()
        .map(|(i, &t)| if t != NO_TRI { i as u32 } else { u32::MAX })
        .collect();
    let mut ring_of: Vec<u32> = src
        .iter()
        .map(|&s| if s != u32::MAX { 0 } else { u32::MAX })
        .collect();
    let d2 = |a: usize, b: usize| {
        let dx = (a % w) as i64 - (b % w) as i64;
        let dy = (a / w) as i64 - (b / w) as i64;
        dx * dx + dy * dy
    };
    let mut frontier: Vec<u32> = (0..tri.len() as u32)
        .filter(|&i| tri[i as usize] != NO_TRI)
        .collect();
    let mut out = HashMap::new();
    for ring in 1..=width {
        let mut next = Vec::new();
        for &i in &frontier {
            let (x, y) = ((i as usize % w) as i64, (i as usize / w) as i64);
            let s = src[i as usize];
            for (dx, dy) in [
                (1, 0),
                (-1, 0),
                (0, 1),
                (0, -1),
                (1, 1),
                (1, -1),
                (-1, 1),
                (-1, -1),
            ] {
                let (nx, ny) = (x + dx, y + dy);
                if nx < 0 || ny < 0 || nx >= w as i64 || ny >= h as i64 {
                    continue;
                }
                let j = ny as usize * w + nx as usize;
                if ring_of[j] == u32::MAX {
                    ring_of[j] = ring;
                    src[j] = s;
                    next.push(j as u32);
                } else if ring_of[j] == ring && d2(j, s as usize) < d2(j, src[j] as usize) {
                    src[j] = s;
                }
            }
        }
        if next.is_empty() {
            break;
        }
        for &j in &next {
            out.insert(j, (src[j as usize], ring));
        }
        frontier = next;
    }
    out
}

/// Every seam edge as its two sides in texel space, walked in the same
/// vertex order.
fn seam_sides(topo: &Topology, tri_chart: &[u32], width: u32, height: u32) -> Vec<(Side, Side)> {
    let texel = |uv: u32| -> Option<Vec2> {
        topo.uvs
            .get(uv as usize)
            .map(|&p| uv_to_texel(p, width, height))
    };
    // Per undirected mesh edge: the first triangle and corner that has it.
    let mut first: HashMap<(u32, u32), (usize, usize)> = HashMap::new();
    let mut out = Vec::new();
    for (t, tv) in topo.tris.iter().enumerate() {
        for k in 0..3 {
            let (a, b) = (tv[k], tv[(k + 1) % 3]);
            let key = (a.min(b), a.max(b));
            let Some(&(t0, k0)) = first.get(&key) else {
                first.insert(key, (t, k));
                continue;
            };
            // Both sides oriented from the smaller vertex index to the larger.
            let side = |t: usize, k: usize| -> Option<Side> {
                let (tv, tu) = (topo.tris.get(t)?, topo.tri_uvs.get(t)?);
                let (ka, kb) = if tv[k] < tv[(k + 1) % 3] {
                    (k, (k + 1) % 3)
                } else {
                    ((k + 1) % 3, k)
                };
                let kc = 3 - ka - kb;
                Side::new(
                    texel(tu[ka])?,
                    texel(tu[kb])?,
                    texel(tu[kc])?,
                    *tri_chart.get(t)?,
                )
            };
            let uv_pair = |t: usize, k: usize| -> Option<(u32, u32)> {
                let (tv, tu) = (topo.tris.get(t)?, topo.tri_uvs.get(t)?);
                let (ua, ub) = (tu[k], tu[(k + 1) % 3]);
                Some(if tv[k] < tv[(k + 1) % 3] {
                    (ua, ub)
                } else {
                    (ub, ua)
                })
            };
            if uv_pair(t0, k0) == uv_pair(t, k) {
                continue;
            }
            if let (Some(s0), Some(s1)) = (side(t0, k0), side(t, k)) {
                out.push((s0, s1));
            }
        }
    }
    out
}

/// Bilinear taps at texel-space point `q` over the texels of `chart`
/// (weights renormalised over those), and the tap that gives the label;
/// `None` when no tap is in the chart.
fn bilinear_in_chart(
    q: Vec2,
    chart: u32,
    w: usize,
    h: usize,
    chart_of: &impl Fn(usize) -> Option<u32>,
) -> Option<([(u32, f32); 4], u32)> {
    let p = q - Vec2::splat(0.5);
    let (fx, fy) = (p.x.floor(), p.y.floor());
    let (tx, ty) = (p.x - fx, p.y - fy);
    let mut taps = [(0u32, 0.0f32); 4];
    let mut sum = 0.0;
    let mut label = None;
    let mut best = -1.0;
    for (k, (dx, dy, wt)) in [
        (0, 0, (1.0 - tx) * (1.0 - ty)),
        (1, 0, tx * (1.0 - ty)),
        (0, 1, (1.0 - tx) * ty),
        (1, 1, tx * ty),
    ]
    .into_iter()
    .enumerate()
    {
        let (x, y) = (fx as i64 + dx, fy as i64 + dy);
        if x < 0 || y < 0 || x >= w as i64 || y >= h as i64 {
            continue;
        }
        let i = y as usize * w + x as usize;
        if chart_of(i) != Some(chart) {
            continue;
        }
        taps[k] = (i as u32, wt);
        sum += wt;
        if wt > best {
            best = wt;
            label = Some(i as u32);
        }
    }
    let label = label?;
    if sum <= 1e-6 {
        return Some((
            [(label, 1.0), (label, 0.0), (label, 0.0), (label, 0.0)],
            label,
        ));
    }
    for t in &mut taps {
        if t.1 == 0.0 {
            t.0 = label;
        }
        t.1 /= sum;
    }
    Some((taps, label))
}

#[cfg(test)]
mod tests {
    use super::*;

    const N: u32 = 64;

    /// A cylinder of `segments` quads around and `rings` along, cut along
    /// one line of vertices: one chart `[u0, u1] × [v0, v1]` whose left and
    /// right edges are the same mesh edges.
    fn cylinder(segments: u32, rings: u32, (u0, u1): (f32, f32), (v0, v1): (f32, f32)) -> Topology {
        let vid = |i: u32, j: u32| (i % segments) * (rings + 1) + j;
        let uid = |i: u32, j: u32| i * (rings + 1) + j;
        let mut uvs = Vec::new();
        for i in 0..=segments {
            for j in 0..=rings {
                uvs.push(Vec2::new(
                    u0 + (u1 - u0) * i as f32 / segments as f32,
                    v0 + (v1 - v0) * j as f32 / rings as f32,
                ));
            }
        }
        let (mut tris, mut tri_uvs) = (Vec::new(), Vec::new());
        for i in 0..segments {
            for j in 0..rings {
                let q = [(i, j), (i + 1, j), (i + 1, j + 1), (i, j + 1)];
                for t in [[0, 1, 2], [0, 2, 3]] {
                    tris.push(t.map(|k| vid(q[k].0, q[k].1)));
                    tri_uvs.push(t.map(|k| uid(q[k].0, q[k].1)));
                }
            }
        }
        Topology {
            vertex_count: (segments * (rings + 1)) as usize,
            tris,
            uvs,
            tri_uvs,
        }
    }

    fn at(x: u32, y: u32) -> usize {
        (y * N + x) as usize
    }

    #[test]
    fn a_ramp_around_a_cylinder_continues_across_its_seam() {
        // The chart spans texels 16..48 across and rows ~19..45; the seam is
        // its left and right edge. The ramp is the signed distance around
        // the surface from the seam: x + ½ − 16 on the left half, x + ½ − 48
        // on the right, so it rises steadily across the seam.
        let topo = cylinder(8, 4, (0.25, 0.75), (0.3, 0.7));
        let fill = SeamFill::with_params(&topo, N, N, &SeamFillParams { width: 6 });
        let (x0, x1) = (16.0f32, 48.0f32);
        let mut image = vec![Vec3::splat(f32::NAN); (N * N) as usize];
        let mut labels = vec![0u8; (N * N) as usize];
        let vb = rasterize_uv(&topo.uvs, &topo.tri_uvs, N, N);
        for y in 0..N {
            for x in 0..N {
                if vb.tri[at(x, y)] == NO_TRI {
                    continue;
                }
                let c = x as f32 + 0.5;
                let (f, l) = if c < 32.0 { (c - x0, 1) } else { (c - x1, 2) };
                image[at(x, y)] = Vec3::new(f, 0.0, 1.0);
                labels[at(x, y)] = l;
            }
        }
        fill.apply(&mut image, &mut labels).expect("fill");
        for y in 24..40 {
            for d in 0..6u32 {
                // Right of the chart: δ = d + ½ beyond the right edge.
                let right = image[at(48 + d, y)];
                assert!(
                    (right.x - (d as f32 + 0.5)).abs() < 0.55,
                    "({}, {y}): {right}",
                    48 + d
                );
                assert_eq!(labels[at(48 + d, y)], 1, "label across the seam");
                // Left of the chart: −δ.
                let left = image[at(15 - d, y)];
                assert!(
                    (left.x + (d as f32 + 0.5)).abs() < 0.55,
                    "({}, {y}): {left}",
                    15 - d
                );
                assert_eq!(labels[at(15 - d, y)], 2);
                assert!((right.z - 1.0).abs() < 1e-5 && (left.z - 1.0).abs() < 1e-5);
            }
            // Not clamped: four texels out the ramp has gone on by four.
            assert!(image[at(52, y)].x > 3.5, "{}", image[at(52, y)]);
        }
        // Above and below the chart the edge is open: nearest chart texel.
        let top = (0..N)
            .find(|&y| vb.tri[at(30, y)] != NO_TRI)
            .expect("chart");
        assert!(top >= 2);
        for x in 20..28 {
            assert_eq!(image[at(x, top - 2)], image[at(x, top)], "column {x}");
            assert_eq!(labels[at(x, top - 2)], 1);
        }
        assert!(fill.across_seams() > 0 && fill.across_seams() < fill.len());
        assert!(
            image
                .iter()
                .zip(&labels)
                .all(|(v, &l)| l == 0 || v.is_finite())
        );
    }

    #[test]
    fn a_ramp_continues_into_a_rotated_chart() {
        // Two quads of a strip sharing the edge t = 1, charted apart: A
        // along u, B along v (rotated), both 19.2 texels per unit of t.
        let topo = Topology {
            vertex_count: 6,
            tris: vec![[0, 2, 3], [0, 3, 1], [2, 4, 5], [2, 5, 3]],
            uvs: vec![
                Vec2::new(0.1, 0.6),
                Vec2::new(0.4, 0.6),
                Vec2::new(0.4, 0.9),
                Vec2::new(0.1, 0.9),
                Vec2::new(0.6, 0.1),
                Vec2::new(0.6, 0.4),
                Vec2::new(0.9, 0.4),
                Vec2::new(0.9, 0.1),
            ],
            tri_uvs: vec![[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]],
        };
        // Surface coordinate t of a texel centre in either chart.
        let t_a = |x: f32| (x / N as f32 - 0.1) / 0.3;
        let t_b = |y: f32| 1.0 + (1.0 - y / N as f32 - 0.1) / 0.3;
        let fill = SeamFill::with_params(&topo, N, N, &SeamFillParams { width: 4 });
        let vb = rasterize_uv(&topo.uvs, &topo.tri_uvs, N, N);
        let mut image = vec![Vec3::ZERO; (N * N) as usize];
        let mut labels = vec![0u8; (N * N) as usize];
        for y in 0..N {
            for x in 0..N {
                let t = vb.tri[at(x, y)];
                if t == NO_TRI {
                    continue;
                }
                let (cx, cy) = (x as f32 + 0.5, y as f32 + 0.5);
                let f = if t < 2 { t_a(cx) } else { t_b(cy) };
                image[at(x, y)] = Vec3::splat(f);
                labels[at(x, y)] = 3;
            }
        }
        fill.apply(&mut image, &mut labels).expect("fill");
        let step = 1.0 / 19.2;
        // Beyond A's edge at t = 1 (x = 25.6), rows inside the edge.
        for y in 9..23 {
            for x in 26..29 {
                let want = t_a(x as f32 + 0.5);
                let got = image[at(x, y)].x;
                assert!(
                    (got - want).abs() < 0.6 * step,
                    "A ({x}, {y}): {got} vs {want}"
                );
                assert!(want > 1.0);
            }
        }
        // Beyond B's edge at t = 1 (y = 57.6), columns inside the edge.
        for x in 41..55 {
            for y in 58..61 {
                let want = t_b(y as f32 + 0.5);
                let got = image[at(x, y)].x;
                assert!(
                    (got - want).abs() < 0.6 * step,
                    "B ({x}, {y}): {got} vs {want}"
                );
                assert_eq!(labels[at(x, y)], 3);
            }
        }
    }

    #[test]
    fn apply_is_idempotent_and_checks_sizes() {
        let topo = cylinder(6, 3, (0.2, 0.8), (0.2, 0.8));
        let fill = SeamFill::new(&topo, N, N);
        let mut image: Vec<Vec3> = (0..N * N).map(|i| Vec3::splat((i % 17) as f32)).collect();
        let mut labels: Vec<u8> = (0..N * N).map(|i| (i % 5) as u8).collect();
        fill.apply(&mut image, &mut labels).expect("fill");
        let (i1, l1) = (image.clone(), labels.clone());
        fill.apply(&mut image, &mut labels).expect("fill");
        assert_eq!((i1, l1), (image.clone(), labels.clone()));
        assert!(matches!(
            fill.apply(&mut image[1..], &mut labels),
            Err(DetailError::Size { what: "image", .. })
        ));
        let none = SeamFill::with_params(&topo, N, N, &SeamFillParams { width: 0 });
        assert!(none.is_empty());
        assert_eq!(SeamFillParams::default().width, 8);
    }
}
