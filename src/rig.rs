//! The sensor rig: a camera and a projector, each a pinhole with Brown–Conrady lens
//! distortion and a pose in the world (mm, Z up, reference plane at Z = 0).
//!
//! Conventions, shared by the WGSL kernels and their CPU twins:
//! - **Continuous pixel coordinates**: pixel (i, j) covers `[i, i+1) × [j, j+1)`, its centre is
//!   `(i + 0.5, j + 0.5)`. A projector column c lights `u ∈ [c, c+1)`, as the decoder reports.
//! - **Lens frame** (OpenCV): x right, y down, z forward along the optical axis.
//! - **Distortion** (Brown–Conrady, OpenCV's order) of normalised coordinates (x, y), r² = x²+y²:
//!   `x_d = x (1 + k1 r² + k2 r⁴ + k3 r⁶) + 2 p1 x y + p2 (r² + 2 x²)`,
//!   `y_d = y (1 + k1 r² + k2 r⁴ + k3 r⁶) + p1 (r² + 2 y²) + 2 p2 x y`,
//!   then `u = fx x_d + cx`, `v = fy y_d + cy`.
//! - Undistortion (for camera rays) is [`UNDISTORT_ITERATIONS`] fixed-point steps, the same on
//!   GPU and CPU; a test checks it converges over the whole image for the presets and k1 = −0.2.

use glam::{DMat3, DVec3, Mat4, Vec2, Vec3};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// Fixed-point undistortion steps (OpenCV uses 5 by default; 20 reach f32 precision for
/// |k1| ≤ 0.5 over a normal field of view).
pub const UNDISTORT_ITERATIONS: u32 = 20;

/// Brown–Conrady distortion coefficients (dimensionless, for normalised coordinates).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Distortion {
    /// Radial r² coefficient.
    pub k1: f32,
    /// Radial r⁴ coefficient.
    pub k2: f32,
    /// Radial r⁶ coefficient.
    pub k3: f32,
    /// Tangential coefficient p1.
    pub p1: f32,
    /// Tangential coefficient p2.
    pub p2: f32,
}

impl Distortion {
    /// Distorts normalised coordinates.
    pub fn apply(&self, p: Vec2) -> Vec2 {
        let (x, y) = (p.x, p.y);
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        let xd = x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x);
        let yd = y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y;
        Vec2::new(xd, yd)
    }

    /// Inverts [`Distortion::apply`] by [`UNDISTORT_ITERATIONS`] fixed-point steps.
    pub fn remove(&self, d: Vec2) -> Vec2 {
        let mut p = d;
        if self.is_zero() {
            return p;
        }
        for _ in 0..UNDISTORT_ITERATIONS {
            let (x, y) = (p.x, p.y);
            let r2 = x * x + y * y;
            let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
            let dx = 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x);
            let dy = self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y;
            p = Vec2::new((d.x - dx) / radial, (d.y - dy) / radial);
        }
        p
    }

    /// Whether all coefficients are zero.
    pub fn is_zero(&self) -> bool {
        *self == Distortion::default()
    }
}

/// Where a device sits and looks: either a look-at triple with an optional roll, or an explicit
/// 4×4 device-to-world matrix (columns: lens x, lens y, lens z axes and the centre, in mm).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Pose {
    /// Look from `eye_mm` at `target_mm`; `up` is the world direction that appears up in the
    /// image (default +Y); `roll_deg` then turns the device about its optical axis
    /// (positive: image content turns clockwise on screen).
    LookAt {
        /// Centre of projection (mm).
        eye_mm: [f32; 3],
        /// A point on the optical axis (mm).
        target_mm: [f32; 3],
        /// World direction shown up in the image.
        #[serde(default = "default_up")]
        up: [f32; 3],
        /// Roll about the optical axis (degrees).
        #[serde(default)]
        roll_deg: f32,
    },
    /// Device-to-world transform, column-major `[[x axis, 0], [y axis, 0], [z axis, 0], [centre, 1]]`.
    Matrix {
        /// The matrix, four columns of four.
        matrix: [[f32; 4]; 4],
    },
}

fn default_up() -> [f32; 3] {
    [0.0, 1.0, 0.0]
}

/// A rigid device frame: the lens axes in world coordinates and the centre of projection.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Frame {
    /// Lens x axis (world, unit).
    pub x: Vec3,
    /// Lens y axis (world, unit).
    pub y: Vec3,
    /// Lens z axis, the viewing direction (world, unit).
    pub z: Vec3,
    /// Centre of projection (mm).
    pub origin: Vec3,
}

impl Pose {
    /// The device frame; errors name `field` when the pose is degenerate.
    pub fn frame(&self, field: &str) -> Result<Frame> {
        let frame = match *self {
            Pose::LookAt {
                eye_mm,
                target_mm,
                up,
                roll_deg,
            } => {
                // Built in f64 so that presets give the same f32 axes on every platform.
                let eye = DVec3::from(eye_mm.map(f64::from));
                let z = DVec3::from(target_mm.map(f64::from)) - eye;
                let up = DVec3::from(up.map(f64::from));
                if z.length() < 1e-9 || z.cross(up).length() < 1e-9 * z.length() * up.length() {
                    return Err(Error::param(
                        field,
                        "eye and target coincide, or up is parallel to the viewing direction",
                    ));
                }
                let z = z.normalize();
                // Image y points down, so the lens y axis is minus `up` made orthogonal to z.
                let y = (z * up.dot(z) - up).normalize();
                let x = y.cross(z);
                let roll = DMat3::from_axis_angle(z, (roll_deg as f64).to_radians());
                Frame {
                    x: (roll * x).as_vec3(),
                    y: (roll * y).as_vec3(),
                    z: z.as_vec3(),
                    origin: eye.as_vec3(),
                }
            }
            Pose::Matrix { matrix } => {
                let m = Mat4::from_cols_array_2d(&matrix);
                let (x, y, z) = (
                    m.x_axis.truncate(),
                    m.y_axis.truncate(),
                    m.z_axis.truncate(),
                );
                let orthonormal = (x.length() - 1.0).abs() < 1e-4
                    && (y.length() - 1.0).abs() < 1e-4
                    && x.dot(y).abs() < 1e-4
                    && (x.cross(y) - z).length() < 1e-3;
                if !orthonormal {
                    return Err(Error::param(
                        field,
                        "matrix columns must be a right-handed orthonormal basis (x × y = z)",
                    ));
                }
                Frame {
                    x,
                    y,
                    z,
                    origin: m.w_axis.truncate(),
                }
            }
        };
        Ok(frame)
    }
}

/// Intrinsics and resolution of one pinhole device.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LensSpec {
    /// Image width (px).
    pub width: u32,
    /// Image height (px).
    pub height: u32,
    /// Focal lengths `[fx, fy]` (px).
    pub focal_px: [f32; 2],
    /// Principal point `[cx, cy]` (px, continuous coordinates); default: the image centre.
    #[serde(default)]
    pub principal_px: Option<[f32; 2]>,
    /// Lens distortion.
    #[serde(default)]
    pub distortion: Distortion,
    /// The pose.
    pub pose: Pose,
}

/// A pinhole device ready for projection: intrinsics, distortion and frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pinhole {
    /// Image width (px).
    pub width: u32,
    /// Image height (px).
    pub height: u32,
    /// Focal lengths (px).
    pub focal_px: Vec2,
    /// Principal point (px).
    pub principal_px: Vec2,
    /// Distortion.
    pub distortion: Distortion,
    /// Pose.
    pub frame: Frame,
}

impl Pinhole {
    /// Validates `spec` (errors name `field`) and builds the device.
    pub fn new(spec: &LensSpec, field: &str) -> Result<Pinhole> {
        if spec.width == 0 || spec.height == 0 {
            return Err(Error::param(
                &format!("{field}.width/height"),
                "must be positive",
            ));
        }
        if !(spec.focal_px[0] > 0.0 && spec.focal_px[1] > 0.0) {
            return Err(Error::param(
                &format!("{field}.focal_px"),
                format!("must be positive, got {:?}", spec.focal_px),
            ));
        }
        let principal = spec
            .principal_px
            .unwrap_or([spec.width as f32 / 2.0, spec.height as f32 / 2.0]);
        Ok(Pinhole {
            width: spec.width,
            height: spec.height,
            focal_px: Vec2::from(spec.focal_px),
            principal_px: Vec2::from(principal),
            distortion: spec.distortion,
            frame: spec.pose.frame(&format!("{field}.pose"))?,
        })
    }

    /// World point → lens frame (mm).
    pub fn to_lens(&self, p: Vec3) -> Vec3 {
        let d = p - self.frame.origin;
        Vec3::new(
            d.dot(self.frame.x),
            d.dot(self.frame.y),
            d.dot(self.frame.z),
        )
    }

    /// Projects a world point to continuous pixel coordinates through the distortion; `None`
    /// behind the device.
    pub fn project(&self, p: Vec3) -> Option<Vec2> {
        let l = self.to_lens(p);
        if l.z <= 0.0 {
            return None;
        }
        let d = self.distortion.apply(Vec2::new(l.x / l.z, l.y / l.z));
        Some(d * self.focal_px + self.principal_px)
    }

    /// The unit world direction of the ray through continuous pixel `px`.
    pub fn ray(&self, px: Vec2) -> Vec3 {
        let n = self
            .distortion
            .remove((px - self.principal_px) / self.focal_px);
        (self.frame.x * n.x + self.frame.y * n.y + self.frame.z).normalize()
    }
}

/// Camera and projector, as a scene file states them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigSpec {
    /// The camera.
    pub camera: LensSpec,
    /// The projector.
    pub projector: LensSpec,
}

/// Standoff of the paper's area sensor above the reference plane (mm).
pub const PAPER_STANDOFF_MM: f32 = 490.19;
/// Baseline of the paper's area sensor between camera and projector centres (mm).
pub const PAPER_BASELINE_MM: f32 = 160.91;
/// Camera footprint of the paper's sensor at the reference plane (mm per px).
pub const PAPER_MM_PER_PX: f32 = 0.165;

/// Named rigs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum Preset {
    /// The area sensor of paper 002: camera and projector both at S = 490.19 mm above the
    /// reference plane, d = 160.91 mm apart along X, 0.165 mm per camera px at Z = 0; a
    /// 1280×960 camera (211 × 158 mm field) and a 1920×1080 projector aimed at the field
    /// centre, 0.14 mm per projector px, so the 8 px GCLS period is about 1.1 mm.
    Paper,
    /// The same geometry with a 4096×3000 camera (12 MP) at the same 0.165 mm per px.
    #[serde(rename = "paper-12mp", alias = "paper12mp")]
    #[cfg_attr(feature = "cli", value(name = "paper-12mp", alias = "paper12mp"))]
    Paper12mp,
}

impl Preset {
    /// The rig of this preset.
    pub fn rig(self) -> RigSpec {
        let (w, h) = match self {
            Preset::Paper => (1280, 960),
            Preset::Paper12mp => (4096, 3000),
        };
        let s = PAPER_STANDOFF_MM;
        let f_cam = s / PAPER_MM_PER_PX;
        // The projector sits at the same height, looking at the field centre; its focal length
        // gives ~0.14 mm per projector px at the centre (distance √(S² + d²) = 516 mm), so the
        // 1920×1080 frame covers ~270 × 152 mm, wider than a 1280×960 camera's 211 × 158 mm
        // field along the baseline. The 12 MP camera (676 × 495 mm) sees beyond it.
        let f_proj = (s * s + PAPER_BASELINE_MM * PAPER_BASELINE_MM).sqrt() / 0.14;
        RigSpec {
            camera: LensSpec {
                width: w,
                height: h,
                focal_px: [f_cam, f_cam],
                principal_px: None,
                distortion: Distortion::default(),
                pose: Pose::LookAt {
                    eye_mm: [0.0, 0.0, s],
                    target_mm: [0.0, 0.0, 0.0],
                    up: default_up(),
                    roll_deg: 0.0,
                },
            },
            projector: LensSpec {
                width: 1920,
                height: 1080,
                focal_px: [f_proj, f_proj],
                principal_px: None,
                distortion: Distortion::default(),
                pose: Pose::LookAt {
                    eye_mm: [PAPER_BASELINE_MM, 0.0, s],
                    target_mm: [0.0, 0.0, 0.0],
                    up: default_up(),
                    roll_deg: 0.0,
                },
            },
        }
    }
}

/// The validated rig.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rig {
    /// The camera.
    pub camera: Pinhole,
    /// The projector.
    pub projector: Pinhole,
}

impl Rig {
    /// Validates `spec`.
    pub fn new(spec: &RigSpec) -> Result<Rig> {
        Ok(Rig {
            camera: Pinhole::new(&spec.camera, "rig.camera")?,
            projector: Pinhole::new(&spec.projector, "rig.projector")?,
        })
    }

    /// Distance from the projector centre to the point its optical axis meets Z = 0, or to its
    /// principal point's target when the axis is parallel to the plane (mm). The irradiance of
    /// a surface facing the projector at this distance is the nominal white level.
    pub fn projector_reference_distance_mm(&self) -> f32 {
        reference_distance_mm(&self.projector)
    }

    /// The camera's nominal footprint (mm per camera px): its distance to Z = 0 along its
    /// axis (as [`Rig::projector_reference_distance_mm`]) over its focal length in px.
    pub fn camera_footprint_mm(&self) -> f32 {
        reference_distance_mm(&self.camera) / self.camera.focal_px.x
    }
}

/// Distance from `device`'s centre to the point its optical axis meets Z = 0, or to its height
/// above the plane when the axis is parallel to it (mm).
fn reference_distance_mm(device: &Pinhole) -> f32 {
    let f = device.frame;
    if f.z.z < -1e-6 {
        (f.origin.z / -f.z.z).abs()
    } else {
        f.origin.z.abs().max(1.0)
    }
}
