// Layered free-viewpoint rendering per fragment, the GPU twin of
// fvv_core::render::render_view: the proxy mesh rasterised into the
// viewer, each fragment blending capture cameras from the λ texture layers
// (colour in an sRGB format, plain or block-compressed, so reads return
// linear light) and their camera maps (1-based camera index, 0 = no data),
// packed four layers to a texel of an Rgba8Uint array: slice s holds
// layers 4s..4s+3 in x, y, z, w.
//
// Three rules, as fvv_core::blend defines them (`counts.w`):
// - Eq. 1 (the paper): R(x) = Σ_c I_c(x)·(N·D_c)·exp(−angle(c)²/γ²) / α
//   over the k cameras nearest the viewer (chosen on the CPU per view),
//   I_c found by searching the camera maps at each bilinear tap (one lookup
//   per layer), each tap's ids loaded once for every camera blended.
// - Unstructured lumigraph: every camera the 4 taps × λ layers name is
//   gathered once (colour and bilinear footprint summed over the taps that
//   hold it, as fvv_core::render's `Gathered`); those covering half the
//   footprint and facing the sample weigh (1 − θ/θ_t)/θ by the penalty θ
//   between the viewing ray and the direction to the camera (the chord
//   between the unit directions), θ_t the (k+1)-th smallest such (π with
//   at most k), a camera at the viewer taking all.
// - Natural neighbour: the cameras the taps name, weighted by their
//   per-view natural-neighbour weights (computed on the CPU, `cams[c].w`)
//   times N·D and renormalised; unstructured-lumigraph weights where none
//   weighs. The few cameras that weigh for a view are listed in `near`
//   (SHADE_NATURAL_LISTED) and looked up as Eq. 1's k are; only where more
//   than MAX_K weigh are the taps' cameras gathered (SHADE_NATURAL).
// A camera counts only where it covers half the tap footprint; the top
// layer is the fallback where no blended camera has data, and transparent
// black where no layer has any.
// Everything is linear light; the target (Rgba8UnormSrgb) encodes.
// WebGL2-class: textureLoad only, no storage buffers, no compute.

const MAX_K: u32 = 16u;
// Layers searched at most (the texture arrays' depth).
const MAX_LAYERS: u32 = 8u;
// Distinct cameras the taps of one fragment can name: 4 taps × λ layers.
const MAX_GATHERED: u32 = 32u;
// Entries of the camera table (camera maps hold a u8 index, 1-based).
const MAX_CAMERAS: u32 = 256u;
// Below this angle (radians) the viewer stands at a camera
// (fvv_core::blend::AT_CAMERA).
const AT_CAMERA: f32 = 1.0e-6;
const PI: f32 = 3.14159265358979;

// What `counts.w` selects.
const SHADE_PAPER: u32 = 0u;
const SHADE_BEST: u32 = 1u;
const SHADE_ULR: u32 = 2u;
const SHADE_NATURAL: u32 = 3u;
// SHADE_NATURAL with the cameras that weigh listed in `near`.
const SHADE_NATURAL_LISTED: u32 = 4u;

struct View {
    clip_from_world: mat4x4<f32>,
    // xyz: the viewer's centre of projection.
    eye: vec4<f32>,
    // x: k (cameras in `near` for Eq. 1, the k of the unstructured
    // lumigraph), y: layers searched (λ), z: atlas size, w: SHADE_PAPER,
    // SHADE_BEST (the top layer only), SHADE_ULR or SHADE_NATURAL.
    counts: vec4<u32>,
    // Per listed camera j (Eq. 1's nearest, or the natural neighbours of
    // SHADE_NATURAL_LISTED): xyz its centre, w its weight for the view.
    near: array<vec4<f32>, 16>,
    // Camera j's 1-based index in the camera maps: near_ids[j / 4][j % 4];
    // 0 after the last.
    near_ids: array<vec4<u32>, 4>,
    // Per capture camera c (0-based, camera-map value c + 1): xyz its
    // centre, w its natural-neighbour weight for this view (0 unless
    // SHADE_NATURAL).
    cams: array<vec4<f32>, MAX_CAMERAS>,
};

@group(0) @binding(0) var<uniform> view: View;
@group(0) @binding(1) var layers: texture_2d_array<f32>;
@group(0) @binding(2) var maps: texture_2d_array<u32>;

// A slice index meaning "no layer".
const NONE: u32 = 0xFFFFFFFFu;

struct VertexIn {
    @location(0) position: vec3<f32>,
    @location(1) normal: vec3<f32>,
    @location(2) uv: vec2<f32>,
};

// Centroid interpolation: multisampled, a silhouette pixel is shaded at a
// point the triangle covers, not at a pixel centre outside it (which would
// extrapolate the UV off the chart); single-sampled it is the centre.
// The position is invariant: the depth pass and the colour pass compute
// the same depth, so the colour pass shades exactly the nearest surface.
struct VertexOut {
    @builtin(position) @invariant clip: vec4<f32>,
    @location(0) @interpolate(perspective, centroid) uv: vec2<f32>,
    @location(1) @interpolate(perspective, centroid) normal: vec3<f32>,
    @location(2) @interpolate(perspective, centroid) world: vec3<f32>,
};

@vertex
fn vs_main(v: VertexIn) -> VertexOut {
    var o: VertexOut;
    o.clip = view.clip_from_world * vec4<f32>(v.position, 1.0);
    o.uv = v.uv;
    o.normal = v.normal;
    o.world = v.position;
    return o;
}

fn normalize_or_zero(v: vec3<f32>) -> vec3<f32> {
    let l = length(v);
    if (l > 0.0 && l < 3.0e38) {
        return v / l;
    }
    return vec3<f32>(0.0);
}

struct Taps {
    ok: bool,
    xy: array<vec2<i32>, 4>,
    w: vec4<f32>,
};

// The bilinear taps of fvv_core::texture::taps: texel centres at +0.5,
// clamped at the border, none beyond half a texel outside.
fn taps(p: vec2<f32>, size: u32) -> Taps {
    var t: Taps;
    let s = f32(size);
    t.ok = p.x >= -0.5 && p.y >= -0.5 && p.x <= s + 0.5 && p.y <= s + 0.5;
    let f = p - vec2<f32>(0.5);
    let f0 = floor(f);
    let d = f - f0;
    let m = i32(size) - 1;
    let x0 = clamp(i32(f0.x), 0, m);
    let x1 = clamp(i32(f0.x) + 1, 0, m);
    let y0 = clamp(i32(f0.y), 0, m);
    let y1 = clamp(i32(f0.y) + 1, 0, m);
    t.xy = array<vec2<i32>, 4>(
        vec2<i32>(x0, y0), vec2<i32>(x1, y0), vec2<i32>(x0, y1), vec2<i32>(x1, y1)
    );
    t.w = vec4<f32>((1.0 - d.x) * (1.0 - d.y), d.x * (1.0 - d.y), (1.0 - d.x) * d.y, d.x * d.y);
    return t;
}

// The camera ids of layers 4s..4s+3 at texel `xy`, those beyond λ zeroed.
fn slice_ids(xy: vec2<i32>, s: u32) -> vec4<u32> {
    let ids = textureLoad(maps, xy, i32(s), 0);
    let layer = vec4<u32>(4u * s) + vec4<u32>(0u, 1u, 2u, 3u);
    return select(vec4<u32>(0u), ids, layer < vec4<u32>(view.counts.y));
}

// Which of the four ids is `cam` first (0..3), or NONE.
fn first_of(ids: vec4<u32>, cam: u32) -> u32 {
    var l = NONE;
    if (ids.w == cam) { l = 3u; }
    if (ids.z == cam) { l = 2u; }
    if (ids.y == cam) { l = 1u; }
    if (ids.x == cam) { l = 0u; }
    return l;
}

struct Sample {
    ok: bool,
    rgb: vec3<f32>,
};

// The first of the λ layers at texel `xy` whose camera map names `cam`
// (`ids`: layers 0..3 there, loaded once): its colour, alpha 1; or zero.
fn tap_view(xy: vec2<i32>, ids: vec4<u32>, cam: u32) -> vec4<f32> {
    var l = first_of(ids, cam);
    // Layers 4..7, where λ > 4.
    if (l == NONE && view.counts.y > 4u) {
        let m = first_of(slice_ids(xy, 1u), cam);
        if (m != NONE) {
            l = 4u + m;
        }
    }
    if (l == NONE) {
        return vec4<f32>(0.0);
    }
    return vec4<f32>(textureLoad(layers, xy, i32(l), 0).rgb, 1.0);
}

// The ids of layers 0..3 at the four taps.
struct TapIds {
    a: vec4<u32>,
    b: vec4<u32>,
    c: vec4<u32>,
    d: vec4<u32>,
};

// Camera `cam`'s view at `t`: at each tap, the first of the λ layers whose
// camera map names it (the four taps written out, so nothing is indexed
// at run time).
fn camera_view(t: Taps, ids: TapIds, cam: u32) -> Sample {
    let a = tap_view(t.xy[0], ids.a, cam) * t.w.x;
    let b = tap_view(t.xy[1], ids.b, cam) * t.w.y;
    let c = tap_view(t.xy[2], ids.c, cam) * t.w.z;
    let d = tap_view(t.xy[3], ids.d, cam) * t.w.w;
    let sum = a + b + c + d;
    var s: Sample;
    s.ok = sum.a >= 0.5;
    s.rgb = sum.rgb / max(sum.a, 1.0e-20);
    return s;
}

fn top_tap(xy: vec2<i32>, id: u32, w: f32) -> vec4<f32> {
    if (id == 0u) {
        return vec4<f32>(0.0);
    }
    return vec4<f32>(textureLoad(layers, xy, 0, 0).rgb, 1.0) * w;
}

fn top_layer(t: Taps, ids: TapIds) -> Sample {
    let sum = top_tap(t.xy[0], ids.a.x, t.w.x) + top_tap(t.xy[1], ids.b.x, t.w.y)
        + top_tap(t.xy[2], ids.c.x, t.w.z) + top_tap(t.xy[3], ids.d.x, t.w.w);
    var s: Sample;
    s.ok = sum.a > 0.0;
    s.rgb = sum.rgb / max(sum.a, 1.0e-20);
    return s;
}

// The cameras the taps name, gathered once per fragment (per-invocation
// memory): 1-based id, colour summed by tap weight, and that weight.
var<private> g_n: u32;
var<private> g_id: array<u32, MAX_GATHERED>;
var<private> g_rgb: array<vec3<f32>, MAX_GATHERED>;
var<private> g_w: array<f32, MAX_GATHERED>;

// Adds the λ layers of one tap (`ids0`: its layers 0..3) to the gathered
// cameras.
fn gather_tap(xy: vec2<i32>, w: f32, ids0: vec4<u32>) {
    var ids = ids0;
    let nl = min(view.counts.y, MAX_LAYERS);
    for (var l = 0u; l < nl; l++) {
        if (l == 4u) {
            ids = slice_ids(xy, 1u);
        }
        let id = ids[l % 4u];
        if (id != 0u) {
            var j = 0u;
            while (j < g_n && g_id[j] != id) {
                j++;
            }
            if (j == g_n && j < MAX_GATHERED) {
                g_id[j] = id;
                g_rgb[j] = vec3<f32>(0.0);
                g_w[j] = 0.0;
                g_n++;
            }
            if (j < MAX_GATHERED) {
                g_rgb[j] += textureLoad(layers, xy, i32(l), 0).rgb * w;
                g_w[j] += w;
            }
        }
    }
}

fn gather(t: Taps, ids: TapIds) {
    g_n = 0u;
    gather_tap(t.xy[0], t.w.x, ids.a);
    gather_tap(t.xy[1], t.w.y, ids.b);
    gather_tap(t.xy[2], t.w.z, ids.c);
    gather_tap(t.xy[3], t.w.w, ids.d);
}

// Direction from `p` to gathered camera j's centre where the camera has
// data there (half the footprint) and faces the sample (n·d > 0); zero
// otherwise.
fn usable_dir(j: u32, p: vec3<f32>, n: vec3<f32>) -> vec3<f32> {
    if (g_w[j] < 0.5) {
        return vec3<f32>(0.0);
    }
    let d = normalize_or_zero(view.cams[min(g_id[j] - 1u, MAX_CAMERAS - 1u)].xyz - p);
    if (dot(n, d) > 0.0) {
        return d;
    }
    return vec3<f32>(0.0);
}

// The unstructured lumigraph's angular penalty, fvv_core::blend::ulr_penalty: the
// chord between unit directions, 2·sin(θ/2), monotone in the angle.
fn penalty(a: vec3<f32>, b: vec3<f32>) -> f32 {
    return length(a - b);
}

// Unstructured-lumigraph blend of the gathered cameras
// (fvv_core::blend::ulr_weights); not ok where no camera is usable.
fn blend_ulr(p: vec3<f32>, n: vec3<f32>) -> Sample {
    var s: Sample;
    s.ok = false;
    s.rgb = vec3<f32>(0.0);
    let ray = normalize_or_zero(view.eye.xyz - p);
    // Angle per gathered camera, −1 where it is not usable.
    var theta: array<f32, MAX_GATHERED>;
    var usable = 0u;
    var at = NONE;
    var at_theta = AT_CAMERA;
    for (var j = 0u; j < g_n; j++) {
        theta[j] = -1.0;
        let d = usable_dir(j, p, n);
        if (any(d != vec3<f32>(0.0))) {
            let th = penalty(ray, d);
            theta[j] = th;
            usable++;
            if (th < at_theta) {
                at = j;
                at_theta = th;
            }
        }
    }
    // The viewer at a camera: all of it.
    if (at != NONE) {
        s.ok = true;
        s.rgb = g_rgb[at] / g_w[at];
        return s;
    }
    // θ_t: the (k+1)-th smallest angle, ties by gathering order.
    let k = view.counts.x;
    var thresh = PI;
    if (usable > k) {
        for (var j = 0u; j < g_n; j++) {
            if (theta[j] >= 0.0) {
                var rank = 0u;
                for (var i = 0u; i < g_n; i++) {
                    if (theta[i] >= 0.0 && (theta[i] < theta[j] || (theta[i] == theta[j] && i < j))) {
                        rank++;
                    }
                }
                if (rank == k) {
                    thresh = theta[j];
                }
            }
        }
    }
    var sum = vec3<f32>(0.0);
    var alpha = 0.0;
    for (var j = 0u; j < g_n; j++) {
        let th = theta[j];
        if (th >= 0.0 && th < thresh) {
            let w = (1.0 - th / thresh) / th;
            if (w > 0.0 && w < 3.0e38) {
                sum += g_rgb[j] / g_w[j] * w;
                alpha += w;
            }
        }
    }
    if (alpha > 0.0 && alpha < 3.0e38) {
        s.ok = true;
        s.rgb = sum / alpha;
        return s;
    }
    // The nearest tie with θ_t (coincident cameras at the edge of the
    // set): the tied nearest share equally, as the CPU's ulr_weights.
    var nearest = 3.0e38;
    for (var j = 0u; j < g_n; j++) {
        if (theta[j] >= 0.0) {
            nearest = min(nearest, theta[j]);
        }
    }
    var count = 0.0;
    sum = vec3<f32>(0.0);
    for (var j = 0u; j < g_n; j++) {
        if (theta[j] >= 0.0 && theta[j] == nearest) {
            sum += g_rgb[j] / g_w[j];
            count += 1.0;
        }
    }
    if (count > 0.0) {
        s.ok = true;
        s.rgb = sum / count;
    }
    return s;
}

// Natural-neighbour blend of the gathered cameras, renormalised over
// those usable here; the unstructured lumigraph where none of them weighs.
fn blend_natural(p: vec3<f32>, n: vec3<f32>) -> Sample {
    var sum = vec3<f32>(0.0);
    var alpha = 0.0;
    for (var j = 0u; j < g_n; j++) {
        let d = usable_dir(j, p, n);
        if (any(d != vec3<f32>(0.0))) {
            // Times N·D, Eq. 1's foreshortening term.
            let w = view.cams[min(g_id[j] - 1u, MAX_CAMERAS - 1u)].w * dot(n, d);
            if (w > 0.0 && w < 3.0e38) {
                sum += g_rgb[j] / g_w[j] * w;
                alpha += w;
            }
        }
    }
    if (alpha > 0.0) {
        var s: Sample;
        s.ok = alpha < 3.0e38;
        s.rgb = sum / alpha;
        return s;
    }
    return blend_ulr(p, n);
}

@fragment
fn fs_main(f: VertexOut) -> @location(0) vec4<f32> {
    let size = view.counts.z;
    // fvv_core::raster::uv_to_texel: texture rows run down, v runs up.
    let xy = vec2<f32>(f.uv.x * f32(size), (1.0 - f.uv.y) * f32(size));
    let t = taps(xy, size);
    // No data: transparent, and still nearest (what the CPU reference
    // leaves there, not a farther surface).
    if (!t.ok) {
        return vec4<f32>(0.0);
    }
    var n = normalize_or_zero(f.normal);
    let p = f.world;
    // Open sheets are seen from both sides.
    if (dot(n, view.eye.xyz - p) < 0.0) {
        n = -n;
    }
    var ids: TapIds;
    ids.a = slice_ids(t.xy[0], 0u);
    ids.b = slice_ids(t.xy[1], 0u);
    ids.c = slice_ids(t.xy[2], 0u);
    ids.d = slice_ids(t.xy[3], 0u);
    let shade = view.counts.w;
    var ulr_fallback = false;
    if (shade == SHADE_PAPER || shade == SHADE_NATURAL_LISTED) {
        // Σ_j w_j·(N·D_j)·I_j and α = Σ_j w_j·(N·D_j) over the listed
        // cameras in one pass (no per-camera arrays, which software
        // rasterisers keep in memory).
        var sum = vec3<f32>(0.0);
        var alpha = 0.0;
        var count = MAX_K;
        if (shade == SHADE_PAPER) {
            count = min(view.counts.x, MAX_K);
        }
        for (var j = 0u; j < count; j++) {
            let id = view.near_ids[j / 4u][j % 4u];
            if (id == 0u) {
                break;
            }
            let c = view.near[j];
            let cos = dot(n, normalize_or_zero(c.xyz - p));
            if (cos > 0.0) {
                let wj = cos * c.w;
                if (wj > 0.0 && wj < 3.0e38) {
                    let s = camera_view(t, ids, id);
                    if (s.ok) {
                        sum += s.rgb * wj;
                        alpha += wj;
                    }
                }
            }
        }
        if (alpha > 0.0 && alpha < 3.0e38) {
            return vec4<f32>(sum / alpha, 1.0);
        }
        // As blend_natural: the unstructured lumigraph where no listed
        // camera weighs.
        ulr_fallback = shade == SHADE_NATURAL_LISTED && alpha == 0.0;
    }
    if (shade == SHADE_ULR || shade == SHADE_NATURAL || ulr_fallback) {
        gather(t, ids);
        var b: Sample;
        if (shade == SHADE_NATURAL) {
            b = blend_natural(p, n);
        } else {
            b = blend_ulr(p, n);
        }
        if (b.ok) {
            return vec4<f32>(b.rgb, 1.0);
        }
    }
    let s = top_layer(t, ids);
    if (!s.ok) {
        return vec4<f32>(0.0);
    }
    return vec4<f32>(s.rgb, 1.0);
}
