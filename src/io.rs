//! Output files that never exist half-written: every file is written under a temporary name
//! beside its target and renamed into place, and output directories are assembled under a
//! temporary name and renamed whole. Also the image and array writers gcls uses.

use std::fs;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

/// Writes `path` through `fill`, atomically: a temporary sibling is written, flushed and renamed.
pub fn write_atomic(
    path: &Path,
    fill: impl FnOnce(&mut BufWriter<fs::File>) -> Result<()>,
) -> Result<()> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let tmp = tempfile::Builder::new()
        .prefix(&format!(
            ".{}.",
            path.file_name().and_then(|n| n.to_str()).unwrap_or("out")
        ))
        .suffix(".partial")
        .tempfile_in(dir)
        .map_err(|e| Error::io(path, e))?;
    let file = tmp.reopen().map_err(|e| Error::io(path, e))?;
    let mut writer = BufWriter::new(file);
    fill(&mut writer)?;
    writer.flush().map_err(|e| Error::io(path, e))?;
    tmp.persist(path).map_err(|e| Error::io(path, e.error))?;
    Ok(())
}

/// The file that marks a directory as a gcls output, which a later run may replace.
pub const MARKER: &str = ".gcls-output";

/// An output directory assembled under a temporary name; [`OutputDir::commit`] renames it to
/// its target (replacing an earlier gcls output there). Dropped without commit, it is removed.
pub struct OutputDir {
    target: PathBuf,
    tmp: Option<tempfile::TempDir>,
}

impl OutputDir {
    /// Starts assembling `target`. Refuses a plain file, or a non-empty directory that gcls did
    /// not write (without the [`MARKER`] file every committed output carries).
    pub fn create(target: &Path) -> Result<Self> {
        if target.is_file() {
            return Err(Error::param(
                "output",
                format!("{} is a file, expected a directory", target.display()),
            ));
        }
        if target.is_dir() {
            let ours = target.join(MARKER).exists();
            let empty = fs::read_dir(target)
                .map_err(|e| Error::io(target, e))?
                .next()
                .is_none();
            if !ours && !empty {
                return Err(Error::param(
                    "output",
                    format!(
                        "{} exists and is not a gcls output; choose another directory",
                        target.display()
                    ),
                ));
            }
        }
        let parent = target
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
        let name = target.file_name().and_then(|n| n.to_str()).unwrap_or("out");
        let tmp = tempfile::Builder::new()
            .prefix(&format!(".{name}."))
            .suffix(".partial")
            .tempdir_in(parent)
            .map_err(|e| Error::io(parent, e))?;
        Ok(OutputDir {
            target: target.to_path_buf(),
            tmp: Some(tmp),
        })
    }

    /// The path of `name` inside the directory being assembled.
    pub fn path(&self, name: &str) -> PathBuf {
        self.tmp.as_ref().expect("committed").path().join(name)
    }

    /// Creates the subdirectory `name` inside the directory being assembled.
    pub fn subdir(&self, name: &str) -> Result<PathBuf> {
        let p = self.path(name);
        fs::create_dir_all(&p).map_err(|e| Error::io(&p, e))?;
        Ok(p)
    }

    /// Renames the assembled directory into place.
    pub fn commit(mut self) -> Result<PathBuf> {
        let tmp = self.tmp.take().expect("committed twice").keep();
        fs::write(tmp.join(MARKER), b"written by gcls; safe to replace\n")
            .map_err(|e| Error::io(tmp.join(MARKER), e))?;
        if self.target.is_dir() {
            fs::remove_dir_all(&self.target).map_err(|e| Error::io(&self.target, e))?;
        }
        fs::rename(&tmp, &self.target).map_err(|e| Error::io(&self.target, e))?;
        Ok(self.target.clone())
    }
}

/// Writes an 8-bit grayscale PNG.
pub fn write_png_gray8(path: &Path, width: u32, height: u32, data: &[u8]) -> Result<()> {
    write_image(path, width, height, data, image::ExtendedColorType::L8)
}

/// Writes a 16-bit grayscale PNG.
pub fn write_png_gray16(path: &Path, width: u32, height: u32, data: &[u16]) -> Result<()> {
    write_image(
        path,
        width,
        height,
        bytemuck::cast_slice(data),
        image::ExtendedColorType::L16,
    )
}

/// Writes an 8-bit RGB PNG.
pub fn write_png_rgb8(path: &Path, width: u32, height: u32, data: &[u8]) -> Result<()> {
    write_image(path, width, height, data, image::ExtendedColorType::Rgb8)
}

fn write_image(
    path: &Path,
    width: u32,
    height: u32,
    data: &[u8],
    color: image::ExtendedColorType,
) -> Result<()> {
    write_atomic(path, |w| {
        let encoder = image::codecs::png::PngEncoder::new_with_quality(
            w,
            image::codecs::png::CompressionType::Fast,
            image::codecs::png::FilterType::Adaptive,
        );
        image::ImageEncoder::write_image(encoder, data, width, height, color).map_err(|e| {
            Error::Image {
                path: path.to_path_buf(),
                message: e.to_string(),
            }
        })
    })
}

/// Writes a 32-bit float grayscale TIFF (NaN allowed).
pub fn write_tiff_f32(path: &Path, width: u32, height: u32, data: &[f32]) -> Result<()> {
    write_atomic(path, |w| {
        let mut enc = tiff::encoder::TiffEncoder::new(w).map_err(|e| Error::Image {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        enc.write_image::<tiff::encoder::colortype::Gray32Float>(width, height, data)
            .map_err(|e| Error::Image {
                path: path.to_path_buf(),
                message: e.to_string(),
            })
    })
}

/// Writes a `.npy` array of shape `(height, width)`.
pub fn write_npy<T: npyz::Serialize + npyz::AutoSerialize + bytemuck::NoUninit>(
    path: &Path,
    width: u32,
    height: u32,
    data: &[T],
) -> Result<()> {
    write_npy_nd(path, &[height as u64, width as u64], data)
}

/// Writes a C-order `.npy` array of any `shape` (e.g. `[height, width, 3]`): format 1.0, the
/// header padded to 64 bytes as numpy writes it, then the samples as they lie in memory
/// (little-endian; npyz's per-item writer elsewhere).
pub fn write_npy_nd<T: npyz::Serialize + npyz::AutoSerialize + bytemuck::NoUninit>(
    path: &Path,
    shape: &[u64],
    data: &[T],
) -> Result<()> {
    debug_assert_eq!(shape.iter().product::<u64>(), data.len() as u64);
    write_atomic(path, |w| {
        if cfg!(target_endian = "little") {
            let dims: String = shape.iter().map(|d| format!("{d}, ")).collect();
            let mut header = format!(
                "{{'descr': {}, 'fortran_order': False, 'shape': ({dims}), }}",
                T::default_dtype().descr()
            );
            // magic (6) + version (2) + length (2) + header, ending in '\n', a multiple of 64.
            let total = (10 + header.len() + 1).next_multiple_of(64);
            header.extend(std::iter::repeat_n(' ', total - 10 - header.len() - 1));
            header.push('\n');
            let mut head = b"\x93NUMPY\x01\x00".to_vec();
            head.extend((header.len() as u16).to_le_bytes());
            head.extend(header.as_bytes());
            w.write_all(&head).map_err(|e| Error::io(path, e))?;
            return w
                .write_all(bytemuck::cast_slice(data))
                .map_err(|e| Error::io(path, e));
        }
        use npyz::WriterBuilder;
        let mut writer = npyz::WriteOptions::new()
            .default_dtype()
            .shape(shape)
            .writer(w)
            .begin_nd()
            .map_err(|e| Error::io(path, e))?;
        writer
            .extend(data.iter().copied())
            .map_err(|e| Error::io(path, e))?;
        writer.finish().map_err(|e| Error::io(path, e))
    })
}

/// Writes pretty JSON.
pub fn write_json<T: serde::Serialize>(path: &Path, value: &T) -> Result<()> {
    write_atomic(path, |w| {
        serde_json::to_writer_pretty(&mut *w, value).map_err(|e| Error::io(path, e.into()))?;
        w.write_all(b"\n").map_err(|e| Error::io(path, e))
    })
}
