// The studio's 3D view: the proxy mesh textured with the label overlay
// (top layer blended with material colours), lit by a head light so its
// shape reads. Colours stay in the texture's sRGB-encoded space end to
// end, as egui's do.

struct Uniforms {
    clip_from_world: mat4x4<f32>,
    // xyz: direction towards the viewer (world); w: amount of shading, 0..1.
    eye_dir: vec4<f32>,
    // Colour where the texture has no data.
    empty: vec4<f32>,
};

@group(0) @binding(0) var<uniform> u: Uniforms;
@group(0) @binding(1) var overlay: texture_2d<f32>;
@group(0) @binding(2) var overlay_sampler: sampler;

struct VertexIn {
    @location(0) position: vec3<f32>,
    @location(1) uv: vec2<f32>,
    @location(2) normal: vec3<f32>,
};

// Centroid: under MSAA a pixel the triangle covers in part is shaded at a
// point inside it, so its UV never reaches past the chart into the gutter
// (the player's layered pass does the same). Whole pixels are shaded at
// their centre, as without MSAA.
struct VertexOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) @interpolate(perspective, centroid) uv: vec2<f32>,
    @location(1) @interpolate(perspective, centroid) normal: vec3<f32>,
};

@vertex
fn vs_main(v: VertexIn) -> VertexOut {
    var o: VertexOut;
    o.clip = u.clip_from_world * vec4<f32>(v.position, 1.0);
    // OBJ texture coordinates have v up; texture rows run down.
    o.uv = vec2<f32>(v.uv.x, 1.0 - v.uv.y);
    o.normal = v.normal;
    return o;
}

@fragment
fn fs_main(i: VertexOut) -> @location(0) vec4<f32> {
    let c = textureSample(overlay, overlay_sampler, i.uv);
    let n = normalize(i.normal);
    let facing = abs(dot(n, u.eye_dir.xyz));
    let shade = mix(1.0, 0.35 + 0.65 * facing, u.eye_dir.w);
    var rgb = u.empty.rgb;
    if (c.a > 0.01) {
        rgb = c.rgb;
    }
    return vec4<f32>(rgb * shade, 1.0);
}
