//! `gcls._gcls`: the Rust half of the Python package `gcls` (pyo3 + numpy).
//!
//! Every function here is a thin call into the `gcls` library's in-memory entry points
//! (`decode::decode`, `synth::render`, `calibrate::fit_planes`, `measure::measure_stack`,
//! `errormap::signed_distances`) or its file-based commands (`decode::run`'s reader,
//! `calibrate::run`). The pure-Python package (`python/gcls/`) normalises the inputs (manifests,
//! scene dicts) and wraps the results; the checks whose messages users see are made here or in
//! the library, so Python and the CLI say the same thing.
//!
//! The GIL is released (`Python::detach`) around every kernel and copy. Outputs are moved from
//! the library's `Vec`s into numpy arrays without a copy; input frames are read in place from
//! the caller's C-contiguous array (a `StackView` of slices of it).

use std::path::{Path, PathBuf};
use std::sync::Mutex;

use numpy::ndarray::{Array2, Array3};
use numpy::{
    IntoPyArray, PyArray1, PyArray2, PyArray3, PyArrayDyn, PyArrayMethods, PyUntypedArray,
    PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyKeyboardInterrupt, PyOSError, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use rayon::prelude::*;

use gcls::decode::{DecodeConfig, DecodeOutput};
use gcls::gpu::{DeviceChoice, GpuContext};
use gcls::pattern::{Axis, PatternSet, Projector};
use gcls::stack::{Manifest, Samples, SamplesRef, Stack, StackView};
use gcls::Error;

/// The name in-memory manifests carry in error messages.
const IN_MEMORY: &str = "<in-memory manifest>";

/// Maps a library error to the Python exception its kind calls for, with the library's message:
/// files that cannot be read are `OSError`; bad shapes, values and manifests are `ValueError`;
/// device failures are `RuntimeError`.
fn to_py(e: Error) -> PyErr {
    let msg = e.to_string();
    // A named file that is not there is a file problem; one that is there but does not parse
    // or validate is a bad value, as for Python's own parsers (json, tomllib). In-memory
    // documents are named `<...>` in messages.
    let missing = |p: &Path| !p.to_string_lossy().starts_with('<') && !p.exists();
    match &e {
        Error::Io { .. } | Error::MissingFrame { .. } | Error::Image { .. } => {
            PyOSError::new_err(msg)
        }
        Error::Manifest { path, .. }
        | Error::Mesh { path, .. }
        | Error::Calibration { path, .. }
            if missing(path) =>
        {
            PyOSError::new_err(msg)
        }
        Error::NoAdapter(_) | Error::Kernel { .. } | Error::DeviceLost { .. } => {
            PyRuntimeError::new_err(msg)
        }
        Error::Interrupted => PyKeyboardInterrupt::new_err(msg),
        _ => PyValueError::new_err(msg),
    }
}

fn value_error(msg: impl Into<String>) -> PyErr {
    PyValueError::new_err(msg.into())
}

/// Runs `work` as the CLI runs a command: inside a [`gcls::io::guarded_call`] (the files it
/// reads are its inputs, and an output that is, contains or lies inside one is refused), on a
/// worker thread while this thread, without the GIL, waits for it and polls the interpreter's
/// signals every 10 ms. On Ctrl-C (or any signal handler that raises) the work is asked to stop
/// ([`gcls::interrupt::request_stop`]: it stops at its next band or frame, and its temporary
/// outputs are removed, any earlier output kept), and the handler's exception
/// (`KeyboardInterrupt`) is raised once it has.
fn run_guarded<T: Send>(
    py: Python<'_>,
    work: impl FnOnce() -> gcls::Result<T> + Send,
) -> PyResult<T> {
    use std::sync::mpsc::{channel, RecvTimeoutError};
    let _call = gcls::io::guarded_call();
    // A signal that arrived before the call stops it before it starts.
    py.check_signals()?;
    std::thread::scope(|scope| {
        let (tx, rx) = channel();
        let worker = std::thread::Builder::new()
            .name("gcls-call".into())
            .spawn_scoped(scope, move || {
                let _ = tx.send(work());
            })
            .map_err(|e| PyRuntimeError::new_err(format!("cannot start a worker thread: {e}")))?;
        let panicked = |worker: std::thread::ScopedJoinHandle<'_, ()>| match worker.join() {
            Err(p) => PyRuntimeError::new_err(format!(
                "gcls panicked: {}",
                p.downcast_ref::<String>()
                    .map(String::as_str)
                    .or_else(|| p.downcast_ref::<&str>().copied())
                    .unwrap_or("?")
            )),
            Ok(()) => PyRuntimeError::new_err("gcls: the work ended without a result"),
        };
        let mut rx = rx;
        loop {
            let (back, got) = py.detach(move || {
                let got = rx.recv_timeout(std::time::Duration::from_millis(10));
                (rx, got)
            });
            rx = back;
            match got {
                Ok(result) => {
                    let _ = worker.join();
                    return result.map_err(to_py);
                }
                Err(RecvTimeoutError::Disconnected) => return Err(panicked(worker)),
                Err(RecvTimeoutError::Timeout) => {}
            }
            if let Err(signalled) = py.check_signals() {
                gcls::interrupt::request_stop();
                py.detach(move || {
                    let _ = rx.recv();
                });
                let _ = worker.join();
                return Err(signalled);
            }
        }
    })
}

/// Refuses to allocate `bytes` for `what` (named by `field`) past the memory this process may
/// use (`GCLS_MEMORY_LIMIT_MB`, else what the machine has), as the CLI does.
fn check_memory(field: &str, what: &str, bytes: u64) -> PyResult<()> {
    gcls::limits::check_memory(field, what, bytes).map_err(to_py)
}

/// The memory (bytes) a decode of frames of `manifest` allocates for its maps:
/// `W·H·(12·A + 10)` for A coded axes (as `Manifest::decode_peak_bytes` counts them).
fn decode_maps_bytes(manifest: &Manifest) -> PyResult<u64> {
    let cam = manifest.camera;
    let px = gcls::limits::check_pixels("camera", cam.width, cam.height).map_err(to_py)?;
    gcls::limits::product(
        "camera",
        &[px, 12 * manifest.pattern.axes.len() as u64 + 10],
    )
    .map_err(to_py)
}

/// Checks that every sample of uint16 frames stays within the manifest's `camera.bit_depth`;
/// the error names the frame (`frames[i]`), the pixel and the value, as the CLI names a frame
/// file's.
fn check_sample_ranges(manifest: &Manifest, view: &FrameView<'_>) -> gcls::Result<()> {
    let FrameView::U16(all) = view else {
        return Ok(());
    };
    let cam = manifest.camera;
    let n = (cam.width * cam.height) as usize;
    let errors: Vec<gcls::Error> = all
        .par_chunks(n)
        .enumerate()
        .filter_map(|(k, frame)| {
            gcls::stack::check_sample_range(Path::new(&format!("frames[{k}]")), cam, frame, 0).err()
        })
        .collect();
    match errors.into_iter().next() {
        Some(e) => Err(e),
        None => Ok(()),
    }
}

/// Reads a text file the package needs (a manifest, a scene, a spec) through the CLI's checks:
/// a regular file (a FIFO, a device or a directory is refused before it is opened), at most
/// 16 MiB, UTF-8. `what` names its role in errors.
#[pyfunction]
#[pyo3(signature = (path, what))]
fn read_text(py: Python<'_>, path: PathBuf, what: &str) -> PyResult<String> {
    py.detach(|| gcls::limits::read_config_text(&path, what))
        .map_err(to_py)
}

/// `check_memory` for the Python half: refuses `bytes` for `what` past the memory limit.
#[pyfunction]
#[pyo3(name = "check_memory", signature = (field, what, bytes))]
fn py_check_memory(field: &str, what: &str, bytes: u64) -> PyResult<()> {
    check_memory(field, what, bytes)
}

// ---------------------------------------------------------------------------------------------
// Devices.

/// One context per device choice for the life of the process: adapters and pipelines are
/// expensive to create, and the contexts are shared by every call (they are `Sync`).
static DEVICES: Mutex<Vec<(String, Option<&'static GpuContext>)>> = Mutex::new(Vec::new());

fn parse_device(device: &str) -> PyResult<DeviceChoice> {
    match device {
        "auto" => Ok(DeviceChoice::Auto),
        "gpu" => Ok(DeviceChoice::Gpu),
        "cpu" => Ok(DeviceChoice::Cpu),
        other => Err(value_error(format!(
            "invalid parameter device: '{other}' (expected 'auto', 'gpu' or 'cpu')"
        ))),
    }
}

/// The context for `device` ("auto", "gpu", "cpu"); `None` runs the CPU twins.
fn device_context(py: Python<'_>, device: &str) -> PyResult<Option<&'static GpuContext>> {
    let choice = parse_device(device)?;
    let mut devices = DEVICES.lock().expect("device table");
    if let Some((_, ctx)) = devices.iter().find(|(d, _)| d == device) {
        return Ok(*ctx);
    }
    let ctx = py
        .detach(|| GpuContext::open(choice))
        .map_err(to_py)?
        .map(|c| &*Box::leak(Box::new(c)));
    devices.push((device.to_string(), ctx));
    Ok(ctx)
}

fn describe(ctx: Option<&GpuContext>) -> String {
    ctx.map(|g| g.describe())
        .unwrap_or_else(|| format!("cpu ({} threads)", rayon::current_num_threads()))
}

/// The device `device` resolves to, as the CLI's summaries name it.
#[pyfunction]
#[pyo3(signature = (device = "auto"))]
fn device_name(py: Python<'_>, device: &str) -> PyResult<String> {
    Ok(describe(device_context(py, device)?))
}

// ---------------------------------------------------------------------------------------------
// Arrays.

fn vec2<'py, T: numpy::Element>(
    py: Python<'py>,
    h: u32,
    w: u32,
    v: Vec<T>,
) -> Bound<'py, PyArray2<T>> {
    Array2::from_shape_vec((h as usize, w as usize), v)
        .expect("map of h*w values")
        .into_pyarray(py)
}

fn vec3<'py>(py: Python<'py>, h: u32, w: u32, v: Vec<[f32; 3]>) -> Bound<'py, PyArray3<f32>> {
    // Array2::from(Vec<[f32; 3]>) reuses the allocation; the reshape is a view of it.
    Array2::from(v)
        .into_shape_with_order((h as usize, w as usize, 3))
        .expect("h*w points")
        .into_pyarray(py)
}

fn flat3<'py>(py: Python<'py>, h: u32, w: u32, v: Vec<f32>) -> Bound<'py, PyArray3<f32>> {
    Array3::from_shape_vec((h as usize, w as usize, 3), v)
        .expect("3 values a pixel")
        .into_pyarray(py)
}

/// The frames of a F×H×W uint8 or uint16 array, as slices of the caller's memory.
enum FrameView<'a> {
    U8(&'a [u8]),
    U16(&'a [u16]),
}

fn describe_array(obj: &Bound<'_, PyAny>) -> String {
    match obj.cast::<PyUntypedArray>() {
        Ok(a) => format!(
            "a {}-dimensional {} array of shape {:?}",
            a.ndim(),
            a.dtype(),
            a.shape()
        ),
        Err(_) => format!(
            "a {}",
            obj.get_type()
                .name()
                .map(|n| n.to_string())
                .unwrap_or_else(|_| "?".into())
        ),
    }
}

/// Checks that `obj` is a C-contiguous F×H×W array of uint8 or uint16 and returns
/// (F, H, W) and the kept read-only borrow.
fn frames_of<'py>(
    name: &str,
    obj: &Bound<'py, PyAny>,
) -> PyResult<((usize, usize, usize), FramesBorrow<'py>)> {
    let borrow = if let Ok(a) = obj.cast::<PyArray3<u8>>() {
        FramesBorrow::U8(a.readonly())
    } else if let Ok(a) = obj.cast::<PyArray3<u16>>() {
        FramesBorrow::U16(a.readonly())
    } else {
        return Err(value_error(format!(
            "{name} must be a 3-dimensional uint8 or uint16 array (frames × height × width), got {}",
            describe_array(obj)
        )));
    };
    let shape = match &borrow {
        FramesBorrow::U8(a) => a.shape().to_vec(),
        FramesBorrow::U16(a) => a.shape().to_vec(),
    };
    let contiguous = match &borrow {
        FramesBorrow::U8(a) => a.is_c_contiguous(),
        FramesBorrow::U16(a) => a.is_c_contiguous(),
    };
    if !contiguous {
        return Err(value_error(format!(
            "{name} must be C-contiguous (numpy.ascontiguousarray), got strides of a view"
        )));
    }
    if shape.iter().any(|&s| s == 0) {
        return Err(value_error(format!(
            "{name} has shape {shape:?}: no frames or an empty camera"
        )));
    }
    Ok(((shape[0], shape[1], shape[2]), borrow))
}

enum FramesBorrow<'py> {
    U8(numpy::PyReadonlyArray3<'py, u8>),
    U16(numpy::PyReadonlyArray3<'py, u16>),
}

impl FramesBorrow<'_> {
    fn view(&self) -> FrameView<'_> {
        match self {
            FramesBorrow::U8(a) => FrameView::U8(a.as_slice().expect("checked C-contiguous")),
            FramesBorrow::U16(a) => FrameView::U16(a.as_slice().expect("checked C-contiguous")),
        }
    }
}

/// Parses `manifest_json` (a `stack.json` document) and checks it against frames of shape
/// (F, H, W): the camera size, the frame count and the sample type's bit depth.
fn manifest_for(
    manifest_json: &str,
    (f, h, w): (usize, usize, usize),
    view: &FrameView<'_>,
) -> PyResult<Manifest> {
    let manifest: Manifest = serde_json::from_str(manifest_json)
        .map_err(|e| value_error(format!("{IN_MEMORY}: not a gcls-stack manifest: {e}")))?;
    manifest.validate(Path::new(IN_MEMORY)).map_err(to_py)?;
    let cam = manifest.camera;
    if (cam.width as usize, cam.height as usize) != (w, h) {
        return Err(value_error(format!(
            "frames are {w}x{h} px (shape {:?}), the manifest's camera is {}x{} px",
            (f, h, w),
            cam.width,
            cam.height
        )));
    }
    if manifest.frames.len() != f {
        return Err(value_error(format!(
            "{f} frames given, the manifest lists {} (one frame per entry, in its order)",
            manifest.frames.len()
        )));
    }
    let ok = match view {
        FrameView::U8(_) => cam.bit_depth == 8,
        FrameView::U16(_) => cam.bit_depth > 8,
    };
    if !ok {
        return Err(value_error(format!(
            "frames are {}, but the manifest's camera.bit_depth is {} (uint8 for 8 bits, uint16 \
             for 10, 12 or 16)",
            match view {
                FrameView::U8(_) => "uint8",
                FrameView::U16(_) => "uint16",
            },
            cam.bit_depth
        )));
    }
    Ok(manifest)
}

/// The frames of `view` as the library's borrowed stack: one slice per manifest entry, no copy.
fn stack_view<'a>(manifest: &'a Manifest, view: &FrameView<'a>) -> StackView<'a> {
    let n = (manifest.camera.width * manifest.camera.height) as usize;
    let frames = match *view {
        FrameView::U8(s) => s.chunks(n).map(SamplesRef::U8).collect(),
        FrameView::U16(s) => s.chunks(n).map(SamplesRef::U16).collect(),
    };
    StackView { manifest, frames }
}

/// The library's owned stack: one frame per manifest entry, copied from the view in parallel
/// (the baseline of the overhead benchmark decodes one).
fn stack_from(manifest: Manifest, view: &FrameView<'_>) -> Stack {
    let n = (manifest.camera.width * manifest.camera.height) as usize;
    let frames = match view {
        FrameView::U8(s) => s.par_chunks(n).map(|c| Samples::U8(c.to_vec())).collect(),
        FrameView::U16(s) => s.par_chunks(n).map(|c| Samples::U16(c.to_vec())).collect(),
    };
    Stack { manifest, frames }
}

// ---------------------------------------------------------------------------------------------
// Patterns.

fn parse_axes(axes: Vec<String>) -> PyResult<Vec<Axis>> {
    axes.iter()
        .map(|a| match a.as_str() {
            "columns" => Ok(Axis::Columns),
            "rows" => Ok(Axis::Rows),
            other => Err(value_error(format!(
                "invalid parameter axes: '{other}' (expected 'columns' or 'rows')"
            ))),
        })
        .collect()
}

/// Renders the projector frames of a pattern set: returns (frames F×H×W uint8, the pattern set
/// as JSON, the frame roles as JSON).
#[pyfunction]
#[pyo3(signature = (projector, axes, period, line_width, inverse, gray_only_unit, device))]
#[allow(clippy::too_many_arguments)]
fn patterns<'py>(
    py: Python<'py>,
    projector: (u32, u32),
    axes: Vec<String>,
    period: u32,
    line_width: u32,
    inverse: bool,
    gray_only_unit: Option<u32>,
    device: &str,
) -> PyResult<(Bound<'py, PyArray3<u8>>, String, String)> {
    let axes = parse_axes(axes)?;
    let projector = Projector {
        width: projector.0,
        height: projector.1,
    };
    let set = match gray_only_unit {
        Some(unit) => PatternSet::gray_only(projector, &axes, unit, inverse),
        None => PatternSet::gcls(projector, &axes, period, line_width, inverse),
    }
    .map_err(to_py)?;
    let gpu = device_context(py, device)?;
    let roles = set.frames();
    let (w, h) = (projector.width as usize, projector.height as usize);
    let frames = py.detach(|| -> gcls::Result<Vec<u8>> {
        let mut all = vec![0u8; roles.len() * w * h];
        match gpu {
            Some(ctx) => {
                for (dst, &role) in all.chunks_mut(w * h).zip(&roles) {
                    let img = gcls::pattern::gpu::render(ctx, &set, role, 255, 0)?;
                    dst.copy_from_slice(&img);
                }
            }
            None => all
                .par_chunks_mut(w * h)
                .zip(roles.par_iter())
                .for_each(|(dst, &role)| {
                    dst.copy_from_slice(&gcls::pattern::cpu::render(&set, role, 255, 0))
                }),
        }
        Ok(all)
    });
    let frames = Array3::from_shape_vec((roles.len(), h, w), frames.map_err(to_py)?)
        .expect("F*H*W samples")
        .into_pyarray(py);
    let set_json = serde_json::to_string(&set).expect("pattern set serialises");
    let roles_json = serde_json::to_string(&roles).expect("roles serialise");
    Ok((frames, set_json, roles_json))
}

// ---------------------------------------------------------------------------------------------
// Decode.

fn decode_config(t: &Bound<'_, PyDict>) -> PyResult<DecodeConfig> {
    const NAMES: &[&str] = &[
        "min_contrast_lsb",
        "saturation_lsb",
        "min_bit_margin_lsb",
        "read_noise_lsb",
        "shot_noise_lsb_per_lsb",
        "switch_ratio",
        "switch_far_ratio",
        "switch_reach_sigmas",
        "consistency_ratio",
        "min_line_ratio",
        "assumed_blur_px",
        "gray_edge_blur_px",
        "mixed_max_chi2",
        "gray_edge_level",
        "settle_radius_px",
        "settle_tolerance_px",
        "edge_jump_px",
    ];
    let mut c = DecodeConfig::default();
    for (k, v) in t.iter() {
        let name: String = k.extract()?;
        if !NAMES.contains(&name.as_str()) {
            return Err(value_error(format!(
                "unknown decode threshold '{name}' (expected one of {})",
                NAMES.join(", ")
            )));
        }
        if v.is_none() {
            continue;
        }
        if name == "gray_edge_level" && v.extract::<String>().is_ok_and(|s| s == "auto") {
            c.gray_edge_level = None;
            continue;
        }
        let x: f64 = v.extract().map_err(|_| {
            value_error(format!(
                "invalid parameter {name}: expected a number, got {}",
                describe_array(&v)
            ))
        })?;
        if !(x.is_finite() && x >= 0.0) {
            return Err(value_error(format!(
                "invalid parameter {name}: must be a finite number ≥ 0, got {x}"
            )));
        }
        let x = x as f32;
        match name.as_str() {
            "min_contrast_lsb" => c.min_contrast_lsb = Some(x),
            "saturation_lsb" => c.saturation_lsb = Some(x),
            "min_bit_margin_lsb" => c.min_bit_margin_lsb = Some(x),
            "read_noise_lsb" => c.read_noise_lsb = Some(x),
            "shot_noise_lsb_per_lsb" => c.shot_noise_lsb_per_lsb = x,
            "switch_ratio" => c.switch_ratio = x,
            "switch_far_ratio" => c.switch_far_ratio = x,
            "switch_reach_sigmas" => c.switch_reach_sigmas = x,
            "consistency_ratio" => c.consistency_ratio = x,
            "min_line_ratio" => c.min_line_ratio = x,
            "assumed_blur_px" => c.assumed_blur_px = x,
            "mixed_max_chi2" => c.mixed_max_chi2 = x,
            "settle_tolerance_px" => c.settle_tolerance_px = x,
            "edge_jump_px" => c.edge_jump_px = x,
            "settle_radius_px" => {
                if x.fract() != 0.0 || x > 64.0 {
                    return Err(value_error(format!(
                        "invalid parameter settle_radius_px: must be a whole number of camera px in [0, 64], got {x}"
                    )));
                }
                c.settle_radius_px = x as u32
            }
            "gray_edge_level" => {
                if !(0.02..=0.98).contains(&x) {
                    return Err(value_error(format!(
                        "invalid parameter gray_edge_level: must be 'auto' or in [0.02, 0.98], got {x}"
                    )));
                }
                c.gray_edge_level = Some(x)
            }
            _ => c.gray_edge_blur_px = x,
        }
    }
    Ok(c)
}

/// A decode's maps as a dict of numpy arrays (moved, not copied) plus the summary as JSON.
fn decode_result<'py>(
    py: Python<'py>,
    out: DecodeOutput,
    summary_json: String,
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    let (w, h) = (out.width, out.height);
    let axes = PyDict::new(py);
    for m in out.axes {
        let a = PyDict::new(py);
        a.set_item("coord_px", vec2(py, h, w, m.coord_px))?;
        a.set_item("sigma_px", vec2(py, h, w, m.sigma_px))?;
        a.set_item("stripe", vec2(py, h, w, m.stripe))?;
        axes.set_item(m.axis.name(), a)?;
    }
    d.set_item("axes", axes)?;
    d.set_item("mask", vec2(py, h, w, out.mask))?;
    d.set_item("modulation_lsb", vec2(py, h, w, out.modulation_lsb))?;
    d.set_item("summary", summary_json)?;
    Ok(d)
}

fn summary_json(
    out: &DecodeOutput,
    manifest: &Manifest,
    stack: &str,
    gpu: Option<&GpuContext>,
    config: &DecodeConfig,
    timings: &gcls::decode::Timings,
    total_s: f64,
) -> String {
    let s = gcls::decode::Summary::new(
        out,
        manifest,
        stack,
        &describe(gpu),
        config,
        timings,
        total_s,
    );
    serde_json::to_string(&s).expect("summary serialises")
}

/// Decodes frames held in memory (F×H×W uint8/uint16, frame i is the manifest's entry i).
#[pyfunction]
#[pyo3(signature = (frames, manifest_json, device, thresholds))]
fn decode<'py>(
    py: Python<'py>,
    frames: &Bound<'py, PyAny>,
    manifest_json: &str,
    device: &str,
    thresholds: &Bound<'py, PyDict>,
) -> PyResult<Bound<'py, PyDict>> {
    let t0 = std::time::Instant::now();
    let config = decode_config(thresholds)?;
    let (shape, borrow) = frames_of("frames", frames)?;
    let view = borrow.view();
    let manifest = manifest_for(manifest_json, shape, &view)?;
    check_memory(
        "frames",
        &format!("the decode's maps of {}x{} px", shape.2, shape.1),
        decode_maps_bytes(&manifest)?,
    )?;
    let gpu = device_context(py, device)?;
    let (out, timings) = run_guarded(py, || -> gcls::Result<_> {
        check_sample_ranges(&manifest, &view)?;
        let stack = stack_view(&manifest, &view);
        let mut timings = gcls::decode::Timings::default();
        let out = gcls::decode::decode_view(&stack, &config, gpu, &mut timings)?;
        Ok((out, timings))
    })?;
    // The summary (statistics over every map) is left to `decode_summary`, on demand: it
    // costs a good part of a decode, and most callers of the in-memory decode want the maps.
    let edge_level = serde_json::to_string(&out.gray_edge_level).expect("edge level serialises");
    let settled = out.settled_pixels;
    let d = decode_result(py, out, String::new())?;
    d.set_item("gray_edge_level", edge_level)?;
    d.set_item("settled_pixels", settled)?;
    d.del_item("summary")?;
    d.set_item(
        "timings",
        serde_json::to_string(&timings).expect("timings serialise"),
    )?;
    d.set_item("total_s", t0.elapsed().as_secs_f64())?;
    d.set_item("device", describe(gpu))?;
    Ok(d)
}

/// The CLI's `summary.json` of a [`decode`] result (the dict it returned, with the manifest
/// and thresholds it was given): counts per mask reason, coordinate range and median σ per
/// axis, thresholds, timings. Copies the maps once into the library's `DecodeOutput`.
#[pyfunction]
#[pyo3(signature = (result, manifest_json, thresholds))]
fn decode_summary(
    py: Python<'_>,
    result: &Bound<'_, PyDict>,
    manifest_json: &str,
    thresholds: &Bound<'_, PyDict>,
) -> PyResult<String> {
    let config = decode_config(thresholds)?;
    let manifest: Manifest = serde_json::from_str(manifest_json)
        .map_err(|e| value_error(format!("{IN_MEMORY}: not a gcls-stack manifest: {e}")))?;
    fn item<'py>(d: &Bound<'py, PyDict>, k: &str) -> PyResult<Bound<'py, PyAny>> {
        d.get_item(k)?
            .ok_or_else(|| value_error(format!("decode result has no '{k}'")))
    }
    fn plane<T: numpy::Element + Copy>(a: &Bound<'_, PyAny>, k: &str) -> PyResult<Vec<T>> {
        let a = a
            .cast::<PyArray2<T>>()
            .map_err(|_| value_error(format!("decode result '{k}' is not the map it returned")))?;
        Ok(a.readonly().as_array().iter().copied().collect())
    }
    let mask = item(result, "mask")?;
    let (h, w) = {
        let m = mask
            .cast::<PyUntypedArray>()
            .map_err(|_| value_error("decode result 'mask' is not an array"))?;
        (m.shape()[0] as u32, m.shape()[1] as u32)
    };
    let mut out = DecodeOutput {
        width: w,
        height: h,
        axes: Vec::new(),
        mask: plane(&mask, "mask")?,
        modulation_lsb: plane(&item(result, "modulation_lsb")?, "modulation_lsb")?,
        gray_edge_level: None,
        settled_pixels: match result.get_item("settled_pixels")? {
            Some(v) => v.extract()?,
            None => 0,
        },
    };
    let axes = item(result, "axes")?;
    let axes = axes
        .cast::<PyDict>()
        .map_err(|_| value_error("decode result 'axes' is not a dict"))?;
    for code in &manifest.pattern.axes {
        let a = item(axes, code.axis.name())?;
        let a = a
            .cast::<PyDict>()
            .map_err(|_| value_error("decode result axis is not a dict"))?;
        out.axes.push(gcls::decode::AxisMaps {
            axis: code.axis,
            coord_px: plane(&item(a, "coord_px")?, "coord_px")?,
            sigma_px: plane(&item(a, "sigma_px")?, "sigma_px")?,
            stripe: plane(&item(a, "stripe")?, "stripe")?,
        });
    }
    let device: String = item(result, "device")?.extract()?;
    let total_s: f64 = item(result, "total_s")?.extract()?;
    let timings: String = item(result, "timings")?.extract()?;
    let edge_level: String = item(result, "gray_edge_level")?.extract()?;
    py.detach(|| {
        let s = gcls::decode::Summary::new(
            &out,
            &manifest,
            IN_MEMORY,
            &device,
            &config,
            &Default::default(),
            total_s,
        );
        let mut v = serde_json::to_value(&s).expect("summary serialises");
        v["timings_s"] = serde_json::from_str(&timings).expect("timings are JSON");
        v["gray_edge_level"] = serde_json::from_str(&edge_level).expect("edge level is JSON");
        Ok(v.to_string())
    })
}

/// Reads and decodes a stack directory (or its `stack.json`) as `gcls decode` does: streamed
/// band by band, the same maps. With `out`, also writes the CLI's output directory.
#[pyfunction]
#[pyo3(signature = (path, device, thresholds, out = None))]
fn decode_stack<'py>(
    py: Python<'py>,
    path: PathBuf,
    device: &str,
    thresholds: &Bound<'py, PyDict>,
    out: Option<PathBuf>,
) -> PyResult<Bound<'py, PyDict>> {
    let config = decode_config(thresholds)?;
    let gpu = device_context(py, device)?;
    let (out, json) = run_guarded(py, || -> gcls::Result<_> {
        if let Some(dir) = &out {
            let (summary, maps) = gcls::decode::run(&path, dir, &config, gpu)?;
            return Ok((maps, serde_json::to_string(&summary).expect("summary")));
        }
        let t0 = std::time::Instant::now();
        let mut timings = gcls::decode::Timings::default();
        let reader = gcls::stack::BandReader::open(&path)?;
        let (manifest, maps) = gcls::decode::decode_streamed(reader, &config, gpu, &mut timings)?;
        let json = summary_json(
            &maps,
            &manifest,
            &path.display().to_string(),
            gpu,
            &config,
            &timings,
            t0.elapsed().as_secs_f64(),
        );
        Ok((maps, json))
    })?;
    decode_result(py, out, json)
}

/// Times the library's own in-memory decode of the same frames (`decode::decode` on a `Stack`
/// built once beforehand): the baseline of the binding's overhead. Returns seconds per repeat.
#[pyfunction]
#[pyo3(signature = (frames, manifest_json, device, repeats))]
fn _time_library_decode(
    py: Python<'_>,
    frames: &Bound<'_, PyAny>,
    manifest_json: &str,
    device: &str,
    repeats: usize,
) -> PyResult<Vec<f64>> {
    let (shape, borrow) = frames_of("frames", frames)?;
    let view = borrow.view();
    let manifest = manifest_for(manifest_json, shape, &view)?;
    let gpu = device_context(py, device)?;
    let config = DecodeConfig::default();
    py.detach(|| -> gcls::Result<Vec<f64>> {
        let stack = stack_from(manifest, &view);
        (0..repeats)
            .map(|_| {
                let t = std::time::Instant::now();
                let out = gcls::decode::decode(&stack, &config, gpu, &mut Default::default())?;
                std::hint::black_box(&out);
                Ok(t.elapsed().as_secs_f64())
            })
            .collect()
    })
    .map_err(to_py)
}

// ---------------------------------------------------------------------------------------------
// Synthesis.

/// Renders a scene: `scene_toml` (TOML text) or `scene_json` (the same document as JSON, from
/// a dict); `name` names it in errors and `base` resolves its relative paths. Returns a dict:
/// frames (F×H×W uint8 or uint16), the stack manifest as JSON, the truth maps. With `out`, also
/// writes the CLI's stack directory (frames, stack.json, truth/), atomically.
#[pyfunction]
#[pyo3(signature = (scene_toml, scene_json, name, base, device, out = None, scene_path = None))]
#[allow(clippy::too_many_arguments)]
fn synth<'py>(
    py: Python<'py>,
    scene_toml: Option<&str>,
    scene_json: Option<&str>,
    name: PathBuf,
    base: PathBuf,
    device: &str,
    out: Option<PathBuf>,
    scene_path: Option<PathBuf>,
) -> PyResult<Bound<'py, PyDict>> {
    let _call = gcls::io::guarded_call();
    let scene = match (scene_toml, scene_json, &scene_path) {
        (None, None, Some(path)) => {
            // Read as the CLI reads a scene file, and noted as this call's input.
            gcls::io::note_input(path);
            let text = py
                .detach(|| gcls::limits::read_config_text(path, "the scene file"))
                .map_err(to_py)?;
            gcls::scene::Scene::parse(&text, path, &base).map_err(to_py)?
        }
        (Some(text), None, None) => gcls::scene::Scene::parse(text, &name, &base).map_err(to_py)?,
        (None, Some(json), None) => {
            // The dict becomes the TOML document it stands for, parsed as a scene file is
            // (presets expanded, unknown keys refused).
            let value: serde_json::Value = serde_json::from_str(json)
                .map_err(|e| value_error(format!("{}: {e}", name.display())))?;
            let text = toml::to_string(&value).map_err(|e| {
                value_error(format!(
                    "{}: not a TOML document (None values have no TOML form): {e}",
                    name.display()
                ))
            })?;
            gcls::scene::Scene::parse(&text, &name, &base).map_err(to_py)?
        }
        _ => {
            return Err(value_error(
                "give exactly one of scene_toml, scene_json and scene_path",
            ))
        }
    };
    let gpu = device_context(py, device)?;
    let rendered = run_guarded(py, || -> gcls::Result<_> {
        if let Some(dir) = &out {
            // Before any work, as `gcls synth` checks its output.
            gcls::io::precheck_dir(dir)?;
        }
        let r = gcls::synth::render(&scene, gpu, &mut |_, _| {})?;
        if let Some(dir) = &out {
            gcls::synth::write(&r, &scene, dir)?;
        }
        Ok(r)
    })?;
    let gcls::synth::Rendered {
        stack,
        truth,
        timings,
        device,
        ..
    } = rendered;
    let cam = stack.manifest.camera;
    let (w, h) = (cam.width, cam.height);
    let n = (w * h) as usize;
    let f = stack.frames.len();
    let d = PyDict::new(py);
    // The frames are separate allocations: one parallel copy into the F×H×W array.
    let frames = if cam.bit_depth == 8 {
        let mut all = vec![0u8; f * n];
        py.detach(|| {
            all.par_chunks_mut(n)
                .zip(stack.frames.par_iter())
                .for_each(|(dst, s)| {
                    if let Samples::U8(v) = s {
                        dst.copy_from_slice(v)
                    }
                })
        });
        Array3::from_shape_vec((f, h as usize, w as usize), all)
            .expect("frames")
            .into_pyarray(py)
            .into_any()
    } else {
        let mut all = vec![0u16; f * n];
        py.detach(|| {
            all.par_chunks_mut(n)
                .zip(stack.frames.par_iter())
                .for_each(|(dst, s)| {
                    if let Samples::U16(v) = s {
                        dst.copy_from_slice(v)
                    }
                })
        });
        Array3::from_shape_vec((f, h as usize, w as usize), all)
            .expect("frames")
            .into_pyarray(py)
            .into_any()
    };
    d.set_item("frames", frames)?;
    d.set_item(
        "manifest",
        serde_json::to_string(&stack.manifest).expect("manifest serialises"),
    )?;
    let t = PyDict::new(py);
    t.set_item("height_mm", vec2(py, h, w, truth.height_mm()))?;
    let (u, v): (Vec<f32>, Vec<f32>) = truth.projector_uv.iter().map(|p| (p[0], p[1])).unzip();
    t.set_item("projector_u_px", vec2(py, h, w, u))?;
    t.set_item("projector_v_px", vec2(py, h, w, v))?;
    t.set_item("xyz_mm", vec3(py, h, w, truth.xyz))?;
    t.set_item("normal", vec3(py, h, w, truth.normal))?;
    t.set_item("mask", vec2(py, h, w, truth.mask))?;
    d.set_item("truth", t)?;
    d.set_item("device", device)?;
    d.set_item(
        "timings",
        serde_json::to_string(&timings).expect("timings serialise"),
    )?;
    Ok(d)
}

// ---------------------------------------------------------------------------------------------
// Calibration.

/// A pixel-to-pixel calibration (the planes of a `.gcal` file). Arrays are H×W float32 (mm or
/// projector px as named), NaN where the reason plane is not 0; the properties return copies.
#[pyclass(module = "gcls._gcls", frozen)]
struct Calibration {
    inner: gcls::calibrate::Calibration,
    /// Where it came from, for error messages.
    source: PathBuf,
}

#[pymethods]
impl Calibration {
    /// Reads a `.gcal` file.
    #[staticmethod]
    fn read(py: Python<'_>, path: PathBuf) -> PyResult<Calibration> {
        if let Ok(m) = std::fs::metadata(&path) {
            if m.is_file() {
                check_memory(
                    "calibration",
                    &format!("reading {}", gcls::io::shown(&path)),
                    m.len(),
                )?;
            }
        }
        let inner = py
            .detach(|| gcls::calibrate::Calibration::read(&path))
            .map_err(to_py)?;
        Ok(Calibration {
            inner,
            source: path,
        })
    }

    /// Writes the calibration to a `.gcal` file as `gcls calibrate` writes its output: under a
    /// temporary name, then renamed into place; an existing file is replaced only if it is a
    /// `.gcal` file (a directory, a special file or any other file is refused and left as is).
    fn write(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        run_guarded(py, || {
            let mut files = gcls::io::OutputFiles::new();
            files.add(
                &path,
                gcls::io::FileKind::Magic(gcls::calibrate::MAGIC),
                &self.inner.to_bytes(),
            )?;
            files.commit()
        })
    }

    /// Camera width (px).
    #[getter]
    fn width(&self) -> u32 {
        self.inner.width
    }

    /// Camera height (px).
    #[getter]
    fn height(&self) -> u32 {
        self.inner.height
    }

    /// The decoded axis the code L is taken along ("columns" or "rows").
    #[getter]
    fn axis(&self) -> Option<&'static str> {
        self.inner.axis.map(|a| a.name())
    }

    /// d per pixel (projector px).
    #[getter]
    fn d_px<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f32>> {
        self.map(py, &self.inner.d_px)
    }

    /// S per pixel (mm).
    #[getter]
    fn s_mm<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f32>> {
        self.map(py, &self.inner.s_mm)
    }

    /// The reference plane's code per pixel (projector px).
    #[getter]
    fn code_ref_px<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f32>> {
        self.map(py, &self.inner.code_ref_px)
    }

    /// RMS of the fit's height residual per pixel (mm).
    #[getter]
    fn residual_mm<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f32>> {
        self.map(py, &self.inner.residual_mm)
    }

    /// Reason per pixel (0 valid; see `gcls.CAL_REASONS`).
    #[getter]
    fn reason<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<u8>> {
        self.map(py, &self.inner.reason)
    }

    /// Exploding vectors' origins X0 (H×W×3, mm), or None.
    #[getter]
    fn x0_mm<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray3<f32>>> {
        let (w, h) = (self.inner.width, self.inner.height);
        self.inner.x0_mm.clone().map(|v| flat3(py, h, w, v))
    }

    /// Exploding vectors' directions V (H×W×3, mm per mm of height), or None.
    #[getter]
    fn v<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray3<f32>>> {
        let (w, h) = (self.inner.width, self.inner.height);
        self.inner.v.clone().map(|v| flat3(py, h, w, v))
    }

    /// Fraction of pixels with a valid fit.
    #[getter]
    fn valid_fraction(&self) -> f64 {
        self.inner.valid_fraction()
    }

    /// The header's metadata (JSON text).
    #[getter]
    fn meta_json(&self) -> String {
        self.inner.meta.to_string()
    }

    fn __repr__(&self) -> String {
        format!(
            "Calibration({}x{} px, axis {}, {:.1} % valid, from {})",
            self.inner.width,
            self.inner.height,
            self.inner.axis.map(|a| a.name()).unwrap_or("none"),
            100.0 * self.inner.valid_fraction(),
            self.source.display()
        )
    }
}

impl Calibration {
    fn map<'py, T: numpy::Element + Copy>(
        &self,
        py: Python<'py>,
        v: &[T],
    ) -> Bound<'py, PyArray2<T>> {
        vec2(py, self.inner.height, self.inner.width, v.to_vec())
    }
}

/// `gcls calibrate CONFIG.toml -o OUT`: decodes every plane stack the config lists, fits and
/// writes the `.gcal` file and its summary. Returns the calibration and the summary as JSON.
#[pyfunction]
#[pyo3(signature = (config, out, device))]
fn calibrate(
    py: Python<'_>,
    config: PathBuf,
    out: PathBuf,
    device: &str,
) -> PyResult<(Calibration, String)> {
    let gpu = device_context(py, device)?;
    let (summary, inner) = run_guarded(py, || gcls::calibrate::run(&config, &out, gpu))?;
    Ok((
        Calibration { inner, source: out },
        serde_json::to_string(&summary).expect("summary serialises"),
    ))
}

/// Fits a calibration from decoded plane codes held in memory (`calibrate::fit_planes`): one
/// H×W float32 code map per plane (projector px along `axis`, NaN where invalid), its height
/// (mm; the plane at 0 mm is the reference) and optionally its known world XYZ (H×W×3 mm).
#[pyfunction]
#[pyo3(signature = (codes, heights_mm, axis, xyz, device))]
fn calibrate_planes(
    py: Python<'_>,
    codes: Vec<Bound<'_, PyAny>>,
    heights_mm: Vec<f64>,
    axis: String,
    xyz: Option<Vec<Option<Bound<'_, PyAny>>>>,
    device: &str,
) -> PyResult<Calibration> {
    let axis = parse_axes(vec![axis])?[0];
    if codes.len() != heights_mm.len() {
        return Err(value_error(format!(
            "{} code maps but {} heights: one height (mm) per plane",
            codes.len(),
            heights_mm.len()
        )));
    }
    if codes.len() < 3 {
        return Err(value_error(format!(
            "{} planes given: the fit needs at least 3 (one at 0 mm)",
            codes.len()
        )));
    }
    let ref_plane = heights_mm.iter().position(|&h| h == 0.0).ok_or_else(|| {
        value_error(format!(
            "no plane at height 0 mm (the reference) among {heights_mm:?}"
        ))
    })?;
    if let Some(h) = heights_mm.iter().find(|h| !h.is_finite()) {
        return Err(value_error(format!("plane height {h} mm is not finite")));
    }
    let mut maps = Vec::new();
    let mut size = None;
    // Every plane's codes (4 bytes a pixel) and XYZ (12) are copied for the fit.
    if let Ok(first) = codes[0].cast::<PyUntypedArray>() {
        let px = first.shape().iter().map(|&d| d as u64).product::<u64>();
        let per_plane = if xyz.is_some() { 16 } else { 4 };
        check_memory(
            "codes",
            &format!("the fit's copies of {} planes of {px} px", codes.len()),
            px.saturating_mul(per_plane)
                .saturating_mul(codes.len() as u64),
        )?;
    }
    for (k, c) in codes.iter().enumerate() {
        let a = c.cast::<PyArray2<f32>>().map_err(|_| {
            value_error(format!(
                "codes[{k}] must be a 2-dimensional float32 array (height × width, projector px), got {}",
                describe_array(c)
            ))
        })?;
        let shape = (a.shape()[0], a.shape()[1]);
        match size {
            None => size = Some(shape),
            Some(s) if s != shape => {
                return Err(value_error(format!(
                    "codes[{k}] has shape {shape:?}, codes[0] has {s:?}: every plane must have the same camera size"
                )))
            }
            _ => {}
        }
        maps.push(
            a.readonly()
                .as_array()
                .iter()
                .copied()
                .collect::<Vec<f32>>(),
        );
    }
    let (h, w) = size.expect("at least 3 planes");
    let mut xyz_maps: Vec<Option<Vec<f32>>> = vec![None; codes.len()];
    if let Some(list) = xyz {
        if list.len() != codes.len() {
            return Err(value_error(format!(
                "{} xyz entries for {} planes (None where unknown)",
                list.len(),
                codes.len()
            )));
        }
        for (k, x) in list.into_iter().enumerate() {
            let Some(x) = x else { continue };
            let a = x.cast::<PyArray3<f32>>().map_err(|_| {
                value_error(format!(
                    "xyz[{k}] must be a float32 array of shape ({h}, {w}, 3) (mm), got {}",
                    describe_array(&x)
                ))
            })?;
            if a.shape() != [h, w, 3] {
                return Err(value_error(format!(
                    "xyz[{k}] has shape {:?}, expected ({h}, {w}, 3) (mm)",
                    a.shape()
                )));
            }
            xyz_maps[k] = Some(a.readonly().as_array().iter().copied().collect());
        }
    }
    let gpu = device_context(py, device)?;
    let mut inner = py
        .detach(|| {
            let planes: Vec<gcls::calibrate::FitPlane> = maps
                .iter()
                .zip(&heights_mm)
                .zip(&xyz_maps)
                .map(|((code, &h), x)| gcls::calibrate::FitPlane {
                    height_mm: h as f32,
                    code,
                    xyz: x.as_deref(),
                })
                .collect();
            gcls::calibrate::fit_planes(w as u32, h as u32, &planes, ref_plane, gpu)
        })
        .map_err(to_py)?
        .0;
    inner.axis = Some(axis);
    Ok(Calibration {
        inner,
        source: PathBuf::from("<calibrate_planes>"),
    })
}

// ---------------------------------------------------------------------------------------------
// Measurement and error maps.

fn measure_result<'py>(
    py: Python<'py>,
    dec: DecodeOutput,
    m: gcls::measure::MeasureOutput,
    summary: String,
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    let (w, h) = (m.width, m.height);
    d.set_item("height_mm", vec2(py, h, w, m.height_mm))?;
    d.set_item("mask", vec2(py, h, w, m.mask))?;
    d.set_item("xyz_mm", m.xyz_mm.map(|v| flat3(py, h, w, v)))?;
    d.set_item("decode", decode_result(py, dec, summary)?)?;
    Ok(d)
}

/// Measures frames held in memory with a calibration: height map (mm), mask, world points.
#[pyfunction]
#[pyo3(signature = (frames, manifest_json, calibration, device))]
fn measure<'py>(
    py: Python<'py>,
    frames: &Bound<'py, PyAny>,
    manifest_json: &str,
    calibration: &Calibration,
    device: &str,
) -> PyResult<Bound<'py, PyDict>> {
    let (shape, borrow) = frames_of("frames", frames)?;
    let view = borrow.view();
    let manifest = manifest_for(manifest_json, shape, &view)?;
    // The decode's maps, then height, mask and points (4 + 1 + 12 bytes a pixel).
    let px = (shape.1 * shape.2) as u64;
    check_memory(
        "frames",
        &format!("the measurement of {}x{} px", shape.2, shape.1),
        decode_maps_bytes(&manifest)?.saturating_add(px.saturating_mul(17)),
    )?;
    let gpu = device_context(py, device)?;
    let (dec, m) = run_guarded(py, || {
        check_sample_ranges(&manifest, &view)?;
        let stack = stack_view(&manifest, &view);
        gcls::measure::measure_stack(&stack, &calibration.inner, &calibration.source, gpu)
    })?;
    measure_result(py, dec, m, "{}".into())
}

/// `gcls measure STACK --calib CAL -o OUT`: reads the stack and the `.gcal` file, writes the
/// CLI's outputs and returns the same maps.
#[pyfunction]
#[pyo3(signature = (stack, calib, out, device))]
fn measure_stack<'py>(
    py: Python<'py>,
    stack: PathBuf,
    calib: PathBuf,
    out: PathBuf,
    device: &str,
) -> PyResult<(Bound<'py, PyDict>, String)> {
    let gpu = device_context(py, device)?;
    let (summary, m) = run_guarded(py, || gcls::measure::run(&stack, &calib, &out, gpu))?;
    let d = PyDict::new(py);
    let (w, h) = (m.width, m.height);
    d.set_item("height_mm", vec2(py, h, w, m.height_mm))?;
    d.set_item("mask", vec2(py, h, w, m.mask))?;
    d.set_item("xyz_mm", m.xyz_mm.map(|v| flat3(py, h, w, v)))?;
    Ok((d, serde_json::to_string(&summary).expect("summary")))
}

/// Signed point-to-mesh distances (mm, + outside) of `points` (float32, shape (..., 3), mm;
/// NaN points give NaN) to the mesh of a scene (`.toml`) or OBJ file. Returns the distances
/// in the points' leading shape and the statistics as JSON.
#[pyfunction]
#[pyo3(signature = (points, mesh))]
fn errormap<'py>(
    py: Python<'py>,
    points: &Bound<'py, PyAny>,
    mesh: PathBuf,
) -> PyResult<(Bound<'py, PyArrayDyn<f32>>, String)> {
    let a = points.cast::<PyArrayDyn<f32>>().map_err(|_| {
        value_error(format!(
            "points must be a float32 array of shape (..., 3) (mm), got {}",
            describe_array(points)
        ))
    })?;
    let shape = a.shape().to_vec();
    if shape.last() != Some(&3) {
        return Err(value_error(format!(
            "points must have a last dimension of 3 (x, y, z in mm), got shape {shape:?}"
        )));
    }
    let ro = a.readonly();
    let owned;
    let flat: &[f32] = match ro.as_slice() {
        Ok(s) => s,
        Err(_) => {
            // A strided or broadcast view: copied once, within the memory limit.
            let n = shape.iter().map(|&d| d as u64).product::<u64>();
            check_memory(
                "points",
                &format!("a C-contiguous copy of the points of shape {shape:?} (a strided or broadcast view)"),
                n.saturating_mul(4),
            )?;
            owned = ro.as_array().iter().copied().collect::<Vec<f32>>();
            &owned
        }
    };
    let pts: &[[f32; 3]] = bytemuck_cast(flat);
    let (errors, stats) = run_guarded(py, || -> gcls::Result<_> {
        let m = gcls::errormap::load_mesh(&mesh)?;
        let bvh = gcls::errormap::distance_bvh(&m);
        let e = gcls::errormap::signed_distances(&bvh, pts);
        let stats = gcls::errormap::ErrorStats::of(&e);
        Ok((e, stats))
    })?;
    let lead = &shape[..shape.len() - 1];
    let arr = PyArray1::from_vec(py, errors).reshape(lead.to_vec())?;
    let mut json = serde_json::to_value(&stats).expect("stats serialise");
    json["triangles_mesh"] = serde_json::Value::String(mesh.display().to_string());
    Ok((arr, json.to_string()))
}

/// `&[f32]` of 3k values as k points (same alignment, no copy).
fn bytemuck_cast(flat: &[f32]) -> &[[f32; 3]] {
    bytemuck::cast_slice(flat)
}

// ---------------------------------------------------------------------------------------------

/// The module's constants: mask reason names, as the CLI writes them.
fn reasons(pairs: &[(u8, &str)]) -> Vec<(u8, String)> {
    pairs.iter().map(|&(c, n)| (c, n.to_string())).collect()
}

#[pymodule]
fn _gcls(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(device_name, m)?)?;
    m.add_function(wrap_pyfunction!(patterns, m)?)?;
    m.add_function(wrap_pyfunction!(decode, m)?)?;
    m.add_function(wrap_pyfunction!(decode_summary, m)?)?;
    m.add_function(wrap_pyfunction!(decode_stack, m)?)?;
    m.add_function(wrap_pyfunction!(_time_library_decode, m)?)?;
    m.add_function(wrap_pyfunction!(synth, m)?)?;
    m.add_function(wrap_pyfunction!(calibrate, m)?)?;
    m.add_function(wrap_pyfunction!(calibrate_planes, m)?)?;
    m.add_function(wrap_pyfunction!(measure, m)?)?;
    m.add_function(wrap_pyfunction!(measure_stack, m)?)?;
    m.add_function(wrap_pyfunction!(errormap, m)?)?;
    m.add_function(wrap_pyfunction!(read_text, m)?)?;
    m.add_function(wrap_pyfunction!(py_check_memory, m)?)?;
    m.add_class::<Calibration>()?;
    m.add("MASK_REASONS", reasons(&gcls::decode::MASK_REASONS))?;
    m.add("MEASURE_REASONS", reasons(&gcls::measure::MEASURE_REASONS))?;
    m.add("CAL_REASONS", reasons(&gcls::calibrate::CAL_REASONS))?;
    m.add("VERSION", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
