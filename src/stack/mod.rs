//! Image stacks: a directory of frames plus a manifest, `stack.json`, that says what every
//! frame is. The manifest can describe stacks in any frame order (ours, OpenCV's, a camera
//! vendor's) because each file is listed with its role. Frames are read in parallel.
//!
//! RGB frames are converted to luminance with the Rec. 709 weights
//! `Y = 0.2126 R + 0.7152 G + 0.0722 B`, in integers rounded to nearest
//! (8-bit: `(54 R + 183 G + 19 B + 128) >> 8`; 16-bit: `(13933 R + 46871 G + 4732 B + 32768) >> 16`).
//! Alpha is ignored.

use std::collections::HashSet;
use std::path::{Component, Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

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
#[serde(deny_unknown_fields)]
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
#[serde(deny_unknown_fields)]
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
    /// Per axis index (0 columns, 1 rows): the gray frame of projected bit `gray_lowest_bit + b`
    /// at `b` (empty when the axis is not coded).
    pub gray: [Vec<usize>; 2],
    /// Per axis: the inverse gray frames, indexed as `gray` (empty without inverses).
    pub gray_inverse: [Vec<usize>; 2],
    /// Per axis: line-shift frame of shift k.
    pub line: [Vec<usize>; 2],
}

/// Rows per streamed band: about eight bands, so that only the first band's read and the last
/// one's decode are not overlapped; no band smaller than 64 rows (nor than 256 Kpix).
pub fn stream_band_rows(camera: CameraInfo) -> u32 {
    let min_rows = 64.max((1u32 << 18).div_ceil(camera.width));
    camera.height.div_ceil(8).max(min_rows).min(camera.height)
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
        Self::for_directory_in_order(dir, pattern, &pattern.frames(), "gcls", bit_depth)
    }

    /// [`Manifest::for_directory`] for frames projected in the order `roles` (a layout of
    /// [`crate::layout::Layout`], named `layout` in errors): file `i` in natural name order
    /// has role `roles[i]`. A wrong number of files is an error that names the expected count
    /// and the whole order.
    pub fn for_directory_in_order(
        dir: &Path,
        pattern: &PatternSet,
        roles: &[FrameRole],
        layout: &str,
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
        if files.len() != roles.len() {
            return Err(stack_err(format!(
                "{} image files in {}, but layout {layout} expects {} frames, one file per \
                 frame, named so that they sort in this projection order: {}",
                files.len(),
                dir.display(),
                roles.len(),
                crate::layout::describe_order(roles)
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
        if let Some(b) = bit_depth {
            if ![8, 10, 12, 16].contains(&b) {
                return Err(Error::param(
                    "--bit-depth",
                    format!("{b} is not one of 8, 10, 12, 16"),
                ));
            }
            if (b > 8) != wide {
                return Err(Error::param(
                    "--bit-depth",
                    format!(
                        "{b} needs {} files, but the files in {} hold {} samples ({} first); \
                         give --bit-depth {} or leave it out",
                        if b > 8 { "16-bit" } else { "8-bit" },
                        dir.display(),
                        if wide { "16-bit" } else { "8-bit" },
                        files[0],
                        if wide { "10, 12 or 16" } else { "8" }
                    ),
                ));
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
                .map(|(file, &role)| FrameEntry { file, role })
                .collect(),
        };
        manifest.validate(&manifest_path)?;
        Ok(manifest)
    }

    /// Reads and validates the manifest at `path` (a stack directory or its `stack.json`).
    /// Anything else (an image, a FIFO, a file that is not JSON), and unknown keys anywhere in
    /// the manifest, are errors naming the file.
    pub fn load(path: &Path) -> Result<(Manifest, PathBuf)> {
        let file = if path.is_dir() {
            path.join(MANIFEST_NAME)
        } else {
            let json = path
                .extension()
                .is_some_and(|e| e.eq_ignore_ascii_case("json"));
            if path.exists() && !json {
                return Err(Error::Manifest {
                    path: path.to_path_buf(),
                    message: "expected a stack directory or its stack.json manifest, not this \
                              file (an image frame? give the directory that holds stack.json)"
                        .into(),
                });
            }
            path.to_path_buf()
        };
        let text = crate::limits::read_regular_text(&file, "the stack manifest")?;
        let manifest_err = |message: String| Error::Manifest {
            path: file.clone(),
            message,
        };
        let value: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| manifest_err(e.to_string()))?;
        check_frame_keys(&value, &file)?;
        let mut manifest: Manifest =
            serde_json::from_value(value).map_err(|e| manifest_err(e.to_string()))?;
        manifest.infer_lowest_bits();
        manifest.validate(&file)?;
        crate::io::note_input(file.parent().unwrap_or(Path::new(".")));
        crate::io::note_input(&file);
        Ok((manifest, file))
    }

    /// Peak memory (bytes) of decoding this stack with `whole_frames` of its frames decoded
    /// whole (formats other than non-interlaced PNG): the output maps, `W·H·(12·A + 10)` for A
    /// coded axes (coordinate, σ and stripe per axis, mask, modulation, the preview, and the
    /// settling pass's decisions), plus
    /// up to three bands of every frame in flight (`3·F·W·R·b`, R rows per band, b bytes per
    /// sample), plus each whole frame (`W·H·b`), plus `4·W·H·b` for each frame being decoded
    /// whole at the same time (its file and its RGB image; up to `T = min(threads, F_whole)`,
    /// at least one). Overflow is an error naming `camera`.
    pub fn decode_peak_bytes(&self, whole_frames: u64) -> Result<u64> {
        let cam = self.camera;
        let px = crate::limits::check_pixels("camera", cam.width, cam.height)?;
        let b = if cam.bit_depth > 8 { 2 } else { 1 };
        let f = self.frames.len() as u64;
        let rows = stream_band_rows(cam) as u64;
        let axes = self.pattern.axes.len() as u64;
        let threads = (rayon::current_num_threads() as u64)
            .min(whole_frames)
            .max(1);
        let p = |factors: &[u64]| crate::limits::product("camera", factors);
        let maps = p(&[px, 12 * axes + 10])?;
        let bands = p(&[3, f, cam.width as u64, rows, b])?;
        let whole = p(&[whole_frames, px, b])?;
        let decoding = p(&[threads, px, 4 * b])?;
        [maps, bands, whole, decoding]
            .iter()
            .try_fold(0u64, |a, &x| a.checked_add(x))
            .ok_or_else(|| {
                Error::limits(
                    "camera",
                    "the decode memory overflows 64 bits",
                    format!("{} bytes (u64::MAX)", u64::MAX),
                )
            })
    }

    /// Infers each axis' `gray_lowest_bit` where the manifest leaves it 0 but its frames list
    /// only the Gray bits `L..gray_bits` (every one of them, `L > 0`): those are the bits that
    /// were projected, so the finest projected stripe is `gray_unit_px << L` px wide. Any
    /// other set of bits is left for [`Manifest::validate`] to name.
    pub fn infer_lowest_bits(&mut self) {
        for code in self.pattern.axes.iter_mut() {
            if code.gray_lowest_bit != 0 {
                continue;
            }
            let listed: HashSet<u32> = self
                .frames
                .iter()
                .filter_map(|f| match f.role {
                    FrameRole::Gray {
                        axis,
                        bit,
                        inverse: false,
                    } if axis == code.axis => Some(bit),
                    _ => None,
                })
                .collect();
            let Some(&low) = listed.iter().min() else {
                continue;
            };
            if low > 0 && low < code.gray_bits && (low..code.gray_bits).all(|b| listed.contains(&b))
            {
                code.gray_lowest_bit = low;
            }
        }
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
        crate::limits::check_pixels("camera", self.camera.width, self.camera.height).map_err(
            |e| Error::Stack {
                path: path.into(),
                message: e.to_string(),
            },
        )?;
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
                    if bit < code.gray_lowest_bit {
                        return bad(format!(
                            "frame {i} ({}): gray bit {bit} of axis {} is below its \
                             gray_lowest_bit {} (the bits that were not projected)",
                            f.file,
                            axis.name(),
                            code.gray_lowest_bit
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
        let needed = self.pattern.frames();
        for role in &needed {
            if !seen.contains(role) {
                return bad(format!(
                    "no frame has role {} ({role:?}), which the pattern set needs: it has {} \
                     frames, {} listed (in gcls's order: {})",
                    role.file_stem(),
                    needed.len(),
                    self.frames.len(),
                    crate::layout::describe_order(&needed)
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
            t.gray[a] = code
                .projected_bits()
                .map(|bit| {
                    find(FrameRole::Gray {
                        axis,
                        bit,
                        inverse: false,
                    })
                })
                .collect();
            if self.pattern.inverse {
                t.gray_inverse[a] = code
                    .projected_bits()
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

/// The samples of one frame borrowed from memory someone else owns (a [`Stack`]'s frame, or
/// a slice of a caller's buffer such as a numpy array), row-major: what the decoders read.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum SamplesRef<'a> {
    /// 8-bit samples.
    U8(&'a [u8]),
    /// 16-bit samples.
    U16(&'a [u16]),
}

impl<'a> SamplesRef<'a> {
    /// Sample `i` as f32.
    pub fn get(&self, i: usize) -> f32 {
        match self {
            SamplesRef::U8(v) => v[i] as f32,
            SamplesRef::U16(v) => v[i] as f32,
        }
    }

    /// The raw bytes (native-endian for 16-bit, as [`Samples::as_bytes`]).
    pub fn as_bytes(&self) -> &'a [u8] {
        match *self {
            SamplesRef::U8(v) => v,
            SamplesRef::U16(v) => bytemuck::cast_slice(v),
        }
    }
}

impl Samples {
    /// The samples, borrowed.
    pub fn view(&self) -> SamplesRef<'_> {
        match self {
            Samples::U8(v) => SamplesRef::U8(v),
            Samples::U16(v) => SamplesRef::U16(v),
        }
    }
}

/// A stack whose frames are borrowed (see [`SamplesRef`]): decoding frames that live in a
/// caller's buffer without copying them into a [`Stack`].
#[derive(Clone, Debug)]
pub struct StackView<'a> {
    /// The manifest.
    pub manifest: &'a Manifest,
    /// The frames, in manifest order, each `width * height` samples.
    pub frames: Vec<SamplesRef<'a>>,
}

impl Stack {
    /// The stack with its frames borrowed.
    pub fn view(&self) -> StackView<'_> {
        StackView {
            manifest: &self.manifest,
            frames: self.frames.iter().map(Samples::view).collect(),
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

impl Stack {
    /// Writes the stack with RGB frames `rgb` (in manifest order, 3 interleaved samples a
    /// pixel at the stack's bit depth) as RGB PNGs, then the manifest, into an output
    /// directory being assembled; reading it back gives their luma ([`rgb_to_luma`]).
    pub fn write_rgb_into(&self, dir: &crate::io::OutputDir, rgb: &[Samples]) -> Result<()> {
        let cam = self.manifest.camera;
        self.manifest.frames.par_iter().zip(rgb).try_for_each(
            |(entry, samples)| match samples {
                Samples::U8(v) => {
                    crate::io::write_png_rgb8(&dir.path(&entry.file), cam.width, cam.height, v)
                }
                Samples::U16(v) => {
                    crate::io::write_png_rgb16(&dir.path(&entry.file), cam.width, cam.height, v)
                }
            },
        )?;
        crate::io::write_json(&dir.path(MANIFEST_NAME), &self.manifest)
    }
}

/// The luma of an RGB frame (3 interleaved samples a pixel), as the stack reader converts
/// RGB image files.
pub fn rgb_to_luma(rgb: &Samples) -> Samples {
    match rgb {
        Samples::U8(v) => Samples::U8(
            v.par_chunks_exact(3)
                .map(|p| luma8(p[0], p[1], p[2]))
                .collect(),
        ),
        Samples::U16(v) => Samples::U16(
            v.par_chunks_exact(3)
                .map(|p| luma16(p[0], p[1], p[2]))
                .collect(),
        ),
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
            Err(Error::SampleRange {
                path: path.into(),
                value: v[i] as u32,
                x: (i % w) as u32,
                y: row0 + (i / w) as u32,
                max,
                bit_depth: camera.bit_depth,
            })
        }
    }
}

/// Checks that the 16-bit samples `v` of frame `name` (a file, or a name such as `frames[3]`
/// for frames held in memory) stay within `camera.bit_depth`; `row0` is the first row of `v`.
/// The error names the frame, the pixel and the value, as for a frame file.
pub fn check_sample_range(name: &Path, camera: CameraInfo, v: &[u16], row0: u32) -> Result<()> {
    check_range(name, camera, v, row0)
}

/// Whether frame paths may leave the stack directory (`--allow-outside`); off by default.
static ALLOW_OUTSIDE: AtomicBool = AtomicBool::new(false);

/// Lets manifests name frames outside their stack directory (absolute paths, `..`, symlinks
/// out), for the rest of the process (the CLI's `--allow-outside`).
pub fn set_allow_outside(allow: bool) {
    ALLOW_OUTSIDE.store(allow, Ordering::SeqCst);
}

/// The path of frame `index` of the manifest at `manifest_path`. Unless
/// [`set_allow_outside`] allowed it, the file must lie inside the manifest's directory:
/// absolute paths and `..` are refused, and so is an existing file whose real path (symlinks
/// resolved) is outside the directory's real path.
pub fn frame_path(manifest_path: &Path, index: usize, entry: &FrameEntry) -> Result<PathBuf> {
    let dir = manifest_path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let path = dir.join(&entry.file);
    if ALLOW_OUTSIDE.load(Ordering::SeqCst) {
        return Ok(path);
    }
    let outside = |why: &str| Error::Stack {
        path: manifest_path.to_path_buf(),
        message: format!(
            "frame {index} ({}) {why}, outside the stack directory {}; frames must lie inside \
             it (pass --allow-outside to read it anyway)",
            entry.file,
            dir.display()
        ),
    };
    let rel = Path::new(&entry.file);
    if entry.file.is_empty() {
        return Err(Error::Stack {
            path: manifest_path.to_path_buf(),
            message: format!("frame {index} has an empty file name"),
        });
    }
    if rel.is_absolute() || rel.has_root() {
        return Err(outside("is an absolute path"));
    }
    if rel
        .components()
        .any(|c| matches!(c, Component::ParentDir | Component::Prefix(_)))
    {
        return Err(outside("climbs out with '..'"));
    }
    if let (Ok(real), Ok(real_dir)) = (path.canonicalize(), dir.canonicalize()) {
        if !real.starts_with(&real_dir) {
            return Err(outside(&format!("is a link to {}", real.display())));
        }
    }
    Ok(path)
}

/// Refuses keys the manifest's frame entries do not have (`role` picks the allowed set), with
/// an [`Error::Manifest`] naming the manifest `path`; the flattened role keeps serde from doing
/// it.
fn check_frame_keys(value: &serde_json::Value, path: &Path) -> Result<()> {
    let Some(frames) = value.get("frames").and_then(|f| f.as_array()) else {
        return Ok(());
    };
    for (i, f) in frames.iter().enumerate() {
        let Some(obj) = f.as_object() else { continue };
        let allowed: &[&str] = match obj.get("role").and_then(|r| r.as_str()) {
            Some("gray") => &["file", "role", "axis", "bit", "inverse"],
            Some("line") => &["file", "role", "axis", "shift"],
            Some("white" | "black") => &["file", "role"],
            _ => continue,
        };
        if let Some(k) = obj.keys().find(|k| !allowed.contains(&k.as_str())) {
            return Err(Error::Manifest {
                path: path.to_path_buf(),
                message: format!(
                    "frames[{i}]: unknown field `{k}`, expected one of {}",
                    allowed
                        .iter()
                        .map(|a| format!("`{a}`"))
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            });
        }
    }
    Ok(())
}

/// Decodes a JPEG frame once, strictly, to its luma: zune-jpeg (the decoder the `image` crate
/// uses for JPEG) in strict mode, since the `image` crate decodes leniently and fills a
/// truncated scan with grey without a word, after checking for the end-of-image marker `FFD9`
/// at the end of the file (trailing zero padding allowed). The size in the header is checked
/// against `camera` before any pixel is decoded. A one-channel JPEG decodes straight to 8-bit
/// luma (no colour conversion); a colour one to RGB, which [`luma8`] reduces as for PNG, so the
/// samples are byte for byte what the `image` crate's decoder gives.
fn read_jpeg(path: &Path, bytes: &[u8], camera: CameraInfo) -> Result<Samples> {
    use zune_core::colorspace::ColorSpace;
    let img_err = |message: String| Error::Image {
        path: path.into(),
        message,
    };
    let end = bytes.len() - bytes.iter().rev().take_while(|&&b| b == 0).count();
    if end < 4 || bytes[end - 2..end] != [0xff, 0xd9] {
        return Err(img_err(
            "truncated JPEG: the file does not end with the end-of-image marker (FFD9)".into(),
        ));
    }
    let options = zune_core::options::DecoderOptions::default()
        .set_strict_mode(true)
        .set_max_width(65535)
        .set_max_height(65535);
    let mut decoder = zune_jpeg::JpegDecoder::new_with_options(
        zune_core::bytestream::ZCursor::new(bytes),
        options,
    );
    let corrupt = |e: zune_jpeg::errors::DecodeErrors| img_err(format!("corrupt JPEG: {e:?}"));
    decoder.decode_headers().map_err(corrupt)?;
    let info = decoder.info().expect("headers decoded");
    let (w, h) = (u32::from(info.width), u32::from(info.height));
    if (w, h) != (camera.width, camera.height) {
        return Err(Error::SizeMismatch {
            path: path.into(),
            width: camera.width,
            height: camera.height,
            got_width: w,
            got_height: h,
        });
    }
    // The output colour space the `image` crate asks for.
    let out = match decoder.input_colorspace().expect("headers decoded") {
        c @ (ColorSpace::Luma | ColorSpace::LumaA | ColorSpace::RGB | ColorSpace::RGBA) => c,
        _ => ColorSpace::RGB,
    };
    if camera.bit_depth > 8 {
        return Err(Error::BitDepth {
            path: path.into(),
            expected: depth_expected(camera),
            got: match out {
                ColorSpace::Luma => "L8",
                ColorSpace::LumaA => "La8",
                ColorSpace::RGBA => "Rgba8",
                _ => "Rgb8",
            }
            .into(),
        });
    }
    decoder.set_options(options.jpeg_set_out_colorspace(out));
    let v = decoder.decode().map_err(corrupt)?;
    Ok(Samples::U8(match out.num_components() {
        1 => v,
        2 => v.iter().step_by(2).copied().collect(),
        ch => v
            .chunks_exact(ch)
            .map(|p| luma8(p[0], p[1], p[2]))
            .collect(),
    }))
}

/// Decodes a whole frame through the `image` crate (formats other than PNG, interlaced PNG).
/// The image header's size is checked against the camera before any pixel is decoded, and a
/// JPEG is decoded strictly by [`read_jpeg`].
fn read_whole(path: &Path, camera: CameraInfo) -> Result<Samples> {
    let img_err = |message: String| Error::Image {
        path: path.into(),
        message,
    };
    let bytes = crate::limits::read_regular(path, "the frame")?;
    if bytes.starts_with(&[0xff, 0xd8, 0xff]) {
        return read_jpeg(path, &bytes, camera);
    }
    let mut reader = image::ImageReader::new(std::io::Cursor::new(&bytes[..]))
        .with_guessed_format()
        .map_err(|e| Error::io(path, e))?;
    let mut limits = image::Limits::default();
    limits.max_alloc = Some(crate::limits::available_memory_bytes()?);
    reader.limits(limits);
    let decoder = reader.into_decoder().map_err(|e| img_err(e.to_string()))?;
    use image::ImageDecoder;
    let (w, h) = decoder.dimensions();
    if (w, h) != (camera.width, camera.height) {
        return Err(Error::SizeMismatch {
            path: path.into(),
            width: camera.width,
            height: camera.height,
            got_width: w,
            got_height: h,
        });
    }
    let img = image::DynamicImage::from_decoder(decoder).map_err(|e| img_err(e.to_string()))?;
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
