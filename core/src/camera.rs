//! Pinhole cameras in the capture format's convention (OpenGL: the camera
//! looks down its local -Z, +Y up in the image, pixel origin top-left).

use glam::{Mat3, Mat4, Vec3, Vec4};
use thiserror::Error;

/// Why a camera description was rejected.
#[derive(Debug, Error, PartialEq)]
pub enum CameraError {
    /// Width or height is zero.
    #[error("image size {width}x{height} must be positive")]
    EmptyImage {
        /// Width in pixels.
        width: u32,
        /// Height in pixels.
        height: u32,
    },
    /// A focal length or principal point is non-finite, or a focal length is not positive.
    #[error(
        "intrinsics must be finite with positive focal lengths (fx {fx}, fy {fy}, cx {cx}, cy {cy})"
    )]
    BadIntrinsics {
        /// Focal length in x (pixels).
        fx: f32,
        /// Focal length in y (pixels).
        fy: f32,
        /// Principal point x.
        cx: f32,
        /// Principal point y.
        cy: f32,
    },
    /// The pose matrix holds NaN or infinity.
    #[error("camera_to_world has non-finite entries")]
    NonFinitePose,
    /// The pose's bottom row is not (0, 0, 0, 1).
    #[error("camera_to_world bottom row must be [0, 0, 0, 1], got {0:?}")]
    NotAffine([f32; 4]),
    /// The pose's 3x3 part is singular or far from a rotation.
    #[error("camera_to_world is not invertible (rotation determinant {0})")]
    Singular(f32),
}

/// Distance in front of the camera below which geometry is clipped (metres).
pub const NEAR_PLANE: f32 = 1e-3;

/// A calibrated pinhole camera.
#[derive(Debug, Clone, PartialEq)]
pub struct Camera {
    /// Name used in paths and reports.
    pub name: String,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Focal length in x, pixels.
    pub fx: f32,
    /// Focal length in y, pixels.
    pub fy: f32,
    /// Principal point x, pixels from the left edge.
    pub cx: f32,
    /// Principal point y, pixels from the top edge.
    pub cy: f32,
    camera_to_world: Mat4,
    world_to_camera: Mat4,
}

impl Camera {
    /// Checks intrinsics and pose and precomputes the inverse pose.
    #[allow(
        clippy::too_many_arguments,
        reason = "mirrors the scene format's fields one to one"
    )]
    pub fn new(
        name: impl Into<String>,
        width: u32,
        height: u32,
        fx: f32,
        fy: f32,
        cx: f32,
        cy: f32,
        camera_to_world: Mat4,
    ) -> Result<Self, CameraError> {
        if width == 0 || height == 0 {
            return Err(CameraError::EmptyImage { width, height });
        }
        let finite = [fx, fy, cx, cy].iter().all(|v| v.is_finite());
        if !finite || fx <= 0.0 || fy <= 0.0 {
            return Err(CameraError::BadIntrinsics { fx, fy, cx, cy });
        }
        if !camera_to_world.is_finite() {
            return Err(CameraError::NonFinitePose);
        }
        let bottom = camera_to_world.row(3);
        if (bottom - Vec4::W).abs().max_element() > 1e-6 {
            return Err(CameraError::NotAffine(bottom.to_array()));
        }
        let det = Mat3::from_mat4(camera_to_world).determinant();
        if !det.is_finite() || det.abs() < 1e-6 {
            return Err(CameraError::Singular(det));
        }
        Ok(Self {
            name: name.into(),
            width,
            height,
            fx,
            fy,
            cx,
            cy,
            camera_to_world,
            world_to_camera: camera_to_world.inverse(),
        })
    }

    /// A camera at `eye` looking at `target` with a vertical field of view
    /// in radians and the principal point at the image centre.
    pub fn look_at(
        name: impl Into<String>,
        width: u32,
        height: u32,
        fov_y: f32,
        eye: Vec3,
        target: Vec3,
    ) -> Result<Self, CameraError> {
        let forward = (target - eye).normalize_or_zero();
        let up_hint = if forward.cross(Vec3::Y).length_squared() < 1e-8 {
            Vec3::Z
        } else {
            Vec3::Y
        };
        let right = forward.cross(up_hint).normalize_or_zero();
        let up = right.cross(forward);
        let pose = Mat4::from_cols(
            right.extend(0.0),
            up.extend(0.0),
            (-forward).extend(0.0),
            eye.extend(1.0),
        );
        let f = 0.5 * height as f32 / (0.5 * fov_y).tan();
        Self::new(
            name,
            width,
            height,
            f,
            f,
            0.5 * width as f32,
            0.5 * height as f32,
            pose,
        )
    }

    /// The same camera with `s` times as many pixels per side (intrinsics
    /// scaled), so pixel (x, y) of this camera covers pixels
    /// (s·x..s·x+s, s·y..s·y+s) of the result: supersampling.
    pub fn scaled(&self, s: u32) -> Result<Self, CameraError> {
        let f = s as f32;
        Self::new(
            self.name.clone(),
            self.width.saturating_mul(s),
            self.height.saturating_mul(s),
            self.fx * f,
            self.fy * f,
            self.cx * f,
            self.cy * f,
            self.camera_to_world,
        )
    }

    /// The camera-to-world pose.
    #[must_use]
    pub fn camera_to_world(&self) -> Mat4 {
        self.camera_to_world
    }

    /// The world-to-camera transform.
    #[must_use]
    pub fn world_to_camera(&self) -> Mat4 {
        self.world_to_camera
    }

    /// Centre of projection in world space.
    #[must_use]
    pub fn centre(&self) -> Vec3 {
        self.camera_to_world.w_axis.truncate()
    }

    /// A world point in camera coordinates.
    #[inline]
    #[must_use]
    pub fn to_camera(&self, p: Vec3) -> Vec3 {
        self.world_to_camera.transform_point3(p)
    }

    /// Pixel position of a camera-space point (no visibility check).
    #[inline]
    #[must_use]
    pub fn camera_to_pixel(&self, pc: Vec3) -> (f32, f32) {
        let inv = 1.0 / -pc.z;
        (
            self.cx + self.fx * pc.x * inv,
            self.cy - self.fy * pc.y * inv,
        )
    }

    /// Pixel coordinates and depth (distance along the view axis) of a world
    /// point, or `None` when it is not in front of the camera.
    #[inline]
    #[must_use]
    pub fn project(&self, p: Vec3) -> Option<(f32, f32, f32)> {
        let pc = self.to_camera(p);
        if pc.z < -NEAR_PLANE {
            let (u, v) = self.camera_to_pixel(pc);
            Some((u, v, -pc.z))
        } else {
            None
        }
    }
}

impl Camera {
    /// World-to-clip matrix for a GPU with clip depth in [0, 1] (wgpu):
    /// the same pinhole as [`Camera::project`], with `near` mapped to depth
    /// 0 and `far` to 1. NDC x runs right, y up; pixel (u, v) has
    /// `ndc = (2u/W − 1, 1 − 2v/H)`.
    #[must_use]
    pub fn clip_from_world(&self, near: f32, far: f32) -> Mat4 {
        let (w, h) = (self.width as f32, self.height as f32);
        let a = far / (near - far);
        let b = near * far / (near - far);
        // Columns of the camera-to-clip matrix (column-major, like glam).
        let proj = Mat4::from_cols(
            Vec4::new(2.0 * self.fx / w, 0.0, 0.0, 0.0),
            Vec4::new(0.0, 2.0 * self.fy / h, 0.0, 0.0),
            Vec4::new(1.0 - 2.0 * self.cx / w, 2.0 * self.cy / h - 1.0, a, -1.0),
            Vec4::new(0.0, 0.0, b, 0.0),
        );
        proj * self.world_to_camera
    }

    /// World-space ray through pixel position (x, y): origin and unit direction.
    #[must_use]
    pub fn pixel_ray(&self, x: f32, y: f32) -> (Vec3, Vec3) {
        let d_cam = Vec3::new((x - self.cx) / self.fx, -(y - self.cy) / self.fy, -1.0);
        let d = self
            .camera_to_world
            .transform_vector3(d_cam)
            .normalize_or_zero();
        (self.centre(), d)
    }
}

/// Angle in radians between two viewpoints as seen from `target`.
#[must_use]
pub fn view_angle(a: Vec3, b: Vec3, target: Vec3) -> f32 {
    let da = (a - target).normalize_or_zero();
    let db = (b - target).normalize_or_zero();
    da.dot(db).clamp(-1.0, 1.0).acos()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn front_camera() -> Camera {
        let pose = Mat4::from_translation(Vec3::new(0.0, 1.0, 3.0));
        Camera::new("c", 100, 80, 50.0, 50.0, 50.0, 40.0, pose).expect("valid camera")
    }

    #[test]
    fn projects_per_format_formula() {
        let cam = front_camera();
        // Straight ahead lands on the principal point.
        let (u, v, d) = cam.project(Vec3::new(0.0, 1.0, 0.0)).expect("in front");
        assert!((u - 50.0).abs() < 1e-4 && (v - 40.0).abs() < 1e-4 && (d - 3.0).abs() < 1e-5);
        // +X is right and +Y is up (smaller v).
        let (u, v, _) = cam.project(Vec3::new(0.3, 1.3, 0.0)).expect("in front");
        assert!((u - 55.0).abs() < 1e-4, "{u}");
        assert!((v - 35.0).abs() < 1e-4, "{v}");
        // Behind the camera.
        assert!(cam.project(Vec3::new(0.0, 1.0, 4.0)).is_none());
    }

    #[test]
    fn look_at_sees_target_at_centre() {
        let cam =
            Camera::look_at("c", 64, 48, 0.8, Vec3::new(2.0, 1.5, 2.0), Vec3::ZERO).expect("valid");
        let (u, v, d) = cam.project(Vec3::ZERO).expect("in front");
        assert!(
            (u - 32.0).abs() < 1e-3 && (v - 24.0).abs() < 1e-3,
            "{u} {v}"
        );
        assert!((d - Vec3::new(2.0, 1.5, 2.0).length()).abs() < 1e-4);
        // Straight down still gives a usable pose.
        assert!(Camera::look_at("top", 8, 8, 0.8, Vec3::Y * 3.0, Vec3::ZERO).is_ok());
    }

    #[test]
    fn rejects_bad_cameras() {
        let bad = Mat4::from_cols_array(&[0.0; 16]);
        let e = Camera::new("c", 8, 8, 1.0, 1.0, 4.0, 4.0, bad).expect_err("singular");
        assert!(matches!(e, CameraError::NotAffine(_)));
        let mut m = Mat4::IDENTITY;
        m.x_axis = Vec4::ZERO;
        assert!(matches!(
            Camera::new("c", 8, 8, 1.0, 1.0, 4.0, 4.0, m),
            Err(CameraError::Singular(_))
        ));
        let mut n = Mat4::IDENTITY;
        n.w_axis.x = f32::NAN;
        assert_eq!(
            Camera::new("c", 8, 8, 1.0, 1.0, 4.0, 4.0, n),
            Err(CameraError::NonFinitePose)
        );
        assert!(matches!(
            Camera::new("c", 0, 8, 1.0, 1.0, 4.0, 4.0, Mat4::IDENTITY),
            Err(CameraError::EmptyImage { .. })
        ));
        assert!(matches!(
            Camera::new("c", 8, 8, -1.0, 1.0, 4.0, 4.0, Mat4::IDENTITY),
            Err(CameraError::BadIntrinsics { .. })
        ));
    }

    #[test]
    fn clip_matrix_agrees_with_projection() {
        let cam = Camera::look_at(
            "c",
            640,
            480,
            0.8,
            Vec3::new(1.0, 1.5, 3.0),
            Vec3::new(0.0, 1.0, 0.0),
        )
        .expect("valid");
        let m = cam.clip_from_world(0.1, 20.0);
        for p in [
            Vec3::new(0.0, 1.0, 0.0),
            Vec3::new(0.3, 0.7, -0.2),
            Vec3::new(-0.5, 1.4, 0.6),
        ] {
            let (u, v, d) = cam.project(p).expect("in front");
            let c = m * p.extend(1.0);
            let ndc = c.truncate() / c.w;
            assert!((ndc.x - (2.0 * u / 640.0 - 1.0)).abs() < 1e-4, "{ndc} {u}");
            assert!((ndc.y - (1.0 - 2.0 * v / 480.0)).abs() < 1e-4, "{ndc} {v}");
            let want = (20.0 / (20.0 - 0.1)) * (1.0 - 0.1 / d);
            assert!((ndc.z - want).abs() < 1e-4 && ndc.z > 0.0 && ndc.z < 1.0);
        }
        // The pixel ray through a projected point passes through it.
        let p = Vec3::new(0.3, 0.7, -0.2);
        let (u, v, d) = cam.project(p).expect("in front");
        let (o, dir) = cam.pixel_ray(u, v);
        let t = (p - o).dot(dir);
        assert!(
            (o + dir * t - p).length() < 1e-4
                && t > 0.0
                && (t - (p - o).length()).abs() < 1e-4
                && d > 0.0
        );
    }

    #[test]
    fn view_angle_of_ring_neighbours() {
        let a = Vec3::new(0.0, 0.0, 3.0);
        let b = Vec3::new(3.0, 0.0, 0.0);
        assert!((view_angle(a, b, Vec3::ZERO) - std::f32::consts::FRAC_PI_2).abs() < 1e-5);
        assert_eq!(
            view_angle(a, a, a),
            0.0_f32.acos().min(std::f32::consts::FRAC_PI_2)
        );
    }
}
