//! Layered free-viewpoint rendering on the GPU: the proxy mesh drawn into
//! the viewer with `shaders/layered.wgsl`, which blends capture cameras
//! from the λ texture layers and their camera maps by any of the rules of
//! `fvv_core::blend`. The GPU twin of `fvv_core::render::render_view`:
//! what depends on the view alone is computed on the CPU by the same
//! functions, once per view (Eq. 1's nearest cameras and angular weights,
//! `fvv_core::render::nearest_cameras`; the natural-neighbour weights,
//! `fvv_core::blend::natural_weights`), and the per-pixel part (the
//! unstructured-lumigraph weights, the gather of the cameras the taps name)
//! in the shader. A depth-only pass draws the mesh first, so the shading
//! pass runs once per pixel on the nearest surface alone: on a software
//! rasteriser that halves the cost of a view, and a phone's GPU that
//! removes hidden surfaces itself pays one cheap pass over a small mesh.

mod view;

use std::num::NonZeroU64;

use bytemuck::{Pod, Zeroable};
use glam::Vec3;
use thiserror::Error;

use fvv_core::camera::Camera;
use fvv_core::layers::LayerStack;
use fvv_core::mesh::{Topology, centroid, vertex_normals};
use fvv_core::render::RenderParams;

pub use view::ViewBlock;

/// The colour target's format: linear output, encoded to sRGB on store.
pub const LAYERED_TARGET_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8UnormSrgb;
const DEPTH_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;
/// Layers the shader searches at most (the texture array's depth).
pub const MAX_LAYERS: u32 = 8;
/// Samples per pixel of the multisampled view ([`LayeredPass::set_samples`]).
pub const MSAA_SAMPLES: u32 = 4;
/// Slices of the packed camera-map array (four layers each).
const MAP_SLICES: u32 = MAX_LAYERS / 4;
/// Entries of the shader's camera table (`View::cams`): 4 KiB of the
/// 16 KiB a WebGL2-class uniform block may hold, one per value a camera
/// map can name.
const CAMERA_TABLE: usize = 256;
/// Most capture cameras the pass blends: camera maps hold a 1-based u8.
pub const MAX_CAMERAS: usize = 255;

/// Why a [`LayeredPass`] call was refused.
#[derive(Debug, Error, PartialEq)]
pub enum LayeredPassError {
    /// The atlas size is zero or beyond the device's 2D texture limit.
    #[error("texture size {size} is outside 1..={max} on this device")]
    TextureSize {
        /// Requested width and height.
        size: u32,
        /// The device's `max_texture_dimension_2d`.
        max: u32,
    },
    /// No layers, or more than the pass holds.
    #[error("{0} layers, the pass holds 1..={MAX_LAYERS}")]
    Layers(usize),
    /// The stack's size differs from the pass's.
    #[error("layer stack of {got}² texels, the pass {want}²")]
    StackSize {
        /// The stack's size.
        got: u32,
        /// The pass's.
        want: u32,
    },
    /// The camera list does not match the stack's camera maps.
    #[error("layer stack names {stack} cameras but {given} were given")]
    CameraCount {
        /// Cameras in the stack.
        stack: usize,
        /// Cameras given.
        given: usize,
    },
    /// Positions do not match the topology.
    #[error("{got} vertex positions for a topology of {want}")]
    VertexCount {
        /// Positions given.
        got: usize,
        /// Positions expected.
        want: usize,
    },
    /// More capture cameras than a camera map can name.
    #[error("{0} capture cameras, the pass blends at most {MAX_CAMERAS}")]
    TooManyCameras(usize),
    /// k must be at least 1 and γ positive and finite.
    #[error("k must be at least 1 and gamma positive (k {k}, gamma {gamma})")]
    BadParams {
        /// k given.
        k: usize,
        /// γ given.
        gamma: f32,
    },
    /// No mesh was sent yet.
    #[error("no mesh: call set_mesh first")]
    NoMesh,
    /// The colour format is not sRGB, needs a feature the device lacks,
    /// or its blocks do not tile the atlas; or layers were sent in another
    /// format than the pass holds.
    #[error("layer colour format {0:?} cannot be used by this pass on this device")]
    ColourFormat(wgpu::TextureFormat),
    /// A layer's colour payload or camera map has the wrong length.
    #[error("layer {layer}: {colour} colour bytes and {map} map bytes, {want:?} expected")]
    LayerBytes {
        /// Layer index.
        layer: usize,
        /// Colour bytes given.
        colour: usize,
        /// Camera-map bytes given.
        map: usize,
        /// Colour and map bytes expected.
        want: (usize, usize),
    },
    /// Samples per pixel other than 1 or [`MSAA_SAMPLES`], or a
    /// multisampled view drawn over a backdrop (the backdrop is in the
    /// single-sampled target, not in the multisampled one).
    #[error("{0} samples per pixel: the pass draws 1, or {MSAA_SAMPLES} into a cleared target")]
    Samples(u32),
    /// The target is not a [`LAYERED_TARGET_FORMAT`] texture.
    #[error("target format {0:?}, the pass draws {LAYERED_TARGET_FORMAT:?}")]
    Target(wgpu::TextureFormat),
}

/// One layer of a frame as a package holds it.
#[derive(Debug, Clone, Copy)]
pub struct LayerData<'a> {
    /// Base-level payload in the pass's colour format.
    pub colour: &'a [u8],
    /// Camera index per texel, rows top to bottom (`0` = none).
    pub camera_map: &'a [u8],
}

/// A frame's mesh with one UV per vertex (vertices split at UV seams).
#[derive(Debug, Clone, Copy)]
pub struct IndexedMesh<'a> {
    /// Position per vertex.
    pub positions: &'a [Vec3],
    /// Unit normal per vertex.
    pub normals: &'a [Vec3],
    /// UV per vertex.
    pub uvs: &'a [glam::Vec2],
    /// Triangles, three indices each.
    pub indices: &'a [u32],
}

/// One vertex of the expanded (non-indexed) triangle list.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable)]
struct Vertex {
    position: [f32; 3],
    normal: [f32; 3],
    uv: [f32; 2],
}

/// The layered view on the GPU with the layers, mesh and view resident.
#[derive(Debug)]
pub struct LayeredPass {
    device: wgpu::Device,
    size: u32,
    layer_count: u32,
    /// Cameras the sent stack's camera maps name.
    stack_cameras: usize,
    module: wgpu::ShaderModule,
    pipeline_layout: wgpu::PipelineLayout,
    /// Samples per pixel of the colour and depth targets (1 or
    /// [`MSAA_SAMPLES`]).
    samples: u32,
    pipelines: Pipelines,
    uniform: wgpu::Buffer,
    /// Colour of the λ layers, in `colour_format` (sRGB, decoded on read).
    colour: wgpu::Texture,
    colour_format: wgpu::TextureFormat,
    /// The λ camera maps, four layers per texel (Rgba8Uint, slice s holds
    /// layers 4s..4s+3).
    maps: wgpu::Texture,
    group: wgpu::BindGroup,
    vertices: Option<(wgpu::Buffer, u32)>,
    /// Centroid of the mesh (where view angles are measured) and the
    /// depth range that holds it from any viewer.
    target: Vec3,
    radius: f32,
    depth: Option<(wgpu::Texture, wgpu::TextureView)>,
    /// The multisampled colour target, resolved into the caller's.
    msaa: Option<(wgpu::Texture, wgpu::TextureView)>,
    /// Natural-neighbour views list the cameras that weigh when they fit
    /// ([`LayeredPass::set_natural_listing`]).
    list_natural: bool,
}

/// The pass's pipelines at one sample count.
#[derive(Debug)]
struct Pipelines {
    /// Depth only: the nearest surface per pixel (or sample), so the
    /// colour pass shades each once rather than once per overlapping
    /// triangle (a figure overlaps itself about twice over).
    depth: wgpu::RenderPipeline,
    /// Shading the nearest surface over a cleared target.
    clear: wgpu::RenderPipeline,
    /// The same over a backdrop (fragments without data, alpha 0, keep it).
    over: wgpu::RenderPipeline,
}

/// The pass's pipelines at `samples` per pixel.
fn pipelines(
    device: &wgpu::Device,
    module: &wgpu::ShaderModule,
    layout: &wgpu::PipelineLayout,
    samples: u32,
) -> Pipelines {
    // The colour pass keeps the fragments at the depth the depth pass
    // wrote (the same vertex shader, its position `@invariant`).
    let make = |colour: Option<Option<wgpu::BlendState>>| {
        let targets = colour.map(|blend| {
            [Some(wgpu::ColorTargetState {
                format: LAYERED_TARGET_FORMAT,
                blend,
                write_mask: wgpu::ColorWrites::ALL,
            })]
        });
        device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("layered"),
            layout: Some(layout),
            vertex: wgpu::VertexState {
                module,
                entry_point: Some("vs_main"),
                compilation_options: wgpu::PipelineCompilationOptions::default(),
                buffers: &[Some(wgpu::VertexBufferLayout {
                    array_stride: std::mem::size_of::<Vertex>() as u64,
                    step_mode: wgpu::VertexStepMode::Vertex,
                    attributes: &wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x3, 2 => Float32x2],
                })],
            },
            // Open sheets are seen from both sides: no culling.
            primitive: wgpu::PrimitiveState::default(),
            depth_stencil: Some(wgpu::DepthStencilState {
                format: DEPTH_FORMAT,
                depth_write_enabled: Some(colour.is_none()),
                depth_compare: Some(if colour.is_none() {
                    wgpu::CompareFunction::Less
                } else {
                    wgpu::CompareFunction::LessEqual
                }),
                stencil: wgpu::StencilState::default(),
                bias: wgpu::DepthBiasState::default(),
            }),
            multisample: wgpu::MultisampleState {
                count: samples,
                ..wgpu::MultisampleState::default()
            },
            fragment: targets.as_ref().map(|targets| wgpu::FragmentState {
                module,
                entry_point: Some("fs_main"),
                compilation_options: wgpu::PipelineCompilationOptions::default(),
                targets,
            }),
            multiview_mask: None,
            cache: None,
        })
    };
    Pipelines {
        depth: make(None),
        clear: make(Some(None)),
        over: make(Some(Some(wgpu::BlendState::ALPHA_BLENDING))),
    }
}

/// Whether `adapter` renders and resolves [`MSAA_SAMPLES`]× multisampled
/// [`LAYERED_TARGET_FORMAT`] colour and the pass's depth (WebGPU
/// guarantees it for both; a device limited to the guaranteed format
/// features gets exactly those).
#[must_use]
pub fn msaa_supported(adapter: &wgpu::Adapter) -> bool {
    msaa_supported_for(adapter, LAYERED_TARGET_FORMAT, DEPTH_FORMAT)
}

/// Whether `adapter` can draw [`MSAA_SAMPLES`] samples per pixel into
/// `colour` with `depth` and resolve the colour (what a view other than
/// this pass's, such as the studio's, needs to know).
#[must_use]
pub fn msaa_supported_for(
    adapter: &wgpu::Adapter,
    colour: wgpu::TextureFormat,
    depth: wgpu::TextureFormat,
) -> bool {
    let c = adapter.get_texture_format_features(colour);
    let d = adapter.get_texture_format_features(depth);
    c.flags.sample_count_supported(MSAA_SAMPLES)
        && c.flags
            .contains(wgpu::TextureFormatFeatureFlags::MULTISAMPLE_RESOLVE)
        && d.flags.sample_count_supported(MSAA_SAMPLES)
}

impl LayeredPass {
    /// A pass for `size`² RGBA8 layers ([`LayeredPass::set_layers`]), up
    /// to [`MAX_LAYERS`] of them.
    pub fn new(device: &wgpu::Device, size: u32) -> Result<Self, LayeredPassError> {
        Self::with_format(device, size, wgpu::TextureFormat::Rgba8UnormSrgb)
    }

    /// A pass whose layer colour is held in `colour_format`, an sRGB
    /// format the device can sample (block-compressed ones need their
    /// feature enabled on the device): what [`LayeredPass::set_layer_data`]
    /// uploads as it is.
    pub fn with_format(
        device: &wgpu::Device,
        size: u32,
        colour_format: wgpu::TextureFormat,
    ) -> Result<Self, LayeredPassError> {
        let max = device.limits().max_texture_dimension_2d;
        if size == 0 || size > max {
            return Err(LayeredPassError::TextureSize { size, max });
        }
        // Compressed textures must be whole blocks on each side.
        let (bw, bh) = colour_format.block_dimensions();
        if !colour_format.is_srgb()
            || !device
                .features()
                .contains(colour_format.required_features())
            || !size.is_multiple_of(bw)
            || !size.is_multiple_of(bh)
        {
            return Err(LayeredPassError::ColourFormat(colour_format));
        }
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("layered"),
            source: wgpu::ShaderSource::Wgsl(include_str!("../../../shaders/layered.wgsl").into()),
        });
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("layered"),
            entries: &[
                wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: wgpu::ShaderStages::VERTEX_FRAGMENT,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Uniform,
                        has_dynamic_offset: false,
                        min_binding_size: NonZeroU64::new(std::mem::size_of::<ViewBlock>() as u64),
                    },
                    count: None,
                },
                wgpu::BindGroupLayoutEntry {
                    binding: 1,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Texture {
                        multisampled: false,
                        sample_type: wgpu::TextureSampleType::Float { filterable: false },
                        view_dimension: wgpu::TextureViewDimension::D2Array,
                    },
                    count: None,
                },
                wgpu::BindGroupLayoutEntry {
                    binding: 2,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Texture {
                        multisampled: false,
                        sample_type: wgpu::TextureSampleType::Uint,
                        view_dimension: wgpu::TextureViewDimension::D2Array,
                    },
                    count: None,
                },
            ],
        });
        let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("layered"),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let pipelines = pipelines(device, &module, &pipeline_layout, 1);
        let uniform = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("layered_view"),
            size: std::mem::size_of::<ViewBlock>() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let array = |label, format, depth| {
            device.create_texture(&wgpu::TextureDescriptor {
                label: Some(label),
                size: wgpu::Extent3d {
                    width: size,
                    height: size,
                    depth_or_array_layers: depth,
                },
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D2,
                format,
                usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
                view_formats: &[],
            })
        };
        // Colour in an sRGB format, so reads decode it to linear light; the
        // camera maps apart, lossless whatever the colour's compression, four
        // layers to a texel so a tap reads all its ids at once.
        let colour = array("layered_colour", colour_format, MAX_LAYERS);
        let maps = array("layered_maps", wgpu::TextureFormat::Rgba8Uint, MAP_SLICES);
        let view_of = |t: &wgpu::Texture| {
            t.create_view(&wgpu::TextureViewDescriptor {
                dimension: Some(wgpu::TextureViewDimension::D2Array),
                ..Default::default()
            })
        };
        let (colour_view, maps_view) = (view_of(&colour), view_of(&maps));
        let group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("layered"),
            layout: &layout,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: uniform.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: wgpu::BindingResource::TextureView(&colour_view),
                },
                wgpu::BindGroupEntry {
                    binding: 2,
                    resource: wgpu::BindingResource::TextureView(&maps_view),
                },
            ],
        });
        Ok(Self {
            device: device.clone(),
            size,
            layer_count: 0,
            stack_cameras: 0,
            module,
            pipeline_layout,
            samples: 1,
            pipelines,
            uniform,
            colour,
            colour_format,
            maps,
            group,
            vertices: None,
            target: Vec3::ZERO,
            radius: 1.0,
            depth: None,
            msaa: None,
            list_natural: true,
        })
    }

    /// Sends a frame's λ layers (RGBA8: sRGB colour, camera map in alpha)
    /// to a pass of [`LayeredPass::new`] (colour `Rgba8UnormSrgb`).
    pub fn set_layers(
        &mut self,
        queue: &wgpu::Queue,
        stack: &LayerStack,
    ) -> Result<(), LayeredPassError> {
        if self.colour_format != wgpu::TextureFormat::Rgba8UnormSrgb {
            return Err(LayeredPassError::ColourFormat(self.colour_format));
        }
        if stack.size != self.size
            || stack
                .layers
                .iter()
                .any(|l| l.dimensions() != (self.size, self.size))
        {
            return Err(LayeredPassError::StackSize {
                got: stack.size,
                want: self.size,
            });
        }
        let maps: Vec<Vec<u8>> = stack
            .layers
            .iter()
            .map(|l| l.as_raw().chunks_exact(4).map(|p| p[3]).collect())
            .collect();
        let layers: Vec<LayerData<'_>> = stack
            .layers
            .iter()
            .zip(&maps)
            .map(|(l, m)| LayerData {
                colour: l.as_raw(),
                camera_map: m,
            })
            .collect();
        self.set_layer_data(queue, &layers, stack.cameras)
    }

    /// Sends a frame's λ layers as a package holds them: each layer's
    /// colour payload in the pass's colour format (base level) and its
    /// camera map (one byte per texel, `0..=cameras`).
    pub fn set_layer_data(
        &mut self,
        queue: &wgpu::Queue,
        layers: &[LayerData<'_>],
        cameras: usize,
    ) -> Result<(), LayeredPassError> {
        let n = layers.len();
        if n == 0 || n > MAX_LAYERS as usize {
            return Err(LayeredPassError::Layers(n));
        }
        let f = self.colour_format;
        let (bw, bh) = f.block_dimensions();
        let block_bytes = f.block_copy_size(None).unwrap_or(4);
        let (cols, rows) = (self.size.div_ceil(bw), self.size.div_ceil(bh));
        let colour_bytes = (cols * rows * block_bytes) as usize;
        let texels = (self.size * self.size) as usize;
        for (l, layer) in layers.iter().enumerate() {
            if layer.colour.len() != colour_bytes || layer.camera_map.len() != texels {
                return Err(LayeredPassError::LayerBytes {
                    layer: l,
                    colour: layer.colour.len(),
                    map: layer.camera_map.len(),
                    want: (colour_bytes, texels),
                });
            }
            let at = |texture| wgpu::TexelCopyTextureInfo {
                texture,
                mip_level: 0,
                origin: wgpu::Origin3d {
                    x: 0,
                    y: 0,
                    z: l as u32,
                },
                aspect: wgpu::TextureAspect::All,
            };
            let extent = wgpu::Extent3d {
                width: self.size,
                height: self.size,
                depth_or_array_layers: 1,
            };
            // Rows of blocks for compressed formats, of texels otherwise.
            queue.write_texture(
                at(&self.colour),
                layer.colour,
                wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(cols * block_bytes),
                    rows_per_image: Some(rows),
                },
                extent,
            );
        }
        let maps: Vec<&[u8]> = layers.iter().map(|l| l.camera_map).collect();
        self.write_maps(queue, &maps);
        self.layer_count = n as u32;
        self.stack_cameras = cameras;
        Ok(())
    }

    /// Sends camera maps alone (one byte per texel each, `0..=cameras`),
    /// keeping the colour: for colour drawn on the GPU and copied in with
    /// [`LayeredPass::copy_colour_layer`].
    pub fn set_camera_maps(
        &mut self,
        queue: &wgpu::Queue,
        maps: &[&[u8]],
        cameras: usize,
    ) -> Result<(), LayeredPassError> {
        let n = maps.len();
        if n == 0 || n > MAX_LAYERS as usize {
            return Err(LayeredPassError::Layers(n));
        }
        let texels = (self.size * self.size) as usize;
        if let Some((l, m)) = maps.iter().enumerate().find(|(_, m)| m.len() != texels) {
            return Err(LayeredPassError::LayerBytes {
                layer: l,
                colour: 0,
                map: m.len(),
                want: (0, texels),
            });
        }
        self.write_maps(queue, maps);
        self.layer_count = n as u32;
        self.stack_cameras = cameras;
        Ok(())
    }

    /// Records a copy of `source` (a `size`² texture of the pass's colour
    /// format with `COPY_SRC`) into colour layer `layer`.
    pub fn copy_colour_layer(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        source: &wgpu::Texture,
        layer: u32,
    ) -> Result<(), LayeredPassError> {
        if source.format() != self.colour_format {
            return Err(LayeredPassError::ColourFormat(source.format()));
        }
        if source.width() != self.size || source.height() != self.size || layer >= MAX_LAYERS {
            return Err(LayeredPassError::StackSize {
                got: source.width(),
                want: self.size,
            });
        }
        encoder.copy_texture_to_texture(
            source.as_image_copy(),
            wgpu::TexelCopyTextureInfo {
                texture: &self.colour,
                mip_level: 0,
                origin: wgpu::Origin3d {
                    x: 0,
                    y: 0,
                    z: layer,
                },
                aspect: wgpu::TextureAspect::All,
            },
            wgpu::Extent3d {
                width: self.size,
                height: self.size,
                depth_or_array_layers: 1,
            },
        );
        Ok(())
    }

    /// The maps interleaved four layers to a texel, layers past λ zero.
    fn write_maps(&self, queue: &wgpu::Queue, maps: &[&[u8]]) {
        let texels = (self.size * self.size) as usize;
        for (slice, group) in maps.chunks(4).enumerate() {
            let mut packed = vec![0u8; texels * 4];
            for (j, map) in group.iter().enumerate() {
                for (px, &id) in packed.chunks_exact_mut(4).zip(map.iter()) {
                    px[j] = id;
                }
            }
            queue.write_texture(
                wgpu::TexelCopyTextureInfo {
                    texture: &self.maps,
                    mip_level: 0,
                    origin: wgpu::Origin3d {
                        x: 0,
                        y: 0,
                        z: slice as u32,
                    },
                    aspect: wgpu::TextureAspect::All,
                },
                &packed,
                wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(self.size * 4),
                    rows_per_image: Some(self.size),
                },
                wgpu::Extent3d {
                    width: self.size,
                    height: self.size,
                    depth_or_array_layers: 1,
                },
            );
        }
    }

    /// Sends a frame's mesh: positions on `topo` (same topology every frame),
    /// with smooth vertex normals as the CPU reference computes them.
    pub fn set_mesh(
        &mut self,
        queue: &wgpu::Queue,
        topo: &Topology,
        positions: &[Vec3],
    ) -> Result<(), LayeredPassError> {
        if positions.len() != topo.vertex_count {
            return Err(LayeredPassError::VertexCount {
                got: positions.len(),
                want: topo.vertex_count,
            });
        }
        let normals = vertex_normals(positions, &topo.tris);
        let mut verts = Vec::with_capacity(topo.tris.len() * 3);
        for (t, tu) in topo.tris.iter().zip(&topo.tri_uvs) {
            for k in 0..3 {
                let (v, u) = (t[k] as usize, tu[k] as usize);
                verts.push(Vertex {
                    position: positions[v].to_array(),
                    normal: normals[v].to_array(),
                    uv: topo.uvs.get(u).map_or([0.0; 2], |uv| uv.to_array()),
                });
            }
        }
        self.upload_vertices(queue, &verts, positions);
        Ok(())
    }

    /// Sends a frame's mesh as a package holds it: one position, normal and
    /// UV per vertex and triangles over them.
    pub fn set_indexed_mesh(
        &mut self,
        queue: &wgpu::Queue,
        mesh: &IndexedMesh<'_>,
    ) -> Result<(), LayeredPassError> {
        let n = mesh.positions.len();
        if mesh.normals.len() != n || mesh.uvs.len() != n {
            return Err(LayeredPassError::VertexCount {
                got: mesh.normals.len().min(mesh.uvs.len()),
                want: n,
            });
        }
        if let Some(&bad) = mesh.indices.iter().find(|&&i| i as usize >= n) {
            return Err(LayeredPassError::VertexCount {
                got: n,
                want: bad as usize + 1,
            });
        }
        let verts: Vec<Vertex> = mesh
            .indices
            .iter()
            .map(|&i| {
                let i = i as usize;
                Vertex {
                    position: mesh.positions[i].to_array(),
                    normal: mesh.normals[i].to_array(),
                    uv: mesh.uvs[i].to_array(),
                }
            })
            .collect();
        self.upload_vertices(queue, &verts, mesh.positions);
        Ok(())
    }

    fn upload_vertices(&mut self, queue: &wgpu::Queue, verts: &[Vertex], positions: &[Vec3]) {
        let bytes: &[u8] = bytemuck::cast_slice(verts);
        let fits = self
            .vertices
            .as_ref()
            .is_some_and(|(b, _)| b.size() == bytes.len() as u64);
        if !fits {
            self.vertices = Some((
                self.device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some("layered_vertices"),
                    size: bytes.len().max(4) as u64,
                    usage: wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST,
                    mapped_at_creation: false,
                }),
                verts.len() as u32,
            ));
        }
        if let Some((b, n)) = &mut self.vertices {
            *n = verts.len() as u32;
            queue.write_buffer(b, 0, bytes);
        }
        self.target = centroid(positions);
        self.radius = positions
            .iter()
            .filter(|p| p.is_finite())
            .map(|p| p.distance(self.target))
            .fold(0.0f32, f32::max)
            .max(1e-3);
    }

    /// Draws the view at `samples` per pixel: 1, or [`MSAA_SAMPLES`] into a
    /// multisampled target resolved into the caller's (check
    /// [`msaa_supported`] first), so a silhouette pixel's alpha is its
    /// coverage. Fragments are still shaded once per pixel and triangle,
    /// at a covered point (centroid interpolation), so the interior is as
    /// at 1 sample. Rebuilds the pipelines when the count changes.
    pub fn set_samples(&mut self, samples: u32) -> Result<(), LayeredPassError> {
        if samples != 1 && samples != MSAA_SAMPLES {
            return Err(LayeredPassError::Samples(samples));
        }
        if samples != self.samples {
            self.pipelines = pipelines(&self.device, &self.module, &self.pipeline_layout, samples);
            self.samples = samples;
            self.depth = None;
            self.msaa = None;
        }
        Ok(())
    }

    /// Whether a natural-neighbour view looks up only the cameras that
    /// weigh for it, listed per view when at most 16 do (the default), or
    /// gathers every camera a fragment's taps name, as views where more
    /// weigh always do. Both give the same view; the list is faster.
    pub fn set_natural_listing(&mut self, on: bool) {
        self.list_natural = on;
    }

    /// Samples per pixel the view is drawn at.
    #[must_use]
    pub fn samples(&self) -> u32 {
        self.samples
    }

    /// Records the view from `viewer` into `target` (cleared to transparent
    /// black): `cameras` are the capture cameras in camera-map order (as
    /// many as the sent stack names). The view is written through `queue`
    /// and takes effect at the next submit.
    pub fn encode(
        &mut self,
        queue: &wgpu::Queue,
        encoder: &mut wgpu::CommandEncoder,
        viewer: &Camera,
        cameras: &[Camera],
        params: &RenderParams,
        target: &wgpu::TextureView,
    ) -> Result<(), LayeredPassError> {
        self.encode_with(queue, encoder, viewer, cameras, params, target, true)
    }

    /// [`LayeredPass::encode`] over what `target` holds (a backdrop drawn
    /// first): pixels the figure does not cover keep it.
    pub fn encode_over(
        &mut self,
        queue: &wgpu::Queue,
        encoder: &mut wgpu::CommandEncoder,
        viewer: &Camera,
        cameras: &[Camera],
        params: &RenderParams,
        target: &wgpu::TextureView,
    ) -> Result<(), LayeredPassError> {
        self.encode_with(queue, encoder, viewer, cameras, params, target, false)
    }

    #[allow(
        clippy::too_many_arguments,
        reason = "encode and encode_over with whether to clear"
    )]
    fn encode_with(
        &mut self,
        queue: &wgpu::Queue,
        encoder: &mut wgpu::CommandEncoder,
        viewer: &Camera,
        cameras: &[Camera],
        params: &RenderParams,
        target: &wgpu::TextureView,
        clear: bool,
    ) -> Result<(), LayeredPassError> {
        if self.stack_cameras != cameras.len() {
            return Err(LayeredPassError::CameraCount {
                stack: self.stack_cameras,
                given: cameras.len(),
            });
        }
        let t = target.texture();
        if t.format() != LAYERED_TARGET_FORMAT {
            return Err(LayeredPassError::Target(t.format()));
        }
        let Some((vertices, count)) = &self.vertices else {
            return Err(LayeredPassError::NoMesh);
        };
        if !clear && self.samples > 1 {
            return Err(LayeredPassError::Samples(self.samples));
        }
        let block = self.view_block(viewer, cameras, params)?;
        queue.write_buffer(&self.uniform, 0, bytemuck::bytes_of(&block));
        let (w, h) = (t.width(), t.height());
        let fits = |t: &Option<(wgpu::Texture, wgpu::TextureView)>| {
            t.as_ref()
                .is_some_and(|(d, _)| d.width() == w && d.height() == h)
        };
        let attachment = |label, format| {
            let d = self.device.create_texture(&wgpu::TextureDescriptor {
                label: Some(label),
                size: wgpu::Extent3d {
                    width: w,
                    height: h,
                    depth_or_array_layers: 1,
                },
                mip_level_count: 1,
                sample_count: self.samples,
                dimension: wgpu::TextureDimension::D2,
                format,
                usage: wgpu::TextureUsages::RENDER_ATTACHMENT,
                view_formats: &[],
            });
            let v = d.create_view(&wgpu::TextureViewDescriptor::default());
            (d, v)
        };
        if !fits(&self.depth) {
            self.depth = Some(attachment("layered_depth", DEPTH_FORMAT));
        }
        if self.samples > 1 && !fits(&self.msaa) {
            self.msaa = Some(attachment("layered_msaa", LAYERED_TARGET_FORMAT));
        }
        let Some((_, depth)) = &self.depth else {
            return Err(LayeredPassError::NoMesh);
        };
        // Multisampled: drawn into the samples, resolved into `target`.
        let (view, resolve_target) = match (&self.msaa, self.samples > 1) {
            (Some((_, m)), true) => (m, Some(target)),
            _ => (target, None),
        };
        // The nearest surface first, kept for the colour pass.
        {
            let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("layered_depth"),
                color_attachments: &[],
                depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                    view: depth,
                    depth_ops: Some(wgpu::Operations {
                        load: wgpu::LoadOp::Clear(1.0),
                        store: wgpu::StoreOp::Store,
                    }),
                    stencil_ops: None,
                }),
                occlusion_query_set: None,
                timestamp_writes: None,
                multiview_mask: None,
            });
            pass.set_pipeline(&self.pipelines.depth);
            pass.set_bind_group(0, &self.group, &[]);
            pass.set_vertex_buffer(0, vertices.slice(..));
            pass.draw(0..*count, 0..1);
        }
        let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
            label: Some("layered"),
            color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                view,
                resolve_target,
                ops: wgpu::Operations {
                    load: if clear {
                        wgpu::LoadOp::Clear(wgpu::Color::TRANSPARENT)
                    } else {
                        wgpu::LoadOp::Load
                    },
                    // The samples are needed only until they are resolved.
                    store: if resolve_target.is_some() {
                        wgpu::StoreOp::Discard
                    } else {
                        wgpu::StoreOp::Store
                    },
                },
                depth_slice: None,
            })],
            depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                view: depth,
                depth_ops: Some(wgpu::Operations {
                    load: wgpu::LoadOp::Load,
                    store: wgpu::StoreOp::Discard,
                }),
                stencil_ops: None,
            }),
            occlusion_query_set: None,
            timestamp_writes: None,
            multiview_mask: None,
        });
        pass.set_pipeline(if clear {
            &self.pipelines.clear
        } else {
            &self.pipelines.over
        });
        pass.set_bind_group(0, &self.group, &[]);
        pass.set_vertex_buffer(0, vertices.slice(..));
        pass.draw(0..*count, 0..1);
        Ok(())
    }
}
