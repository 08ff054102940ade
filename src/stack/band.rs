//! Frames read band by band: every frame file is opened once and read row by row, so that a
//! stack can be decoded while the rest of it is still being read (I/O overlapping the GPU)
//! and without ever holding all of it in memory.
//!
//! PNG frames (what gcls writes, and what most cameras save losslessly) are streamed through
//! the `png` decoder a band of rows at a time. Other formats and interlaced PNGs are decoded
//! whole when the stack is opened (zune-jpeg, the `image` crate), then handed out band by band,
//! or uncopied in one band of every row.

use std::fs::File;
use std::io::{BufReader, Read, Seek};
use std::path::{Path, PathBuf};

use rayon::prelude::*;

use super::{luma16, luma8, CameraInfo, FrameEntry, Manifest, Samples, Stack};
use crate::error::{Error, Result};

/// One frame being read: a row-streaming PNG decoder, or a whole decoded image.
enum Source {
    Png(Box<png::Reader<BufReader<File>>>),
    Whole(Samples),
}

/// One frame of a stack, read a band of rows at a time from the top.
pub struct FrameReader {
    path: PathBuf,
    camera: CameraInfo,
    source: Source,
    /// Rows already handed out.
    row: u32,
}

/// Colour layouts gcls accepts, as channels per pixel in the decoder's output.
fn channels(color: png::ColorType) -> Option<usize> {
    match color {
        png::ColorType::Grayscale => Some(1),
        png::ColorType::GrayscaleAlpha => Some(2),
        png::ColorType::Rgb => Some(3),
        png::ColorType::Rgba => Some(4),
        png::ColorType::Indexed => None,
    }
}

impl FrameReader {
    /// Opens frame `index` of a stack and checks its size and bit depth against `camera`.
    pub fn open(path: &Path, index: usize, entry: &FrameEntry, camera: CameraInfo) -> Result<Self> {
        if !path.exists() {
            return Err(Error::MissingFrame {
                path: path.into(),
                index,
                role: format!("{:?}", entry.role),
            });
        }
        crate::limits::check_regular_file(path, &format!("frame {index}"))?;
        let mut file = File::open(path).map_err(|e| Error::io(path, e))?;
        let mut head = [0u8; 24];
        let is_png = file.read_exact(&mut head).is_ok()
            && head[..8] == [0x89, b'P', b'N', b'G', 0x0d, 0x0a, 0x1a, 0x0a];
        // The size in the IHDR chunk (which must come first) before the decoder sees it.
        if is_png && &head[12..16] == b"IHDR" {
            let w = u32::from_be_bytes(head[16..20].try_into().expect("4 bytes"));
            let h = u32::from_be_bytes(head[20..24].try_into().expect("4 bytes"));
            if (w, h) != (camera.width, camera.height) {
                return Err(Error::SizeMismatch {
                    path: path.into(),
                    width: camera.width,
                    height: camera.height,
                    got_width: w,
                    got_height: h,
                });
            }
        }
        file.rewind().map_err(|e| Error::io(path, e))?;
        let source = match is_png
            .then(|| Self::open_png(path, file, camera))
            .transpose()?
        {
            Some(Some(reader)) => Source::Png(Box::new(reader)),
            // Not a PNG, or an interlaced one: the whole image through the `image` crate.
            _ => Source::Whole(super::read_whole(path, camera)?),
        };
        Ok(FrameReader {
            path: path.into(),
            camera,
            source,
            row: 0,
        })
    }

    /// A row-streaming decoder for the PNG `file` (at `path`), or `None` when it is interlaced.
    fn open_png(
        path: &Path,
        file: File,
        camera: CameraInfo,
    ) -> Result<Option<png::Reader<BufReader<File>>>> {
        let img_err = |message: String| Error::Image {
            path: path.into(),
            message,
        };
        let mut decoder = png::Decoder::new(BufReader::with_capacity(1 << 20, file));
        decoder.set_transformations(png::Transformations::EXPAND);
        let reader = decoder.read_info().map_err(|e| img_err(e.to_string()))?;
        let info = reader.info();
        if info.interlaced {
            return Ok(None);
        }
        if (info.width, info.height) != (camera.width, camera.height) {
            return Err(Error::SizeMismatch {
                path: path.into(),
                width: camera.width,
                height: camera.height,
                got_width: info.width,
                got_height: info.height,
            });
        }
        let (color, depth) = reader.output_color_type();
        let wide = camera.bit_depth > 8;
        if channels(color).is_none() || (depth == png::BitDepth::Sixteen) != wide {
            return Err(Error::BitDepth {
                path: path.into(),
                expected: super::depth_expected(camera),
                got: format!("{color:?} {}-bit", depth as u8),
            });
        }
        Ok(Some(reader))
    }

    /// The next `rows` rows (fewer at the bottom of the frame) as samples.
    pub fn read_rows(&mut self, rows: u32) -> Result<Samples> {
        let rows = rows.min(self.camera.height - self.row);
        let w = self.camera.width as usize;
        let (lo, hi) = (self.row as usize * w, (self.row + rows) as usize * w);
        let samples = match &mut self.source {
            Source::Whole(_) if lo == hi => match self.camera.bit_depth > 8 {
                false => Samples::U8(Vec::new()),
                true => Samples::U16(Vec::new()),
            },
            // The whole frame in one band is handed over, not copied.
            Source::Whole(Samples::U8(v)) if lo == 0 && hi == v.len() => {
                Samples::U8(std::mem::take(v))
            }
            Source::Whole(Samples::U16(v)) if lo == 0 && hi == v.len() => {
                Samples::U16(std::mem::take(v))
            }
            Source::Whole(Samples::U8(v)) => Samples::U8(v[lo..hi].to_vec()),
            Source::Whole(Samples::U16(v)) => Samples::U16(v[lo..hi].to_vec()),
            Source::Png(reader) => {
                let ch = channels(reader.output_color_type().0).expect("checked at open");
                let wide = self.camera.bit_depth > 8;
                let mut out8 = Vec::with_capacity(if wide { 0 } else { hi - lo });
                let mut out16 = Vec::with_capacity(if wide { hi - lo } else { 0 });
                for y in self.row..self.row + rows {
                    let row = reader
                        .next_row()
                        .map_err(|e| Error::Image {
                            path: self.path.clone(),
                            message: format!("row {y}: {e}"),
                        })?
                        .ok_or_else(|| Error::Image {
                            path: self.path.clone(),
                            message: format!("image data ends before row {y}"),
                        })?;
                    let data = row.data();
                    if wide {
                        // 16-bit PNG samples are big-endian.
                        let s = |i: usize| u16::from_be_bytes([data[2 * i], data[2 * i + 1]]);
                        match ch {
                            1 => out16.extend((0..w).map(s)),
                            2 => out16.extend((0..w).map(|x| s(2 * x))),
                            _ => out16.extend(
                                (0..w).map(|x| luma16(s(ch * x), s(ch * x + 1), s(ch * x + 2))),
                            ),
                        }
                    } else {
                        match ch {
                            1 => out8.extend_from_slice(&data[..w]),
                            2 => out8.extend((0..w).map(|x| data[2 * x])),
                            _ => out8.extend(
                                data.chunks_exact(ch)
                                    .take(w)
                                    .map(|p| luma8(p[0], p[1], p[2])),
                            ),
                        }
                    }
                }
                if rows > 0 && self.row + rows == self.camera.height {
                    // The rest of the file (checksums, IEND): a truncated file fails here.
                    reader.finish().map_err(|e| Error::Image {
                        path: self.path.clone(),
                        message: format!("after the last row: {e}"),
                    })?;
                }
                if wide {
                    super::check_range(&self.path, self.camera, &out16, self.row)?;
                    Samples::U16(out16)
                } else {
                    Samples::U8(out8)
                }
            }
        };
        self.row += rows;
        Ok(samples)
    }

    /// Reads the rest of the frame.
    pub fn read_all(mut self) -> Result<Samples> {
        let rows = self.camera.height - self.row;
        self.read_rows(rows)
    }
}

/// A stack read band by band: all frames opened, each band read from every frame in parallel.
pub struct BandReader {
    /// The stack's manifest (the whole camera).
    pub manifest: Manifest,
    /// Where the manifest was read from.
    pub manifest_path: PathBuf,
    frames: Vec<FrameReader>,
    row: u32,
}

impl BandReader {
    /// Reads the manifest at `path` (directory or `stack.json`) and opens every frame,
    /// checking each one's size and bit depth before any pixel is read.
    pub fn open(path: &Path) -> Result<Self> {
        let (manifest, file) = Manifest::load(path)?;
        let paths = manifest
            .frames
            .iter()
            .enumerate()
            .map(|(i, e)| super::frame_path(&file, i, e))
            .collect::<Result<Vec<_>>>()?;
        // Frames other than PNG are decoded whole; PNGs are streamed (an interlaced one is
        // also decoded whole, but is rare enough to leave out of the estimate).
        let whole = manifest
            .frames
            .iter()
            .filter(|e| !e.file.to_ascii_lowercase().ends_with(".png"))
            .count() as u64;
        let c = manifest.camera;
        crate::limits::check_memory(
            "camera",
            &format!(
                "decoding {} ({}x{} px, {} frames)",
                file.display(),
                c.width,
                c.height,
                manifest.frames.len()
            ),
            manifest.decode_peak_bytes(whole)?,
        )?;
        let frames = manifest
            .frames
            .par_iter()
            .zip(&paths)
            .enumerate()
            .map(|(i, (e, p))| FrameReader::open(p, i, e, manifest.camera))
            .collect::<Result<Vec<_>>>()?;
        Ok(BandReader {
            manifest,
            manifest_path: file,
            frames,
            row: 0,
        })
    }

    /// Whether every frame was decoded whole when it was opened (no PNG streamed row by
    /// row): then a band of all the remaining rows hands each frame over without a copy, and
    /// smaller bands would only copy them.
    pub fn frames_whole(&self) -> bool {
        self.frames
            .iter()
            .all(|f| matches!(f.source, Source::Whole(_)))
    }

    /// The first camera row of the next band.
    pub fn next_row(&self) -> u32 {
        self.row
    }

    /// The next `rows` rows of every frame (fewer at the bottom; `None` when all are read), as
    /// a stack whose camera is the band.
    pub fn next_band(&mut self, rows: u32) -> Result<Option<Stack>> {
        let rows = rows.max(1).min(self.manifest.camera.height - self.row);
        if rows == 0 {
            return Ok(None);
        }
        let frames = self
            .frames
            .par_iter_mut()
            .map(|f| f.read_rows(rows))
            .collect::<Result<Vec<_>>>()?;
        self.row += rows;
        let mut manifest = self.manifest.clone();
        manifest.camera.height = rows;
        Ok(Some(Stack { manifest, frames }))
    }
}
