//! Relighting on the GPU: Eq. 2 in texture space, the twin of
//! `fvv_core::relight::relight_texels`, drawn by `shaders/relight.wgsl` into
//! an sRGB texture of the UV atlas's size that a renderer then samples.
//!
//! A [`RelightPass`] keeps every input on the GPU and re-sends only what a
//! call names: the surface ([`RelightPass::set_surface`]) and detail map
//! change per frame, labels per paint stroke, materials and light strengths
//! per slider move (a few KiB), light directions with their shadow maps.
//! [`RelightPass::encode`] records one fullscreen draw.
//!
//! Everything it binds fits `wgpu::Limits::downlevel_webgl2_defaults()`
//! (uniform buffers only, no storage buffers, no compute, eight textures),
//! so the same pass runs on phone-class GL devices; sizes are limited only
//! by the device's `max_texture_dimension_2d` (2048 on WebGL2).
//!
//! Non-finite inputs are replaced by zero at upload, component by component,
//! where the CPU reference replaces them (WGSL cannot test for NaN
//! reliably). Where the CPU reference lets a NaN position or normal reach
//! `ShadowMap::lit` unfiltered, the GPU sees the zeroed value instead; the
//! two agree on every finite input.

use std::num::NonZeroU64;

use bytemuck::{Pod, Zeroable};
use glam::Vec3;
use thiserror::Error;

use fvv_core::relight::{Lighting, MAX_LIGHTS, MaterialParams, SurfaceTexels};
use fvv_core::shading::ShadowMap;

use crate::backdrop::{Backdrop, SceneBlock};
use crate::half::f16_bits;

/// Format of the texture [`RelightPass::encode`] draws into: the store does
/// the sRGB encode (exact, with rounding, where a shader `pow` would cost
/// ALU and add its own error), and a renderer sampling it gets linear values
/// filtered in linear light for free.
pub const TARGET_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8UnormSrgb;
/// Entries of the material table (labels are `u8`).
pub const MATERIAL_SLOTS: usize = 256;
/// Largest percentage-closer filter radius the shader loops over
/// (`ShadowParams::pcf_radius`; 1 = 3x3, the default).
pub const MAX_PCF_RADIUS: i32 = 7;

/// Why a [`RelightPass`] call was refused.
#[derive(Debug, Error, PartialEq)]
pub enum RelightPassError {
    /// The atlas size is zero or beyond the device's 2D texture limit.
    #[error("texture size {size} is outside 1..={max} on this device")]
    TextureSize {
        /// Requested width and height.
        size: u32,
        /// The device's `max_texture_dimension_2d`.
        max: u32,
    },
    /// An input's texel count differs from the pass's.
    #[error("{what} has {got} texels, the pass {want}")]
    Size {
        /// Which input.
        what: &'static str,
        /// Its texel count.
        got: usize,
        /// The pass's (`size²`).
        want: usize,
    },
    /// More lights than the shader has room for.
    #[error("{0} lights, at most {MAX_LIGHTS}")]
    TooManyLights(usize),
    /// One shadow map per light is needed.
    #[error("{lights} lights but {shadows} shadow maps")]
    Shadows {
        /// Lights given.
        lights: usize,
        /// Shadow maps given (or held, for [`RelightPass::update_lights`]).
        shadows: usize,
    },
    /// A shadow map larger than the device's 2D texture limit.
    #[error("shadow map of {res}² texels, the device allows {max}")]
    ShadowResolution {
        /// The map's resolution.
        res: u32,
        /// The device's `max_texture_dimension_2d`.
        max: u32,
    },
    /// A shadow filter wider than the shader loops over.
    #[error("shadow filter radius {0}, at most {MAX_PCF_RADIUS}")]
    PcfRadius(i32),
    /// The target is not a [`TARGET_FORMAT`] texture of the pass's size.
    #[error("target is {width}x{height} {format:?}, the pass draws {size}² {TARGET_FORMAT:?}")]
    Target {
        /// Target width.
        width: u32,
        /// Target height.
        height: u32,
        /// Target format.
        format: wgpu::TextureFormat,
        /// The pass's size.
        size: u32,
    },
    /// Mapping a read-back buffer failed.
    #[error("reading the texture back failed: {0}")]
    ReadBack(String),
}

/// Mirrors `FrameBlock` in `shaders/relight.wgsl`: what changes with the view.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable)]
pub struct FrameBlock {
    eye: [f32; 3],
    _pad: f32,
}

/// Mirrors `LightBlock`: one light and its shadow map's frame.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable)]
pub struct LightBlock {
    direction: [f32; 3],
    strength: f32,
    shadow_dir: [f32; 3],
    bias_texels: f32,
    right: [f32; 3],
    scale: f32,
    up: [f32; 3],
    res: i32,
    origin: [f32; 2],
    pcf_radius: i32,
    _pad: i32,
}

/// Mirrors `LightingBlock`: Eq. 2's strengths and up to [`MAX_LIGHTS`] lights.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable)]
pub struct LightingBlock {
    ambient: f32,
    diffuse: f32,
    count: u32,
    _pad: u32,
    lights: [LightBlock; MAX_LIGHTS],
}

/// Mirrors `Material`: one [`MaterialParams`].
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable)]
pub struct MaterialEntry {
    kd: [f32; 3],
    specular: f32,
    rho: f32,
    _pad: [f32; 3],
}

/// Mirrors `MaterialBlock`: the material table as given, up to
/// [`MATERIAL_SLOTS`] entries.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable)]
pub struct MaterialBlock {
    count: u32,
    _pad: [u32; 3],
    entries: [MaterialEntry; MATERIAL_SLOTS],
}

fn finite_f(v: f32) -> f32 {
    if v.is_finite() { v } else { 0.0 }
}

fn finite3(v: Vec3) -> [f32; 3] {
    [finite_f(v.x), finite_f(v.y), finite_f(v.z)]
}

impl FrameBlock {
    /// The block for a viewer at `eye`.
    #[must_use]
    pub fn new(eye: Vec3) -> Self {
        Self {
            eye: finite3(eye),
            _pad: 0.0,
        }
    }
}

impl LightingBlock {
    /// Strengths and directions from `lighting`, shadow frames from
    /// `shadows` (entry j for light j); lights past [`MAX_LIGHTS`] and
    /// missing maps are left out, the caller checks the counts.
    #[must_use]
    pub fn new(lighting: &Lighting, shadows: &[ShadowMap]) -> Self {
        let mut block = Self::zeroed();
        block.set_strengths(lighting);
        for (b, sm) in block.lights.iter_mut().zip(shadows) {
            let f = sm.frame();
            b.shadow_dir = finite3(f.dir);
            b.bias_texels = finite_f(f.params.bias_texels);
            b.right = finite3(f.right);
            b.scale = finite_f(f.scale);
            b.up = finite3(f.up);
            b.res = i32::try_from(f.res).unwrap_or(i32::MAX);
            b.origin = [finite_f(f.origin.x), finite_f(f.origin.y)];
            b.pcf_radius = f.params.pcf_radius;
        }
        block
    }

    /// Replaces the strengths and light directions, keeping the shadow frames.
    fn set_strengths(&mut self, lighting: &Lighting) {
        self.ambient = finite_f(lighting.ambient);
        self.diffuse = finite_f(lighting.diffuse);
        let count = lighting.lights.len().min(MAX_LIGHTS);
        self.count = count as u32;
        for (b, l) in self.lights.iter_mut().zip(&lighting.lights) {
            b.direction = finite3(l.direction);
            b.strength = finite_f(l.strength);
        }
    }
}

impl MaterialBlock {
    /// The table of `materials` (entries past [`MATERIAL_SLOTS`] cannot be
    /// reached by a `u8` label and are left out).
    #[must_use]
    pub fn new(materials: &[MaterialParams]) -> Self {
        let mut block = Self::zeroed();
        let count = materials.len().min(MATERIAL_SLOTS);
        block.count = count as u32;
        for (e, m) in block.entries.iter_mut().zip(materials) {
            e.kd = finite3(m.kd);
            e.specular = finite_f(m.is);
            e.rho = finite_f(m.rho);
        }
        block
    }
}

/// A texture to draw the relit atlas into, and to read it back from.
#[derive(Debug)]
pub struct RelitTarget {
    /// `TARGET_FORMAT`, `RENDER_ATTACHMENT | TEXTURE_BINDING | COPY_SRC`.
    pub texture: wgpu::Texture,
    /// Its default view.
    pub view: wgpu::TextureView,
}

impl RelitTarget {
    /// A `size`² target.
    #[must_use]
    pub fn new(device: &wgpu::Device, size: u32) -> Self {
        let texture = texture_2d(
            device,
            "relit",
            size,
            1,
            TARGET_FORMAT,
            wgpu::TextureUsages::RENDER_ATTACHMENT
                | wgpu::TextureUsages::TEXTURE_BINDING
                | wgpu::TextureUsages::COPY_SRC,
        );
        let view = texture.create_view(&wgpu::TextureViewDescriptor::default());
        Self { texture, view }
    }

    /// The texels as 8-bit sRGB RGBA, row-major (waits for the GPU).
    pub fn read_rgba8(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
    ) -> Result<Vec<u8>, RelightPassError> {
        read_rgba8(device, queue, &self.texture)
    }
}

/// Reads a 4-byte-per-texel 2D texture with `COPY_SRC` back, row-major,
/// waiting for the GPU.
pub fn read_rgba8(
    device: &wgpu::Device,
    queue: &wgpu::Queue,
    texture: &wgpu::Texture,
) -> Result<Vec<u8>, RelightPassError> {
    let (w, h) = (texture.width(), texture.height());
    // Rows of a texture-to-buffer copy are padded to 256 bytes.
    let row =
        (w * 4).div_ceil(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT) * wgpu::COPY_BYTES_PER_ROW_ALIGNMENT;
    let buffer = device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("relit_read_back"),
        size: u64::from(row) * u64::from(h),
        usage: wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::MAP_READ,
        mapped_at_creation: false,
    });
    let mut enc = device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None });
    enc.copy_texture_to_buffer(
        texture.as_image_copy(),
        wgpu::TexelCopyBufferInfo {
            buffer: &buffer,
            layout: wgpu::TexelCopyBufferLayout {
                offset: 0,
                bytes_per_row: Some(row),
                rows_per_image: Some(h),
            },
        },
        texture.size(),
    );
    queue.submit([enc.finish()]);
    let (tx, rx) = std::sync::mpsc::channel();
    buffer.map_async(wgpu::MapMode::Read, .., move |r| {
        // The receiver outlives the wait below; a send can only fail after it.
        let _ = tx.send(r);
    });
    device
        .poll(wgpu::PollType::wait_indefinitely())
        .map_err(|e| RelightPassError::ReadBack(e.to_string()))?;
    rx.recv()
        .map_err(|e| RelightPassError::ReadBack(e.to_string()))?
        .map_err(|e| RelightPassError::ReadBack(e.to_string()))?;
    let view = buffer
        .get_mapped_range(..)
        .map_err(|e| RelightPassError::ReadBack(e.to_string()))?;
    let mut out = Vec::with_capacity((w * h * 4) as usize);
    for y in 0..h {
        let start = (y * row) as usize;
        out.extend_from_slice(&view[start..start + (w * 4) as usize]);
    }
    Ok(out)
}

/// Eq. 2 per texel of a UV atlas on the GPU, with every input resident.
#[derive(Debug)]
pub struct RelightPass {
    device: wgpu::Device,
    size: u32,
    pipeline: wgpu::RenderPipeline,
    sky_pipeline: wgpu::RenderPipeline,
    floor_pipeline: wgpu::RenderPipeline,
    scene: wgpu::Buffer,
    layout: wgpu::BindGroupLayout,
    frame: wgpu::Buffer,
    lighting: wgpu::Buffer,
    materials: wgpu::Buffer,
    position_kind: wgpu::Texture,
    normals: wgpu::Texture,
    labels: wgpu::Texture,
    detail: wgpu::Texture,
    shadows: wgpu::Texture,
    group: wgpu::BindGroup,
    lighting_block: LightingBlock,
    shadow_count: usize,
}

// Error budget of the storage formats, measured on the 512² figure of the
// relight_gpu test (limits: mean 1/255, max 4/255): with everything in
// full floats the GPU is off by mean 0.05/255, max 1/255. Half-float
// normals push the max to 10/255 on a few texels (a 2^-11 step moves a
// shadow-filter tap across its depth test or a grazing light across
// N·L = 0), so normals and positions stay full floats. Half-float detail
// leaves both numbers unchanged and halves that texture.
const POSITION_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba32Float;
const NORMAL_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba32Float;
const DETAIL_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba16Float;
const LABEL_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::R8Uint;
const SHADOW_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::R32Float;

fn texture_2d(
    device: &wgpu::Device,
    label: &str,
    size: u32,
    layers: u32,
    format: wgpu::TextureFormat,
    usage: wgpu::TextureUsages,
) -> wgpu::Texture {
    device.create_texture(&wgpu::TextureDescriptor {
        label: Some(label),
        size: wgpu::Extent3d {
            width: size,
            height: size,
            depth_or_array_layers: layers,
        },
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format,
        usage,
        view_formats: &[],
    })
}

fn input_texture(
    device: &wgpu::Device,
    label: &str,
    size: u32,
    format: wgpu::TextureFormat,
) -> wgpu::Texture {
    texture_2d(
        device,
        label,
        size,
        1,
        format,
        wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
    )
}

fn uniform_buffer<T>(device: &wgpu::Device, label: &str) -> wgpu::Buffer {
    device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size: std::mem::size_of::<T>() as u64,
        usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    })
}

/// Writes `bytes` (`bytes_per_texel` each, row-major) into layer `layer` of
/// `texture`, `size`² texels from the corner.
fn write_layer(
    queue: &wgpu::Queue,
    texture: &wgpu::Texture,
    layer: u32,
    size: u32,
    bytes_per_texel: u32,
    bytes: &[u8],
) {
    queue.write_texture(
        wgpu::TexelCopyTextureInfo {
            texture,
            mip_level: 0,
            origin: wgpu::Origin3d {
                x: 0,
                y: 0,
                z: layer,
            },
            aspect: wgpu::TextureAspect::All,
        },
        bytes,
        wgpu::TexelCopyBufferLayout {
            offset: 0,
            bytes_per_row: Some(size * bytes_per_texel),
            rows_per_image: Some(size),
        },
        wgpu::Extent3d {
            width: size,
            height: size,
            depth_or_array_layers: 1,
        },
    );
}

impl RelightPass {
    /// Builds the pipeline and the (empty) inputs for a `size`² atlas.
    /// Until the `set_*` calls every texel is empty.
    pub fn new(device: &wgpu::Device, size: u32) -> Result<Self, RelightPassError> {
        let max = device.limits().max_texture_dimension_2d;
        if size == 0 || size > max {
            return Err(RelightPassError::TextureSize { size, max });
        }
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("relight"),
            source: wgpu::ShaderSource::Wgsl(include_str!("../../shaders/relight.wgsl").into()),
        });
        let uniform_entry = |binding, size: usize| wgpu::BindGroupLayoutEntry {
            binding,
            visibility: wgpu::ShaderStages::FRAGMENT,
            ty: wgpu::BindingType::Buffer {
                ty: wgpu::BufferBindingType::Uniform,
                has_dynamic_offset: false,
                min_binding_size: NonZeroU64::new(size as u64),
            },
            count: None,
        };
        let texture_entry = |binding, sample_type, view_dimension| wgpu::BindGroupLayoutEntry {
            binding,
            visibility: wgpu::ShaderStages::FRAGMENT,
            ty: wgpu::BindingType::Texture {
                multisampled: false,
                sample_type,
                view_dimension,
            },
            count: None,
        };
        let float = wgpu::TextureSampleType::Float { filterable: false };
        let d2 = wgpu::TextureViewDimension::D2;
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("relight"),
            entries: &[
                uniform_entry(0, std::mem::size_of::<FrameBlock>()),
                uniform_entry(1, std::mem::size_of::<LightingBlock>()),
                uniform_entry(2, std::mem::size_of::<MaterialBlock>()),
                texture_entry(3, float, d2),
                texture_entry(4, float, d2),
                texture_entry(5, wgpu::TextureSampleType::Uint, d2),
                texture_entry(6, float, d2),
                texture_entry(7, float, wgpu::TextureViewDimension::D2Array),
                wgpu::BindGroupLayoutEntry {
                    binding: 8,
                    visibility: wgpu::ShaderStages::VERTEX_FRAGMENT,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Uniform,
                        has_dynamic_offset: false,
                        min_binding_size: NonZeroU64::new(std::mem::size_of::<SceneBlock>() as u64),
                    },
                    count: None,
                },
            ],
        });
        let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("relight"),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("relight"),
            layout: Some(&pipeline_layout),
            vertex: wgpu::VertexState {
                module: &module,
                entry_point: Some("vs_main"),
                compilation_options: wgpu::PipelineCompilationOptions::default(),
                buffers: &[],
            },
            primitive: wgpu::PrimitiveState::default(),
            depth_stencil: None,
            multisample: wgpu::MultisampleState::default(),
            fragment: Some(wgpu::FragmentState {
                module: &module,
                entry_point: Some("fs_main"),
                compilation_options: wgpu::PipelineCompilationOptions::default(),
                targets: &[Some(wgpu::ColorTargetState {
                    format: TARGET_FORMAT,
                    blend: None,
                    write_mask: wgpu::ColorWrites::ALL,
                })],
            }),
            multiview_mask: None,
            cache: None,
        });
        let backdrop_pipeline = |vs: &str, fs: &str| {
            device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                label: Some(fs),
                layout: Some(&pipeline_layout),
                vertex: wgpu::VertexState {
                    module: &module,
                    entry_point: Some(vs),
                    compilation_options: wgpu::PipelineCompilationOptions::default(),
                    buffers: &[],
                },
                primitive: wgpu::PrimitiveState::default(),
                depth_stencil: None,
                multisample: wgpu::MultisampleState::default(),
                fragment: Some(wgpu::FragmentState {
                    module: &module,
                    entry_point: Some(fs),
                    compilation_options: wgpu::PipelineCompilationOptions::default(),
                    targets: &[Some(wgpu::ColorTargetState {
                        format: TARGET_FORMAT,
                        blend: None,
                        write_mask: wgpu::ColorWrites::ALL,
                    })],
                }),
                multiview_mask: None,
                cache: None,
            })
        };
        let sky_pipeline = backdrop_pipeline("vs_main", "fs_sky");
        let floor_pipeline = backdrop_pipeline("vs_floor", "fs_floor");
        let scene = uniform_buffer::<SceneBlock>(device, "relight_scene");
        let frame = uniform_buffer::<FrameBlock>(device, "relight_frame");
        let lighting = uniform_buffer::<LightingBlock>(device, "relight_lighting");
        let materials = uniform_buffer::<MaterialBlock>(device, "relight_materials");
        let position_kind = input_texture(device, "relight_position_kind", size, POSITION_FORMAT);
        let normals = input_texture(device, "relight_normals", size, NORMAL_FORMAT);
        let labels = input_texture(device, "relight_labels", size, LABEL_FORMAT);
        let detail = input_texture(device, "relight_detail", size, DETAIL_FORMAT);
        let shadows = Self::shadow_array(device, 1);
        let group = Self::bind_group(
            device,
            &layout,
            [&frame, &lighting, &materials, &scene],
            [&position_kind, &normals, &labels, &detail],
            &shadows,
        );
        Ok(Self {
            device: device.clone(),
            size,
            pipeline,
            sky_pipeline,
            floor_pipeline,
            scene,
            layout,
            frame,
            lighting,
            materials,
            position_kind,
            normals,
            labels,
            detail,
            shadows,
            group,
            lighting_block: LightingBlock::zeroed(),
            shadow_count: 0,
        })
    }

    fn shadow_array(device: &wgpu::Device, res: u32) -> wgpu::Texture {
        texture_2d(
            device,
            "relight_shadows",
            res,
            MAX_LIGHTS as u32,
            SHADOW_FORMAT,
            wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
        )
    }

    fn bind_group(
        device: &wgpu::Device,
        layout: &wgpu::BindGroupLayout,
        buffers: [&wgpu::Buffer; 4],
        textures: [&wgpu::Texture; 4],
        shadows: &wgpu::Texture,
    ) -> wgpu::BindGroup {
        let views: Vec<wgpu::TextureView> = textures
            .iter()
            .map(|t| t.create_view(&wgpu::TextureViewDescriptor::default()))
            .collect();
        let shadow_view = shadows.create_view(&wgpu::TextureViewDescriptor {
            dimension: Some(wgpu::TextureViewDimension::D2Array),
            ..Default::default()
        });
        // Frame, lighting and materials at 0..=2; the backdrop's scene at 8.
        let mut entries: Vec<wgpu::BindGroupEntry<'_>> = buffers
            .iter()
            .zip([0u32, 1, 2, 8])
            .map(|(b, binding)| wgpu::BindGroupEntry {
                binding,
                resource: b.as_entire_binding(),
            })
            .collect();
        for (i, v) in views.iter().enumerate() {
            entries.push(wgpu::BindGroupEntry {
                binding: (3 + i) as u32,
                resource: wgpu::BindingResource::TextureView(v),
            });
        }
        entries.push(wgpu::BindGroupEntry {
            binding: 7,
            resource: wgpu::BindingResource::TextureView(&shadow_view),
        });
        device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("relight"),
            layout,
            entries: &entries,
        })
    }

    /// Width and height of the atlas in texels.
    #[must_use]
    pub fn size(&self) -> u32 {
        self.size
    }

    /// A target of this pass's size for [`RelightPass::encode`].
    #[must_use]
    pub fn create_target(&self) -> RelitTarget {
        RelitTarget::new(&self.device, self.size)
    }

    fn check_len(&self, what: &'static str, got: usize) -> Result<(), RelightPassError> {
        let want = (self.size as usize).pow(2);
        if got == want {
            Ok(())
        } else {
            Err(RelightPassError::Size { what, got, want })
        }
    }

    /// Sends the surface: position, kind and normal per texel (once per frame).
    pub fn set_surface(
        &self,
        queue: &wgpu::Queue,
        surface: &SurfaceTexels,
    ) -> Result<(), RelightPassError> {
        self.check_len("surface", surface.len())?;
        self.check_len("surface positions", surface.position.len())?;
        self.check_len("surface normals", surface.normal.len())?;
        let position_kind: Vec<[f32; 4]> = surface
            .position
            .iter()
            .zip(&surface.kind)
            .map(|(p, &k)| {
                let [x, y, z] = finite3(*p);
                [x, y, z, f32::from(k)]
            })
            .collect();
        write_layer(
            queue,
            &self.position_kind,
            0,
            self.size,
            16,
            bytemuck::cast_slice(&position_kind),
        );
        let normals: Vec<[f32; 4]> = surface
            .normal
            .iter()
            .map(|n| {
                let [x, y, z] = finite3(*n);
                [x, y, z, 0.0]
            })
            .collect();
        write_layer(
            queue,
            &self.normals,
            0,
            self.size,
            16,
            bytemuck::cast_slice(&normals),
        );
        Ok(())
    }

    /// Sends the material label per texel.
    pub fn set_labels(&self, queue: &wgpu::Queue, labels: &[u8]) -> Result<(), RelightPassError> {
        self.check_len("label map", labels.len())?;
        write_layer(queue, &self.labels, 0, self.size, 1, labels);
        Ok(())
    }

    /// Sends the detail `k_D` per texel, linear RGB, as half floats
    /// (components beyond ±65504 saturate there; a detail map is an albedo
    /// residual of a few units at most).
    pub fn set_detail(&self, queue: &wgpu::Queue, detail: &[Vec3]) -> Result<(), RelightPassError> {
        self.check_len("detail map", detail.len())?;
        let texels: Vec<[u16; 4]> = detail
            .iter()
            .map(|d| {
                let [x, y, z] = finite3(*d).map(f16_bits);
                [x, y, z, 0]
            })
            .collect();
        write_layer(
            queue,
            &self.detail,
            0,
            self.size,
            8,
            bytemuck::cast_slice(&texels),
        );
        Ok(())
    }

    /// Sends the material table (`materials[label]`, as
    /// `fvv_core::relight::material_of` reads it): 8 KiB.
    pub fn set_materials(&self, queue: &wgpu::Queue, materials: &[MaterialParams]) {
        queue.write_buffer(
            &self.materials,
            0,
            bytemuck::bytes_of(&MaterialBlock::new(materials)),
        );
    }

    /// Sends the lights and one shadow map per light (heights and frames):
    /// what a change of light direction needs.
    pub fn set_lighting(
        &mut self,
        queue: &wgpu::Queue,
        lighting: &Lighting,
        shadows: &[ShadowMap],
    ) -> Result<(), RelightPassError> {
        let lights = lighting.lights.len();
        if lights > MAX_LIGHTS {
            return Err(RelightPassError::TooManyLights(lights));
        }
        if shadows.len() != lights {
            return Err(RelightPassError::Shadows {
                lights,
                shadows: shadows.len(),
            });
        }
        let max = self.device.limits().max_texture_dimension_2d;
        for sm in shadows {
            let f = sm.frame();
            if f.res > max {
                return Err(RelightPassError::ShadowResolution { res: f.res, max });
            }
            if f.params.pcf_radius > MAX_PCF_RADIUS {
                return Err(RelightPassError::PcfRadius(f.params.pcf_radius));
            }
        }
        let need = shadows.iter().map(|s| s.frame().res).max().unwrap_or(1);
        if need > self.shadows.width() {
            self.shadows = Self::shadow_array(&self.device, need);
            self.group = Self::bind_group(
                &self.device,
                &self.layout,
                [&self.frame, &self.lighting, &self.materials, &self.scene],
                [
                    &self.position_kind,
                    &self.normals,
                    &self.labels,
                    &self.detail,
                ],
                &self.shadows,
            );
        }
        for (j, sm) in shadows.iter().enumerate() {
            // NEG_INFINITY ("nothing here") as the lowest finite float: every
            // finite depth passes both alike, and the shader sees no infinity.
            let heights: Vec<f32> = sm
                .heights()
                .iter()
                .map(|&h| {
                    if h.is_finite() {
                        h
                    } else if h > 0.0 {
                        f32::MAX
                    } else {
                        f32::MIN
                    }
                })
                .collect();
            write_layer(
                queue,
                &self.shadows,
                j as u32,
                sm.frame().res,
                4,
                bytemuck::cast_slice(&heights),
            );
        }
        self.lighting_block = LightingBlock::new(lighting, shadows);
        self.shadow_count = lights;
        queue.write_buffer(&self.lighting, 0, bytemuck::bytes_of(&self.lighting_block));
        Ok(())
    }

    /// Sends new strengths (ambient, diffuse, per light) and light
    /// directions for the shading terms, keeping the shadow maps sent last:
    /// a slider move, a few hundred bytes. `lighting` must hold as many
    /// lights as those maps.
    pub fn update_lights(
        &mut self,
        queue: &wgpu::Queue,
        lighting: &Lighting,
    ) -> Result<(), RelightPassError> {
        let lights = lighting.lights.len();
        if lights != self.shadow_count {
            return Err(RelightPassError::Shadows {
                lights,
                shadows: self.shadow_count,
            });
        }
        self.lighting_block.set_strengths(lighting);
        queue.write_buffer(&self.lighting, 0, bytemuck::bytes_of(&self.lighting_block));
        Ok(())
    }

    /// Records the backdrop seen from `viewer` into `target` (a
    /// [`TARGET_FORMAT`] texture of any size, cleared first): the sky, then
    /// the floor lit by the lights and shadowed by the shadow maps sent
    /// last, as `fvv_core::relight::shade` would light a material with
    /// `k_d` the floor's albedo and no specular term. The figure is drawn
    /// over it afterwards. Like [`RelightPass::encode`] it writes the eye
    /// through `queue`: record one view per submit.
    pub fn encode_backdrop(
        &self,
        queue: &wgpu::Queue,
        encoder: &mut wgpu::CommandEncoder,
        viewer: &fvv_core::camera::Camera,
        backdrop: &Backdrop,
        target: &wgpu::TextureView,
    ) -> Result<(), RelightPassError> {
        let t = target.texture();
        if t.format() != TARGET_FORMAT {
            return Err(RelightPassError::Target {
                width: t.width(),
                height: t.height(),
                format: t.format(),
                size: self.size,
            });
        }
        let eye = viewer.centre();
        let block = SceneBlock::new(viewer, backdrop, t.width(), t.height());
        queue.write_buffer(&self.scene, 0, bytemuck::bytes_of(&block));
        queue.write_buffer(&self.frame, 0, bytemuck::bytes_of(&FrameBlock::new(eye)));
        let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
            label: Some("backdrop"),
            color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                view: target,
                resolve_target: None,
                ops: wgpu::Operations {
                    load: wgpu::LoadOp::Clear(wgpu::Color::BLACK),
                    store: wgpu::StoreOp::Store,
                },
                depth_slice: None,
            })],
            depth_stencil_attachment: None,
            occlusion_query_set: None,
            timestamp_writes: None,
            multiview_mask: None,
        });
        pass.set_bind_group(0, &self.group, &[]);
        pass.set_pipeline(&self.sky_pipeline);
        pass.draw(0..3, 0..1);
        // From below, the floor would hide the figure it is drawn under.
        if eye.y > backdrop.floor_y {
            pass.set_pipeline(&self.floor_pipeline);
            pass.draw(0..6, 0..1);
        }
        Ok(())
    }

    /// Records the relighting of every texel, seen from `eye`, into
    /// `target` (a [`TARGET_FORMAT`] texture of the pass's size). The eye
    /// is written through `queue` and takes effect at the next submit, so
    /// record one pass per submit when the eye differs.
    pub fn encode(
        &self,
        queue: &wgpu::Queue,
        encoder: &mut wgpu::CommandEncoder,
        eye: Vec3,
        target: &wgpu::TextureView,
    ) -> Result<(), RelightPassError> {
        let t = target.texture();
        if t.width() != self.size || t.height() != self.size || t.format() != TARGET_FORMAT {
            return Err(RelightPassError::Target {
                width: t.width(),
                height: t.height(),
                format: t.format(),
                size: self.size,
            });
        }
        queue.write_buffer(&self.frame, 0, bytemuck::bytes_of(&FrameBlock::new(eye)));
        let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
            label: Some("relight"),
            color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                view: target,
                resolve_target: None,
                ops: wgpu::Operations {
                    load: wgpu::LoadOp::Clear(wgpu::Color::TRANSPARENT),
                    store: wgpu::StoreOp::Store,
                },
                depth_slice: None,
            })],
            depth_stencil_attachment: None,
            occlusion_query_set: None,
            timestamp_writes: None,
            multiview_mask: None,
        });
        pass.set_pipeline(&self.pipeline);
        pass.set_bind_group(0, &self.group, &[]);
        pass.draw(0..3, 0..1);
        Ok(())
    }
}
