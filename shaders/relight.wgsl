// Relighting (Eq. 2 of the method) in texture space: a fullscreen triangle
// over a target of the UV atlas's size, one fragment per texel. The GPU
// half of `fvv_core::relight`: `shade`, `facing_normal`, `material_of` and
// `fvv_core::shading::ShadowMap::lit` below repeat the Rust operation for
// operation (same order of products and sums, same clamps), so the two
// agree to rounding. `fvv_player::relight` uploads the inputs and mirrors
// the uniform blocks.
//
// Non-finite values: WGSL promises nothing about NaN or infinity (a compiler
// may assume they never occur and fold a test for them away), so nothing
// here tests for them. Instead the uploader replaces every non-finite input
// by zero, component by component, at the places where the CPU reference
// applies `finite_or_zero` / `finite_f`, and stores the shadow maps'
// "nothing here" (NEG_INFINITY) as -F32_MAX, which every finite depth
// passes just as it passes NEG_INFINITY. Products of finite inputs that
// overflow f32 (a ρ or k_D near 1e38) are left undefined here, where the
// CPU would carry an infinity through to its clamp.
//
// Output: linear RGB with alpha 1 on surface texels, (0, 0, 0, 0) on empty
// ones, written to an Rgba8UnormSrgb target, whose store does the clamp
// and the sRGB encode.

const MAX_LIGHTS: u32 = 4u;
const KIND_EMPTY: u32 = 0u;
const KIND_OPEN: u32 = 2u;
const F32_MAX: f32 = 3.40282347e38;

// The eye position, sent once per pass.
struct FrameBlock {
    eye: vec3<f32>,
    _pad: f32,
};

// One directional light and the placement of its shadow map (`ShadowFrame`).
struct LightBlock {
    direction: vec3<f32>,
    strength: f32,
    // The map's own unit direction towards the light.
    shadow_dir: vec3<f32>,
    bias_texels: f32,
    right: vec3<f32>,
    // Map texels per world unit.
    scale: f32,
    up: vec3<f32>,
    // Map width and height in texels (layer `j` of `shadow_heights`).
    res: i32,
    origin: vec2<f32>,
    pcf_radius: i32,
    _pad: i32,
};

struct LightingBlock {
    ambient: f32,
    diffuse: f32,
    count: u32,
    _pad: u32,
    lights: array<LightBlock, 4>,
};

// `MaterialParams`; `specular` is i_s.
struct Material {
    kd: vec3<f32>,
    specular: f32,
    rho: f32,
    _pad0: f32,
    _pad1: f32,
    _pad2: f32,
};

// The material table as given (`count` entries, at most 256: labels are u8).
struct MaterialBlock {
    count: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
    entries: array<Material, 256>,
};

@group(0) @binding(0) var<uniform> frame: FrameBlock;
@group(0) @binding(1) var<uniform> lighting: LightingBlock;
@group(0) @binding(2) var<uniform> materials: MaterialBlock;
// xyz: world position; w: texel kind (0 empty, 1 surface, 2 open sheet).
@group(0) @binding(3) var position_kind: texture_2d<f32>;
@group(0) @binding(4) var normals: texture_2d<f32>;
@group(0) @binding(5) var labels: texture_2d<u32>;
@group(0) @binding(6) var detail: texture_2d<f32>;
// One height map per light, layer j for light j.
@group(0) @binding(7) var shadow_heights: texture_2d_array<f32>;

// glam's `Vec3::dot`: the same order of products and sums.
fn dot3(a: vec3<f32>, b: vec3<f32>) -> f32 {
    return a.x * b.x + a.y * b.y + a.z * b.z;
}

// glam's `normalize_or_zero`: scale by 1/length when that is finite and
// positive, i.e. when 0 < |v|² < infinity; zero otherwise.
fn normalize_or_zero(v: vec3<f32>) -> vec3<f32> {
    let d = dot3(v, v);
    if d > 0.0 && d <= F32_MAX {
        return v * (1.0 / sqrt(d));
    }
    return vec3<f32>(0.0);
}

// `material_of`: labels past the table use entry 0; an empty table gives
// `MaterialParams::default()`.
fn material_of(label: u32) -> Material {
    if label < materials.count {
        return materials.entries[label];
    }
    if materials.count > 0u {
        return materials.entries[0];
    }
    return Material(vec3<f32>(0.5), 0.0, 1.0, 0.0, 0.0, 0.0);
}

// `facing_normal`: open sheets face the viewer.
fn facing_normal(kind: u32, n: vec3<f32>, p: vec3<f32>, eye: vec3<f32>) -> vec3<f32> {
    if kind == KIND_OPEN && dot3(n, eye - p) < 0.0 {
        return -n;
    }
    return n;
}

// `ShadowMap::lit`: the fraction of the (2r+1)² percentage-closer kernel of
// light `j`'s map that sees `p` (normal `n`) lit; texels outside the map
// count as lit.
fn shadow_lit(j: u32, p: vec3<f32>, n: vec3<f32>) -> f32 {
    let l = lighting.lights[j];
    let cos = clamp(dot3(n, l.shadow_dir), 1e-3, 1.0);
    let tan = min(sqrt(max(1.0 - cos * cos, 0.0)) / cos, 8.0);
    let texel = 1.0 / l.scale;
    let bias = l.bias_texels * texel * (1.0 + tan);
    let q = (vec2<f32>(dot3(p, l.right), dot3(p, l.up)) - l.origin) * l.scale;
    let d = dot3(p, l.shadow_dir) + bias;
    let r = l.pcf_radius;
    // The CPU converts to i64; i32 cannot hold every float, so clamp first.
    // A centre clamped this far outside still gives an all-outside kernel,
    // which counts as lit there too.
    let lo = f32(-r - 1);
    let hi = f32(l.res + r);
    let c = vec2<i32>(clamp(floor(q), vec2<f32>(lo), vec2<f32>(hi)));
    var lit = 0u;
    var total = 0u;
    for (var y = c.y - r; y <= c.y + r; y++) {
        for (var x = c.x - r; x <= c.x + r; x++) {
            total += 1u;
            if x < 0 || y < 0 || x >= l.res || y >= l.res {
                lit += 1u;
                continue;
            }
            if textureLoad(shadow_heights, vec2<i32>(x, y), i32(j), 0).x <= d {
                lit += 1u;
            }
        }
    }
    // A negative radius gives an empty kernel: 0/0 on the CPU, which
    // `shade` reads as 0 (non-finite shadow terms count as zero).
    if total == 0u {
        return 0.0;
    }
    return f32(lit) / f32(total);
}

// Eq. 2 at one point (`shade`), linear RGB: `lit[j]` is light j's shadow
// term, `n` is used as given (turn open sheets with `facing_normal` first).
// Kept apart from the texel lookups so a camera-space pass can call it.
fn shade(m: Material, k_detail: vec3<f32>, n_in: vec3<f32>, p: vec3<f32>, eye: vec3<f32>, lit: vec4<f32>) -> vec3<f32> {
    let albedo = max(m.kd + m.rho * k_detail, vec3<f32>(0.0));
    let n = normalize_or_zero(n_in);
    let v = normalize_or_zero(eye - p);
    let i_s = max(m.specular, 0.0);
    let i_d = max(lighting.diffuse, 0.0);
    var diffuse = max(lighting.ambient, 0.0);
    var specular = 0.0;
    let count = min(lighting.count, MAX_LIGHTS);
    for (var j = 0u; j < count; j++) {
        let l = lighting.lights[j];
        let dir = normalize_or_zero(l.direction);
        let s = max(l.strength, 0.0);
        let sh = clamp(lit[j], 0.0, 1.0);
        let ndl = dot3(n, dir);
        if ndl <= 0.0 {
            continue;
        }
        diffuse += s * i_d * ndl * sh;
        let r = 2.0 * ndl * n - dir;
        let rdv = clamp(dot3(r, v), 0.0, 1.0);
        // γ = 2 (`fvv_core::relight::EXPONENT`).
        specular += s * i_s * rdv * rdv * sh;
    }
    return albedo * diffuse + vec3<f32>(specular);
}

@vertex
fn vs_main(@builtin(vertex_index) i: u32) -> @builtin(position) vec4<f32> {
    let x = f32((i << 1u) & 2u);
    let y = f32(i & 2u);
    return vec4<f32>(x * 2.0 - 1.0, 1.0 - y * 2.0, 0.0, 1.0);
}

// One texel of the atlas (`relight_texels`).
@fragment
fn fs_main(@builtin(position) frag: vec4<f32>) -> @location(0) vec4<f32> {
    let texel = vec2<i32>(floor(frag.xy));
    let pk = textureLoad(position_kind, texel, 0);
    let kind = u32(pk.w);
    if kind == KIND_EMPTY {
        return vec4<f32>(0.0);
    }
    let p = pk.xyz;
    let eye = frame.eye;
    let n = facing_normal(kind, textureLoad(normals, texel, 0).xyz, p, eye);
    var lit = vec4<f32>(1.0);
    let count = min(lighting.count, MAX_LIGHTS);
    for (var j = 0u; j < count; j++) {
        lit[j] = shadow_lit(j, p, n);
    }
    let m = material_of(textureLoad(labels, texel, 0).x);
    let c = shade(m, textureLoad(detail, texel, 0).xyz, n, p, eye, lit);
    // `encode_u8` clamps to [0, 1]; the UNORM store would too.
    return vec4<f32>(clamp(c, vec3<f32>(0.0), vec3<f32>(1.0)), 1.0);
}

// The CG backdrop around a relit figure (the method's Fig. 7): a sky and a
// floor under the figure that takes its shadow from the same shadow maps
// and is lit by the same `shade` (a material without specular or detail).
struct SceneBlock {
    clip_from_world: mat4x4<f32>,
    world_from_clip: mat4x4<f32>,
    // x: floor height; y, z: floor centre (x, z); w: half its side.
    floor: vec4<f32>,
    // rgb: floor albedo, linear.
    floor_albedo: vec4<f32>,
    sky_zenith: vec4<f32>,
    sky_horizon: vec4<f32>,
    // xy: target size in pixels.
    viewport: vec4<f32>,
};

@group(0) @binding(8) var<uniform> scene: SceneBlock;

// Linear sky colour along a unit view direction: the horizon colour
// blending to the zenith's with height, darker below the horizon.
fn sky_colour(dir: vec3<f32>) -> vec3<f32> {
    let up = clamp(dir.y, 0.0, 1.0);
    let down = clamp(-dir.y * 4.0, 0.0, 1.0);
    let c = mix(scene.sky_horizon.rgb, scene.sky_zenith.rgb, sqrt(up));
    return mix(c, scene.sky_horizon.rgb * 0.5, down);
}

@fragment
fn fs_sky(@builtin(position) frag: vec4<f32>) -> @location(0) vec4<f32> {
    let ndc = vec2<f32>(frag.x / scene.viewport.x * 2.0 - 1.0, 1.0 - frag.y / scene.viewport.y * 2.0);
    let near = scene.world_from_clip * vec4<f32>(ndc, 0.0, 1.0);
    let far = scene.world_from_clip * vec4<f32>(ndc, 1.0, 1.0);
    let dir = normalize_or_zero(far.xyz / far.w - near.xyz / near.w);
    return vec4<f32>(sky_colour(dir), 1.0);
}

struct FloorOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) world: vec3<f32>,
};

@vertex
fn vs_floor(@builtin(vertex_index) i: u32) -> FloorOut {
    // Two triangles over the square: corner signs per vertex.
    let sx = select(-1.0, 1.0, i == 1u || i == 2u || i == 4u);
    let sz = select(-1.0, 1.0, i == 2u || i == 4u || i == 5u);
    let p = vec3<f32>(
        scene.floor.y + sx * scene.floor.w,
        scene.floor.x,
        scene.floor.z + sz * scene.floor.w,
    );
    var o: FloorOut;
    o.clip = scene.clip_from_world * vec4<f32>(p, 1.0);
    o.world = p;
    return o;
}

@fragment
fn fs_floor(f: FloorOut) -> @location(0) vec4<f32> {
    let p = f.world;
    let n = vec3<f32>(0.0, 1.0, 0.0);
    var lit = vec4<f32>(1.0);
    let count = min(lighting.count, MAX_LIGHTS);
    for (var j = 0u; j < count; j++) {
        lit[j] = shadow_lit(j, p, n);
    }
    var m: Material;
    m.kd = scene.floor_albedo.rgb;
    m.specular = 0.0;
    m.rho = 0.0;
    let c = shade(m, vec3<f32>(0.0), n, p, frame.eye, lit);
    return vec4<f32>(clamp(c, vec3<f32>(0.0), vec3<f32>(1.0)), 1.0);
}
