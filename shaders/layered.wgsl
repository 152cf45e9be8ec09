// Layered free-viewpoint rendering (Eq. 1) per fragment, the GPU twin of
// fvv_core::render::render_view: the proxy mesh rasterised into the
// viewer, each fragment blending the k capture cameras nearest the viewer
// from the λ texture layers (colour in an sRGB format, plain or
// block-compressed, so reads return linear light) and their camera maps
// (1-based camera index, 0 = no data), packed four layers to a texel of an
// Rgba8Uint array: slice s holds layers 4s..4s+3 in x, y, z, w. Each tap
// loads its ids once for every camera blended.
//
// R(x) = Σ_c I_c(x)·(N·D_c)·exp(−angle(c)²/γ²) / α, with I_c found by
// searching the camera maps at each bilinear tap (one lookup per layer),
// a camera counted only where it covers half the tap footprint, and the
// top layer as the fallback where none of the k cameras has data, and
// transparent black where no layer has any.
// Everything is linear light; the target (Rgba8UnormSrgb) encodes.
// WebGL2-class: textureLoad only, no storage buffers, no compute.

const MAX_K: u32 = 16u;

struct View {
    clip_from_world: mat4x4<f32>,
    // xyz: the viewer's centre of projection.
    eye: vec4<f32>,
    // x: k cameras in `near`, y: layers searched (λ), z: atlas size,
    // w: 1 = best camera only (the top layer), 0 = Eq. 1.
    counts: vec4<u32>,
    // Per nearest camera j: xyz its centre, w its angular weight.
    near: array<vec4<f32>, 16>,
    // Camera j's 1-based index in the camera maps: near_ids[j / 4][j % 4].
    near_ids: array<vec4<u32>, 4>,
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

struct VertexOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) uv: vec2<f32>,
    @location(1) normal: vec3<f32>,
    @location(2) world: vec3<f32>,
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
    if (view.counts.w == 0u) {
        // Σ_j w_j·I_j and α = Σ_j w_j in one pass (no per-camera arrays,
        // which software rasterisers keep in memory).
        var sum = vec3<f32>(0.0);
        var alpha = 0.0;
        let k = min(view.counts.x, MAX_K);
        for (var j = 0u; j < k; j++) {
            let c = view.near[j];
            let cos = dot(n, normalize_or_zero(c.xyz - p));
            if (cos > 0.0) {
                let wj = cos * c.w;
                if (wj > 0.0 && wj < 3.0e38) {
                    let s = camera_view(t, ids, view.near_ids[j / 4u][j % 4u]);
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
    }
    let s = top_layer(t, ids);
    if (!s.ok) {
        return vec4<f32>(0.0);
    }
    return vec4<f32>(s.rgb, 1.0);
}
