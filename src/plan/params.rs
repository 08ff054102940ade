//! Constraints, workspace and configuration of the sensor planner, and the Pod structs that the
//! `plan` kernel (shaders/plan.wgsl) shares with its CPU twin
//! (src/plan/cpu.rs) and its host (src/plan/gpu.rs).

use bytemuck::{Pod, Zeroable};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::errormodel::params::PoseSigma;
use crate::synth::params::DeviceParams;

/// Failure bits of one facet under one view (0: every constraint met). Must match the
/// `FAIL_*` constants of shaders/plan.wgsl.
pub mod fail {
    /// The facet faces away from the camera (visibility).
    pub const CAMERA_BACKFACING: u32 = 1;
    /// The facet faces away from the projector (visibility).
    pub const PROJECTOR_BACKFACING: u32 = 2;
    /// Another facet lies between the facet and the camera centre (visibility).
    pub const CAMERA_OCCLUDED: u32 = 4;
    /// Another facet lies between the facet and the projector centre (visibility).
    pub const PROJECTOR_OCCLUDED: u32 = 8;
    /// The facet projects outside the camera frame, or lies behind it (field of view).
    pub const CAMERA_FOV: u32 = 16;
    /// The facet projects outside the projector frame, or lies behind it (field of view).
    pub const PROJECTOR_FOV: u32 = 32;
    /// The camera pixel footprint on the facet exceeds the required size (resolution).
    pub const RESOLUTION: u32 = 64;
    /// Fewer projector pixels per mm² on the facet than required (point density).
    pub const DENSITY: u32 = 128;
    /// The facet's depth along the camera axis is outside [near, far] (focus).
    pub const FOCUS: u32 = 256;
    /// The angle between the facet normal and the camera or projector ray exceeds the
    /// maximum (incidence).
    pub const INCIDENCE: u32 = 512;
    /// The error model predicts a larger error than `constraints.predicted_error.max_mm`
    /// (error). Set by the host after the kernel (src/plan/predicted.rs), only where every
    /// other constraint is met; the kernel never sets it.
    pub const ERROR: u32 = 1024;

    /// Every bit with its constraint's name, in report order.
    pub const NAMES: [(u32, &str); 11] = [
        (CAMERA_BACKFACING, "visibility: faces away from the camera"),
        (
            PROJECTOR_BACKFACING,
            "visibility: faces away from the projector",
        ),
        (CAMERA_OCCLUDED, "visibility: occluded from the camera"),
        (
            PROJECTOR_OCCLUDED,
            "visibility: occluded from the projector",
        ),
        (CAMERA_FOV, "field of view: outside the camera frame"),
        (PROJECTOR_FOV, "field of view: outside the projector frame"),
        (RESOLUTION, "resolution: camera pixel footprint too large"),
        (DENSITY, "point density: too few projector pixels per mm²"),
        (FOCUS, "focus: outside the near-far depth range"),
        (
            INCIDENCE,
            "incidence: angle to camera or projector too large",
        ),
        (ERROR, "error: predicted error above the bound"),
    ];

    /// The names of the bits set in `mask`.
    pub fn names(mask: u32) -> Vec<&'static str> {
        NAMES
            .iter()
            .filter(|(b, _)| mask & b != 0)
            .map(|(_, n)| *n)
            .collect()
    }
}

/// What every planned facet must satisfy (paper 002, §IV).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Constraints {
    /// Largest camera pixel footprint on the surface (mm per px): `d / (f · cos θ_c)`, with
    /// `d` the distance to the camera centre, `f` the smaller focal length (px), `θ_c` the
    /// incidence angle (resolution).
    pub max_footprint_mm: f32,
    /// Least projector pixels per mm² on the surface: `f_p² · cos θ_p / d_p²` (point density).
    pub min_density_per_mm2: f32,
    /// Nearest depth along the camera's optical axis (mm) (focus).
    pub focus_near_mm: f32,
    /// Farthest depth along the camera's optical axis (mm) (focus).
    pub focus_far_mm: f32,
    /// Largest angle between the facet normal and the ray to the camera or the projector
    /// centre (degrees) (incidence).
    pub max_incidence_deg: f32,
    /// Margin kept inside the camera and projector frames (px) (field of view).
    pub frame_margin_px: f32,
    /// The error model of paper 000 as a further constraint (error), or, without `max_mm`,
    /// only reported; absent: not evaluated (and absent from plan.json).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub predicted_error: Option<PredictedError>,
}

/// The error model (paper 000, src/errormodel/) per facet and view: the total error
/// e_t = e_q + e_d (eq. 25) of a segment of `segment_mm` on the facet, through its centroid,
/// along the facet's steepest slope as the camera sees it (the direction of the largest
/// footprint), with the camera's pixels as quantization cells (eq. 4) and the robot's pose
/// error `pose` as displacement (correlated, first order). The predicted error of a facet is
/// the smallest `E` (mm on the part) with P(|e_t| ≤ E) ≥ `confidence`: the paper's acceptance
/// rule P(accuracy ≥ 1 − T) ≥ Th with T·L = E and Th = `confidence`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PredictedError {
    /// Largest predicted error of a covered facet (mm on the part); absent: the predicted
    /// error is only reported, for the plan and the naive grid.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_mm: Option<f64>,
    /// The probability the error stays within the predicted error (the threshold Th).
    pub confidence: f64,
    /// Length of the dimensioned segment on the facet (mm; the paper's 20 mm).
    pub segment_mm: f64,
    /// σ of the robot's pose errors, in the camera frame (paper 000: 0.03 mm and 0.0003 rad).
    pub pose: PoseSigma,
}

impl Default for PredictedError {
    /// Report only, at 95 %, a 20 mm segment, the paper's pose σ.
    fn default() -> Self {
        PredictedError {
            max_mm: None,
            confidence: 0.95,
            segment_mm: 20.0,
            pose: PoseSigma::paper(),
        }
    }
}

impl PredictedError {
    /// Checks every field (errors name it, under `constraints.predicted_error`).
    pub fn validate(&self) -> Result<()> {
        let f = |n: &str| format!("constraints.predicted_error.{n}");
        if let Some(m) = self.max_mm {
            if !(m > 0.0 && m.is_finite()) {
                return Err(Error::param(
                    &f("max_mm"),
                    format!("must be positive and finite, got {m} mm"),
                ));
            }
        }
        if !(self.confidence > 0.0 && self.confidence < 1.0) {
            return Err(Error::param(
                &f("confidence"),
                format!("must be within (0, 1), got {}", self.confidence),
            ));
        }
        if !(self.segment_mm > 0.0 && self.segment_mm.is_finite()) {
            return Err(Error::param(
                &f("segment_mm"),
                format!("must be positive and finite, got {} mm", self.segment_mm),
            ));
        }
        self.pose.validate().map_err(|e| match e {
            Error::Param { name, message } => Error::param(&f(&name), message),
            other => other,
        })
    }
}

impl Default for Constraints {
    /// For the `paper` rig: 0.25 mm per camera px (0.15 mm straight on at 445 mm), 20 projector
    /// px per mm² (about 0.22 mm between coded points), the calibrated volume's depths 395–495 mm
    /// (heights −5..95 mm above the reference plane at 490.19 mm), 60°, 2 px.
    fn default() -> Self {
        Constraints {
            max_footprint_mm: 0.25,
            min_density_per_mm2: 20.0,
            focus_near_mm: 395.0,
            focus_far_mm: 495.0,
            max_incidence_deg: 60.0,
            frame_margin_px: 2.0,
            predicted_error: None,
        }
    }
}

/// The robot's reach: an axis-aligned box in the part frame (mm) that must hold the part.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Workspace {
    /// Lower corner (mm).
    pub min_mm: [f32; 3],
    /// Upper corner (mm).
    pub max_mm: [f32; 3],
}

impl Default for Workspace {
    /// A 2 × 2 × 1 m cell centred on the part frame's origin in X and Y.
    fn default() -> Self {
        Workspace {
            min_mm: [-1000.0, -1000.0, -500.0],
            max_mm: [1000.0, 1000.0, 500.0],
        }
    }
}

/// How the recursive bounding-box search runs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SearchConfig {
    /// Height of a box's centroid above the sensor's reference plane at a candidate viewpoint
    /// (mm): the standoff along the mean normal is the rig's standoff minus this (the middle of
    /// the calibrated volume by default).
    pub target_height_mm: f32,
    /// Deepest recursion (a box split this often is a leaf).
    pub max_depth: u32,
    /// A box with at most this many facets is not split further.
    pub min_facets: usize,
    /// Rolls about the mean normal tried per box before it is split (degrees).
    pub rolls_deg: Vec<f32>,
    /// Overlap of neighbouring views of the naive grid plan (fraction of the field).
    pub naive_overlap: f32,
    /// A candidate that sees at least this fraction of its box's area is kept for what it
    /// sees, and the search goes on in a box fitted to the facets it misses (1: the paper's
    /// all-or-split rule).
    pub accept_fraction: f32,
}

impl Default for SearchConfig {
    fn default() -> Self {
        SearchConfig {
            target_height_mm: 45.0,
            max_depth: 12,
            min_facets: 1,
            rolls_deg: vec![0.0, 90.0],
            naive_overlap: 0.1,
            accept_fraction: 0.5,
        }
    }
}

/// The deepest `search.max_depth`: a split halves a box's facets (or peels off the facets a
/// view sees), so 64 levels are more than any mesh of 2⁶⁴ facets needs.
pub const MAX_SEARCH_DEPTH: u32 = 64;
/// The most roll angles (`search.rolls_deg`) tried per box: every roll is one visibility job
/// per facet of the box.
pub const MAX_ROLLS: usize = 360;

impl SearchConfig {
    /// Checks every field (errors name it and the value, under `search`).
    pub fn validate(&self) -> Result<()> {
        if !(self.target_height_mm.is_finite() && self.target_height_mm.abs() <= 1e4) {
            return Err(Error::param(
                "search.target_height_mm",
                format!(
                    "must be finite, within ±10000 mm, got {} mm",
                    self.target_height_mm
                ),
            ));
        }
        crate::limits::check_count(
            "search.max_depth",
            self.max_depth as u64,
            0,
            MAX_SEARCH_DEPTH as u64,
        )?;
        crate::limits::check_count(
            "search.rolls_deg",
            self.rolls_deg.len() as u64,
            1,
            MAX_ROLLS as u64,
        )
        .map_err(|_| {
            Error::param(
                "search.rolls_deg",
                format!(
                    "needs 1..={MAX_ROLLS} roll angles, got {}",
                    self.rolls_deg.len()
                ),
            )
        })?;
        for (k, &r) in self.rolls_deg.iter().enumerate() {
            if !(r.is_finite() && r.abs() <= 360.0) {
                return Err(Error::param(
                    &format!("search.rolls_deg[{k}]"),
                    format!("must be a finite angle within ±360 degrees, got {r}"),
                ));
            }
        }
        if !(self.naive_overlap >= 0.0 && self.naive_overlap <= 0.9) {
            return Err(Error::param(
                "search.naive_overlap",
                format!(
                    "must be a fraction within 0..=0.9 of the field, got {}",
                    self.naive_overlap
                ),
            ));
        }
        if !(self.accept_fraction > 0.0 && self.accept_fraction <= 1.0) {
            return Err(Error::param(
                "search.accept_fraction",
                format!(
                    "must be a fraction within (0, 1], got {}",
                    self.accept_fraction
                ),
            ));
        }
        Ok(())
    }
}

impl Workspace {
    /// Every corner finite, `min_mm` below `max_mm` on each axis.
    pub fn validate(&self) -> Result<()> {
        for k in 0..3 {
            let axis = ["x", "y", "z"][k];
            for (name, v) in [("min_mm", self.min_mm[k]), ("max_mm", self.max_mm[k])] {
                if !v.is_finite() {
                    return Err(Error::param(
                        &format!("workspace.{name}[{k}]"),
                        format!("must be finite, got {v} mm"),
                    ));
                }
            }
            if !(self.min_mm[k] < self.max_mm[k]) {
                return Err(Error::param(
                    "workspace",
                    format!(
                        "min_mm.{axis} ({}) must be below max_mm.{axis} ({})",
                        self.min_mm[k], self.max_mm[k]
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// The validated numbers of [`Constraints`] the kernel compares against.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Thresholds {
    /// Cosine of the largest incidence angle.
    pub cos_max_incidence: f32,
    /// Largest camera footprint (mm per px).
    pub max_footprint_mm: f32,
    /// Smallest projector density (px per mm²).
    pub min_density_per_mm2: f32,
    /// Near end of the depth of field (mm).
    pub near_mm: f32,
    /// Far end of the depth of field (mm).
    pub far_mm: f32,
    /// Margin inside the image edges (px).
    pub margin_px: f32,
}

impl Constraints {
    /// Checks every field (errors name it and the value).
    pub fn thresholds(&self) -> Result<Thresholds> {
        let positive = |name: &str, v: f32| {
            if v > 0.0 && v.is_finite() {
                Ok(())
            } else {
                Err(Error::param(
                    &format!("constraints.{name}"),
                    format!("must be positive and finite, got {v}"),
                ))
            }
        };
        positive("max_footprint_mm", self.max_footprint_mm)?;
        positive("min_density_per_mm2", self.min_density_per_mm2)?;
        positive("focus_near_mm", self.focus_near_mm)?;
        positive("focus_far_mm", self.focus_far_mm)?;
        if !(self.focus_far_mm > self.focus_near_mm) {
            return Err(Error::param(
                "constraints.focus_far_mm",
                format!(
                    "must exceed focus_near_mm ({} mm), got {} mm",
                    self.focus_near_mm, self.focus_far_mm
                ),
            ));
        }
        if !(self.max_incidence_deg > 0.0 && self.max_incidence_deg < 90.0) {
            return Err(Error::param(
                "constraints.max_incidence_deg",
                format!(
                    "must be within (0, 90) degrees, got {}",
                    self.max_incidence_deg
                ),
            ));
        }
        if !(self.frame_margin_px >= 0.0 && self.frame_margin_px.is_finite()) {
            return Err(Error::param(
                "constraints.frame_margin_px",
                format!(
                    "must be finite and at least 0 px, got {}",
                    self.frame_margin_px
                ),
            ));
        }
        if let Some(pe) = &self.predicted_error {
            pe.validate()?;
        }
        Ok(Thresholds {
            cos_max_incidence: self.max_incidence_deg.to_radians().cos(),
            max_footprint_mm: self.max_footprint_mm,
            min_density_per_mm2: self.min_density_per_mm2,
            near_mm: self.focus_near_mm,
            far_mm: self.focus_far_mm,
            margin_px: self.frame_margin_px,
        })
    }
}

/// Shadow-ray origin offset along the facet normal (mm), as the synthesis' shadow rays
/// (`synth::params::SHADOW_EPS_MM`): 20× the f32 error of a point 500 mm away.
pub const SHADOW_EPS_MM: f32 = 1e-3;

/// One facet as the kernel reads it; must match `Facet` in shaders/plan.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable, PartialEq)]
pub struct Facet {
    /// Centroid (mm), w: area (mm²).
    pub centroid: [f32; 4],
    /// Unit normal (from the winding, counter-clockwise outside), w: 0.
    pub normal: [f32; 4],
}
crate::shaders::wgsl_layout!(Facet as "Facet", size 32, {
    centroid: 0,
    normal: 16,
});

/// One candidate view: the posed camera and projector; must match `View` in
/// shaders/plan.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable, PartialEq)]
pub struct ViewDevices {
    /// The camera in the part frame.
    pub camera: DeviceParams,
    /// The projector in the part frame.
    pub projector: DeviceParams,
}
crate::shaders::wgsl_layout!(ViewDevices as "View", size 224, {
    camera: 0,
    projector: 112,
});

/// Uniform parameters; must match `Params` in shaders/plan.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable, PartialEq)]
pub struct VisParams {
    /// Jobs (facet, view pairs) in this dispatch.
    pub jobs: u32,
    /// Invocations per dispatch row.
    pub grid_width: u32,
    /// Shadow-ray offset (mm).
    pub shadow_eps_mm: f32,
    /// cos of the largest incidence angle.
    pub cos_max_incidence: f32,
    /// Largest camera footprint (mm per px).
    pub max_footprint_mm: f32,
    /// Least projector density (px per mm²).
    pub min_density_per_mm2: f32,
    /// Focus range along the camera axis (mm).
    pub near_mm: f32,
    /// Focus range along the camera axis (mm).
    pub far_mm: f32,
    /// Frame margin (px).
    pub margin_px: f32,
    /// Padding.
    pub _pad: [u32; 3],
    /// The BVH's root node (box min, left_first bits; box max, count bits).
    pub root: [[u32; 4]; 2],
}
crate::shaders::wgsl_layout!(VisParams as "Params", size 80, {
    jobs: 0,
    grid_width: 4,
    shadow_eps_mm: 8,
    cos_max_incidence: 12,
    max_footprint_mm: 16,
    min_density_per_mm2: 20,
    near_mm: 24,
    far_mm: 28,
    margin_px: 32,
    _pad: 36,
    root: 48,
});

impl VisParams {
    /// The parameters of `t` for `jobs` jobs (grid width and root set by the host).
    pub fn new(t: &Thresholds, jobs: u32) -> Self {
        VisParams {
            jobs,
            grid_width: 0,
            shadow_eps_mm: SHADOW_EPS_MM,
            cos_max_incidence: t.cos_max_incidence,
            max_footprint_mm: t.max_footprint_mm,
            min_density_per_mm2: t.min_density_per_mm2,
            near_mm: t.near_mm,
            far_mm: t.far_mm,
            margin_px: t.margin_px,
            _pad: [0; 3],
            root: [[0; 4]; 2],
        }
    }
}
