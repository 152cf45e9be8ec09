//! The 3D view: the current frame's mesh textured with the label overlay,
//! drawn with wgpu through `egui_wgpu::CallbackTrait`. Pipelines and GPU
//! buffers are built once into the renderer's `callback_resources`; each
//! frame sends a small uniform block plus whatever geometry or texels
//! changed. The mesh is drawn into an offscreen target with its own depth
//! buffer, then copied into egui's pass, so it does not depend on how
//! egui's render pass is configured. Where the adapter can, the offscreen
//! pass is multisampled ([`msaa_samples`]) and resolved, so silhouettes
//! are anti-aliased as the player's are; pixels the figure covers whole
//! are shaded once, at their centre, exactly as without it.
//!
//! In the *As played* mode the view is drawn instead by the player's own
//! renderer ([`fvv_player::LayeredPass`], `shaders/layered.wgsl` over the
//! frame's λ layers, blended as the package says) and laid over the background by
//! `fs_over_background` in `shaders/blit.wgsl`, so the artist sees what
//! the phone draws from the same layers.

use std::sync::{Arc, Mutex};

use bytemuck::{Pod, Zeroable};
use glam::{Mat4, Vec3};
use image::RgbaImage;

use fvv_core::camera::Camera;
use fvv_core::layers::LayerStack;
use fvv_core::mesh::{Topology, vertex_normals};
use fvv_core::paint::Rect;
use fvv_core::render::RenderParams;
use fvv_player::{LAYERED_TARGET_FORMAT, LayeredPass, LayeredPassError};

/// One corner of the expanded triangle list.
#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
pub struct Vertex {
    /// World position.
    pub position: [f32; 3],
    /// Texture coordinate (OBJ convention).
    pub uv: [f32; 2],
    /// Smooth normal.
    pub normal: [f32; 3],
}

/// Mirrors `Uniforms` in `shaders/studio_mesh.wgsl`.
#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
pub struct Uniforms {
    /// World to clip (wgpu depth range).
    pub clip_from_world: [[f32; 4]; 4],
    /// xyz: unit direction to the viewer; w: shading amount.
    pub eye_dir: [f32; 4],
    /// Colour of texels without data.
    pub empty: [f32; 4],
}

/// Orbit camera around the figure.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Orbit {
    /// Azimuth, radians.
    pub yaw: f32,
    /// Elevation, radians.
    pub pitch: f32,
    /// Distance from the target, metres.
    pub distance: f32,
    /// Point orbited.
    pub target: Vec3,
}

impl Orbit {
    /// Unit direction from the target towards the camera.
    #[must_use]
    pub fn back(&self) -> Vec3 {
        Vec3::new(
            self.yaw.sin() * self.pitch.cos(),
            self.pitch.sin(),
            self.yaw.cos() * self.pitch.cos(),
        )
    }

    /// Where the camera is.
    #[must_use]
    pub fn eye(&self) -> Vec3 {
        self.target + self.back() * self.distance
    }

    /// The camera for a view of `width`×`height` pixels.
    #[must_use]
    pub fn camera(&self, width: u32, height: u32) -> Option<Camera> {
        Camera::look_at(
            "orbit",
            width.max(1),
            height.max(1),
            40f32.to_radians(),
            self.eye(),
            self.target,
        )
        .ok()
    }
}

/// Expands a frame's mesh into a triangle list with smooth normals.
#[must_use]
pub fn vertices(topo: &Topology, positions: &[Vec3]) -> Vec<Vertex> {
    let normals = vertex_normals(positions, &topo.tris);
    topo.tris
        .iter()
        .zip(&topo.tri_uvs)
        .flat_map(|(t, tu)| (0..3).map(move |k| (t[k] as usize, tu[k] as usize)))
        .map(|(v, u)| Vertex {
            position: positions.get(v).copied().unwrap_or(Vec3::ZERO).to_array(),
            uv: topo.uvs.get(u).map_or([0.0; 2], |t| t.to_array()),
            normal: normals.get(v).copied().unwrap_or(Vec3::ZERO).to_array(),
        })
        .collect()
}

/// One frame as the player draws it: its λ layers and its mesh.
#[derive(Debug)]
pub struct PlayedFrame {
    /// The frame.
    pub frame: usize,
    /// Its layers (sRGB colour, camera map in alpha).
    pub stack: LayerStack,
    /// The sequence's topology.
    pub topology: Arc<Topology>,
    /// The frame's vertex positions.
    pub positions: Vec<Vec3>,
}

/// How the *As played* view is drawn this frame.
#[derive(Debug, Clone)]
pub struct PlayedView {
    /// The viewer.
    pub viewer: Camera,
    /// The capture cameras, in camera-map order.
    pub cameras: Arc<Vec<Camera>>,
    /// k, γ, λ and the blend rule, as the package's manifest holds them.
    pub params: RenderParams,
}

/// What the UI hands the GPU side between frames, and what the GPU side
/// reports back.
#[derive(Default)]
pub struct Pending {
    /// New geometry (frame changed).
    pub vertices: Option<Arc<Vec<Vertex>>>,
    /// A whole new overlay (frame or size changed).
    pub overlay: Option<Arc<RgbaImage>>,
    /// Changed texel rectangles of the overlay, with their RGBA bytes.
    pub patches: Vec<(Rect, Vec<u8>)>,
    /// A new frame for the *As played* view.
    pub played: Option<Arc<PlayedFrame>>,
    /// Why the player's renderer refused the last frame or view (set by
    /// the GPU side, cleared when it draws one).
    pub played_error: Option<String>,
}

/// Shared between the app and the paint callbacks.
pub type SharedPending = Arc<Mutex<Pending>>;

struct Offscreen {
    size: [u32; 2],
    color: wgpu::Texture,
    color_view: wgpu::TextureView,
    /// The multisampled colour the pass draws into and resolves into
    /// `color` (none at one sample).
    msaa_view: Option<wgpu::TextureView>,
    depth_view: wgpu::TextureView,
    blit_group: wgpu::BindGroup,
}

/// GPU resources, built once and kept in `callback_resources`.
pub struct MeshResources {
    pipeline: wgpu::RenderPipeline,
    blit: wgpu::RenderPipeline,
    mesh_layout: wgpu::BindGroupLayout,
    blit_layout: wgpu::BindGroupLayout,
    uniforms: wgpu::Buffer,
    sampler: wgpu::Sampler,
    texture: Option<(wgpu::Texture, [u32; 2])>,
    mesh_group: Option<wgpu::BindGroup>,
    vertex_buffer: Option<(wgpu::Buffer, u32)>,
    offscreen: Option<Offscreen>,
    samples: u32,
    /// `fs_over_background` of `shaders/blit.wgsl`.
    over: wgpu::RenderPipeline,
    played: Option<Played>,
}

/// The player's renderer with a frame sent, and the target it draws into.
struct Played {
    pass: LayeredPass,
    /// Side of the layers the pass holds.
    size: u32,
    frame: usize,
    /// Sized as the offscreen target; sampled through an sRGB view.
    target: Option<(wgpu::Texture, wgpu::TextureView, wgpu::BindGroup)>,
}

const COLOR_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8Unorm;
const DEPTH_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;
/// Samples per pixel the 3D view draws with on `adapter`: the player's
/// [`fvv_player::layered::MSAA_SAMPLES`] where the studio's colour and
/// depth formats and the player's support them, else 1.
#[must_use]
pub fn msaa_samples(adapter: &wgpu::Adapter) -> u32 {
    if fvv_player::layered::msaa_supported_for(adapter, COLOR_FORMAT, DEPTH_FORMAT)
        && fvv_player::layered::msaa_supported(adapter)
    {
        fvv_player::layered::MSAA_SAMPLES
    } else {
        1
    }
}

/// Background of the 3D view.
pub const CLEAR: wgpu::Color = wgpu::Color {
    r: 0.12,
    g: 0.12,
    b: 0.13,
    a: 1.0,
};

impl MeshResources {
    /// Builds the pipelines for egui's output format, drawing the mesh
    /// with `samples` per pixel (1, or what [`msaa_samples`] says the
    /// adapter supports).
    #[must_use]
    pub fn new(device: &wgpu::Device, target_format: wgpu::TextureFormat, samples: u32) -> Self {
        let samples = samples.max(1);
        let mesh_module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("studio_mesh"),
            source: wgpu::ShaderSource::Wgsl(
                include_str!("../../../shaders/studio_mesh.wgsl").into(),
            ),
        });
        let blit_module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("blit"),
            source: wgpu::ShaderSource::Wgsl(include_str!("../../../shaders/blit.wgsl").into()),
        });
        let tex_entry = |binding| wgpu::BindGroupLayoutEntry {
            binding,
            visibility: wgpu::ShaderStages::FRAGMENT,
            ty: wgpu::BindingType::Texture {
                multisampled: false,
                sample_type: wgpu::TextureSampleType::Float { filterable: true },
                view_dimension: wgpu::TextureViewDimension::D2,
            },
            count: None,
        };
        let sampler_entry = |binding| wgpu::BindGroupLayoutEntry {
            binding,
            visibility: wgpu::ShaderStages::FRAGMENT,
            ty: wgpu::BindingType::Sampler(wgpu::SamplerBindingType::Filtering),
            count: None,
        };
        let mesh_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("studio_mesh"),
            entries: &[
                wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: wgpu::ShaderStages::VERTEX | wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Uniform,
                        has_dynamic_offset: false,
                        min_binding_size: None,
                    },
                    count: None,
                },
                tex_entry(1),
                sampler_entry(2),
            ],
        });
        let blit_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("blit"),
            entries: &[tex_entry(0), sampler_entry(1)],
        });
        let layout = |l: &wgpu::BindGroupLayout| {
            device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                label: None,
                bind_group_layouts: &[Some(l)],
                immediate_size: 0,
            })
        };
        let mesh_pl = layout(&mesh_layout);
        let blit_pl = layout(&blit_layout);
        let pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("studio_mesh"),
            layout: Some(&mesh_pl),
            vertex: wgpu::VertexState {
                module: &mesh_module,
                entry_point: Some("vs_main"),
                compilation_options: wgpu::PipelineCompilationOptions::default(),
                buffers: &[Some(wgpu::VertexBufferLayout {
                    array_stride: std::mem::size_of::<Vertex>() as u64,
                    step_mode: wgpu::VertexStepMode::Vertex,
                    attributes: &wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x2, 2 => Float32x3],
                })],
            },
            primitive: wgpu::PrimitiveState::default(),
            depth_stencil: Some(wgpu::DepthStencilState {
                format: DEPTH_FORMAT,
                depth_write_enabled: Some(true),
                depth_compare: Some(wgpu::CompareFunction::Less),
                stencil: wgpu::StencilState::default(),
                bias: wgpu::DepthBiasState::default(),
            }),
            multisample: wgpu::MultisampleState {
                count: samples,
                ..Default::default()
            },
            fragment: Some(wgpu::FragmentState {
                module: &mesh_module,
                entry_point: Some("fs_main"),
                compilation_options: wgpu::PipelineCompilationOptions::default(),
                targets: &[Some(wgpu::ColorTargetState {
                    format: COLOR_FORMAT,
                    blend: None,
                    write_mask: wgpu::ColorWrites::ALL,
                })],
            }),
            multiview_mask: None,
            cache: None,
        });
        // A fullscreen triangle of `blit.wgsl` through `entry` into `format`.
        let fullscreen = |label, entry, format| {
            device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                label: Some(label),
                layout: Some(&blit_pl),
                vertex: wgpu::VertexState {
                    module: &blit_module,
                    entry_point: Some("vs_main"),
                    compilation_options: wgpu::PipelineCompilationOptions::default(),
                    buffers: &[],
                },
                primitive: wgpu::PrimitiveState::default(),
                depth_stencil: None,
                multisample: wgpu::MultisampleState::default(),
                fragment: Some(wgpu::FragmentState {
                    module: &blit_module,
                    entry_point: Some(entry),
                    compilation_options: wgpu::PipelineCompilationOptions::default(),
                    targets: &[Some(wgpu::ColorTargetState {
                        format,
                        blend: None,
                        write_mask: wgpu::ColorWrites::ALL,
                    })],
                }),
                multiview_mask: None,
                cache: None,
            })
        };
        let blit = fullscreen("blit", "fs_main", target_format);
        let over = fullscreen("played_over_background", "fs_over_background", COLOR_FORMAT);
        let uniforms = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("studio_mesh_uniforms"),
            size: std::mem::size_of::<Uniforms>() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let sampler = device.create_sampler(&wgpu::SamplerDescriptor {
            label: Some("studio_linear"),
            mag_filter: wgpu::FilterMode::Linear,
            min_filter: wgpu::FilterMode::Linear,
            ..Default::default()
        });
        Self {
            pipeline,
            blit,
            mesh_layout,
            blit_layout,
            uniforms,
            sampler,
            texture: None,
            mesh_group: None,
            vertex_buffer: None,
            offscreen: None,
            samples,
            over,
            played: None,
        }
    }

    /// Samples per pixel of the mesh pass.
    #[must_use]
    pub fn samples(&self) -> u32 {
        self.samples
    }

    /// The frame the *As played* view has layers of.
    #[must_use]
    pub fn played_frame(&self) -> Option<usize> {
        self.played.as_ref().map(|p| p.frame)
    }

    /// Uploads what is pending and draws into the offscreen target: the
    /// player's view of the sent layers when `played` is given and a frame
    /// has been sent, else the textured mesh.
    #[allow(
        clippy::too_many_arguments,
        reason = "the device, the frame's commands, what changed and the view"
    )]
    pub fn draw(
        &mut self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        encoder: &mut wgpu::CommandEncoder,
        pending: &mut Pending,
        uniforms: &Uniforms,
        size: [u32; 2],
        played: Option<&PlayedView>,
    ) {
        self.upload(device, queue, pending);
        self.ensure_offscreen(device, size);
        queue.write_buffer(&self.uniforms, 0, bytemuck::bytes_of(uniforms));
        if let Some(view) = played
            && self.played.is_some()
        {
            match self.draw_played(device, queue, encoder, view) {
                Ok(()) => {
                    pending.played_error = None;
                    return;
                }
                // The mesh is drawn instead, and the UI says why.
                Err(e) => pending.played_error = Some(e.to_string()),
            }
        }
        let Some(off) = &self.offscreen else {
            return;
        };
        let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
            label: Some("studio_mesh"),
            color_attachments: &[Some(match &off.msaa_view {
                Some(msaa) => wgpu::RenderPassColorAttachment {
                    view: msaa,
                    resolve_target: Some(&off.color_view),
                    ops: wgpu::Operations {
                        load: wgpu::LoadOp::Clear(CLEAR),
                        // Only the resolved colour is read.
                        store: wgpu::StoreOp::Discard,
                    },
                    depth_slice: None,
                },
                None => wgpu::RenderPassColorAttachment {
                    view: &off.color_view,
                    resolve_target: None,
                    ops: wgpu::Operations {
                        load: wgpu::LoadOp::Clear(CLEAR),
                        store: wgpu::StoreOp::Store,
                    },
                    depth_slice: None,
                },
            })],
            depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                view: &off.depth_view,
                depth_ops: Some(wgpu::Operations {
                    load: wgpu::LoadOp::Clear(1.0),
                    store: wgpu::StoreOp::Discard,
                }),
                stencil_ops: None,
            }),
            occlusion_query_set: None,
            timestamp_writes: None,
            multiview_mask: None,
        });
        if let (Some(group), Some((vb, n))) = (&self.mesh_group, &self.vertex_buffer) {
            pass.set_pipeline(&self.pipeline);
            pass.set_bind_group(0, group, &[]);
            pass.set_vertex_buffer(0, vb.slice(..));
            pass.draw(0..*n, 0..1);
        }
    }

    /// Sends a frame's layers and mesh to the player's renderer, made for
    /// their size the first time and when it changes.
    fn set_played(
        &mut self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        f: &PlayedFrame,
    ) -> Result<(), LayeredPassError> {
        let size = f.stack.size;
        let mut p = match self.played.take().filter(|p| p.size == size) {
            Some(p) => p,
            None => {
                let mut pass = LayeredPass::new(device, size)?;
                pass.set_samples(self.samples)?;
                Played {
                    pass,
                    size,
                    frame: f.frame,
                    target: None,
                }
            }
        };
        p.pass.set_layers(queue, &f.stack)?;
        p.pass.set_mesh(queue, &f.topology, &f.positions)?;
        p.frame = f.frame;
        self.played = Some(p);
        Ok(())
    }

    /// The player's view into its own target, then laid over the
    /// background into the offscreen target.
    fn draw_played(
        &mut self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        encoder: &mut wgpu::CommandEncoder,
        view: &PlayedView,
    ) -> Result<(), LayeredPassError> {
        let (Some(off), Some(p)) = (&self.offscreen, &mut self.played) else {
            return Ok(());
        };
        if p.target
            .as_ref()
            .is_none_or(|(t, ..)| [t.width(), t.height()] != off.size)
        {
            let texture = texture_2d(
                device,
                "played_view",
                off.size,
                LAYERED_TARGET_FORMAT,
                wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::TEXTURE_BINDING,
                1,
            );
            let tv = texture.create_view(&wgpu::TextureViewDescriptor::default());
            let group = blit_group(device, &self.blit_layout, &self.sampler, &tv);
            p.target = Some((texture, tv, group));
        }
        let Some((_, target, group)) = &p.target else {
            return Ok(());
        };
        p.pass.encode(
            queue,
            encoder,
            &view.viewer,
            &view.cameras,
            &view.params,
            target,
        )?;
        let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
            label: Some("played_over_background"),
            color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                view: &off.color_view,
                resolve_target: None,
                ops: wgpu::Operations {
                    load: wgpu::LoadOp::Clear(CLEAR),
                    store: wgpu::StoreOp::Store,
                },
                depth_slice: None,
            })],
            depth_stencil_attachment: None,
            occlusion_query_set: None,
            timestamp_writes: None,
            multiview_mask: None,
        });
        pass.set_pipeline(&self.over);
        pass.set_bind_group(0, group, &[]);
        pass.draw(0..3, 0..1);
        Ok(())
    }

    /// Reads the offscreen target back (for tests comparing with the CPU reference).
    pub fn read_back(&self, device: &wgpu::Device, queue: &wgpu::Queue) -> Option<RgbaImage> {
        let off = self.offscreen.as_ref()?;
        let [w, h] = off.size;
        // Rows of a texture-to-buffer copy are padded to 256 bytes.
        let row = (w * 4).div_ceil(256) * 256;
        let buffer = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("studio_read_back"),
            size: u64::from(row * h),
            usage: wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::MAP_READ,
            mapped_at_creation: false,
        });
        let mut enc =
            device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None });
        enc.copy_texture_to_buffer(
            wgpu::TexelCopyTextureInfo {
                texture: &off.color,
                mip_level: 0,
                origin: wgpu::Origin3d::ZERO,
                aspect: wgpu::TextureAspect::All,
            },
            wgpu::TexelCopyBufferInfo {
                buffer: &buffer,
                layout: wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(row),
                    rows_per_image: Some(h),
                },
            },
            wgpu::Extent3d {
                width: w,
                height: h,
                depth_or_array_layers: 1,
            },
        );
        queue.submit([enc.finish()]);
        buffer.slice(..).map_async(wgpu::MapMode::Read, |_| {});
        device.poll(wgpu::PollType::wait_indefinitely()).ok()?;
        let view = buffer.slice(..).get_mapped_range().ok()?;
        let mut out = Vec::with_capacity((w * h * 4) as usize);
        for y in 0..h {
            let start = (y * row) as usize;
            out.extend_from_slice(&view[start..start + (w * 4) as usize]);
        }
        RgbaImage::from_raw(w, h, out)
    }

    fn upload(&mut self, device: &wgpu::Device, queue: &wgpu::Queue, pending: &mut Pending) {
        if let Some(f) = pending.played.take() {
            pending.played_error = self
                .set_played(device, queue, &f)
                .err()
                .map(|e| e.to_string());
            if pending.played_error.is_some() {
                self.played = None;
            }
        }
        if let Some(v) = pending.vertices.take() {
            let buffer = device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("studio_mesh_vertices"),
                size: (v.len().max(1) * std::mem::size_of::<Vertex>()) as u64,
                usage: wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            });
            queue.write_buffer(&buffer, 0, bytemuck::cast_slice(&v));
            self.vertex_buffer = Some((buffer, v.len() as u32));
        }
        if let Some(img) = pending.overlay.take() {
            let size = [img.width(), img.height()];
            if self.texture.as_ref().is_none_or(|t| t.1 != size) {
                let texture = texture_2d(
                    device,
                    "studio_overlay",
                    size,
                    COLOR_FORMAT,
                    wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
                    1,
                );
                let view = texture.create_view(&wgpu::TextureViewDescriptor::default());
                self.mesh_group = Some(device.create_bind_group(&wgpu::BindGroupDescriptor {
                    label: Some("studio_mesh"),
                    layout: &self.mesh_layout,
                    entries: &[
                        wgpu::BindGroupEntry {
                            binding: 0,
                            resource: self.uniforms.as_entire_binding(),
                        },
                        wgpu::BindGroupEntry {
                            binding: 1,
                            resource: wgpu::BindingResource::TextureView(&view),
                        },
                        wgpu::BindGroupEntry {
                            binding: 2,
                            resource: wgpu::BindingResource::Sampler(&self.sampler),
                        },
                    ],
                }));
                self.texture = Some((texture, size));
            }
            pending.patches.clear();
            self.write_rect(queue, Rect::full(size[0], size[1]), img.as_raw());
        }
        for (rect, bytes) in std::mem::take(&mut pending.patches) {
            self.write_rect(queue, rect, &bytes);
        }
    }

    fn write_rect(&self, queue: &wgpu::Queue, rect: Rect, bytes: &[u8]) {
        let Some((texture, size)) = &self.texture else {
            return;
        };
        if rect.is_empty()
            || rect.x1 > size[0]
            || rect.y1 > size[1]
            || bytes.len() != (rect.width() * rect.height() * 4) as usize
        {
            return;
        }
        queue.write_texture(
            wgpu::TexelCopyTextureInfo {
                texture,
                mip_level: 0,
                origin: wgpu::Origin3d {
                    x: rect.x0,
                    y: rect.y0,
                    z: 0,
                },
                aspect: wgpu::TextureAspect::All,
            },
            bytes,
            wgpu::TexelCopyBufferLayout {
                offset: 0,
                bytes_per_row: Some(4 * rect.width()),
                rows_per_image: Some(rect.height()),
            },
            wgpu::Extent3d {
                width: rect.width(),
                height: rect.height(),
                depth_or_array_layers: 1,
            },
        );
    }

    fn ensure_offscreen(&mut self, device: &wgpu::Device, size: [u32; 2]) {
        if self.offscreen.as_ref().is_some_and(|o| o.size == size) {
            return;
        }
        let make = |format, usage, samples| {
            texture_2d(device, "studio_offscreen", size, format, usage, samples)
        };
        let color = make(
            COLOR_FORMAT,
            wgpu::TextureUsages::RENDER_ATTACHMENT
                | wgpu::TextureUsages::TEXTURE_BINDING
                | wgpu::TextureUsages::COPY_SRC,
            1,
        );
        let color_view = color.create_view(&wgpu::TextureViewDescriptor::default());
        let msaa_view = (self.samples > 1).then(|| {
            make(
                COLOR_FORMAT,
                wgpu::TextureUsages::RENDER_ATTACHMENT,
                self.samples,
            )
            .create_view(&wgpu::TextureViewDescriptor::default())
        });
        let depth_view = make(
            DEPTH_FORMAT,
            wgpu::TextureUsages::RENDER_ATTACHMENT,
            self.samples,
        )
        .create_view(&wgpu::TextureViewDescriptor::default());
        let blit_group = blit_group(device, &self.blit_layout, &self.sampler, &color_view);
        self.offscreen = Some(Offscreen {
            size,
            color,
            color_view,
            msaa_view,
            depth_view,
            blit_group,
        });
    }
}

/// What `blit.wgsl` reads: `view` and the view's sampler.
fn blit_group(
    device: &wgpu::Device,
    layout: &wgpu::BindGroupLayout,
    sampler: &wgpu::Sampler,
    view: &wgpu::TextureView,
) -> wgpu::BindGroup {
    device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: Some("blit"),
        layout,
        entries: &[
            wgpu::BindGroupEntry {
                binding: 0,
                resource: wgpu::BindingResource::TextureView(view),
            },
            wgpu::BindGroupEntry {
                binding: 1,
                resource: wgpu::BindingResource::Sampler(sampler),
            },
        ],
    })
}

fn texture_2d(
    device: &wgpu::Device,
    label: &str,
    size: [u32; 2],
    format: wgpu::TextureFormat,
    usage: wgpu::TextureUsages,
    samples: u32,
) -> wgpu::Texture {
    device.create_texture(&wgpu::TextureDescriptor {
        label: Some(label),
        size: wgpu::Extent3d {
            width: size[0],
            height: size[1],
            depth_or_array_layers: 1,
        },
        mip_level_count: 1,
        sample_count: samples,
        dimension: wgpu::TextureDimension::D2,
        format,
        usage,
        view_formats: &[],
    })
}

/// One frame's draw of the 3D view.
pub struct MeshCallback {
    /// Uniforms for this frame.
    pub uniforms: Uniforms,
    /// Target size in physical pixels.
    pub size: [u32; 2],
    /// Geometry and texels changed since the last draw.
    pub pending: SharedPending,
    /// Draw with the player's renderer (the *As played* mode).
    pub played: Option<PlayedView>,
}

impl egui_wgpu::CallbackTrait for MeshCallback {
    fn prepare(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        _screen: &egui_wgpu::ScreenDescriptor,
        encoder: &mut wgpu::CommandEncoder,
        resources: &mut egui_wgpu::CallbackResources,
    ) -> Vec<wgpu::CommandBuffer> {
        if let Some(res) = resources.get_mut::<MeshResources>()
            && let Ok(mut p) = self.pending.lock()
        {
            res.draw(
                device,
                queue,
                encoder,
                &mut p,
                &self.uniforms,
                self.size,
                self.played.as_ref(),
            );
        }
        Vec::new()
    }

    fn paint(
        &self,
        _info: egui::PaintCallbackInfo,
        pass: &mut wgpu::RenderPass<'static>,
        resources: &egui_wgpu::CallbackResources,
    ) {
        let Some(res) = resources.get::<MeshResources>() else {
            return;
        };
        let Some(off) = &res.offscreen else {
            return;
        };
        pass.set_pipeline(&res.blit);
        pass.set_bind_group(0, &off.blit_group, &[]);
        pass.draw(0..3, 0..1);
    }
}

/// Uniforms for a camera.
#[must_use]
pub fn uniforms_for(cam: &Camera, target: Vec3) -> Uniforms {
    let m: Mat4 = cam.clip_from_world(0.05, 50.0);
    let eye = (cam.centre() - target).normalize_or_zero();
    Uniforms {
        clip_from_world: m.to_cols_array_2d(),
        eye_dir: [eye.x, eye.y, eye.z, 0.6],
        empty: [0.35, 0.35, 0.38, 1.0],
    }
}
