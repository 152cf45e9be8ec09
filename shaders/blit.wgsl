// Copies an offscreen colour target into egui's render pass: one triangle
// covering the viewport egui sets to the callback's rectangle.

@group(0) @binding(0) var src: texture_2d<f32>;
@group(0) @binding(1) var src_sampler: sampler;

struct VertexOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) uv: vec2<f32>,
};

@vertex
fn vs_main(@builtin(vertex_index) i: u32) -> VertexOut {
    let x = f32((i << 1u) & 2u);
    let y = f32(i & 2u);
    var o: VertexOut;
    o.clip = vec4<f32>(x * 2.0 - 1.0, 1.0 - y * 2.0, 0.0, 1.0);
    o.uv = vec2<f32>(x, y);
    return o;
}

@fragment
fn fs_main(i: VertexOut) -> @location(0) vec4<f32> {
    return textureSample(src, src_sampler, i.uv);
}

// The player's layered view (premultiplied linear light, read through an
// sRGB view) over the 3D view's background, written as sRGB bytes into a
// non-sRGB target: what `fs_main` then copies like any other view.
// BACKGROUND is `view3d::CLEAR`, sRGB-encoded.
const BACKGROUND: vec3<f32> = vec3<f32>(0.12, 0.12, 0.13);

fn srgb_to_linear(c: vec3<f32>) -> vec3<f32> {
    let lo = c / 12.92;
    let hi = pow((c + 0.055) / 1.055, vec3<f32>(2.4));
    return select(hi, lo, c <= vec3<f32>(0.04045));
}

fn linear_to_srgb(c: vec3<f32>) -> vec3<f32> {
    let lo = c * 12.92;
    let hi = 1.055 * pow(c, vec3<f32>(1.0 / 2.4)) - 0.055;
    return select(hi, lo, c <= vec3<f32>(0.0031308));
}

@fragment
fn fs_over_background(i: VertexOut) -> @location(0) vec4<f32> {
    // Same size as the target: one texel per pixel.
    let c = textureLoad(src, vec2<i32>(floor(i.clip.xy)), 0);
    let lin = c.rgb + srgb_to_linear(BACKGROUND) * (1.0 - c.a);
    return vec4<f32>(linear_to_srgb(clamp(lin, vec3<f32>(0.0), vec3<f32>(1.0))), 1.0);
}
