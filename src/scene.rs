//! Scene files (TOML) for scan synthesis: the rig (a preset and/or explicit camera and
//! projector), the meshes with their transforms and albedo, the light, the sensor, and the
//! projected patterns. Paths inside a scene file are relative to it.
//!
//! ```toml
//! seed = 7                 # noise seed: the same seed gives the same bytes
//! supersampling = 2        # samples per pixel along each axis (anti-aliased edges)
//!
//! [rig]
//! preset = "paper"         # paper | paper-12mp; tables below override single fields
//! [rig.camera.distortion]
//! k1 = -0.2
//! [rig.camera.pose]
//! roll_deg = 5.0
//!
//! [patterns]               # GCLS along the projector columns (the defaults)
//! axes = ["columns"]
//! period_px = 8
//! line_width_px = 2
//! inverse = true
//!
//! [light]
//! white_level = 0.75       # fraction of full scale: albedo 1, facing the projector, full white
//! ambient_level = 0.02     # fraction of full scale for albedo 1
//! projector_black_level = 0.03
//! projector_blur_px = 0.5  # projector defocus, Gaussian σ (projector px)
//! projector_gamma = 1.0    # projector response: blurred level P gives P^gamma (1: linear)
//!
//! [sensor]
//! bit_depth = 8
//! full_well_e = 10000.0
//! read_noise_e = 8.0
//! blur_px = 0.0            # camera defocus, Gaussian σ (camera px)
//! noise = true
//! # jpeg_quality = 90      # JPEG round trip of every frame (off when absent)
//! # vignetting = [-0.3, 0.0]  # irradiance × (1 + k1·r² + k2·r⁴), r = 1 at the far corner
//! color = "gray"           # gray | rgb | bayer_rggb | bayer_bggr | bayer_grbg | bayer_gbrg
//! channel_gains = [0.6, 1.0, 0.45]  # camera response [r, g, b] to the projector's white
//!
//! [material]
//! # subsurface = { fraction = 0.3, radius_mm = 2.0 }  # share of the light re-emitted after
//! #   a Gaussian spread of σ radius_mm across the surface (off when absent)
//! # interreflection = { samples = 16 }  # one bounce between the meshes, rays per pixel
//!
//! [[mesh]]
//! part = "gauge"           # plane | gauge | stepped | sphere | obj
//! translate_mm = [0.0, 0.0, 0.0]
//! rotate_deg = [0.0, 0.0, 0.0]   # about X, then Y, then Z
//! albedo = 0.8
//! ```

use std::path::{Path, PathBuf};

use glam::{Mat4, Vec3};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::mesh::{GaugeSpec, Mesh, SteppedSpec};
use crate::pattern::{Axis, PatternSet, Projector};
use crate::rig::{Preset, Rig, RigSpec};

/// The whole scene file.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneFile {
    /// Noise seed.
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// Samples per pixel along each axis (1..=8).
    #[serde(default = "default_ss")]
    pub supersampling: u32,
    /// The rig.
    pub rig: RigSpec,
    /// The projected patterns.
    #[serde(default)]
    pub patterns: PatternSpec,
    /// Light.
    #[serde(default)]
    pub light: LightSpec,
    /// Camera sensor.
    #[serde(default)]
    pub sensor: SensorSpec,
    /// Light transport in the surfaces (off by default).
    #[serde(default, skip_serializing_if = "MaterialSpec::is_off")]
    pub material: MaterialSpec,
    /// The meshes.
    #[serde(default)]
    pub mesh: Vec<MeshSpec>,
}

/// `[material]`: light transport beyond the direct Lambertian reflection, every effect off
/// by default.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MaterialSpec {
    /// Subsurface scattering and other short-range global light transport: a share of the
    /// light leaving each surface point left it after a spread across the surface (Gupta et
    /// al., IJCV 2013). Off when absent.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub subsurface: Option<SubsurfaceSpec>,
    /// One-bounce interreflection between the mesh surfaces (Lambertian, the meshes' albedo).
    /// Off when absent.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub interreflection: Option<InterreflectionSpec>,
}

/// `[material] interreflection = { samples }`: every camera pixel's surface point receives the
/// projector light once reflected by the other surface points it sees, estimated from
/// `samples` cosine-weighted rays over its hemisphere (a fixed sequence per pixel).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InterreflectionSpec {
    /// Bounce rays per camera pixel, 1..=[`MAX_INTERREFLECTION_SAMPLES`].
    pub samples: u32,
}

/// The most bounce rays per camera pixel `[material] interreflection` takes.
pub const MAX_INTERREFLECTION_SAMPLES: u32 = 256;

impl MaterialSpec {
    /// Whether every effect is off (the default).
    pub fn is_off(&self) -> bool {
        *self == MaterialSpec::default()
    }
}

/// `[material] subsurface = { fraction, radius_mm }`: the irradiance `E` of every camera pixel
/// becomes `(1 − fraction)·E + fraction·S(E)`, `S` a normalised Gaussian spread of σ
/// `radius_mm` over the surface (weights from the 3-D distance between the pixels' surface
/// points, so background and other surfaces take no share).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SubsurfaceSpec {
    /// Share of the light re-emitted after the spread, 0..=1.
    pub fraction: f32,
    /// Gaussian σ of the spread across the surface (mm), positive.
    pub radius_mm: f32,
}

/// The most camera px the subsurface spread reaches along a row or column: 3σ at the nominal
/// footprint (64 px: 129 taps a pass).
pub const MAX_SUBSURFACE_REACH_PX: u32 = 64;

impl SubsurfaceSpec {
    /// Camera px each pass of the spread reaches on either side: 3σ at `footprint_mm` (mm per
    /// camera px, [`Rig::camera_footprint_mm`]), rounded up, at least 1.
    pub fn reach_px(&self, footprint_mm: f32) -> u32 {
        ((3.0 * self.radius_mm as f64 / footprint_mm as f64).ceil() as u32).max(1)
    }
}

fn default_seed() -> u64 {
    1
}
fn default_ss() -> u32 {
    2
}

/// Which pattern set the projector throws.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PatternSpec {
    /// Coded axes.
    pub axes: Vec<Axis>,
    /// Line period (projector px); the Gray step equals it.
    pub period_px: u32,
    /// Line width (projector px).
    pub line_width_px: u32,
    /// Inverse Gray frames.
    pub inverse: bool,
    /// Plain Gray code without line shift, this many px per code step.
    pub gray_only_unit_px: Option<u32>,
}

impl Default for PatternSpec {
    fn default() -> Self {
        PatternSpec {
            axes: vec![Axis::Columns],
            period_px: 8,
            line_width_px: 2,
            inverse: true,
            gray_only_unit_px: None,
        }
    }
}

impl PatternSpec {
    /// The pattern set for a projector of `width × height` px.
    pub fn pattern_set(&self, width: u32, height: u32) -> Result<PatternSet> {
        let projector = Projector { width, height };
        match self.gray_only_unit_px {
            Some(unit) => PatternSet::gray_only(projector, &self.axes, unit, self.inverse),
            None => PatternSet::gcls(
                projector,
                &self.axes,
                self.period_px,
                self.line_width_px,
                self.inverse,
            ),
        }
    }
}

/// Light levels.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LightSpec {
    /// Signal (fraction of full scale) of albedo 1 facing the projector at its reference
    /// distance (where its axis meets Z = 0) under full white.
    pub white_level: f32,
    /// Signal (fraction of full scale) of albedo 1 from ambient light alone.
    pub ambient_level: f32,
    /// The projector's black as a fraction of its white.
    pub projector_black_level: f32,
    /// Projector defocus, Gaussian σ (projector px).
    pub projector_blur_px: f32,
    /// Projector response exponent γ (0.25..=4): the projector emits `P^γ` of its white where
    /// the blurred pattern level is `P` (0..1), before the black level is added. 1 (the
    /// default) is a linear projector.
    #[serde(skip_serializing_if = "is_linear")]
    pub projector_gamma: f32,
}

fn is_linear(gamma: &f32) -> bool {
    *gamma == 1.0
}

impl Default for LightSpec {
    fn default() -> Self {
        LightSpec {
            white_level: 0.75,
            ambient_level: 0.02,
            projector_black_level: 0.03,
            projector_blur_px: 0.5,
            projector_gamma: 1.0,
        }
    }
}

/// The camera sensor.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SensorSpec {
    /// Bits per sample: 8, 10, 12 or 16.
    pub bit_depth: u32,
    /// Electrons at full scale.
    pub full_well_e: f32,
    /// Read noise (electrons, σ).
    pub read_noise_e: f32,
    /// Camera defocus, Gaussian σ (camera px), at most 5.
    pub blur_px: f32,
    /// Shot and read noise on (off gives the noise-free image).
    pub noise: bool,
    /// JPEG compression of every frame at this quality (1..=100, the `image` crate's
    /// baseline encoder, 4:4:4 gray), off when absent: the frames carry the codec's artefacts
    /// (8-bit sensors only) and are stored losslessly as PNG. Applied on the host to the
    /// frames of either twin.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub jpeg_quality: Option<u8>,
    /// Camera vignetting `[k1, k2]`, off when absent: pixel (x, y) receives
    /// `V = 1 + k1·r² + k2·r⁴` of its irradiance (after the camera blur, before noise), `r` the
    /// distance of the pixel centre from the principal point over that of the image corner
    /// farthest from it (r = 1 there). V must lie within (0, 1] for r in 0..=1.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vignetting: Option<[f32; 2]>,
    /// The frames' colour ([`SensorColor`]): `"gray"` (the default), `"rgb"` (3-channel
    /// frames) or a raw Bayer mosaic `"bayer_rggb"`, `"bayer_bggr"`, `"bayer_grbg"`,
    /// `"bayer_gbrg"` (one channel, each pixel through its colour filter).
    #[serde(skip_serializing_if = "is_gray")]
    pub color: String,
    /// The camera's response `[r, g, b]` to the projector's white light through each colour
    /// filter, each within (0, 1]: a colour channel receives its gain times the irradiance
    /// (after vignetting, before noise). Read only when `color` is not `"gray"`.
    #[serde(skip_serializing_if = "is_default_gains")]
    pub channel_gains: [f32; 3],
}

fn is_gray(color: &String) -> bool {
    color == "gray"
}

/// The default of `[sensor] channel_gains`: a colour camera's typical response to a white
/// LED projector, green strongest.
pub const DEFAULT_CHANNEL_GAINS: [f32; 3] = [0.6, 1.0, 0.45];

fn is_default_gains(g: &[f32; 3]) -> bool {
    *g == DEFAULT_CHANNEL_GAINS
}

/// The colour of synthesized frames, `[sensor] color`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SensorColor {
    /// One channel, no colour filter (no gain applied).
    Gray,
    /// Three channels per pixel, each the irradiance times its channel gain, with its own
    /// noise; written as RGB PNG frames.
    Rgb,
    /// A raw single-channel Bayer mosaic: pixel (x, y) takes the gain of its filter colour,
    /// `cell[(x & 1) + 2·(y & 1)]` (0 red, 1 green, 2 blue); written without demosaicing.
    Bayer([usize; 4]),
}

impl SensorColor {
    /// The names `[sensor] color` accepts.
    pub const NAMES: [&'static str; 6] = [
        "gray",
        "rgb",
        "bayer_rggb",
        "bayer_bggr",
        "bayer_grbg",
        "bayer_gbrg",
    ];

    /// Parses a `[sensor] color` value.
    pub fn parse(name: &str) -> Result<SensorColor> {
        Ok(match name {
            "gray" => SensorColor::Gray,
            "rgb" => SensorColor::Rgb,
            "bayer_rggb" => SensorColor::Bayer([0, 1, 1, 2]),
            "bayer_bggr" => SensorColor::Bayer([2, 1, 1, 0]),
            "bayer_grbg" => SensorColor::Bayer([1, 0, 2, 1]),
            "bayer_gbrg" => SensorColor::Bayer([1, 2, 0, 1]),
            _ => {
                return Err(Error::param(
                    "sensor.color",
                    format!("must be one of {:?}, got {name:?}", SensorColor::NAMES),
                ))
            }
        })
    }
}

impl SensorSpec {
    /// The parsed `color` (an error naming `sensor.color` for an unknown value).
    pub fn color(&self) -> Result<SensorColor> {
        SensorColor::parse(&self.color)
    }
}

impl Default for SensorSpec {
    fn default() -> Self {
        SensorSpec {
            bit_depth: 8,
            full_well_e: 10_000.0,
            read_noise_e: 8.0,
            blur_px: 0.0,
            noise: true,
            jpeg_quality: None,
            vignetting: None,
            color: "gray".to_string(),
            channel_gains: DEFAULT_CHANNEL_GAINS,
        }
    }
}

/// Which part a mesh entry is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Part {
    /// A flat rectangle at Z = 0 (`size_mm`).
    Plane,
    /// The paper's gauge block with four shallow slots (`gauge`).
    Gauge,
    /// A base with two steps and two slots (`stepped`).
    Stepped,
    /// An icosphere (`radius_mm`, `subdivisions`).
    Sphere,
    /// A Wavefront OBJ file (`path`).
    Obj,
}

/// One mesh of the scene.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MeshSpec {
    /// The part.
    pub part: Part,
    /// OBJ file, relative to the scene file.
    #[serde(default)]
    pub path: Option<PathBuf>,
    /// Plane size `[x, y]` (mm).
    #[serde(default = "default_plane")]
    pub size_mm: [f32; 2],
    /// Sphere radius (mm).
    #[serde(default = "default_radius")]
    pub radius_mm: f32,
    /// Sphere subdivisions (20·4ⁿ triangles).
    #[serde(default = "default_subdivisions")]
    pub subdivisions: u32,
    /// Gauge block geometry.
    #[serde(default)]
    pub gauge: GaugeSpec,
    /// Stepped part geometry.
    #[serde(default)]
    pub stepped: SteppedSpec,
    /// Uniform scale applied first.
    #[serde(default = "default_scale")]
    pub scale: f32,
    /// Rotations about X, then Y, then Z (degrees), after the scale.
    #[serde(default)]
    pub rotate_deg: [f32; 3],
    /// Translation (mm), last.
    #[serde(default)]
    pub translate_mm: [f32; 3],
    /// Lambertian albedo (0..1).
    #[serde(default = "default_albedo")]
    pub albedo: f32,
    /// An albedo texture (PNG/TIFF/..., gray or RGB as Rec. 709 luma, 0..1), relative to the
    /// scene file, multiplying `albedo` through the mesh's texture coordinates (u right, v up,
    /// repeating; nearest texel). The part needs uvs: plane, gauge, stepped, or an OBJ with them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub texture: Option<PathBuf>,
}

fn default_plane() -> [f32; 2] {
    [400.0, 300.0]
}
fn default_radius() -> f32 {
    25.0
}
fn default_subdivisions() -> u32 {
    5
}
fn default_scale() -> f32 {
    1.0
}
fn default_albedo() -> f32 {
    0.8
}

impl MeshSpec {
    /// The transform of this entry.
    pub fn transform(&self) -> Mat4 {
        let [rx, ry, rz] = self.rotate_deg.map(f32::to_radians);
        Mat4::from_translation(Vec3::from(self.translate_mm))
            * Mat4::from_rotation_z(rz)
            * Mat4::from_rotation_y(ry)
            * Mat4::from_rotation_x(rx)
            * Mat4::from_scale(Vec3::splat(self.scale))
    }

    /// Builds the mesh in world coordinates; `base` resolves relative paths; `field` names the
    /// entry in errors.
    pub fn build(&self, base: &Path, field: &str) -> Result<Mesh> {
        if !(0.0..=1.0).contains(&self.albedo) {
            return Err(Error::param(
                &format!("{field}.albedo"),
                format!("must be within 0..1, got {}", self.albedo),
            ));
        }
        if !(self.scale > 0.0) {
            return Err(Error::param(&format!("{field}.scale"), "must be positive"));
        }
        let mesh = match self.part {
            Part::Plane => {
                if !(self.size_mm[0] > 0.0 && self.size_mm[1] > 0.0) {
                    return Err(Error::param(
                        &format!("{field}.size_mm"),
                        "must be positive",
                    ));
                }
                Mesh::plane(self.size_mm[0], self.size_mm[1])
            }
            Part::Gauge => Mesh::gauge_block(&self.gauge)?,
            Part::Stepped => Mesh::stepped_part(&self.stepped)?,
            Part::Sphere => {
                if !(self.radius_mm > 0.0) || self.subdivisions > 9 {
                    return Err(Error::param(
                        &format!("{field}.radius_mm/subdivisions"),
                        "radius must be positive and subdivisions at most 9",
                    ));
                }
                Mesh::sphere(self.radius_mm, self.subdivisions)
            }
            Part::Obj => {
                let path = self.path.as_ref().ok_or_else(|| {
                    Error::param(&format!("{field}.path"), "an obj part needs a path")
                })?;
                Mesh::load_obj(&base.join(path))?
            }
        };
        Ok(mesh.transformed(self.transform()))
    }
}

/// A loaded scene: the validated rig and pattern set, the meshes merged in world coordinates
/// with an albedo per triangle, and the settings.
#[derive(Clone, Debug)]
pub struct Scene {
    /// The scene file as read (with the preset expanded).
    pub file: SceneFile,
    /// The rig.
    pub rig: Rig,
    /// The pattern set, for the rig's projector.
    pub patterns: PatternSet,
    /// All meshes merged (world, mm).
    pub mesh: Mesh,
    /// Albedo of every triangle of `mesh`.
    pub albedo: Vec<f32>,
    /// Albedo textures, when a mesh has one.
    pub textures: Option<Textures>,
}

/// Albedo textures in the layout the `raycast` kernel reads, one `vec4` array: for every
/// triangle t, entries `2t` = (u0, v0, u1, v1) and `2t+1` = (u2, v2, texel offset bits, width |
/// height << 16 bits), offset `u32::MAX` for an untextured triangle; then from entry
/// `2 · triangles` the gray texels (0..1), four per entry, row-major with row 0 at the top.
#[derive(Clone, Debug, Default)]
pub struct Textures {
    /// The packed array.
    pub data: Vec<[f32; 4]>,
    /// Index of the first texel entry (`2 · triangles`).
    pub texel_base: u32,
}

/// The most `[[mesh]]` entries of a scene.
pub const MAX_MESHES: usize = 1024;
/// Memory per scene triangle (bytes): the merged mesh (about 18), its albedo (4), texture
/// coordinates (32) and the BVH with its build (about 250).
pub const SCENE_BYTES_PER_TRIANGLE: u64 = 300;

/// Peak memory (bytes) of synthesizing `pixels` camera pixels with `frames` frames of
/// `bit_depth` bits: the frames at their sample width (`F·b` per pixel), the truth (XYZ,
/// normal, projector uv, mask: 33 bytes per pixel) and the height map written with it (4).
/// Meshes, the BVH and the per-band geometry come on top; they do not scale with the camera.
pub fn synth_peak_bytes(pixels: u64, frames: u64, bit_depth: u32) -> Result<u64> {
    let b = if bit_depth > 8 { 2 } else { 1 };
    let per_px = frames
        .checked_mul(b)
        .and_then(|f| f.checked_add(37))
        .ok_or_else(|| {
            Error::limits(
                "rig.camera.width/height",
                format!("{frames} frames of {b} bytes a pixel overflows 64 bits"),
                format!("{} (u64::MAX)", u64::MAX),
            )
        })?;
    crate::limits::product("rig.camera.width/height", &[pixels, per_px])
}

/// Loads a texture as gray values 0..1 (Rec. 709 luma for colour), row-major.
fn load_texture(path: &Path, field: &str) -> Result<(u32, u32, Vec<f32>)> {
    crate::limits::check_regular_file(path, field)?;
    let img = image::open(path).map_err(|e| Error::Image {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    let g = img.to_luma32f();
    let (w, h) = g.dimensions();
    if w == 0 || h == 0 || w > 0xffff || h > 0xffff {
        return Err(Error::param(
            field,
            format!("{}: texture must be 1..65535 px a side", path.display()),
        ));
    }
    Ok((w, h, g.into_raw()))
}

/// Checks `sensor.vignetting = [k1, k2]`: finite, and `V(s) = 1 + k1·s + k2·s²` (s = r²)
/// within (0, 1] over s in 0..=1: at s = 1 and, for a parabola turning inside, at its vertex.
fn check_vignetting([k1, k2]: [f32; 2]) -> Result<()> {
    let err = |why: String| Err(Error::param("sensor.vignetting", why));
    if !(k1.is_finite() && k2.is_finite()) {
        return err(format!("[k1, k2] must be finite, got [{k1}, {k2}]"));
    }
    let (k1, k2) = (k1 as f64, k2 as f64);
    let v = |s: f64| 1.0 + k1 * s + k2 * s * s;
    let mut at = vec![1.0];
    if k2 != 0.0 {
        let vertex = -k1 / (2.0 * k2);
        if vertex > 0.0 && vertex < 1.0 {
            at.push(vertex);
        }
    }
    for s in at {
        let f = v(s);
        if !(f > 0.0 && f <= 1.0) {
            return err(format!(
                "1 + k1·r² + k2·r⁴ must lie within (0, 1] for r in 0..=1; [{k1}, {k2}] gives {f:.4} at r = {:.3}",
                s.sqrt()
            ));
        }
    }
    Ok(())
}

/// Checks `material.subsurface`: a fraction within 0..=1 and a positive radius whose reach
/// ([`SubsurfaceSpec::reach_px`]) at `rig`'s nominal camera footprint is at most
/// [`MAX_SUBSURFACE_REACH_PX`].
fn check_subsurface(s: SubsurfaceSpec, rig: &Rig) -> Result<()> {
    if !(0.0..=1.0).contains(&s.fraction) {
        return Err(Error::param(
            "material.subsurface.fraction",
            format!("must be within 0..=1, got {}", s.fraction),
        ));
    }
    if !(s.radius_mm > 0.0) {
        return Err(Error::param(
            "material.subsurface.radius_mm",
            format!("must be positive, got {}", s.radius_mm),
        ));
    }
    let footprint = rig.camera_footprint_mm();
    let reach = s.reach_px(footprint);
    let max = MAX_SUBSURFACE_REACH_PX;
    if reach > max {
        return Err(Error::param(
            "material.subsurface.radius_mm",
            format!(
                "{} mm spreads over 3σ = {reach} camera px at this rig's {footprint:.4} mm per px; at most {max} px",
                s.radius_mm
            ),
        ));
    }
    Ok(())
}

/// Deep-merges `over` into `base` (tables recursively, everything else replaced).
fn merge(base: &mut toml::Value, over: toml::Value) {
    match (base, over) {
        (toml::Value::Table(b), toml::Value::Table(o)) => {
            for (k, v) in o {
                // An explicit pose matrix replaces a preset's look-at instead of merging with it.
                let replaces = k == "pose" && v.get("matrix").is_some();
                match b.get_mut(&k).filter(|_| !replaces) {
                    Some(slot) => merge(slot, v),
                    None => {
                        b.insert(k, v);
                    }
                }
            }
        }
        (slot, v) => *slot = v,
    }
}

/// The `gcls synth` flags that override a scene file; `None` (and `no_inverse` false) keeps
/// the file's value.
#[derive(Clone, Debug, Default)]
pub struct SceneOverrides {
    /// `--axes`: the coded axes.
    pub axes: Option<Vec<Axis>>,
    /// `--period`: the line period (projector px).
    pub period_px: Option<u32>,
    /// `--gray-only-unit`: plain Gray code with this many px per step.
    pub gray_only_unit_px: Option<u32>,
    /// `--no-inverse`: leave out the inverse Gray frames.
    pub no_inverse: bool,
    /// `--supersampling`: samples per pixel along each axis.
    pub supersampling: Option<u32>,
    /// `--seed`: the noise seed.
    pub seed: Option<u64>,
}

impl SceneFile {
    /// Lays `o` over the file; a zero period or unit is refused naming its flag.
    pub fn apply_overrides(&mut self, o: &SceneOverrides) -> Result<()> {
        if let Some(a) = &o.axes {
            self.patterns.axes = a.clone();
        }
        if let Some(p) = o.period_px {
            crate::limits::check_positive_px("--period", p)?;
            self.patterns.period_px = p;
        }
        if let Some(u) = o.gray_only_unit_px {
            crate::limits::check_positive_px("--gray-only-unit", u)?;
            self.patterns.gray_only_unit_px = Some(u);
        }
        if o.no_inverse {
            self.patterns.inverse = false;
        }
        if let Some(ss) = o.supersampling {
            self.supersampling = ss;
        }
        if let Some(seed) = o.seed {
            self.seed = seed;
        }
        Ok(())
    }
}

impl Scene {
    /// Reads and validates a scene file.
    pub fn load(path: &Path) -> Result<Scene> {
        crate::io::note_input(path);
        let text = crate::limits::read_regular_text(path, "the scene file")?;
        let base = path.parent().unwrap_or(Path::new("."));
        Scene::parse(&text, path, base)
    }

    /// Reads the scene file at `path` ([`Scene::load`]), lays `overrides` over it and
    /// validates the result again.
    pub fn load_with(path: &Path, overrides: &SceneOverrides) -> Result<Scene> {
        let loaded = Scene::load(path)?;
        let mut file = loaded.file.clone();
        file.apply_overrides(overrides)?;
        let base = path.parent().unwrap_or(Path::new("."));
        Scene::from_file(file, base)
    }

    /// Parses scene `text`; `path` names it in errors and `base` resolves its relative paths.
    pub fn parse(text: &str, path: &Path, base: &Path) -> Result<Scene> {
        let manifest = |message: String| Error::Manifest {
            path: path.to_path_buf(),
            message,
        };
        let mut value: toml::Value = toml::from_str(text).map_err(|e| manifest(e.to_string()))?;
        // Expand `rig.preset` into a full rig, then lay the file's own rig fields over it.
        if let Some(rig) = value.get_mut("rig").and_then(|r| r.as_table_mut()) {
            if let Some(preset) = rig.remove("preset") {
                let preset: Preset = preset
                    .try_into()
                    .map_err(|e: toml::de::Error| manifest(format!("rig.preset: {e}")))?;
                let mut expanded = toml::Value::try_from(preset.rig())
                    .map_err(|e| manifest(format!("rig.preset: {e}")))?;
                merge(&mut expanded, toml::Value::Table(std::mem::take(rig)));
                *rig = expanded.as_table().cloned().unwrap_or_default();
            }
        }
        crate::limits::check_finite_toml(&value, path)?;
        let file: SceneFile = value
            .try_into()
            .map_err(|e: toml::de::Error| manifest(e.to_string()))?;
        Scene::from_file(file, base)
    }

    /// Validates a parsed scene file and builds its meshes.
    pub fn from_file(file: SceneFile, base: &Path) -> Result<Scene> {
        // Every float of the scene (the preset's included) must be finite; the field is named.
        let value = toml::Value::try_from(&file)
            .map_err(|e| Error::param("scene", format!("cannot check the scene's numbers: {e}")))?;
        if let Some((field, v)) = crate::limits::first_non_finite(&value) {
            return Err(Error::param(&field, format!("{v} is not finite")));
        }
        if !(1..=8).contains(&file.supersampling) {
            return Err(Error::param("supersampling", "must be 1..=8"));
        }
        let s = &file.sensor;
        if ![8, 10, 12, 16].contains(&s.bit_depth) {
            return Err(Error::param(
                "sensor.bit_depth",
                format!("must be 8, 10, 12 or 16, got {}", s.bit_depth),
            ));
        }
        if !(s.full_well_e > 0.0) || !(s.read_noise_e >= 0.0) {
            return Err(Error::param(
                "sensor.full_well_e/read_noise_e",
                "full well must be positive and read noise non-negative",
            ));
        }
        if !(0.0..=5.0).contains(&s.blur_px) {
            return Err(Error::param("sensor.blur_px", "must be within 0..=5 px"));
        }
        if let Some(q) = s.jpeg_quality {
            if !(1..=100).contains(&q) || s.bit_depth != 8 {
                return Err(Error::param(
                    "sensor.jpeg_quality",
                    format!(
                        "must be 1..=100 with an 8-bit sensor, got quality {q} at {} bits",
                        s.bit_depth
                    ),
                ));
            }
        }
        if let Some(k) = s.vignetting {
            check_vignetting(k)?;
        }
        let color = s.color()?;
        if color != SensorColor::Gray {
            let g = s.channel_gains;
            if !g.iter().all(|g| g.is_finite() && *g > 0.0 && *g <= 1.0) {
                return Err(Error::param(
                    "sensor.channel_gains",
                    format!("[r, g, b] must each lie within (0, 1], got {g:?}"),
                ));
            }
        }
        if color == SensorColor::Rgb && s.jpeg_quality.is_some() {
            return Err(Error::param(
                "sensor.jpeg_quality",
                "the JPEG round trip takes one-channel frames (color \"gray\" or a Bayer mosaic), not \"rgb\"",
            ));
        }
        let l = &file.light;
        if !(l.white_level > 0.0) || !(l.ambient_level >= 0.0) {
            return Err(Error::param(
                "light.white_level/ambient_level",
                "white must be positive and ambient non-negative",
            ));
        }
        if !(0.0..1.0).contains(&l.projector_black_level) {
            return Err(Error::param(
                "light.projector_black_level",
                "must be within 0..1",
            ));
        }
        if !(0.0..=8.0).contains(&l.projector_blur_px) {
            return Err(Error::param(
                "light.projector_blur_px",
                "must be within 0..=8 px",
            ));
        }
        if !(0.25..=4.0).contains(&l.projector_gamma) {
            return Err(Error::param(
                "light.projector_gamma",
                format!("must be within 0.25..=4, got {}", l.projector_gamma),
            ));
        }
        let rig = Rig::new(&file.rig)?;
        if let Some(ss) = file.material.subsurface {
            check_subsurface(ss, &rig)?;
        }
        if let Some(ir) = file.material.interreflection {
            if !(1..=MAX_INTERREFLECTION_SAMPLES).contains(&ir.samples) {
                return Err(Error::param(
                    "material.interreflection.samples",
                    format!(
                        "must be 1..={MAX_INTERREFLECTION_SAMPLES} bounce rays per pixel, got {}",
                        ir.samples
                    ),
                ));
            }
        }
        let patterns = file
            .patterns
            .pattern_set(rig.projector.width, rig.projector.height)?;
        let cam = &rig.camera;
        let px = crate::limits::check_pixels("rig.camera.width/height", cam.width, cam.height)?;
        crate::limits::check_memory(
            "rig.camera.width/height",
            &format!(
                "synthesizing {}x{} px x {} frames",
                cam.width,
                cam.height,
                patterns.frames().len()
            ),
            synth_peak_bytes(px, patterns.frames().len() as u64, s.bit_depth)?,
        )?;
        if file.mesh.is_empty() {
            return Err(Error::param("mesh", "the scene has no [[mesh]] entry"));
        }
        crate::limits::check_count("mesh", file.mesh.len() as u64, 1, MAX_MESHES as u64).map_err(
            |_| {
                Error::param(
                    "mesh",
                    format!(
                        "{} [[mesh]] entries, more than the {MAX_MESHES} a scene may have",
                        file.mesh.len()
                    ),
                )
            },
        )?;
        // The built-in parts' triangles, before any is built (an OBJ's are bounded by its file).
        let triangles: u64 = file
            .mesh
            .iter()
            .map(|m| match m.part {
                Part::Sphere => 20u64 << (2 * m.subdivisions.min(9)),
                _ => 0,
            })
            .sum();
        crate::limits::check_items_memory(
            "mesh",
            &format!("the scene's {triangles} sphere triangles"),
            triangles,
            SCENE_BYTES_PER_TRIANGLE,
        )?;
        let mut mesh = Mesh {
            positions: Vec::new(),
            triangles: Vec::new(),
            uvs: None,
        };
        let mut albedo = Vec::new();
        let mut tex_uv: Vec<[f32; 4]> = Vec::new();
        let mut texels: Vec<f32> = Vec::new();
        let mut textured = false;
        for (k, spec) in file.mesh.iter().enumerate() {
            let field = format!("mesh[{k}]");
            let m = spec.build(base, &field)?;
            albedo.extend(std::iter::repeat_n(spec.albedo, m.triangles.len()));
            match &spec.texture {
                Some(path) => {
                    let uvs = m.uvs.as_ref().ok_or_else(|| {
                        Error::param(
                            &format!("{field}.texture"),
                            "this part has no texture coordinates",
                        )
                    })?;
                    let (w, h, t) = load_texture(&base.join(path), &format!("{field}.texture"))?;
                    let offset = texels.len() as u32;
                    texels.extend(t);
                    for tri in &m.triangles {
                        let [a, b, c] = tri.map(|i| uvs[i as usize]);
                        tex_uv.push([a.x, a.y, b.x, b.y]);
                        tex_uv.push([
                            c.x,
                            c.y,
                            f32::from_bits(offset),
                            f32::from_bits(w | h << 16),
                        ]);
                    }
                    textured = true;
                }
                None => {
                    for _ in &m.triangles {
                        tex_uv.push([0.0; 4]);
                        tex_uv.push([0.0, 0.0, f32::from_bits(u32::MAX), 0.0]);
                    }
                }
            }
            mesh.append(&m);
        }
        let textures = textured.then(|| {
            let texel_base = tex_uv.len() as u32;
            let mut data = tex_uv;
            data.extend(texels.chunks(4).map(|c| {
                let mut e = [0.0; 4];
                e[..c.len()].copy_from_slice(c);
                e
            }));
            Textures { data, texel_base }
        });
        Ok(Scene {
            file,
            rig,
            patterns,
            mesh,
            albedo,
            textures,
        })
    }
}
