//! The one error type of gcls. Every variant names the file, frame, pixel or field that went
//! wrong and what was expected, so a CLI user can act on the message alone.

use std::path::PathBuf;

/// Everything that can go wrong in gcls.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A file could not be opened, read, written or renamed.
    #[error("{path}: {source}")]
    Io {
        /// The file concerned.
        path: PathBuf,
        /// The operating-system error.
        source: std::io::Error,
    },
    /// A manifest or config file is malformed: bad JSON/TOML, an unknown role, a missing field.
    #[error("{path}: {message}")]
    Manifest {
        /// The manifest or config file.
        path: PathBuf,
        /// What is wrong and what was expected.
        message: String,
    },
    /// The manifest is well-formed but describes an impossible stack (a bit listed twice, a
    /// missing inverse, a line shift outside the period...).
    #[error("{path}: invalid stack: {message}")]
    Stack {
        /// The manifest file.
        path: PathBuf,
        /// What is inconsistent.
        message: String,
    },
    /// A frame listed in the manifest does not exist.
    #[error("{path}: missing frame {index} (role {role}) listed in the manifest")]
    MissingFrame {
        /// The expected frame file.
        path: PathBuf,
        /// Its position in the manifest's frame list.
        index: usize,
        /// Its role, as written in the manifest.
        role: String,
    },
    /// An image file is unreadable, truncated or in an unsupported encoding.
    #[error("{path}: cannot decode image: {message}")]
    Image {
        /// The image file.
        path: PathBuf,
        /// The decoder's complaint.
        message: String,
    },
    /// A mesh file is unreadable, malformed, empty or indexes a vertex it does not have.
    #[error("{path}: cannot load mesh: {message}")]
    Mesh {
        /// The mesh file.
        path: PathBuf,
        /// What is wrong and what was expected.
        message: String,
    },
    /// A frame's size differs from the manifest's camera size.
    #[error("{path}: frame is {got_width}x{got_height} px, the manifest's camera is {width}x{height} px")]
    SizeMismatch {
        /// The frame file.
        path: PathBuf,
        /// Expected width (px).
        width: u32,
        /// Expected height (px).
        height: u32,
        /// Width found (px).
        got_width: u32,
        /// Height found (px).
        got_height: u32,
    },
    /// A frame's bit depth is not the manifest's, or not one gcls supports (8 or 16).
    #[error("{path}: frame has {got} bits per sample, expected {expected}")]
    BitDepth {
        /// The frame file.
        path: PathBuf,
        /// Expected bits per sample.
        expected: String,
        /// Found bits per sample, or the colour type found.
        got: String,
    },
    /// A 16-bit sample exceeds the largest value of the manifest's `camera.bit_depth`.
    #[error("{path}: sample value {value} at pixel ({x}, {y}) exceeds {max}, the largest value of camera.bit_depth {bit_depth}")]
    SampleRange {
        /// The frame file.
        path: PathBuf,
        /// The sample found.
        value: u32,
        /// Its column (px).
        x: u32,
        /// Its row (px).
        y: u32,
        /// The largest value allowed, `2^bit_depth - 1`.
        max: u32,
        /// The manifest's camera bit depth.
        bit_depth: u32,
    },
    /// A parameter given by the user is out of range or malformed. A size, count or memory
    /// need that exceeds a bound is [`Error::Limits`] instead.
    #[error("invalid parameter {name}: {message}")]
    Param {
        /// The parameter or CLI flag.
        name: String,
        /// What is wrong and what was expected.
        message: String,
    },
    /// A size, count or memory need exceeds a bound: gcls's own (32-bit pixel indices, 64-bit
    /// byte counts, a config file's size) or this machine's (memory, GPU binding and texture
    /// limits). The input is well-formed; it is too large here.
    #[error("{field}: {value}, more than {bound}")]
    Limits {
        /// The field, flag, file or buffer whose size is too large.
        field: String,
        /// The size found or needed, with its unit.
        value: String,
        /// The bound it exceeds, with its unit and where it comes from.
        bound: String,
    },
    /// No GPU adapter could be found or created where one was required.
    #[error("no GPU adapter: {0}")]
    NoAdapter(String),
    /// A WGSL kernel failed to compile or validate, or a GPU operation failed validation.
    #[error("GPU kernel {kernel}: {message}")]
    Kernel {
        /// The kernel (shader stem) concerned.
        kernel: String,
        /// The validation message.
        message: String,
    },
    /// The GPU device was lost or a readback failed; the work was abandoned.
    #[error("GPU device lost or failed during {during}: {message}")]
    DeviceLost {
        /// What gcls was doing.
        during: String,
        /// The driver's reason.
        message: String,
    },
    /// A calibration file (`.gcal`) is unreadable, corrupt, of another version, or does not
    /// fit the data it is applied to.
    #[error("{path}: calibration: {message}")]
    Calibration {
        /// The calibration file (or config) concerned.
        path: PathBuf,
        /// What is wrong and what was expected.
        message: String,
    },
    /// The operation was interrupted (Ctrl-C); nothing partial was left behind.
    #[error("interrupted")]
    Interrupted,
}

/// Short form of `std::result::Result<T, gcls::Error>`.
pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    /// Wraps an I/O error with the path it concerns.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source: explain_os_error(source),
        }
    }

    /// A parameter error.
    pub fn param(name: &str, message: impl Into<String>) -> Self {
        Error::Param {
            name: name.to_string(),
            message: message.into(),
        }
    }

    /// An exceeded bound: `field`'s `value` (with its unit) is more than `bound`.
    pub fn limits(
        field: impl Into<String>,
        value: impl Into<String>,
        bound: impl Into<String>,
    ) -> Self {
        Error::Limits {
            field: field.into(),
            value: value.into(),
            bound: bound.into(),
        }
    }
}

/// The OS error number of `e`, also where an encoder wrapped the OS error in its own error or
/// kept only its text (the PNG encoder's write errors).
fn os_error_code(e: &std::io::Error) -> Option<i32> {
    if let Some(code) = e.raw_os_error() {
        return Some(code);
    }
    let mut inner: Option<&(dyn std::error::Error + 'static)> =
        e.get_ref().map(|r| r as &(dyn std::error::Error + 'static));
    for _ in 0..8 {
        let Some(err) = inner else {
            break;
        };
        if let Some(code) = err
            .downcast_ref::<std::io::Error>()
            .and_then(std::io::Error::raw_os_error)
        {
            return Some(code);
        }
        if let Some(io) = err.downcast_ref::<std::io::Error>() {
            inner = io
                .get_ref()
                .map(|r| r as &(dyn std::error::Error + 'static));
            continue;
        }
        inner = err.source();
    }
    // The `png` encoder keeps only the text of the OS error ("No space left on device (os
    // error 28)"), which ends as std writes every OS error.
    let text = e.to_string();
    let code = text.strip_suffix(')')?.rsplit_once("(os error ")?.1;
    code.parse().ok()
}

/// The operating system's error, said plainly where its own words mislead: ENOSPC is "disk
/// full", EFBIG "file size limit exceeded", ELOOP "symlink loop". Used by [`Error::io`].
pub fn explain_os_error(source: std::io::Error) -> std::io::Error {
    let why = match os_error_code(&source) {
        Some(libc::ENOSPC) => "disk full (no space left on the device)",
        Some(libc::EDQUOT) => "disk quota exceeded (disk full for this user)",
        Some(libc::EFBIG) => {
            "file size limit exceeded (`ulimit -f`, or the file system's largest file)"
        }
        Some(libc::ELOOP) => "symlink loop (too many levels of symbolic links)",
        _ => return source,
    };
    std::io::Error::new(source.kind(), why)
}
