//! Settings of the error model of paper 000 (Yang, Marefat, Ciarallo 1999): the camera
//! (focal length, pixel size, image size), the pose-error σ of the robot that places it, the
//! segments to be dimensioned and the sensor settings that view them. Every struct validates
//! itself and names the offending field in its error.
//!
//! Frames: the camera frame has x right, y down in the image and z along the viewing
//! direction (depth > 0), in mm. Image coordinates are on the image plane in mm
//! (`u = f·X/Z`, `v = f·Y/Z`), as in the paper; a pixel is `pixel_mm[0]` × `pixel_mm[1]`.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// The longest focal length of the model's camera (mm).
pub const MAX_FOCAL_MM: f64 = 1000.0;
/// The largest pixel of the model's camera (mm).
pub const MAX_PIXEL_MM: f64 = 1.0;
/// The longest segment and the farthest distance of a sensor setting (mm): 100 m.
pub const MAX_SCENE_MM: f64 = 1e5;

/// The camera of the model.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraModel {
    /// Focal length (mm).
    pub focal_mm: f64,
    /// Pixel width r_x and height r_y on the image plane (mm).
    pub pixel_mm: [f64; 2],
    /// Image size (px), for the field-of-view check.
    pub size_px: [u32; 2],
}

impl CameraModel {
    /// The CCD of the paper's experiments: 512 × 480 pixels of 0.01 × 0.013 mm. The paper does
    /// not give the focal length; 16 mm is assumed (a 5.1 × 6.2 mm sensor behind a common
    /// C-mount lens).
    pub fn paper() -> Self {
        CameraModel {
            focal_mm: 16.0,
            pixel_mm: [0.01, 0.013],
            size_px: [512, 480],
        }
    }

    /// Checks the fields (positive, within [`MAX_FOCAL_MM`] and [`MAX_PIXEL_MM`]).
    pub fn validate(&self) -> Result<()> {
        if !(self.focal_mm > 0.0 && self.focal_mm <= MAX_FOCAL_MM) {
            return Err(Error::param(
                "camera.focal_mm",
                format!(
                    "must be within (0, {MAX_FOCAL_MM}] mm, got {}",
                    self.focal_mm
                ),
            ));
        }
        for (k, &r) in self.pixel_mm.iter().enumerate() {
            if !(r > 0.0 && r <= MAX_PIXEL_MM) {
                return Err(Error::param(
                    &format!("camera.pixel_mm[{k}]"),
                    format!("pixel size must be within (0, {MAX_PIXEL_MM}] mm, got {r} mm"),
                ));
            }
        }
        if self.size_px[0] == 0 || self.size_px[1] == 0 {
            return Err(Error::param(
                "camera.size_px",
                format!("must be positive, got {:?}", self.size_px),
            ));
        }
        Ok(())
    }

    /// Half the image extent on the image plane (mm), x and y.
    pub fn half_extent_mm(&self) -> [f64; 2] {
        [
            0.5 * self.size_px[0] as f64 * self.pixel_mm[0],
            0.5 * self.size_px[1] as f64 * self.pixel_mm[1],
        ]
    }
}

/// Standard deviations of the sensor's pose errors (eq. 10), applied in the camera frame as
/// `Q' = Trans(dx, dy, dz)·Rot(x, δx)·Rot(y, δy)·Rot(z, δz)·Q` (eq. 7).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseSigma {
    /// σ of the translations dx, dy, dz (mm).
    pub translation_mm: [f64; 3],
    /// σ of the rotations δx, δy, δz (rad).
    pub rotation_rad: [f64; 3],
}

/// The largest pose σ of a translation (mm): beyond it the first-order model has no meaning
/// for parts of a few hundred mm.
pub const MAX_SIGMA_TRANSLATION_MM: f64 = 50.0;
/// The largest pose σ of a rotation (rad, about 5.7°).
pub const MAX_SIGMA_ROTATION_RAD: f64 = 0.1;

/// The paper's orientation figure, 0.0003 rad, read as a standard deviation (see
/// docs/errormodel.md).
pub const PAPER_ROTATION_RAD: f64 = 0.0003;
/// The paper's translation figure, 0.03 mm, read as a standard deviation.
pub const PAPER_TRANSLATION_MM: f64 = 0.03;

impl PoseSigma {
    /// The paper's figures read as standard deviations: σ = 0.03 mm and 0.0003 rad per axis.
    pub fn paper() -> Self {
        PoseSigma {
            translation_mm: [PAPER_TRANSLATION_MM; 3],
            rotation_rad: [PAPER_ROTATION_RAD; 3],
        }
    }

    /// The paper's figures read literally as variances: σ = √0.03 mm = 0.173 mm and
    /// √0.0003 rad = 0.0173 rad (1.0°) per axis.
    pub fn paper_as_variances() -> Self {
        PoseSigma {
            translation_mm: [PAPER_TRANSLATION_MM.sqrt(); 3],
            rotation_rad: [PAPER_ROTATION_RAD.sqrt(); 3],
        }
    }

    /// The six σ in the order (dx, dy, dz, δx, δy, δz).
    pub fn as_array(&self) -> [f64; 6] {
        let [a, b, c] = self.translation_mm;
        let [d, e, f] = self.rotation_rad;
        [a, b, c, d, e, f]
    }

    /// All σ non-negative and finite, at most [`MAX_SIGMA_TRANSLATION_MM`] and
    /// [`MAX_SIGMA_ROTATION_RAD`].
    pub fn validate(&self) -> Result<()> {
        for (k, &s) in self.translation_mm.iter().enumerate() {
            if !(0.0..=MAX_SIGMA_TRANSLATION_MM).contains(&s) {
                return Err(Error::param(
                    &format!("pose.translation_mm[{k}]"),
                    format!("σ must be within 0..={MAX_SIGMA_TRANSLATION_MM} mm, got {s} mm"),
                ));
            }
        }
        for (k, &s) in self.rotation_rad.iter().enumerate() {
            if !(0.0..=MAX_SIGMA_ROTATION_RAD).contains(&s) {
                return Err(Error::param(
                    &format!("pose.rotation_rad[{k}]"),
                    format!("σ must be within 0..={MAX_SIGMA_ROTATION_RAD} rad, got {s} rad"),
                ));
            }
        }
        Ok(())
    }
}

/// A sensor setting for one segment, the parameters of eq. 28: the segment of model length
/// `length_mm` has its midpoint at `(tx, ty, distance)` in the camera frame and makes the angle
/// β with the optical axis (β = 90°: the segment is perpendicular to it); `image_angle_deg`
/// turns it about the optical axis (the angle γ of its image to the image's u axis when
/// centred).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorSetting {
    /// Name in tables.
    pub name: String,
    /// Model (3-D) length of the segment (mm).
    pub length_mm: f64,
    /// Distance t_z of the segment's midpoint along the optical axis (mm).
    pub distance_mm: f64,
    /// Angle β between the segment and the optical axis (degrees).
    pub beta_deg: f64,
    /// Off-axis position (t_x, t_y) of the midpoint (mm).
    #[serde(default)]
    pub offset_mm: [f64; 2],
    /// Direction of the segment about the optical axis (degrees).
    #[serde(default)]
    pub image_angle_deg: f64,
}

impl SensorSetting {
    /// The segment's end points in the camera frame (mm).
    pub fn endpoints(&self) -> [[f64; 3]; 2] {
        let (b, g) = (
            self.beta_deg.to_radians(),
            self.image_angle_deg.to_radians(),
        );
        let dir = [b.sin() * g.cos(), b.sin() * g.sin(), b.cos()];
        let m = [self.offset_mm[0], self.offset_mm[1], self.distance_mm];
        let h = 0.5 * self.length_mm;
        [
            [m[0] - h * dir[0], m[1] - h * dir[1], m[2] - h * dir[2]],
            [m[0] + h * dir[0], m[1] + h * dir[1], m[2] + h * dir[2]],
        ]
    }

    /// Checks the fields and that both end points are in front of the camera and project
    /// inside the image (errors name `settings[index]`).
    pub fn validate(&self, camera: &CameraModel, index: usize) -> Result<()> {
        let field = |f: &str| format!("settings[{index}].{f}");
        if !(self.length_mm > 0.0 && self.length_mm <= MAX_SCENE_MM) {
            return Err(Error::param(
                &field("length_mm"),
                format!(
                    "must be within (0, {MAX_SCENE_MM}] mm, got {} mm",
                    self.length_mm
                ),
            ));
        }
        if !(self.distance_mm > 0.0 && self.distance_mm <= MAX_SCENE_MM) {
            return Err(Error::param(
                &field("distance_mm"),
                format!(
                    "must be within (0, {MAX_SCENE_MM}] mm, got {} mm",
                    self.distance_mm
                ),
            ));
        }
        if !(self.beta_deg > 0.0 && self.beta_deg < 180.0) {
            return Err(Error::param(
                &field("beta_deg"),
                format!(
                    "the segment must not lie along the optical axis: β within (0, 180)°, got {}",
                    self.beta_deg
                ),
            ));
        }
        if !(self.offset_mm.iter().all(|v| v.is_finite()) && self.image_angle_deg.is_finite()) {
            return Err(Error::param(
                &field("offset_mm/image_angle_deg"),
                "must be finite",
            ));
        }
        let half = camera.half_extent_mm();
        for (k, p) in self.endpoints().iter().enumerate() {
            if p[2] <= 0.0 {
                return Err(Error::param(
                    &field("distance_mm"),
                    format!("end point {k} is behind the camera (z = {:.3} mm)", p[2]),
                ));
            }
            let (u, v) = (camera.focal_mm * p[0] / p[2], camera.focal_mm * p[1] / p[2]);
            if u.abs() > half[0] || v.abs() > half[1] {
                return Err(Error::param(
                    &field("offset_mm"),
                    format!(
                        "end point {k} projects to ({u:.3}, {v:.3}) mm, outside the view (±{:.3}, ±{:.3}) mm",
                        half[0], half[1]
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// Numerical settings of the model's pdfs.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GridOptions {
    /// Points of each tabulated pdf (a point's image error, a component's, the segment's).
    pub points: usize,
    /// Half-width of a tabulated pdf in standard deviations of its first-order normal.
    pub half_width_sigmas: f64,
}

impl Default for GridOptions {
    /// 128 points over ±8σ: the planner's setting (its likelihoods agree with 1024 points
    /// over ±10σ within 1e-4, tests/errormodel.rs).
    fn default() -> Self {
        GridOptions {
            points: 128,
            half_width_sigmas: 8.0,
        }
    }
}

impl GridOptions {
    /// 16..=65536 points, a half-width of 4σ..=64σ.
    pub fn validate(&self) -> Result<()> {
        if self.points < 16 || self.points > 1 << 16 {
            return Err(Error::param(
                "grid.points",
                format!("must be within 16..=65536, got {}", self.points),
            ));
        }
        if !(self.half_width_sigmas >= 4.0 && self.half_width_sigmas <= 64.0) {
            return Err(Error::param(
                "grid.half_width_sigmas",
                format!("must be within 4..=64, got {}", self.half_width_sigmas),
            ));
        }
        Ok(())
    }
}

/// The acceptance rule of §5: a setting is accepted when P(accuracy ≥ 1 − T) ≥ Th.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Acceptance {
    /// Tolerance T on the accuracy (0.01: 99 % accuracy).
    pub tolerance: f64,
    /// Threshold Th on the likelihood.
    pub threshold: f64,
}

impl Default for Acceptance {
    /// 99 % accuracy with likelihood 0.75.
    fn default() -> Self {
        Acceptance {
            tolerance: 0.01,
            threshold: 0.75,
        }
    }
}

impl Acceptance {
    /// T within (0, 1), Th within [0, 1].
    pub fn validate(&self) -> Result<()> {
        if !(self.tolerance > 0.0 && self.tolerance < 1.0) {
            return Err(Error::param(
                "acceptance.tolerance",
                format!("T must be within (0, 1), got {}", self.tolerance),
            ));
        }
        if !(0.0..=1.0).contains(&self.threshold) {
            return Err(Error::param(
                "acceptance.threshold",
                format!("Th must be within [0, 1], got {}", self.threshold),
            ));
        }
        Ok(())
    }
}
