//! Image stacks: a directory of frames plus a manifest, `stack.json`, that says what every
//! frame is. The manifest can describe stacks in any frame order (ours, OpenCV's, a camera
//! vendor's) because each file is listed with its role. Frames are read in parallel.
//!
//! RGB frames are converted to luminance with the Rec. 709 weights
//! `Y = 0.2126 R + 0.7152 G + 0.0722 B`, in integers rounded to nearest
//! (8-bit: `(54 R + 183 G + 19 B + 128) >> 8`; 16-bit: `(13933 R + 46871 G + 4732 B + 32768) >> 16`).
//! Alpha is ignored.

use std::collections::HashSet;
use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::pattern::{Axis, FrameRole, PatternSet};

mod band;
pub use band::{BandReader, FrameReader};

/// The manifest's file name inside a stack directory.
pub const MANIFEST_NAME: &str = "stack.json";
/// The value of the manifest's `format` field.
pub const FORMAT: &str = "gcls-stack";

/// The camera that recorded a stack.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct CameraInfo {
    /// Width (px).
    pub width: u32,
    /// Height (px).
    pub height: u32,
    /// Significant bits per sample: 8 (8-bit files), or 10, 12 or 16 (16-bit files).
    pub bit_depth: u32,
}

impl CameraInfo {
    /// The largest sample value, `2^bit_depth - 1`.
    pub fn full_scale(&self) -> f32 {
        ((1u64 << self.bit_depth) - 1) as f32
    }
}

/// One frame file and its role.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FrameEntry {
    /// File name, relative to the manifest's directory.
    pub file: String,
    /// What the frame shows.
    #[serde(flatten)]
    pub role: FrameRole,
}

/// The manifest of a stack (`stack.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// Always `"gcls-stack"`.
    pub format: String,
    /// Format version, 1.
    pub version: u32,
    /// The camera.
    pub camera: CameraInfo,
    /// The projected pattern set.
    pub pattern: PatternSet,
    /// Every frame, in any order.
    pub frames: Vec<FrameEntry>,
}

/// Frame indices by role: what the decoder needs to find each frame.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct RoleTable {
    /// Index of the white frame.
    pub white: usize,
    /// Index of the black frame.
    pub black: usize,
    /// Per axis index (0 columns, 1 rows): gray frame of bit b, or None when the axis is not coded.
    pub gray: [Vec<usize>; 2],
    /// Per axis: inverse gray frame of bit b (empty without inverses).
    pub gray_inverse: [Vec<usize>; 2],
    /// Per axis: line-shift frame of shift k.
    pub line: [Vec<usize>; 2],
}

impl Manifest {
    /// A manifest for `pattern` recorded by `camera`, frames in the default order, named
    /// `f000_white.png`, `f001_black.png`, ...
    pub fn for_pattern(pattern: &PatternSet, camera: CameraInfo) -> Self {
        let frames = pattern
            .frames()
            .into_iter()
            .enumerate()
            .map(|(i, role)| FrameEntry {
                file: format!("f{i:03}_{}.png", role.file_stem()),
                role,
            })
            .collect();
        Manifest {
            format: FORMAT.into(),
            version: 1,
            camera,
            pattern: pattern.clone(),
            frames,
        }
    }

    /// The manifest of a directory of captured frames, for `gcls stack`: the image files in
    /// `dir` (PNG, TIFF, BMP, JPEG), in natural name order (digit runs compare as numbers, so
    /// `img2` comes before `img10`), are the frames of `pattern` in its projection order
    /// ([`PatternSet::frames`], the order `gcls patterns` writes). The camera size comes from
    /// the files, which must all have it; the bit depth is `bit_depth`, or else 8 for 8-bit
    /// files and 16 for 16-bit ones.
    pub fn for_directory(
        dir: &Path,
        pattern: &PatternSet,
        bit_depth: Option<u32>,
    ) -> Result<Manifest> {
        pattern.validate()?;
        let manifest_path = dir.join(MANIFEST_NAME);
        let stack_err = |message: String| Error::Stack {
            path: manifest_path.clone(),
            message,
        };
        let mut files: Vec<String> = std::fs::read_dir(dir)
            .map_err(|e| Error::io(dir, e))?
            .filter_map(|e| e.ok())
            .filter(|e| e.file_type().is_ok_and(|t| t.is_file()))
            .filter_map(|e| e.file_name().into_string().ok())
            .filter(|name| !name.starts_with('.') && is_image_name(name))
            .collect();
        files.sort_by(|a, b| natural_cmp(a, b));
        let roles = pattern.frames();
        if files.len() != roles.len() {
            return Err(stack_err(format!(
                "{} image files in {}, but the pattern set has {} frames ({}, …): one file per \
                 frame, named in projection order",
                files.len(),
                dir.display(),
                roles.len(),
                roles
                    .iter()
                    .take(3)
                    .map(|r| r.file_stem())
                    .collect::<Vec<_>>()
                    .join(", ")
            )));
        }
        // Size and sample width from every file's header.
        let headers: Vec<(u32, u32, bool)> = files
            .par_iter()
            .map(|name| {
                let path = dir.join(name);
                let img_err = |message: String| Error::Image {
                    path: path.clone(),
                    message,
                };
                let decoder = image::ImageReader::open(&path)
                    .map_err(|e| Error::io(&path, e))?
                    .with_guessed_format()
                    .map_err(|e| Error::io(&path, e))?
                    .into_decoder()
                    .map_err(|e| img_err(e.to_string()))?;
                use image::ImageDecoder;
                let (w, h) = decoder.dimensions();
                let wide =
                    decoder.color_type().bytes_per_pixel() > decoder.color_type().channel_count();
                Ok((w, h, wide))
            })
            .collect::<Result<_>>()?;
        let (width, height, wide) = headers[0];
        for (name, &(w, h, other_wide)) in files.iter().zip(&headers) {
            if (w, h) != (width, height) {
                return Err(Error::SizeMismatch {
                    path: dir.join(name),
                    width,
                    height,
                    got_width: w,
                    got_height: h,
                });
            }
            if other_wide != wide {
                return Err(Error::BitDepth {
                    path: dir.join(name),
                    expected: format!(
                        "{} samples, as {}",
                        if wide { "16-bit" } else { "8-bit" },
                        files[0]
                    ),
                    got: format!("{} samples", if other_wide { "16-bit" } else { "8-bit" }),
                });
            }
        }
        let camera = CameraInfo {
            width,
            height,
            bit_depth: bit_depth.unwrap_or(if wide { 16 } else { 8 }),
        };
        let manifest = Manifest {
            format: FORMAT.into(),
            version: 1,
            camera,
            pattern: pattern.clone(),
            frames: files
                .into_iter()
                .zip(roles)
                .map(|(file, role)| FrameEntry { file, role })
                .collect(),
        };
        manifest.validate(&manifest_path)?;
        Ok(manifest)
    }

    /// Reads and validates the manifest at `path` (a stack directory or its `stack.json`).
    pub fn load(path: &Path) -> Result<(Manifest, PathBuf)> {
        let file = if path.is_dir() {
            path.join(MANIFEST_NAME)
        } else {
            path.to_path_buf()
        };
        let text = std::fs::read_to_string(&file).map_err(|e| Error::io(&file, e))?;
        let manifest: Manifest = serde_json::from_str(&text).map_err(|e| Error::Manifest {
            path: file.clone(),
            message: e.to_string(),
        })?;
        manifest.validate(&file)?;
        Ok((manifest, file))
    }

    /// Checks the manifest against itself: format, bit depth, pattern, and that every role
    /// the pattern needs is listed exactly once.
    pub fn validate(&self, path: &Path) -> Result<()> {
        let bad = |message: String| {
            Err(Error::Stack {
                path: path.to_path_buf(),
                message,
            })
        };
        if self.format != FORMAT {
            return Err(Error::Manifest {
                path: path.into(),
                message: format!("format is '{}', expected '{FORMAT}'", self.format),
            });
        }
        if self.version != 1 {
            return Err(Error::Manifest {
                path: path.into(),
                message: format!("version {} is not supported (expected 1)", self.version),
            });
        }
        if ![8, 10, 12, 16].contains(&self.camera.bit_depth) {
            return Err(Error::BitDepth {
                path: path.into(),
                expected: "camera.bit_depth of 8, 10, 12 or 16".into(),
                got: self.camera.bit_depth.to_string(),
            });
        }
        if self.camera.width == 0 || self.camera.height == 0 {
            return bad(format!(
                "camera size {}x{} px is empty",
                self.camera.width, self.camera.height
            ));
        }
        self.pattern.validate().map_err(|e| Error::Stack {
            path: path.into(),
            message: e.to_string(),
        })?;
        let mut seen = HashSet::new();
        for (i, f) in self.frames.iter().enumerate() {
            if !seen.insert(f.role) {
                return bad(format!("frame {i} ({}) repeats role {:?}", f.file, f.role));
            }
            let check_axis = |axis: Axis| {
                self.pattern.axis(axis).ok_or_else(|| Error::Stack {
                    path: path.into(),
                    message: format!(
                        "frame {i} ({}) codes axis {} which the pattern does not code",
                        f.file,
                        axis.name()
                    ),
                })
            };
            match f.role {
                FrameRole::Gray { axis, bit, inverse } => {
                    let code = check_axis(axis)?;
                    if bit >= code.gray_bits {
                        return bad(format!(
                            "frame {i} ({}): gray bit {bit} is beyond the {} bits of axis {}",
                            f.file,
                            code.gray_bits,
                            axis.name()
                        ));
                    }
                    if inverse && !self.pattern.inverse {
                        return bad(format!(
                            "frame {i} ({}) is an inverse frame but pattern.inverse is false",
                            f.file
                        ));
                    }
                }
                FrameRole::Line { axis, shift } => {
                    let code = check_axis(axis)?;
                    if shift >= code.line_shifts {
                        return bad(format!(
                            "frame {i} ({}): line shift {shift} is beyond the {} shifts of axis {}",
                            f.file,
                            code.line_shifts,
                            axis.name()
                        ));
                    }
                }
                _ => {}
            }
        }
        for role in self.pattern.frames() {
            if !seen.contains(&role) {
                return bad(format!(
                    "no frame has role {role:?}, which the pattern set needs"
                ));
            }
        }
        Ok(())
    }

    /// Frame indices by role (the manifest must be valid).
    pub fn roles(&self) -> RoleTable {
        let find = |role: FrameRole| {
            self.frames
                .iter()
                .position(|f| f.role == role)
                .expect("validated manifest")
        };
        let mut t = RoleTable {
            white: find(FrameRole::White),
            black: find(FrameRole::Black),
            ..Default::default()
        };
        for code in &self.pattern.axes {
            let a = code.axis.index();
            let axis = code.axis;
            t.gray[a] = (0..code.gray_bits)
                .map(|bit| {
                    find(FrameRole::Gray {
                        axis,
                        bit,
                        inverse: false,
                    })
                })
                .collect();
            if self.pattern.inverse {
                t.gray_inverse[a] = (0..code.gray_bits)
                    .map(|bit| {
                        find(FrameRole::Gray {
                            axis,
                            bit,
                            inverse: true,
                        })
                    })
                    .collect();
            }
            t.line[a] = (0..code.line_shifts)
                .map(|shift| find(FrameRole::Line { axis, shift }))
                .collect();
        }
        t
    }
}

/// The samples of one frame, row-major.
#[derive(Clone, Debug, PartialEq)]
pub enum Samples {
    /// 8-bit samples.
    U8(Vec<u8>),
    /// 16-bit samples (10-, 12- or 16-bit cameras).
    U16(Vec<u16>),
}

impl Samples {
    /// Sample `i` as f32.
    pub fn get(&self, i: usize) -> f32 {
        match self {
            Samples::U8(v) => v[i] as f32,
            Samples::U16(v) => v[i] as f32,
        }
    }

    /// The raw bytes (little-endian for 16-bit).
    pub fn as_bytes(&self) -> &[u8] {
        match self {
            Samples::U8(v) => v,
            Samples::U16(v) => bytemuck::cast_slice(v),
        }
    }
}

/// A stack in memory: its manifest and every frame at its own bit depth (never as f32).
#[derive(Clone, Debug)]
pub struct Stack {
    /// The manifest.
    pub manifest: Manifest,
    /// The frames, in manifest order.
    pub frames: Vec<Samples>,
}

impl Stack {
    /// Reads the stack at `path` (directory or manifest), frames in parallel.
    pub fn read(path: &Path) -> Result<Stack> {
        let mut reader = BandReader::open(path)?;
        let rows = reader.manifest.camera.height;
        let path = reader.manifest_path.clone();
        reader.next_band(rows)?.ok_or_else(|| Error::Stack {
            path,
            message: "the camera has no rows".into(),
        })
    }

    /// Number of camera pixels.
    pub fn pixels(&self) -> usize {
        (self.manifest.camera.width * self.manifest.camera.height) as usize
    }

    /// Writes the stack into directory `out` (PNG frames, then the manifest), atomically.
    pub fn write(&self, out: &Path) -> Result<PathBuf> {
        let dir = crate::io::OutputDir::create(out)?;
        self.write_into(&dir)?;
        dir.commit()
    }

    /// Writes the frames and the manifest into an output directory being assembled.
    pub fn write_into(&self, dir: &crate::io::OutputDir) -> Result<()> {
        let cam = self.manifest.camera;
        self.manifest
            .frames
            .par_iter()
            .zip(&self.frames)
            .try_for_each(|(entry, samples)| match samples {
                Samples::U8(v) => {
                    crate::io::write_png_gray8(&dir.path(&entry.file), cam.width, cam.height, v)
                }
                Samples::U16(v) => {
                    crate::io::write_png_gray16(&dir.path(&entry.file), cam.width, cam.height, v)
                }
            })?;
        crate::io::write_json(&dir.path(MANIFEST_NAME), &self.manifest)
    }
}

fn luma8(r: u8, g: u8, b: u8) -> u8 {
    ((54 * r as u32 + 183 * g as u32 + 19 * b as u32 + 128) >> 8) as u8
}

fn luma16(r: u16, g: u16, b: u16) -> u16 {
    ((13933 * r as u64 + 46871 * g as u64 + 4732 * b as u64 + 32768) >> 16) as u16
}

/// Whether `name` has an extension of an image format gcls reads.
fn is_image_name(name: &str) -> bool {
    let ext = name.rsplit_once('.').map(|(_, e)| e.to_ascii_lowercase());
    matches!(
        ext.as_deref(),
        Some("png" | "tif" | "tiff" | "bmp" | "jpg" | "jpeg")
    )
}

/// Natural order of file names: runs of digits compare by value, everything else by
/// character (`frame2.png` < `frame10.png`).
fn natural_cmp(a: &str, b: &str) -> std::cmp::Ordering {
    let (mut a, mut b) = (a.as_bytes(), b.as_bytes());
    loop {
        match (a.first(), b.first()) {
            (None, None) => return std::cmp::Ordering::Equal,
            (None, Some(_)) => return std::cmp::Ordering::Less,
            (Some(_), None) => return std::cmp::Ordering::Greater,
            (Some(x), Some(y)) if x.is_ascii_digit() && y.is_ascii_digit() => {
                let da = a.iter().take_while(|c| c.is_ascii_digit()).count();
                let db = b.iter().take_while(|c| c.is_ascii_digit()).count();
                let (na, nb) = (&a[..da], &b[..db]);
                // Compare by value: strip leading zeros, then by length, then digit by digit.
                let strip = |n: &[u8]| {
                    let z = n.iter().take_while(|&&c| c == b'0').count();
                    n[z..].to_vec()
                };
                let (va, vb) = (strip(na), strip(nb));
                let ord = va.len().cmp(&vb.len()).then(va.cmp(&vb)).then(da.cmp(&db));
                if ord != std::cmp::Ordering::Equal {
                    return ord;
                }
                a = &a[da..];
                b = &b[db..];
            }
            (Some(x), Some(y)) => {
                if x != y {
                    return x.cmp(y);
                }
                a = &a[1..];
                b = &b[1..];
            }
        }
    }
}

/// Reads one frame and converts it to the manifest's bit depth (gray or RGB in).
pub fn read_frame(
    path: &Path,
    index: usize,
    entry: &FrameEntry,
    camera: CameraInfo,
) -> Result<Samples> {
    FrameReader::open(path, index, entry, camera)?.read_all()
}

/// What a frame of `camera` must be, for error messages.
fn depth_expected(camera: CameraInfo) -> String {
    format!(
        "{} (camera.bit_depth {})",
        if camera.bit_depth > 8 {
            "16-bit gray or RGB"
        } else {
            "8-bit gray or RGB"
        },
        camera.bit_depth
    )
}

/// Checks that 16-bit samples stay within `camera.bit_depth`; `row0` is the first row of `v`.
fn check_range(path: &Path, camera: CameraInfo, v: &[u16], row0: u32) -> Result<()> {
    if camera.bit_depth >= 16 {
        return Ok(());
    }
    let max = (1u32 << camera.bit_depth) - 1;
    match v.iter().position(|&s| s as u32 > max) {
        None => Ok(()),
        Some(i) => {
            let w = camera.width as usize;
            Err(Error::BitDepth {
                path: path.into(),
                expected: format!("samples ≤ {max} (camera.bit_depth {})", camera.bit_depth),
                got: format!("{} at pixel ({}, {})", v[i], i % w, row0 as usize + i / w),
            })
        }
    }
}

/// Decodes a whole frame through the `image` crate (formats other than PNG, interlaced PNG).
fn read_whole(path: &Path, camera: CameraInfo) -> Result<Samples> {
    let img_err = |message: String| Error::Image {
        path: path.into(),
        message,
    };
    let img = image::ImageReader::open(path)
        .map_err(|e| Error::io(path, e))?
        .with_guessed_format()
        .map_err(|e| Error::io(path, e))?
        .decode()
        .map_err(|e| img_err(e.to_string()))?;
    if (img.width(), img.height()) != (camera.width, camera.height) {
        return Err(Error::SizeMismatch {
            path: path.into(),
            width: camera.width,
            height: camera.height,
            got_width: img.width(),
            got_height: img.height(),
        });
    }
    let wide = camera.bit_depth > 8;
    use image::DynamicImage as D;
    let samples = match (img, wide) {
        (D::ImageLuma8(b), false) => Samples::U8(b.into_raw()),
        (D::ImageLumaA8(b), false) => Samples::U8(b.pixels().map(|p| p[0]).collect()),
        (D::ImageRgb8(b), false) => {
            Samples::U8(b.pixels().map(|p| luma8(p[0], p[1], p[2])).collect())
        }
        (D::ImageRgba8(b), false) => {
            Samples::U8(b.pixels().map(|p| luma8(p[0], p[1], p[2])).collect())
        }
        (D::ImageLuma16(b), true) => Samples::U16(b.into_raw()),
        (D::ImageLumaA16(b), true) => Samples::U16(b.pixels().map(|p| p[0]).collect()),
        (D::ImageRgb16(b), true) => {
            Samples::U16(b.pixels().map(|p| luma16(p[0], p[1], p[2])).collect())
        }
        (D::ImageRgba16(b), true) => {
            Samples::U16(b.pixels().map(|p| luma16(p[0], p[1], p[2])).collect())
        }
        (other, _) => {
            return Err(Error::BitDepth {
                path: path.into(),
                expected: depth_expected(camera),
                got: format!("{:?}", other.color()),
            })
        }
    };
    if let Samples::U16(v) = &samples {
        check_range(path, camera, v, 0)?;
    }
    Ok(samples)
}
