//! Capture scenes in the `fvv-scene` format, version 1
//! (`SCENE_FORMAT.md`): `scene.json`, one OBJ per frame, one image per
//! camera per frame, optional label maps and relit held-out images.
//!
//! [`Scene::open`] reads `scene.json` and frame 0's mesh (for the topology);
//! everything else is loaded per frame on request, so a sequence of any
//! length costs the memory of one frame. Every error names the file.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use glam::{Mat4, Vec3, Vec4};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::camera::{Camera, CameraError};
use crate::labels::{LabelError, LabelMap, read_label_png};
use crate::mesh::{MeshError, Topology, parse_obj};
use crate::texture::LinearImage;

/// The format name in `scene.json`.
pub const FORMAT: &str = "fvv-scene";
/// The newest format version this reader understands.
pub const VERSION: u32 = 1;

/// Why a scene or one of its files could not be used.
#[derive(Debug, Error)]
pub enum SceneError {
    /// A file is missing or unreadable.
    #[error("{path}: {cause}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        cause: std::io::Error,
    },
    /// `scene.json` is not valid JSON or lacks required fields.
    #[error("{path}: {cause}")]
    Json {
        /// The file.
        path: PathBuf,
        /// The parser's message, with line and column.
        cause: serde_json::Error,
    },
    /// `scene.json` parsed but its content is inconsistent.
    #[error("{path}: {message}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A camera's intrinsics or pose are unusable.
    #[error("{path}: camera `{name}`: {cause}")]
    Camera {
        /// The file.
        path: PathBuf,
        /// The camera's name.
        name: String,
        /// The cause.
        cause: CameraError,
    },
    /// A mesh file is malformed or its topology differs from frame 0.
    #[error("{path}: {cause}")]
    Mesh {
        /// The file.
        path: PathBuf,
        /// The cause.
        cause: MeshError,
    },
    /// An image is unreadable or has the wrong size.
    #[error("{path}: {message}")]
    Image {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A label map is unreadable.
    #[error(transparent)]
    Labels(#[from] LabelError),
    /// A frame index past the end of the sequence.
    #[error("frame {frame} out of range: the scene has {frames} frames")]
    FrameOutOfRange {
        /// The frame asked for.
        frame: usize,
        /// Frames in the scene.
        frames: usize,
    },
}

/// One camera as written in `scene.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraDesc {
    /// Unique name, used in the image path template.
    pub name: String,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Focal length x in pixels.
    pub fx: f64,
    /// Focal length y in pixels.
    pub fy: f64,
    /// Principal point x.
    pub cx: f64,
    /// Principal point y.
    pub cy: f64,
    /// Row-major 4x4 pose, OpenGL convention.
    pub camera_to_world: [[f64; 4]; 4],
}

impl CameraDesc {
    /// Describes a [`Camera`].
    #[must_use]
    pub fn from_camera(c: &Camera) -> Self {
        let m = c.camera_to_world();
        let rows = [0, 1, 2, 3].map(|r| m.row(r).to_array().map(f64::from));
        Self {
            name: c.name.clone(),
            width: c.width,
            height: c.height,
            fx: c.fx.into(),
            fy: c.fy.into(),
            cx: c.cx.into(),
            cy: c.cy.into(),
            camera_to_world: rows,
        }
    }

    /// Validates and converts to a [`Camera`].
    pub fn to_camera(&self) -> Result<Camera, CameraError> {
        let r = self
            .camera_to_world
            .map(|row| Vec4::from_array(row.map(|v| v as f32)));
        let m = Mat4::from_cols(r[0], r[1], r[2], r[3]).transpose();
        Camera::new(
            self.name.clone(),
            self.width,
            self.height,
            self.fx as f32,
            self.fy as f32,
            self.cx as f32,
            self.cy as f32,
            m,
        )
    }
}

/// A material id and name.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MaterialDesc {
    /// Label value in the label maps (1..=255).
    pub id: u8,
    /// Human-readable name.
    pub name: String,
}

/// A directional light. Version 1 defines the direction only; `strength`
/// and `ambient` are the optional extra fields the format allows, read when
/// a scene gives them (the built-in sample does) and estimated otherwise.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LightDesc {
    /// Unit vector from the scene towards the light.
    pub direction_to_light: [f64; 3],
    /// Diffuse strength `i_d` of Eq. 2: the radiance of a white surface
    /// facing the light, without the ambient term.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub strength: Option<f64>,
    /// Ambient strength `i_a` of Eq. 2 that goes with this light.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ambient: Option<f64>,
}

impl LightDesc {
    /// The unit direction towards the light (zero if the file's is zero).
    #[must_use]
    pub fn direction(&self) -> Vec3 {
        Vec3::from_array(self.direction_to_light.map(|v| v as f32)).normalize_or_zero()
    }
}

/// The lights a capture was taken under.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Lights {
    /// The light of the capture images.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub capture: Option<LightDesc>,
    /// The light of the `image_relit` images.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub novel: Option<LightDesc>,
}

/// `scene.json`, field for field.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneFile {
    /// Always `"fvv-scene"`.
    pub format: String,
    /// Format version (1).
    pub version: u32,
    /// Frames per second.
    pub fps: f64,
    /// Number of frames.
    pub frames: usize,
    /// Mesh path template.
    pub mesh: String,
    /// Image path template.
    pub image: String,
    /// Ground-truth label map path template.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub labels_uv: Option<String>,
    /// Relit held-out image path template.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub image_relit: Option<String>,
    /// Cameras whose images may texture the layers.
    pub capture_cameras: Vec<String>,
    /// Every camera, capture and held out.
    pub cameras: Vec<CameraDesc>,
    /// Material names by id.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub materials: Vec<MaterialDesc>,
    /// Capture and novel lights.
    #[serde(default)]
    pub lights: Lights,
}

/// Why a path template cannot be expanded.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum TemplateError {
    /// A `{` without its `}`.
    #[error("unclosed `{{` in template `{0}`")]
    Unclosed(String),
    /// `{camera}` in a template of a per-frame file.
    #[error("`{{camera}}` is not allowed in `{0}`")]
    CameraNotAllowed(String),
    /// `{frame:0N}` with an N that is no number.
    #[error("bad padding `{key}` in template `{template}`")]
    BadPadding {
        /// The placeholder.
        key: String,
        /// The template.
        template: String,
    },
    /// A placeholder other than `frame`, `frame:0N` and `camera`.
    #[error("unknown placeholder `{{{key}}}` in template `{template}`")]
    Unknown {
        /// The placeholder.
        key: String,
        /// The template.
        template: String,
    },
}

/// Expands `{frame:0N}`, `{frame}` and `{camera}` in a path template.
pub fn expand_template(
    template: &str,
    frame: usize,
    camera: Option<&str>,
) -> Result<String, TemplateError> {
    let mut out = String::with_capacity(template.len() + 8);
    let mut rest = template;
    while let Some(start) = rest.find('{') {
        out.push_str(&rest[..start]);
        let Some(len) = rest[start..].find('}') else {
            return Err(TemplateError::Unclosed(template.into()));
        };
        let key = &rest[start + 1..start + len];
        match key {
            "camera" => match camera {
                Some(c) => out.push_str(c),
                None => return Err(TemplateError::CameraNotAllowed(template.into())),
            },
            "frame" => out.push_str(&frame.to_string()),
            k if k.starts_with("frame:0") => {
                let width: usize =
                    k["frame:0".len()..]
                        .parse()
                        .map_err(|_| TemplateError::BadPadding {
                            key: k.into(),
                            template: template.into(),
                        })?;
                out.push_str(&format!("{frame:0width$}"));
            }
            k => {
                return Err(TemplateError::Unknown {
                    key: k.into(),
                    template: template.into(),
                });
            }
        }
        rest = &rest[start + len + 1..];
    }
    out.push_str(rest);
    Ok(out)
}

/// An opened capture scene.
#[derive(Debug, Clone)]
pub struct Scene {
    /// Folder holding `scene.json`; templates are relative to it.
    pub root: PathBuf,
    /// The parsed `scene.json`.
    pub file: SceneFile,
    /// Every camera, in `scene.json` order.
    pub cameras: Vec<Camera>,
    /// Indices into `cameras` of the capture cameras, in `capture_cameras` order.
    pub capture: Vec<usize>,
    /// Indices into `cameras` of the held-out cameras.
    pub heldout: Vec<usize>,
    /// Faces and texture coordinates shared by every frame (from frame 0).
    pub topology: Arc<Topology>,
}

fn read_file(path: &Path) -> Result<Vec<u8>, SceneError> {
    std::fs::read(path).map_err(|cause| SceneError::Io {
        path: path.to_path_buf(),
        cause,
    })
}

impl Scene {
    /// Opens a scene from its folder or its `scene.json`.
    pub fn open(path: &Path) -> Result<Self, SceneError> {
        // A folder, or anything not named *.json, means the scene.json inside it.
        let is_json = path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("json"));
        let json = if path.is_dir() || !is_json {
            path.join("scene.json")
        } else {
            path.to_path_buf()
        };
        let root = json.parent().map(Path::to_path_buf).unwrap_or_default();
        let bytes = read_file(&json)?;
        let invalid = |message: String| SceneError::Invalid {
            path: json.clone(),
            message,
        };
        // Check the header before the body, so a newer file says so instead
        // of failing on a field this version does not know.
        #[derive(Deserialize)]
        struct Header {
            format: Option<String>,
            version: Option<u32>,
        }
        let header: Header = serde_json::from_slice(&bytes).map_err(|cause| SceneError::Json {
            path: json.clone(),
            cause,
        })?;
        if header.format.as_deref() != Some(FORMAT) {
            return Err(invalid(format!(
                "`format` is {:?}, expected \"{FORMAT}\"",
                header.format.unwrap_or_default()
            )));
        }
        match header.version {
            Some(VERSION) => {}
            Some(v) => {
                return Err(invalid(format!(
                    "format version {v} is not supported (this build reads version {VERSION})"
                )));
            }
            None => return Err(invalid("missing `version`".into())),
        }
        let file: SceneFile = serde_json::from_slice(&bytes).map_err(|cause| SceneError::Json {
            path: json.clone(),
            cause,
        })?;
        if file.frames == 0 {
            return Err(invalid("`frames` is 0".into()));
        }
        for (what, t) in [
            ("mesh", Some(&file.mesh)),
            ("labels_uv", file.labels_uv.as_ref()),
        ] {
            if let Some(t) = t {
                expand_template(t, 0, None).map_err(|m| invalid(format!("`{what}`: {m}")))?;
            }
        }
        for (what, t) in [
            ("image", Some(&file.image)),
            ("image_relit", file.image_relit.as_ref()),
        ] {
            if let Some(t) = t {
                expand_template(t, 0, Some("c")).map_err(|m| invalid(format!("`{what}`: {m}")))?;
                if !t.contains("{camera}") {
                    return Err(invalid(format!(
                        "`{what}` template `{t}` lacks `{{camera}}`"
                    )));
                }
            }
        }
        let mut cameras = Vec::with_capacity(file.cameras.len());
        for d in &file.cameras {
            if cameras.iter().any(|c: &Camera| c.name == d.name) {
                return Err(invalid(format!("camera `{}` is listed twice", d.name)));
            }
            cameras.push(d.to_camera().map_err(|cause| SceneError::Camera {
                path: json.clone(),
                name: d.name.clone(),
                cause,
            })?);
        }
        let mut capture = Vec::with_capacity(file.capture_cameras.len());
        for name in &file.capture_cameras {
            let Some(i) = cameras.iter().position(|c| &c.name == name) else {
                return Err(invalid(format!(
                    "capture camera `{name}` is not in `cameras`"
                )));
            };
            if capture.contains(&i) {
                return Err(invalid(format!("capture camera `{name}` is listed twice")));
            }
            capture.push(i);
        }
        if capture.is_empty() {
            return Err(invalid("`capture_cameras` is empty".into()));
        }
        if capture.len() > 254 {
            return Err(invalid(
                "more than 254 capture cameras do not fit a camera map".into(),
            ));
        }
        let heldout = (0..cameras.len())
            .filter(|i| !capture.contains(i))
            .collect();
        let mut scene = Self {
            root,
            file,
            cameras,
            capture,
            heldout,
            topology: Arc::new(Topology {
                vertex_count: 0,
                tris: Vec::new(),
                uvs: Vec::new(),
                tri_uvs: Vec::new(),
            }),
        };
        let mesh_path = scene.mesh_path(0)?;
        let text = read_file(&mesh_path)?;
        let obj = parse_obj(&String::from_utf8_lossy(&text)).map_err(|cause| SceneError::Mesh {
            path: mesh_path,
            cause,
        })?;
        scene.topology = Arc::new(obj.topology);
        Ok(scene)
    }

    /// Number of frames.
    #[must_use]
    pub fn frames(&self) -> usize {
        self.file.frames
    }

    fn check_frame(&self, frame: usize) -> Result<(), SceneError> {
        if frame >= self.frames() {
            return Err(SceneError::FrameOutOfRange {
                frame,
                frames: self.frames(),
            });
        }
        Ok(())
    }

    fn path(
        &self,
        template: &str,
        frame: usize,
        camera: Option<&str>,
    ) -> Result<PathBuf, SceneError> {
        self.check_frame(frame)?;
        let rel = expand_template(template, frame, camera).map_err(|e| SceneError::Invalid {
            path: self.root.join("scene.json"),
            message: e.to_string(),
        })?;
        Ok(self.root.join(rel))
    }

    /// Path of a frame's mesh.
    pub fn mesh_path(&self, frame: usize) -> Result<PathBuf, SceneError> {
        self.path(&self.file.mesh, frame, None)
    }

    /// Path of camera `cam`'s image (index into `cameras`) at `frame`.
    pub fn image_path(&self, cam: usize, frame: usize) -> Result<PathBuf, SceneError> {
        self.path(&self.file.image, frame, Some(&self.cameras[cam].name))
    }

    /// Loads a frame's vertex positions and checks its topology against frame 0.
    pub fn load_positions(&self, frame: usize) -> Result<Vec<Vec3>, SceneError> {
        let path = self.mesh_path(frame)?;
        let text = read_file(&path)?;
        let obj = parse_obj(&String::from_utf8_lossy(&text)).map_err(|cause| SceneError::Mesh {
            path: path.clone(),
            cause,
        })?;
        self.topology
            .check_same(&obj.topology)
            .map_err(|cause| SceneError::Mesh { path, cause })?;
        Ok(obj.positions)
    }

    fn load_rgba(&self, path: PathBuf, cam: usize) -> Result<LinearImage, SceneError> {
        let bytes = read_file(&path)?;
        let img = image::load_from_memory(&bytes).map_err(|e| SceneError::Image {
            path: path.clone(),
            message: e.to_string(),
        })?;
        let c = &self.cameras[cam];
        if img.width() != c.width || img.height() != c.height {
            return Err(SceneError::Image {
                path,
                message: format!(
                    "image is {}x{} but camera `{}` is {}x{}",
                    img.width(),
                    img.height(),
                    c.name,
                    c.width,
                    c.height
                ),
            });
        }
        Ok(LinearImage::from_rgba8(&img.to_rgba8()))
    }

    /// Loads camera `cam`'s image at `frame`, checking its size.
    pub fn load_image(&self, cam: usize, frame: usize) -> Result<LinearImage, SceneError> {
        self.load_rgba(self.image_path(cam, frame)?, cam)
    }

    /// Loads the relit image of held-out camera `cam`, if the scene has them.
    pub fn load_relit(&self, cam: usize, frame: usize) -> Result<Option<LinearImage>, SceneError> {
        let Some(t) = self.file.image_relit.clone() else {
            return Ok(None);
        };
        let path = self.path(&t, frame, Some(&self.cameras[cam].name))?;
        self.load_rgba(path, cam).map(Some)
    }

    /// Loads the ground-truth label map of `frame`, if the scene has them.
    pub fn load_labels(&self, frame: usize) -> Result<Option<LabelMap>, SceneError> {
        let Some(t) = self.file.labels_uv.clone() else {
            return Ok(None);
        };
        let path = self.path(&t, frame, None)?;
        Ok(Some(read_label_png(&path)?))
    }

    /// Index into `cameras` of the camera named `name`.
    #[must_use]
    pub fn camera_index(&self, name: &str) -> Option<usize> {
        self.cameras.iter().position(|c| c.name == name)
    }

    /// The capture light's direction, if given.
    #[must_use]
    pub fn capture_light(&self) -> Option<Vec3> {
        self.file.lights.capture.as_ref().map(LightDesc::direction)
    }

    /// The novel light's direction, if given.
    #[must_use]
    pub fn novel_light(&self) -> Option<Vec3> {
        self.file.lights.novel.as_ref().map(LightDesc::direction)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn templates_expand() {
        assert_eq!(
            expand_template("images/{camera}/frame_{frame:04}.png", 7, Some("cap_01")).expect("ok"),
            "images/cap_01/frame_0007.png"
        );
        assert_eq!(
            expand_template("m{frame}.obj", 12, None).expect("ok"),
            "m12.obj"
        );
        assert!(expand_template("m{frames}.obj", 1, None).is_err());
        assert!(expand_template("m{frame.obj", 1, None).is_err());
        assert!(expand_template("{camera}.png", 1, None).is_err());
    }

    #[test]
    fn camera_desc_round_trips() {
        let cam =
            Camera::look_at("a", 64, 48, 0.7, Vec3::new(1.0, 2.0, 3.0), Vec3::ZERO).expect("valid");
        let back = CameraDesc::from_camera(&cam).to_camera().expect("valid");
        assert_eq!(back.name, "a");
        let p = Vec3::new(0.1, 0.2, -0.3);
        let (a, b) = (
            cam.project(p).expect("front"),
            back.project(p).expect("front"),
        );
        assert!((a.0 - b.0).abs() < 1e-3 && (a.1 - b.1).abs() < 1e-3);
    }
}
