//! Pixel-to-pixel calibration (paper 002, §II-B, eq. 3; Figs. 3, 4 and 6).
//!
//! Inputs are n decoded scans of a flat reference plane at known heights h_k (mm), one of them
//! at h = 0 (the reference). Per camera pixel, `L_k = code_k − code_ref` is the displacement of
//! the decoded projector coordinate along the coded axis (projector px), and
//! `[h_k, −L_k]·[d, S]ᵀ = −h_k·L_k` is solved in the least-squares sense (the `calibrate` kernel,
//! shaders/calibrate.wgsl, or its CPU twin). In this code form `d` is in projector px (it
//! carries the sign of the code direction) and `S` in mm; the form is exact for any pinhole
//! projector and camera: along one camera ray the projector coordinate is a linear-fractional
//! function of h.
//!
//! Where the planes come with known world XYZ (`<stack>/truth/xyz.npy`), the exploding vectors
//! `X(h) = X0 + h·V` are fitted per pixel (Z = h on a plane, so X and Y are fitted and
//! `X0_z = 0`, `V_z = 1`).
//!
//! **The pixel-distance form and the offset angle θ** (Fig. 4). The paper measures L in camera
//! pixels: the distance from a pixel to its correspondent on the reference plane, the reference
//! pixel with the same code. With one coded axis the correspondent lies anywhere along a stripe;
//! it is looked for along a per-pixel direction θ(x,y). gcls calibrates θ from plane stacks coded
//! along both axes: the correspondent of pixel p on plane k is the sub-pixel point q of the
//! reference where `(u_ref, v_ref)(q) = (u_k, v_k)(p)` (2-D Newton on bilinear code maps), and
//! θ is the angle of the summed vectors `q − p` over the planes. It then fits the pixel-distance
//! form (d in camera px, S in mm) to `L = (q − p)·(cos θ, sin θ)`, and reports what an
//! uncalibrated θ costs: the same search along the image row instead of θ
//! ([`offset_angle_table`] gives the paper's Tables I–II).
//!
//! Reason codes ([`CAL_REASONS`]): 0 valid; 1 the reference plane did not decode the pixel; 2
//! fewer than 2 non-reference planes decoded it; 3 singular system (L proportional to h);
//! 4 a non-finite d, S or residual. Exploding vectors ([`XYZ_REASONS`]): 0 valid, 1 fewer than 2
//! planes with a known XYZ. θ ([`THETA_REASONS`]): 0 valid, 1 no correspondent on any plane.

pub mod cpu;
pub mod geometry;
pub mod gpu;
pub mod params;

use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::calibrate::params::{RawFit, MAX_PLANES};
use crate::decode::{DecodeConfig, DecodeOutput, Timings};
use crate::error::{Error, Result};
use crate::gpu::GpuContext;
use crate::pattern::Axis;
use crate::stack::Stack;

/// Calibration reason codes (the `reason` plane). Must be kept in sync with shaders/calibrate.wgsl.
pub const CAL_REASONS: [(u8, &str); 5] = [
    (0, "valid"),
    (1, "reference_invalid"),
    (2, "too_few_planes"),
    (3, "singular"),
    (4, "non_finite"),
];

/// Exploding-vector reason codes (the `xyz_reason` plane).
pub const XYZ_REASONS: [(u8, &str); 2] = [(0, "valid"), (1, "too_few_planes")];

/// Offset-angle reason codes (the `theta_reason` plane).
pub const THETA_REASONS: [(u8, &str); 2] = [(0, "valid"), (1, "no_correspondent")];

/// The magic bytes opening a calibration file.
pub const MAGIC: &[u8; 8] = b"GCLSCAL\0";
/// The calibration file format version this build reads and writes. Version 2 ends in an
/// FNV-1a 64 checksum of everything before it, header included; version 1 files (whose
/// checksum covered the data only, so that a swapped plane name went unnoticed) are refused
/// with a message to recalibrate.
pub const VERSION: u32 = 2;

// ---------------------------------------------------------------------------------------------
// The config file.

/// One plane of a calibration config.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlaneEntry {
    /// Stack directory (with stack.json), relative to the config file.
    pub stack: PathBuf,
    /// Height of the plane above the reference (mm).
    pub height_mm: f64,
    /// Optional known world XYZ per pixel: H×W×3 f32 `.npy` (mm, NaN where unknown), relative to
    /// the config file.
    #[serde(default)]
    pub xyz: Option<PathBuf>,
}

/// A calibration config (TOML).
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibConfig {
    /// The decoded axis whose coordinate gives L.
    pub axis: Axis,
    /// Camera pixel size on the reference plane, R (mm/px), for the pixel-distance form; optional.
    #[serde(default)]
    pub mm_per_px: Option<f64>,
    /// The planes, in any order.
    #[serde(rename = "plane")]
    pub planes: Vec<PlaneEntry>,
}

impl CalibConfig {
    /// Parses and validates the TOML at `path`; relative paths are resolved against its folder.
    pub fn load(path: &Path) -> Result<CalibConfig> {
        crate::io::note_input(path);
        let text = crate::limits::read_regular_text(path, "the calibration config")?;
        let mut cfg: CalibConfig = toml::from_str(&text).map_err(|e| Error::Manifest {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        let base = path.parent().unwrap_or(Path::new("."));
        for p in &mut cfg.planes {
            p.stack = base.join(&p.stack);
            p.xyz = p.xyz.as_ref().map(|x| base.join(x));
            crate::io::note_input(&p.stack);
            if let Some(x) = &p.xyz {
                crate::io::note_input(x);
            }
        }
        cfg.validate(path)?;
        Ok(cfg)
    }

    /// Checks the plane list: at least 3 planes (the reference and two more, the fewest that
    /// determine d and S), at most [`MAX_PLANES`], exactly one at 0 mm, finite and distinct heights.
    pub fn validate(&self, path: &Path) -> Result<()> {
        let err = |message: String| Error::Manifest {
            path: path.to_path_buf(),
            message,
        };
        let n = self.planes.len();
        if n < 3 {
            return Err(err(format!(
                "{n} [[plane]] entries; at least 3 are needed (the reference at height_mm = 0 and two others: each pixel fits two unknowns, d and S, from the non-reference planes)"
            )));
        }
        if n > MAX_PLANES {
            return Err(err(format!(
                "{n} [[plane]] entries; at most {MAX_PLANES} are supported"
            )));
        }
        for (k, p) in self.planes.iter().enumerate() {
            if !p.height_mm.is_finite() {
                return Err(err(format!(
                    "plane {} ({}): height_mm is not finite",
                    k + 1,
                    p.stack.display()
                )));
            }
            for (j, q) in self.planes.iter().enumerate().take(k) {
                if q.height_mm == p.height_mm {
                    return Err(err(format!(
                        "planes {} ({}) and {} ({}) have the same height_mm = {}; every plane needs its own height",
                        j + 1,
                        q.stack.display(),
                        k + 1,
                        p.stack.display(),
                        p.height_mm
                    )));
                }
            }
        }
        if let Some(r) = self.mm_per_px {
            if !(r.is_finite() && r > 0.0) {
                return Err(err(format!(
                    "mm_per_px = {r}: must be a finite, positive camera pixel size (mm/px)"
                )));
            }
        }
        let zeros = self.planes.iter().filter(|p| p.height_mm == 0.0).count();
        if zeros != 1 {
            return Err(err(format!(
                "{zeros} planes at height_mm = 0; exactly one (the reference plane) is needed"
            )));
        }
        Ok(())
    }

    /// Index of the reference plane (height 0).
    pub fn reference(&self) -> usize {
        self.planes
            .iter()
            .position(|p| p.height_mm == 0.0)
            .expect("validated")
    }
}

// ---------------------------------------------------------------------------------------------
// In-memory calibration.

/// One source plane, as recorded in the calibration file.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct SourcePlane {
    /// The plane's stack directory.
    pub stack: String,
    /// The plane's height (mm).
    pub height_mm: f64,
    /// Its world X, Y file (`.npy`), where one was given.
    pub xyz: Option<String>,
}

/// A per-pixel calibration: the planes of a `.gcal` file.
#[derive(Clone, Debug, Default)]
pub struct Calibration {
    /// Camera width (px).
    pub width: u32,
    /// Camera height (px).
    pub height: u32,
    /// The decoded axis L is taken along.
    pub axis: Option<Axis>,
    /// d (projector px, signed), NaN where `reason != 0`.
    pub d_px: Vec<f32>,
    /// S (mm), NaN where `reason != 0`.
    pub s_mm: Vec<f32>,
    /// The reference plane's code (projector px), NaN where it did not decode.
    pub code_ref_px: Vec<f32>,
    /// RMS of the fit's height residual over the planes used (mm), NaN where `reason != 0`.
    pub residual_mm: Vec<f32>,
    /// Non-reference planes used in the fit.
    pub planes_used: Vec<u8>,
    /// See [`CAL_REASONS`].
    pub reason: Vec<u8>,
    /// Exploding vectors: X0 (mm, 3 per pixel) and V (mm per mm of height, 3 per pixel), NaN
    /// where `xyz_reason != 0`.
    pub x0_mm: Option<Vec<f32>>,
    /// V (mm per mm of height, 3 per pixel), NaN where `xyz_reason != 0`.
    pub v: Option<Vec<f32>>,
    /// See [`XYZ_REASONS`].
    pub xyz_reason: Option<Vec<u8>>,
    /// Offset angle θ (rad, image x towards image y) of the correspondent direction.
    pub theta_rad: Option<Vec<f32>>,
    /// See [`THETA_REASONS`].
    pub theta_reason: Option<Vec<u8>>,
    /// Pixel-distance form: d (camera px), S (mm), residual (mm), reason ([`CAL_REASONS`]).
    pub pd_d_px: Option<Vec<f32>>,
    /// Pixel-distance form: S (mm).
    pub pd_s_mm: Option<Vec<f32>>,
    /// Pixel-distance form: fit residual (mm).
    pub pd_residual_mm: Option<Vec<f32>>,
    /// Pixel-distance form: reason ([`CAL_REASONS`]).
    pub pd_reason: Option<Vec<u8>>,
    /// Free-form metadata stored in the header (sources, creation info, summary).
    pub meta: serde_json::Value,
}

/// Plane k's inputs to a fit.
pub struct FitPlane<'a> {
    /// Height (mm).
    pub height_mm: f32,
    /// Code map along the calibration axis (projector px), NaN where invalid.
    pub code: &'a [f32],
    /// Known world XYZ (mm, 3 per pixel, NaN unknown), if any.
    pub xyz: Option<&'a [f32]>,
}

/// Fits d, S per pixel on `gpu` or the CPU, and the exploding vectors when any plane has XYZ
/// (planes without it count as unknown there).
/// Returns the calibration and the number of GPU bands (0 on the CPU).
pub fn fit_planes(
    width: u32,
    height: u32,
    planes: &[FitPlane],
    ref_plane: usize,
    gpu: Option<&GpuContext>,
) -> Result<(Calibration, u32)> {
    let n = (width * height) as usize;
    for (k, p) in planes.iter().enumerate() {
        assert_eq!(p.code.len(), n, "plane {k} code size");
        if let Some(x) = p.xyz {
            assert_eq!(x.len(), 3 * n, "plane {k} xyz size");
        }
    }
    let heights: Vec<f32> = planes.iter().map(|p| p.height_mm).collect();
    let codes: Vec<&[f32]> = planes.iter().map(|p| p.code).collect();
    let has_xyz = planes.iter().any(|p| p.xyz.is_some());
    let xy_store: Vec<Vec<f32>> = if has_xyz {
        planes
            .iter()
            .map(|p| match p.xyz {
                Some(x) => x.par_chunks(3).flat_map_iter(|c| [c[0], c[1]]).collect(),
                None => vec![f32::NAN; 2 * n],
            })
            .collect()
    } else {
        Vec::new()
    };
    let xy: Vec<&[f32]> = xy_store.iter().map(|v| v.as_slice()).collect();
    let xy = has_xyz.then_some(xy.as_slice());
    let (raw, bands) = match gpu {
        Some(ctx) => {
            crate::calibrate::gpu::fit(ctx, n, width as usize, &heights, ref_plane, &codes, xy)?
        }
        None => (
            crate::calibrate::cpu::fit(n, &heights, ref_plane, &codes, xy),
            0,
        ),
    };
    Ok((Calibration::from_raw(width, height, &raw, has_xyz), bands))
}

impl Calibration {
    /// Unpacks the kernel's raw outputs.
    pub fn from_raw(width: u32, height: u32, raw: &RawFit, has_xyz: bool) -> Calibration {
        let n = raw.fit.len();
        let mut c = Calibration {
            width,
            height,
            d_px: raw.fit.iter().map(|f| f[0]).collect(),
            s_mm: raw.fit.iter().map(|f| f[1]).collect(),
            code_ref_px: raw.fit.iter().map(|f| f[2]).collect(),
            residual_mm: raw.fit.iter().map(|f| f[3]).collect(),
            planes_used: raw.info.iter().map(|i| ((i >> 8) & 0xff) as u8).collect(),
            reason: raw.info.iter().map(|i| (i & 0xff) as u8).collect(),
            ..Default::default()
        };
        if has_xyz {
            let mut x0 = vec![0f32; 3 * n];
            let mut v = vec![0f32; 3 * n];
            let mut r = vec![0u8; n];
            for i in 0..n {
                let e = raw.ev[i];
                r[i] = ((raw.info[i] >> 16) & 0xff) as u8;
                let ok = r[i] == 0;
                let nan = f32::NAN;
                x0[3 * i..3 * i + 3].copy_from_slice(&if ok {
                    [e[0], e[1], 0.0]
                } else {
                    [nan; 3]
                });
                v[3 * i..3 * i + 3].copy_from_slice(&if ok { [e[2], e[3], 1.0] } else { [nan; 3] });
            }
            c.x0_mm = Some(x0);
            c.v = Some(v);
            c.xyz_reason = Some(r);
        }
        c
    }

    /// Number of pixels.
    pub fn pixels(&self) -> usize {
        (self.width * self.height) as usize
    }

    /// Fraction of pixels with a valid fit.
    pub fn valid_fraction(&self) -> f64 {
        self.reason.iter().filter(|&&r| r == 0).count() as f64 / self.pixels().max(1) as f64
    }

    /// The height (mm) this calibration gives pixel `i` for code `code` (projector px).
    pub fn height_of(&self, i: usize, code: f32) -> f32 {
        let l = code - self.code_ref_px[i];
        l * self.s_mm[i] / (self.d_px[i] + l)
    }
}

// ---------------------------------------------------------------------------------------------
// Correspondent search and the offset angle.

/// Bilinear sample of `map` (row-major, `w` wide, pixel i's centre at i + 0.5) at (x, y);
/// `None` outside or where a neighbour is not finite.
pub fn bilinear(map: &[f32], w: u32, h: u32, x: f64, y: f64) -> Option<f64> {
    let (fx, fy) = (x - 0.5, y - 0.5);
    let (x0, y0) = (fx.floor(), fy.floor());
    if x0 < 0.0 || y0 < 0.0 || x0 + 1.0 >= w as f64 || y0 + 1.0 >= h as f64 {
        return None;
    }
    let (tx, ty) = (fx - x0, fy - y0);
    let i = y0 as usize * w as usize + x0 as usize;
    let (a, b, c, d) = (
        map[i] as f64,
        map[i + 1] as f64,
        map[i + w as usize] as f64,
        map[i + w as usize + 1] as f64,
    );
    let v = (a * (1.0 - tx) + b * tx) * (1.0 - ty) + (c * (1.0 - tx) + d * tx) * ty;
    v.is_finite().then_some(v)
}

const SEARCH_TOL_PX: f64 = 1e-5;
const SEARCH_ITERATIONS: usize = 40;
const SEARCH_MAX_STEP_PX: f64 = 64.0;

/// The signed distance t (camera px) from (x, y) along the unit direction (dx, dy) at which
/// `map` takes the value `target`, by Newton's method on bilinear samples (derivative from
/// central differences ±0.5 px). `None` when the search leaves the image or stalls.
pub fn search_along(
    map: &[f32],
    w: u32,
    h: u32,
    (x, y): (f64, f64),
    (dx, dy): (f64, f64),
    target: f64,
) -> Option<f64> {
    let at = |t: f64| bilinear(map, w, h, x + t * dx, y + t * dy);
    let mut t = 0.0;
    for _ in 0..SEARCH_ITERATIONS {
        let g = at(t)? - target;
        let slope = at(t + 0.5)? - at(t - 0.5)?;
        if slope.abs() < 1e-9 {
            return None;
        }
        let step = (-g / slope).clamp(-SEARCH_MAX_STEP_PX, SEARCH_MAX_STEP_PX);
        t += step;
        if step.abs() < SEARCH_TOL_PX {
            return Some(t);
        }
    }
    None
}

/// The sub-pixel point q where `(u_ref, v_ref)(q) = target`, by 2-D Newton from `start`.
pub fn correspondent(
    u_ref: &[f32],
    v_ref: &[f32],
    w: u32,
    h: u32,
    start: (f64, f64),
    target: (f64, f64),
) -> Option<(f64, f64)> {
    let (mut x, mut y) = start;
    for _ in 0..SEARCH_ITERATIONS {
        let fu = bilinear(u_ref, w, h, x, y)? - target.0;
        let fv = bilinear(v_ref, w, h, x, y)? - target.1;
        let ux = bilinear(u_ref, w, h, x + 0.5, y)? - bilinear(u_ref, w, h, x - 0.5, y)?;
        let uy = bilinear(u_ref, w, h, x, y + 0.5)? - bilinear(u_ref, w, h, x, y - 0.5)?;
        let vx = bilinear(v_ref, w, h, x + 0.5, y)? - bilinear(v_ref, w, h, x - 0.5, y)?;
        let vy = bilinear(v_ref, w, h, x, y + 0.5)? - bilinear(v_ref, w, h, x, y - 0.5)?;
        let det = ux * vy - uy * vx;
        if det.abs() < 1e-12 {
            return None;
        }
        let sx = (-(vy * fu - uy * fv) / det).clamp(-SEARCH_MAX_STEP_PX, SEARCH_MAX_STEP_PX);
        let sy = (-(-vx * fu + ux * fv) / det).clamp(-SEARCH_MAX_STEP_PX, SEARCH_MAX_STEP_PX);
        x += sx;
        y += sy;
        if sx.abs() < SEARCH_TOL_PX && sy.abs() < SEARCH_TOL_PX {
            return Some((x, y));
        }
    }
    None
}

/// Codes of one plane along both axes (projector px, NaN where invalid).
pub struct TwoAxisPlane<'a> {
    /// The plane's height (mm).
    pub height_mm: f32,
    /// Column codes (projector px).
    pub u: &'a [f32],
    /// Row codes (projector px).
    pub v: &'a [f32],
}

/// θ per pixel and the pixel distances `L_k = (q_k − p)·(cos θ, sin θ)` (camera px, NaN where
/// no correspondent) of every plane (the reference's are 0).
pub struct ThetaMaps {
    /// θ per pixel (rad).
    pub theta_rad: Vec<f32>,
    /// Why θ is missing, per pixel ([`THETA_REASONS`]).
    pub theta_reason: Vec<u8>,
    /// The pixel distances L_k per plane (camera px).
    pub distance_px: Vec<Vec<f32>>,
}

/// Calibrates θ from two-axis plane codes: per pixel the correspondent of every non-reference
/// plane on the reference, θ the angle of their summed displacement.
pub fn calibrate_theta(w: u32, h: u32, planes: &[TwoAxisPlane], ref_plane: usize) -> ThetaMaps {
    let n = (w * h) as usize;
    let r = &planes[ref_plane];
    let per_pixel: Vec<(f32, u8, Vec<f32>)> = (0..n)
        .into_par_iter()
        .with_min_len(256)
        .map(|i| {
            let p = ((i as u32 % w) as f64 + 0.5, (i as u32 / w) as f64 + 0.5);
            let q: Vec<Option<(f64, f64)>> = planes
                .iter()
                .enumerate()
                .map(|(k, pl)| {
                    if k == ref_plane || !(pl.u[i].is_finite() && pl.v[i].is_finite()) {
                        return None;
                    }
                    correspondent(r.u, r.v, w, h, p, (pl.u[i] as f64, pl.v[i] as f64))
                })
                .collect();
            let (sx, sy) = q
                .iter()
                .flatten()
                .fold((0.0, 0.0), |(a, b), &(x, y)| (a + x - p.0, b + y - p.1));
            let mut dist = vec![f32::NAN; planes.len()];
            dist[ref_plane] = 0.0;
            if q.iter().flatten().count() == 0 || (sx == 0.0 && sy == 0.0) {
                return (f32::NAN, 1u8, dist);
            }
            let theta = sy.atan2(sx);
            let (s, c) = theta.sin_cos();
            for (k, qk) in q.iter().enumerate() {
                if let Some((x, y)) = qk {
                    dist[k] = ((x - p.0) * c + (y - p.1) * s) as f32;
                }
            }
            (theta as f32, 0u8, dist)
        })
        .collect();
    let mut maps = ThetaMaps {
        theta_rad: Vec::with_capacity(n),
        theta_reason: Vec::with_capacity(n),
        distance_px: vec![Vec::with_capacity(n); planes.len()],
    };
    for (t, r, d) in per_pixel {
        maps.theta_rad.push(t);
        maps.theta_reason.push(r);
        for (k, v) in d.into_iter().enumerate() {
            maps.distance_px[k].push(v);
        }
    }
    maps
}

/// What reading L along image rows instead of θ costs on one plane (per-pixel version of
/// Tables I–II), over pixels where both searches succeed and the pixel-distance fit is valid.
#[derive(Clone, Debug, Serialize)]
pub struct ThetaCost {
    /// The plane's height (mm).
    pub height_mm: f64,
    /// Pixels compared.
    pub pixels: u64,
    /// RMS and largest |L_row| − |L_θ| (camera px).
    pub l_error_rms_px: f64,
    /// Largest |L_row| − |L_θ| (camera px).
    pub l_error_max_px: f64,
    /// RMS and largest |h(L_row) − h(L_θ)| (mm) under the pixel-distance fit.
    pub h_error_rms_mm: f64,
    /// Largest |h(L_row) − h(L_θ)| (mm).
    pub h_error_max_mm: f64,
}

/// The per-pixel cost of an uncalibrated θ on every non-reference plane. `u_ref` and `u` are
/// the reference and plane codes along the calibration axis.
pub fn theta_cost(cal: &Calibration, u_ref: &[f32], planes: &[(f64, &[f32])]) -> Vec<ThetaCost> {
    let (w, h) = (cal.width, cal.height);
    let (Some(theta), Some(d), Some(s), Some(reason)) =
        (&cal.theta_rad, &cal.pd_d_px, &cal.pd_s_mm, &cal.pd_reason)
    else {
        return Vec::new();
    };
    planes
        .iter()
        .filter(|(hk, _)| *hk != 0.0)
        .map(|&(hk, u)| {
            let per: Vec<Option<(f64, f64)>> = (0..cal.pixels())
                .into_par_iter()
                .with_min_len(256)
                .map(|i| {
                    if reason[i] != 0 || !u[i].is_finite() {
                        return None;
                    }
                    let p = ((i as u32 % w) as f64 + 0.5, (i as u32 / w) as f64 + 0.5);
                    let (st, ct) = (theta[i] as f64).sin_cos();
                    let t_theta = search_along(u_ref, w, h, p, (ct, st), u[i] as f64)?;
                    let t_row = search_along(u_ref, w, h, p, (1.0, 0.0), u[i] as f64)?;
                    let hh = |l: f64| l * s[i] as f64 / (d[i] as f64 + l);
                    let (lt, lr) = (t_theta.abs(), t_row.abs());
                    Some((lr - lt, hh(lr) - hh(lt)))
                })
                .collect();
            let ok: Vec<(f64, f64)> = per.into_iter().flatten().collect();
            let m = ok.len().max(1) as f64;
            ThetaCost {
                height_mm: hk,
                pixels: ok.len() as u64,
                l_error_rms_px: (ok.iter().map(|e| e.0 * e.0).sum::<f64>() / m).sqrt(),
                l_error_max_px: ok.iter().map(|e| e.0.abs()).fold(0.0, f64::max),
                h_error_rms_mm: (ok.iter().map(|e| e.1 * e.1).sum::<f64>() / m).sqrt(),
                h_error_max_mm: ok.iter().map(|e| e.1.abs()).fold(0.0, f64::max),
            }
        })
        .collect()
}

/// One entry of the paper's Tables I–II.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct OffsetAngleError {
    /// The plane's height h (mm).
    pub height_mm: f64,
    /// The offset angle θ (degrees).
    pub theta_deg: f64,
    /// The true pixel distance L = h·d / ((S − h)·R) (camera px).
    pub distance_px: f64,
    /// Error of L read along the image row: L / cos θ − L (camera px); Table I.
    pub l_error_px: f64,
    /// The resulting height error h(L / cos θ) − h (mm); Table II.
    pub h_error_mm: f64,
}

/// The cost of an uncalibrated offset angle θ for a sensor with standoff `s_mm`, baseline
/// `d_mm` and `r_mm_per_px` on the reference plane (paper 002, Tables I–II: S = 490.19 mm,
/// d = 160.91 mm, R = 0.165 mm/px, h = 20/50/80 mm, θ = 2..8°): at height h the true distance
/// is `L = h·d/(S − h)` (mm), read along the row it becomes `L/cos θ`, and
/// `h' = L'·S/(d + L')`.
pub fn offset_angle_table(
    s_mm: f64,
    d_mm: f64,
    r_mm_per_px: f64,
    heights_mm: &[f64],
    thetas_deg: &[f64],
) -> Vec<OffsetAngleError> {
    let mut out = Vec::new();
    for &h in heights_mm {
        for &t in thetas_deg {
            let l_mm = h * d_mm / (s_mm - h);
            let read_mm = l_mm / t.to_radians().cos();
            out.push(OffsetAngleError {
                height_mm: h,
                theta_deg: t,
                distance_px: l_mm / r_mm_per_px,
                l_error_px: (read_mm - l_mm) / r_mm_per_px,
                h_error_mm: read_mm * s_mm / (d_mm + read_mm) - h,
            });
        }
    }
    out
}

// ---------------------------------------------------------------------------------------------
// The calibration file.

/// Description of one raw plane in a calibration file.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct PlaneSpec {
    /// Plane name (`d`, `S`, `code_ref`, ...).
    pub name: String,
    /// `f32` or `u8`, little-endian.
    pub dtype: String,
    /// Values per pixel (3 for X0 and V).
    pub components: u32,
    /// Units of the values.
    pub units: String,
    /// Offset of the plane from the start of the data section (bytes).
    pub offset: u64,
    /// Length (bytes) = width × height × components × size of dtype.
    pub bytes: u64,
}

/// The JSON header of a calibration file.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Header {
    /// Always `gcls-calibration`.
    pub format: String,
    /// The format version.
    pub version: u32,
    /// Camera width (px).
    pub width: u32,
    /// Camera height (px).
    pub height: u32,
    /// The decoded axis L is taken along.
    pub axis: Option<Axis>,
    /// The planes of the data section.
    pub planes: Vec<PlaneSpec>,
    /// FNV-1a 64 of the data section, hex.
    pub data_fnv1a64: String,
    /// Sources, creation info, summary.
    pub meta: serde_json::Value,
}

fn fnv1a64(data: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf29ce484222325;
    let mut chunks = data.chunks_exact(8);
    for c in &mut chunks {
        h ^= u64::from_le_bytes(c.try_into().expect("8 bytes"));
        h = h.wrapping_mul(0x100000001b3);
    }
    for &b in chunks.remainder() {
        h ^= b as u64;
        h = h.wrapping_mul(0x100000001b3);
    }
    h
}

/// The planes a calibration file may hold, in the order gcls writes them: (name, dtype,
/// components).
pub const KNOWN_PLANES: [(&str, &str, u32); 15] = [
    ("d", "f32", 1),
    ("S", "f32", 1),
    ("code_ref", "f32", 1),
    ("residual", "f32", 1),
    ("planes_used", "u8", 1),
    ("reason", "u8", 1),
    ("X0", "f32", 3),
    ("V", "f32", 3),
    ("xyz_reason", "u8", 1),
    ("theta", "f32", 1),
    ("theta_reason", "u8", 1),
    ("pd_d", "f32", 1),
    ("pd_S", "f32", 1),
    ("pd_residual", "f32", 1),
    ("pd_reason", "u8", 1),
];

/// `s` cut to 64 characters, for echoing a header's strings.
fn cut_name(s: &str) -> String {
    match s.char_indices().nth(64) {
        Some((i, _)) => format!("{}...", &s[..i]),
        None => s.to_string(),
    }
}

/// Planes that come together or not at all.
const PLANE_GROUPS: [&[&str]; 3] = [
    &["X0", "V", "xyz_reason"],
    &["theta", "theta_reason"],
    &["pd_d", "pd_S", "pd_residual", "pd_reason"],
];

/// Checks a calibration header's plane table on its own, whatever the checksums say: every
/// name known ([`KNOWN_PLANES`]) and listed once, its dtype and components those of its name,
/// offsets on 8-byte boundaries, no two planes sharing bytes, and the planes of a group
/// ([`PLANE_GROUPS`]) together. Sizes against the image are checked by the reader.
fn check_plane_specs(planes: &[PlaneSpec]) -> std::result::Result<(), String> {
    for (k, p) in planes.iter().enumerate() {
        let Some(&(_, dtype, comp)) = KNOWN_PLANES.iter().find(|e| e.0 == p.name) else {
            let known: Vec<&str> = KNOWN_PLANES.iter().map(|e| e.0).collect();
            return Err(format!(
                "header planes[{k}]: unknown plane {:?} (known: {})",
                cut_name(&p.name),
                known.join(", ")
            ));
        };
        if let Some(j) = planes[..k].iter().position(|q| q.name == p.name) {
            return Err(format!(
                "header planes[{k}]: plane {} is listed twice (also planes[{j}])",
                p.name
            ));
        }
        if p.dtype != dtype || p.components != comp {
            return Err(format!(
                "header planes[{k}]: plane {}: {} with {} components, expected {dtype} with {comp}",
                p.name,
                cut_name(&p.dtype),
                p.components
            ));
        }
        if p.offset % 8 != 0 {
            return Err(format!(
                "header planes[{k}]: plane {}: offset {} is not a multiple of 8",
                p.name, p.offset
            ));
        }
    }
    let mut order: Vec<usize> = (0..planes.len()).collect();
    order.sort_by_key(|&k| planes[k].offset);
    for w in order.windows(2) {
        let (a, b) = (&planes[w[0]], &planes[w[1]]);
        if a.offset.saturating_add(a.bytes) > b.offset {
            return Err(format!(
                "header planes[{}] and planes[{}]: planes {} (bytes {}..{}) and {} (from byte {}) overlap",
                w[0],
                w[1],
                a.name,
                a.offset,
                a.offset.saturating_add(a.bytes),
                b.name,
                b.offset
            ));
        }
    }
    for group in PLANE_GROUPS {
        let present: Vec<&str> = group
            .iter()
            .copied()
            .filter(|g| planes.iter().any(|p| p.name == *g))
            .collect();
        if !present.is_empty() && present.len() != group.len() {
            return Err(format!(
                "header planes: {} present without {} (these planes come together)",
                present.join(", "),
                group
                    .iter()
                    .filter(|g| !present.contains(g))
                    .copied()
                    .collect::<Vec<_>>()
                    .join(", ")
            ));
        }
    }
    Ok(())
}

/// A calibration file's bytes being parsed.
enum FileBytes<'a> {
    Borrowed(&'a [u8]),
    Owned(Vec<u8>),
}

impl FileBytes<'_> {
    fn as_slice(&self) -> &[u8] {
        match self {
            FileBytes::Borrowed(b) => b,
            FileBytes::Owned(v) => v,
        }
    }

    /// Gives the bytes from `start` on back to the allocator (owned bytes only).
    fn release_from(&mut self, start: usize) {
        if let FileBytes::Owned(v) = self {
            v.truncate(start);
            v.shrink_to_fit();
        }
    }
}

/// [`fnv1a64`] over bytes given in pieces.
#[derive(Default)]
struct Fnv1a64 {
    state: Option<u64>,
    carry: Vec<u8>,
}

impl Fnv1a64 {
    fn word(h: u64, w: &[u8]) -> u64 {
        (h ^ u64::from_le_bytes(w.try_into().expect("8 bytes"))).wrapping_mul(0x100000001b3)
    }

    fn update(&mut self, mut bytes: &[u8]) {
        let mut h = self.state.unwrap_or(0xcbf29ce484222325);
        if !self.carry.is_empty() {
            let take = (8 - self.carry.len()).min(bytes.len());
            self.carry.extend_from_slice(&bytes[..take]);
            bytes = &bytes[take..];
            if self.carry.len() == 8 {
                h = Self::word(h, &self.carry);
                self.carry.clear();
            }
        }
        let mut chunks = bytes.chunks_exact(8);
        for c in &mut chunks {
            h = Self::word(h, c);
        }
        self.carry.extend_from_slice(chunks.remainder());
        self.state = Some(h);
    }

    fn finish(self) -> u64 {
        let mut h = self.state.unwrap_or(0xcbf29ce484222325);
        for &b in &self.carry {
            h ^= b as u64;
            h = h.wrapping_mul(0x100000001b3);
        }
        h
    }
}

enum PlaneData<'a> {
    F32(&'a [f32]),
    U8(&'a [u8]),
}

impl Calibration {
    fn named_planes(&self) -> Vec<(&'static str, &'static str, u32, PlaneData<'_>)> {
        use PlaneData::*;
        let mut v = vec![
            (
                "d",
                "projector px (signed, along the axis)",
                1,
                F32(&self.d_px),
            ),
            ("S", "mm", 1, F32(&self.s_mm)),
            ("code_ref", "projector px", 1, F32(&self.code_ref_px)),
            ("residual", "mm", 1, F32(&self.residual_mm)),
            ("planes_used", "count", 1, U8(&self.planes_used)),
            (
                "reason",
                "code (see header meta.reasons)",
                1,
                U8(&self.reason),
            ),
        ];
        if let (Some(x0), Some(vv), Some(r)) = (&self.x0_mm, &self.v, &self.xyz_reason) {
            v.push(("X0", "mm", 3, F32(x0)));
            v.push(("V", "mm per mm of height", 3, F32(vv)));
            v.push(("xyz_reason", "code", 1, U8(r)));
        }
        if let (Some(t), Some(r)) = (&self.theta_rad, &self.theta_reason) {
            v.push(("theta", "rad", 1, F32(t)));
            v.push(("theta_reason", "code", 1, U8(r)));
        }
        if let (Some(d), Some(s), Some(res), Some(r)) = (
            &self.pd_d_px,
            &self.pd_s_mm,
            &self.pd_residual_mm,
            &self.pd_reason,
        ) {
            v.push(("pd_d", "camera px", 1, F32(d)));
            v.push(("pd_S", "mm", 1, F32(s)));
            v.push(("pd_residual", "mm", 1, F32(res)));
            v.push(("pd_reason", "code", 1, U8(r)));
        }
        v
    }

    /// Serialises the calibration: magic, version (u32 LE), header length (u64 LE), the JSON
    /// header, zero padding to a multiple of 8, the planes at their header offsets, and last the
    /// FNV-1a 64 (u64 LE) of all the bytes before it.
    pub fn to_bytes(&self) -> Vec<u8> {
        // The data section is hashed as it will be laid out, then written once after the
        // header that holds its checksum: no second copy of the planes.
        let planes: Vec<(&str, &str, u32, &str, &[u8])> = self
            .named_planes()
            .into_iter()
            .map(|(name, units, components, plane)| match plane {
                PlaneData::F32(v) => (name, units, components, "f32", bytemuck::cast_slice(v)),
                PlaneData::U8(v) => (name, units, components, "u8", v),
            })
            .collect();
        let mut data_hash = Fnv1a64::default();
        let mut data_len = 0u64;
        let mut specs = Vec::new();
        for &(name, units, components, dtype, bytes) in &planes {
            let offset = data_len;
            data_hash.update(bytes);
            data_len += bytes.len() as u64;
            let pad = data_len.next_multiple_of(8) - data_len;
            data_hash.update(&[0u8; 8][..pad as usize]);
            data_len += pad;
            specs.push(PlaneSpec {
                name: name.into(),
                dtype: dtype.into(),
                components,
                units: units.into(),
                offset,
                bytes: bytes.len() as u64,
            });
        }
        let header = Header {
            format: "gcls-calibration".into(),
            version: VERSION,
            width: self.width,
            height: self.height,
            axis: self.axis,
            planes: specs,
            data_fnv1a64: format!("{:016x}", data_hash.finish()),
            meta: self.meta.clone(),
        };
        let mut json = serde_json::to_vec_pretty(&header).expect("header serialises");
        while (20 + json.len()) % 8 != 0 {
            json.push(b' ');
        }
        let mut out = Vec::with_capacity(20 + json.len() + data_len as usize + 8);
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&VERSION.to_le_bytes());
        out.extend_from_slice(&(json.len() as u64).to_le_bytes());
        out.extend_from_slice(&json);
        for &(_, _, _, _, bytes) in &planes {
            out.extend_from_slice(bytes);
            out.resize(out.len().next_multiple_of(8), 0);
        }
        let sum = fnv1a64(&out);
        out.extend_from_slice(&sum.to_le_bytes());
        out
    }

    /// Writes the calibration file atomically.
    pub fn write(&self, path: &Path) -> Result<()> {
        let bytes = self.to_bytes();
        crate::io::write_atomic(path, |w| {
            w.write_all(&bytes).map_err(|e| Error::io(path, e))
        })
    }

    /// Reads and validates a calibration file; every error names it.
    pub fn read(path: &Path) -> Result<Calibration> {
        crate::io::note_input(path);
        crate::limits::check_regular_file(path, "the calibration file")?;
        let mut bytes = Vec::new();
        std::fs::File::open(path)
            .and_then(|mut f| f.read_to_end(&mut bytes))
            .map_err(|e| Error::io(path, e))?;
        Self::parse(FileBytes::Owned(bytes)).map_err(|message| Error::Calibration {
            path: path.to_path_buf(),
            message,
        })
    }

    /// Parses a calibration file's bytes; an [`Error::Calibration`] says what is wrong (its
    /// path is `(in memory)`; [`Calibration::read`] names the file).
    pub fn from_bytes(bytes: &[u8]) -> Result<Calibration> {
        Self::parse(FileBytes::Borrowed(bytes)).map_err(|message| Error::Calibration {
            path: PathBuf::from("(in memory)"),
            message,
        })
    }

    /// [`Self::from_bytes`]; where the bytes are owned, each plane's bytes are released as the
    /// plane is converted (from the end of the file), so that reading holds little more than
    /// one copy of the calibration.
    fn parse(mut src: FileBytes<'_>) -> std::result::Result<Calibration, String> {
        let bytes = src.as_slice();
        if bytes.len() < 20 || &bytes[..8] != MAGIC {
            return Err("not a gcls calibration file (bad magic; expected GCLSCAL)".into());
        }
        let version = u32::from_le_bytes(bytes[8..12].try_into().expect("4 bytes"));
        if version == 1 {
            return Err(
                "format version 1, whose checksum does not cover the header; this gcls reads \
                 version 2 only: calibrate again (gcls calibrate) to write it"
                    .into(),
            );
        }
        if version != VERSION {
            return Err(format!(
                "format version {version}; this gcls reads version {VERSION}"
            ));
        }
        let hlen = u64::from_le_bytes(bytes[12..20].try_into().expect("8 bytes"));
        if hlen > (bytes.len() - 20) as u64 {
            return Err(format!(
                "truncated: header of {hlen} bytes, file of {} bytes",
                bytes.len()
            ));
        }
        let header: Header = serde_json::from_slice(&bytes[20..20 + hlen as usize])
            .map_err(|e| format!("malformed header: {e}"))?;
        check_plane_specs(&header.planes)?;
        // The data section ends where the last plane does (padded to 8 bytes); the checksum
        // of everything before it follows.
        let data_start = 20 + hlen;
        let mut data_len = 0u64;
        for p in &header.planes {
            let end = p
                .offset
                .checked_add(p.bytes)
                .map(|e| e.next_multiple_of(8))
                .ok_or_else(|| format!("plane {}: offset + bytes overflows", p.name))?;
            data_len = data_len.max(end);
        }
        let want_len = data_start
            .checked_add(data_len)
            .and_then(|l| l.checked_add(8))
            .ok_or("plane sizes overflow")?;
        if (bytes.len() as u64) < want_len {
            return Err(format!(
                "truncated: the header's planes need {want_len} bytes, the file has {}",
                bytes.len()
            ));
        }
        if (bytes.len() as u64) > want_len {
            return Err(format!(
                "{} bytes after the checksum (the header's planes need {want_len} bytes)",
                bytes.len() as u64 - want_len
            ));
        }
        let body = &bytes[..bytes.len() - 8];
        let stored = u64::from_le_bytes(bytes[bytes.len() - 8..].try_into().expect("8 bytes"));
        let sum = fnv1a64(body);
        if sum != stored {
            return Err(format!(
                "file checksum {sum:016x} does not match the stored {stored:016x} (corrupt or altered file; the checksum covers the header and the data)"
            ));
        }
        let data = &body[data_start as usize..];
        crate::limits::check_pixels("calibration width/height", header.width, header.height)
            .map_err(|e| e.to_string())?;
        if header.format != "gcls-calibration" || header.version != VERSION {
            return Err(format!(
                "header says format {:?} version {}, expected gcls-calibration version {VERSION}",
                header.format, header.version
            ));
        }
        let n = header.width as u64 * header.height as u64;
        if n == 0 {
            return Err("empty calibration (0 pixels)".into());
        }
        for p in &header.planes {
            let size = match p.dtype.as_str() {
                "f32" => 4,
                "u8" => 1,
                other => return Err(format!("plane {}: unknown dtype {other}", p.name)),
            };
            let expected = match p.name.as_str() {
                "X0" | "V" => Some((4, 3)),
                "d" | "S" | "code_ref" | "residual" | "theta" | "pd_d" | "pd_S" | "pd_residual" => {
                    Some((4, 1))
                }
                "planes_used" | "reason" | "xyz_reason" | "theta_reason" | "pd_reason" => {
                    Some((1, 1))
                }
                _ => None,
            };
            if let Some((sz, comp)) = expected {
                if (sz, comp) != (size, p.components as u64) {
                    return Err(format!(
                        "plane {}: {} with {} components, expected {} with {comp}",
                        p.name,
                        p.dtype,
                        p.components,
                        if sz == 4 { "f32" } else { "u8" }
                    ));
                }
            }
            let want = n
                .checked_mul(p.components as u64)
                .and_then(|v| v.checked_mul(size))
                .ok_or_else(|| {
                    format!(
                        "plane {}: {}x{} px x {} components overflows",
                        p.name, header.width, header.height, p.components
                    )
                })?;
            if p.bytes != want {
                return Err(format!(
                    "plane {}: {} bytes, expected {want} for {}x{} px x {}",
                    p.name, p.bytes, header.width, header.height, p.components
                ));
            }
            if p.offset
                .checked_add(p.bytes)
                .is_none_or(|end| end > data.len() as u64)
            {
                return Err(format!(
                    "truncated: plane {} needs bytes {}..{} of the data section, which has {}",
                    p.name,
                    p.offset,
                    p.offset + p.bytes,
                    data.len()
                ));
            }
        }
        let sum = format!("{:016x}", fnv1a64(&data[..data_len as usize]));
        if sum != header.data_fnv1a64 {
            return Err(format!(
                "data checksum {sum} does not match the header's {} (corrupt file)",
                header.data_fnv1a64
            ));
        }
        // The planes do not overlap (check_plane_specs): converted from the last one back,
        // the bytes after each plane's start can go once it is converted.
        let mut f32s: BTreeMap<String, Vec<f32>> = BTreeMap::new();
        let mut u8s: BTreeMap<String, Vec<u8>> = BTreeMap::new();
        let mut order: Vec<&PlaneSpec> = header.planes.iter().collect();
        order.sort_by_key(|p| std::cmp::Reverse(p.offset));
        for p in order {
            let start = data_start as usize + p.offset as usize;
            let raw = &src.as_slice()[start..start + p.bytes as usize];
            if p.dtype == "f32" {
                let v: Vec<f32> = raw
                    .chunks_exact(4)
                    .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
                    .collect();
                f32s.insert(p.name.clone(), v);
            } else {
                u8s.insert(p.name.clone(), raw.to_vec());
            }
            src.release_from(start);
        }
        let mut take_f = |name: &str| f32s.remove(name);
        let need =
            |v: Option<Vec<f32>>, name: &str| v.ok_or_else(|| format!("plane {name} missing"));
        let d = need(take_f("d"), "d")?;
        let s = need(take_f("S"), "S")?;
        let code_ref = need(take_f("code_ref"), "code_ref")?;
        let residual = need(take_f("residual"), "residual")?;
        let c = Calibration {
            width: header.width,
            height: header.height,
            axis: header.axis,
            d_px: d,
            s_mm: s,
            code_ref_px: code_ref,
            residual_mm: residual,
            x0_mm: take_f("X0"),
            v: take_f("V"),
            theta_rad: take_f("theta"),
            pd_d_px: take_f("pd_d"),
            pd_s_mm: take_f("pd_S"),
            pd_residual_mm: take_f("pd_residual"),
            planes_used: u8s
                .remove("planes_used")
                .ok_or("plane planes_used missing")?,
            reason: u8s.remove("reason").ok_or("plane reason missing")?,
            xyz_reason: u8s.remove("xyz_reason"),
            theta_reason: u8s.remove("theta_reason"),
            pd_reason: u8s.remove("pd_reason"),
            meta: header.meta,
        };
        if c.x0_mm.is_some() != c.xyz_reason.is_some() || c.v.is_some() != c.x0_mm.is_some() {
            return Err("exploding-vector planes X0, V, xyz_reason must come together".into());
        }
        Ok(c)
    }
}

// ---------------------------------------------------------------------------------------------
// The whole `gcls calibrate` command.

/// Reads an H×W×3 f32 `.npy` of world XYZ (mm).
pub fn read_xyz(path: &Path, width: u32, height: u32) -> Result<Vec<f32>> {
    let bytes = crate::limits::read_regular(path, "the XYZ array")?;
    let bad = |message: String| Error::Manifest {
        path: path.to_path_buf(),
        message,
    };
    let npy = npyz::NpyFile::new(&bytes[..]).map_err(|e| bad(format!("not a .npy file: {e}")))?;
    let shape = npy.shape().to_vec();
    if shape != [height as u64, width as u64, 3] {
        return Err(bad(format!(
            "shape {shape:?}, expected [{height}, {width}, 3] (H×W×3 world XYZ in mm)"
        )));
    }
    npy.into_vec::<f32>()
        .map_err(|e| bad(format!("expected f32 values: {e}")))
}

/// Per-plane decode statistics in the summary.
#[derive(Clone, Debug, Serialize)]
pub struct PlaneSummary {
    /// The plane's stack directory.
    pub stack: String,
    /// The plane's height (mm).
    pub height_mm: f64,
    /// Fraction of its pixels decoded.
    pub decoded_fraction: f64,
    /// Its world X, Y file, where one was given.
    pub xyz: Option<String>,
}

/// The JSON summary of `gcls calibrate`.
#[derive(Clone, Debug, Serialize)]
pub struct CalibSummary {
    /// The calibration file written.
    pub output: String,
    /// The device that ran the fit (`gpu` or `cpu`).
    pub device: String,
    /// Camera width (px).
    pub width: u32,
    /// Camera height (px).
    pub height: u32,
    /// The decoded axis L is taken along.
    pub axis: Axis,
    /// Per-plane decode statistics.
    pub planes: Vec<PlaneSummary>,
    /// Fraction of the pixels with a valid fit.
    pub valid_fraction: f64,
    /// Pixels per reason ([`CAL_REASONS`]).
    pub counts: BTreeMap<String, u64>,
    /// RMS over valid pixels of the per-pixel fit residual (mm).
    pub residual_rms_mm: f64,
    /// Largest per-pixel fit residual over valid pixels (mm).
    pub residual_max_mm: f64,
    /// Whether exploding vectors (X0, V) were fitted.
    pub exploding_vectors: bool,
    /// Fraction of the pixels with valid exploding vectors.
    pub xyz_valid_fraction: Option<f64>,
    /// θ statistics, where θ was calibrated.
    pub theta: Option<ThetaSummary>,
    /// Sanity-check findings that `--force` overrode (empty otherwise).
    pub warnings: Vec<String>,
    /// Wall-clock seconds per phase.
    pub timings_s: CalibTimings,
}

/// The line `gcls calibrate` prints after the JSON summary (the output file follows it).
impl std::fmt::Display for CalibSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "calibrated {}x{} px from {} planes on {}: {:.1} % valid, residual RMS {:.2e} mm, {:.3} s",
            self.width,
            self.height,
            self.planes.len(),
            self.device,
            100.0 * self.valid_fraction,
            self.residual_rms_mm,
            self.timings_s.total_s,
        )
    }
}

/// θ statistics and the per-pixel cost of an uncalibrated θ.
#[derive(Clone, Debug, Serialize)]
pub struct ThetaSummary {
    /// Fraction of the pixels with a θ.
    pub valid_fraction: f64,
    /// Smallest θ (degrees).
    pub theta_min_deg: f64,
    /// Mean θ (degrees).
    pub theta_mean_deg: f64,
    /// Largest θ (degrees).
    pub theta_max_deg: f64,
    /// Fraction of the pixels with a valid pixel-distance fit.
    pub pd_valid_fraction: f64,
    /// RMS of the pixel-distance fit residual over valid pixels (mm).
    pub pd_residual_rms_mm: f64,
    /// Per plane: what reading L along image rows instead of θ costs.
    pub uncalibrated_cost: Vec<ThetaCost>,
}

/// Wall-clock seconds per phase.
#[derive(Clone, Debug, Default, Serialize)]
pub struct CalibTimings {
    /// Reading the stacks (s).
    pub read_s: f64,
    /// Decoding them (s).
    pub decode_s: f64,
    /// The per-pixel fit (s).
    pub fit_s: f64,
    /// The θ search and pixel-distance fit (s).
    pub theta_s: f64,
    /// Writing the calibration (s).
    pub write_s: f64,
    /// The whole command (s).
    pub total_s: f64,
    /// Bands the fit ran in.
    pub bands: u32,
}

fn rms_max(values: impl Iterator<Item = f32>) -> (f64, f64) {
    let (mut n, mut s, mut m) = (0u64, 0f64, 0f64);
    for v in values {
        n += 1;
        s += (v as f64).powi(2);
        m = m.max((v as f64).abs());
    }
    ((s / n.max(1) as f64).sqrt(), m)
}

fn code_map(out: &DecodeOutput, axis: Axis, stack: &Path) -> Result<Vec<f32>> {
    let m = out.axis(axis).ok_or_else(|| Error::Param {
        name: "axis".into(),
        message: format!("{} is not coded along {}", stack.display(), axis.name()),
    })?;
    Ok((0..out.mask.len())
        .map(|i| {
            if out.mask[i] == 0 {
                m.coord_px[i]
            } else {
                f32::NAN
            }
        })
        .collect())
}

/// What `gcls calibrate` keeps of one plane's decode: the codes along the calibration axis and
/// their σ, the codes along the other axis where it is coded (for θ), all NaN where the decode
/// masked the pixel, and the number of pixels decoded.
struct PlaneMaps {
    code: Vec<f32>,
    sigma: Vec<f32>,
    other: Option<Vec<f32>>,
    decoded: u64,
}

impl PlaneMaps {
    fn of(out: &DecodeOutput, axis: Axis, stack: &Path) -> Result<PlaneMaps> {
        let masked = |v: &[f32]| -> Vec<f32> {
            (0..out.mask.len())
                .map(|i| if out.mask[i] == 0 { v[i] } else { f32::NAN })
                .collect()
        };
        let code = code_map(out, axis, stack)?;
        let sigma = masked(&out.axis(axis).expect("axis checked by code_map").sigma_px);
        let other_axis = match axis {
            Axis::Columns => Axis::Rows,
            Axis::Rows => Axis::Columns,
        };
        let other = out.axis(other_axis).map(|m| masked(&m.coord_px));
        Ok(PlaneMaps {
            code,
            sigma,
            other,
            decoded: out.counts()[0],
        })
    }
}

/// Options of `gcls calibrate`.
#[derive(Clone, Debug, Default)]
pub struct CalibOptions {
    /// Calibrate even when the sanity checks ([`sanity_checks`]) fail; their findings go to the
    /// summary's `warnings`.
    pub force: bool,
}

/// A plane's decoded surface is "not planar" when more than this fraction of its sampled
/// pixels lie farther than [`PLANARITY_TOLERANCE_PX`] (or 10 σ of the decode, if larger) from
/// the best quartic polynomial surface `code(x, y)` over the image. A flat plane, seen through
/// pinhole lenses with Brown–Conrady distortion of |k1| ≤ 0.2, fits a quartic to a fraction
/// of a projector px; a step of a few mm (a gauge block, a part on the plane) does not.
pub const PLANARITY_MAX_OUTLIERS: f64 = 0.02;
/// See [`PLANARITY_MAX_OUTLIERS`] (projector px).
pub const PLANARITY_TOLERANCE_PX: f64 = 1.5;
/// The fit residual (RMS over valid pixels, mm) may be at most this many times the decode σ
/// propagated to height (RMS over the same pixels), and at least [`RESIDUAL_FLOOR_MM`].
pub const RESIDUAL_SIGMA_FACTOR: f64 = 20.0;
/// See [`RESIDUAL_SIGMA_FACTOR`] (mm): residuals below it are never refused.
pub const RESIDUAL_FLOOR_MM: f64 = 0.1;
/// Heights contradict the codes when the codes of more than this fraction of pixels decoded on
/// all planes do not change monotonically with height_mm (by more than 3 σ): swapped heights.
pub const MONOTONIC_MAX_VIOLATIONS: f64 = 0.2;

/// Decodes every plane of `config_path`, fits, writes the calibration file `out` and returns
/// the summary (also written beside it as `<out>.json`). Refuses contradictory plane sets
/// ([`sanity_checks`]).
pub fn run(
    config_path: &Path,
    out: &Path,
    gpu: Option<&GpuContext>,
) -> Result<(CalibSummary, Calibration)> {
    run_with(config_path, out, gpu, &CalibOptions::default())
}

/// The real path of a plane's stack manifest, to tell two listings of one stack apart.
fn stack_identity(stack: &Path) -> PathBuf {
    let manifest = if stack.is_dir() {
        stack.join(crate::stack::MANIFEST_NAME)
    } else {
        stack.to_path_buf()
    };
    manifest.canonicalize().unwrap_or(manifest)
}

/// Refuses a config that lists one stack twice (after resolving symlinks and `..`).
pub fn check_distinct_stacks(cfg: &CalibConfig, config_path: &Path) -> Result<()> {
    let ids: Vec<PathBuf> = cfg
        .planes
        .iter()
        .map(|p| stack_identity(&p.stack))
        .collect();
    for k in 0..ids.len() {
        for j in 0..k {
            if ids[j] == ids[k] {
                return Err(Error::Calibration {
                    path: config_path.to_path_buf(),
                    message: format!(
                        "planes {} (height_mm {}) and {} (height_mm {}) are the same stack {}; \
                         every plane needs its own scan (pass --force to calibrate anyway)",
                        j + 1,
                        cfg.planes[j].height_mm,
                        k + 1,
                        cfg.planes[k].height_mm,
                        ids[k].display()
                    ),
                });
            }
        }
    }
    Ok(())
}

/// Fraction of sampled valid pixels of a `w × h` code map farther than `tol_px` from its best
/// quartic surface, and the number of samples; `None` with fewer than 100 valid samples.
pub fn planarity_outliers(code: &[f32], w: u32, h: u32, tol_px: f64) -> Option<(f64, usize)> {
    const TERMS: usize = 15;
    let n = (w as usize) * (h as usize);
    let step = ((n as f64 / 40_000.0).sqrt().floor() as usize).max(1);
    let basis = |x: usize, y: usize| {
        let a = 2.0 * (x as f64 + 0.5) / w as f64 - 1.0;
        let b = 2.0 * (y as f64 + 0.5) / h as f64 - 1.0;
        let mut t = [0f64; TERMS];
        let mut k = 0;
        for deg in 0..=4 {
            for i in 0..=deg {
                t[k] = a.powi(deg - i) * b.powi(i);
                k += 1;
            }
        }
        t
    };
    let samples: Vec<(usize, usize, f64)> = (0..h as usize)
        .step_by(step)
        .flat_map(|y| (0..w as usize).step_by(step).map(move |x| (x, y)))
        .filter_map(|(x, y)| {
            let c = code[y * w as usize + x];
            c.is_finite().then_some((x, y, c as f64))
        })
        .collect();
    if samples.len() < 100 {
        return None;
    }
    let mut ata = [[0f64; TERMS]; TERMS];
    let mut atb = [0f64; TERMS];
    for &(x, y, c) in &samples {
        let t = basis(x, y);
        for i in 0..TERMS {
            atb[i] += t[i] * c;
            for j in 0..TERMS {
                ata[i][j] += t[i] * t[j];
            }
        }
    }
    // Gaussian elimination with partial pivoting.
    for col in 0..TERMS {
        let piv = (col..TERMS).max_by(|&a, &b| ata[a][col].abs().total_cmp(&ata[b][col].abs()))?;
        if ata[piv][col].abs() < 1e-12 {
            return None;
        }
        ata.swap(col, piv);
        atb.swap(col, piv);
        for r in col + 1..TERMS {
            let f = ata[r][col] / ata[col][col];
            for c in col..TERMS {
                ata[r][c] -= f * ata[col][c];
            }
            atb[r] -= f * atb[col];
        }
    }
    let mut coef = [0f64; TERMS];
    for r in (0..TERMS).rev() {
        let s: f64 = (r + 1..TERMS).map(|c| ata[r][c] * coef[c]).sum();
        coef[r] = (atb[r] - s) / ata[r][r];
    }
    let far = samples
        .iter()
        .filter(|&&(x, y, c)| {
            let t = basis(x, y);
            let fit: f64 = t.iter().zip(&coef).map(|(a, b)| a * b).sum();
            (c - fit).abs() > tol_px
        })
        .count();
    Some((far as f64 / samples.len() as f64, samples.len()))
}

/// The checks `gcls calibrate` makes before it writes anything, each refusing the plane set
/// unless `--force` is given (then each finding is returned as a warning):
/// - the heights fit what the displacements can mean ([`geometry::geometry_findings`]): each
///   plane's height as the other planes predict it, and the fitted sensor side S beyond
///   every plane;
/// - every plane's decoded surface is planar ([`planarity_outliers`]);
/// - the codes change monotonically with the heights (swapped heights break this);
/// - the fit residual is not far above the decode σ propagated to height
///   ([`RESIDUAL_SIGMA_FACTOR`]) with the slope between planes adjacent in height
///   ([`geometry::secant_slope`]), not the fit's own.
///
/// A fit with too few valid pixels ([`geometry::valid_pixels_error`]) is refused before these,
/// `--force` or not.
pub fn sanity_checks(
    cfg: &CalibConfig,
    codes: &[Vec<f32>],
    sigmas: &[Vec<f32>],
    cal: &Calibration,
    ref_plane: usize,
) -> Vec<String> {
    let (w, h) = (cal.width, cal.height);
    let n = cal.pixels();
    let planes: Vec<geometry::PlaneAt> = cfg
        .planes
        .iter()
        .map(|p| geometry::PlaneAt {
            height_mm: p.height_mm,
            stack: &p.stack,
        })
        .collect();
    let maps = geometry::FitMaps {
        reason: &cal.reason,
        s_mm: &cal.s_mm,
    };
    let mut findings = geometry::geometry_findings(&planes, codes, &maps, ref_plane);
    for (k, p) in cfg.planes.iter().enumerate() {
        let med_sigma = crate::decode::median_where(&sigmas[k], |i| sigmas[k][i].is_finite());
        let tol = PLANARITY_TOLERANCE_PX.max(10.0 * med_sigma as f64);
        if let Some((frac, samples)) = planarity_outliers(&codes[k], w, h, tol) {
            if frac > PLANARITY_MAX_OUTLIERS {
                findings.push(format!(
                    "plane {} ({}, height_mm {}) is not planar: {:.1} % of {samples} sampled pixels lie more than {tol:.2} projector px from a smooth surface (at most {:.0} % may); a part or gauge on the plane, or not a plane scan?",
                    k + 1,
                    p.stack.display(),
                    p.height_mm,
                    100.0 * frac,
                    100.0 * PLANARITY_MAX_OUTLIERS
                ));
            }
        }
    }
    // Monotonic codes: along every pixel's ray, L = code - code_ref moves one way with h.
    let mut order: Vec<usize> = (0..cfg.planes.len()).collect();
    order.sort_by(|&a, &b| cfg.planes[a].height_mm.total_cmp(&cfg.planes[b].height_mm));
    let (checked, bad, worst) = (0..n)
        .into_par_iter()
        .map(|i| {
            let vals: Vec<(f64, f64)> = order
                .iter()
                .map(|&k| (codes[k][i] as f64, sigmas[k][i] as f64))
                .collect();
            if vals.iter().any(|v| !v.0.is_finite()) {
                return (0u64, 0u64, [0u64; MAX_PLANES]);
            }
            let dir = (vals[vals.len() - 1].0 - vals[0].0).signum();
            let mut worst = [0u64; MAX_PLANES];
            let mut broken = false;
            for j in 1..vals.len() {
                let step = (vals[j].0 - vals[j - 1].0) * dir;
                let noise = 3.0 * (vals[j].1.powi(2) + vals[j - 1].1.powi(2)).sqrt();
                if step < -noise.max(1e-3) {
                    broken = true;
                    worst[j] += 1;
                }
            }
            (1, broken as u64, worst)
        })
        .reduce(
            || (0, 0, [0; MAX_PLANES]),
            |a, b| {
                let mut w = a.2;
                for j in 0..MAX_PLANES {
                    w[j] += b.2[j];
                }
                (a.0 + b.0, a.1 + b.1, w)
            },
        );
    if checked > 0 && bad as f64 > MONOTONIC_MAX_VIOLATIONS * checked as f64 {
        let j = (1..order.len()).max_by_key(|&j| worst[j]).unwrap_or(1);
        let (a, b) = (order[j - 1], order[j]);
        findings.push(format!(
            "the heights contradict the codes: at {:.1} % of {checked} pixels the code does not move one way with height_mm (most often between plane {} at {} mm and plane {} at {} mm); swapped heights?",
            100.0 * bad as f64 / checked as f64,
            a + 1,
            cfg.planes[a].height_mm,
            b + 1,
            cfg.planes[b].height_mm
        ));
    }
    // Residual against the decode noise, σ_L² = σ_k² + σ_ref² taken to height with dh/dL from
    // the planes themselves (geometry::secant_slope), not from the fit under test: a wrong
    // height steepens the fitted model and with it any bound derived from it.
    let mut hl: Vec<(f64, f64)> = Vec::with_capacity(cfg.planes.len());
    let (mut res2, mut sig2, mut m) = (0f64, 0f64, 0u64);
    for i in 0..n {
        if cal.reason[i] != 0 {
            continue;
        }
        hl.clear();
        hl.push((0.0, 0.0));
        let mut sl2_sum = 0f64;
        let mut used = 0u32;
        for k in 0..cfg.planes.len() {
            if k == ref_plane || !codes[k][i].is_finite() {
                continue;
            }
            let l = codes[k][i] as f64 - codes[ref_plane][i] as f64;
            hl.push((cfg.planes[k].height_mm, l));
            sl2_sum += (sigmas[k][i] as f64).powi(2) + (sigmas[ref_plane][i] as f64).powi(2);
            used += 1;
        }
        let dh = geometry::secant_slope(&mut hl);
        let local = dh * dh * sl2_sum;
        if used == 0 || !local.is_finite() {
            continue;
        }
        res2 += (cal.residual_mm[i] as f64).powi(2);
        sig2 += local / used as f64;
        m += 1;
    }
    if m > 0 {
        let (res, sig) = ((res2 / m as f64).sqrt(), (sig2 / m as f64).sqrt());
        let limit = (RESIDUAL_SIGMA_FACTOR * sig).max(RESIDUAL_FLOOR_MM);
        if res > limit {
            findings.push(format!(
                "the planes contradict each other: fit residual RMS {res:.4} mm, but the decode noise gives {sig:.4} mm (at most {limit:.4} mm: {RESIDUAL_SIGMA_FACTOR}× that, or {RESIDUAL_FLOOR_MM} mm); a wrong height_mm, a stack listed twice, or a plane that is not flat?"
            ));
        }
    }
    findings
}

/// [`run`] with options (`--force`).
pub fn run_with(
    config_path: &Path,
    out: &Path,
    gpu: Option<&GpuContext>,
    options: &CalibOptions,
) -> Result<(CalibSummary, Calibration)> {
    let t_all = Instant::now();
    let mut timings = CalibTimings::default();
    let cfg = CalibConfig::load(config_path)?;
    let json_path = {
        let mut p = out.as_os_str().to_owned();
        p.push(".json");
        PathBuf::from(p)
    };
    crate::io::precheck_file(out, crate::io::FileKind::Magic(MAGIC))?;
    crate::io::precheck_file(&json_path, crate::io::FileKind::Json)?;
    let ref_plane = cfg.reference();
    let mut warnings = Vec::new();
    if let Err(e) = check_distinct_stacks(&cfg, config_path) {
        if !options.force {
            return Err(e);
        }
        warnings.push(e.to_string());
    }
    // Read and decode every plane; sizes must agree. Of each decode only the maps the fit
    // and θ read are kept (codes and σ), not the whole output.
    let mut decoded: Vec<PlaneMaps> = Vec::new();
    let mut size: Option<(u32, u32, PathBuf)> = None;
    let config = DecodeConfig::default();
    let task = crate::progress::Task::new("calibration", "planes", cfg.planes.len() as u64);
    for p in &cfg.planes {
        task.note(&format!("plane at {} mm", p.height_mm));
        let t = Instant::now();
        let stack = Stack::read(&p.stack)?;
        timings.read_s += t.elapsed().as_secs_f64();
        let (w, h) = (stack.manifest.camera.width, stack.manifest.camera.height);
        match &size {
            None => size = Some((w, h, p.stack.clone())),
            Some((w0, h0, first)) if (*w0, *h0) != (w, h) => {
                return Err(Error::Param {
                    name: "plane".into(),
                    message: format!(
                        "{} is {w}x{h} px but {} is {w0}x{h0} px; every plane must have the same camera size",
                        p.stack.display(),
                        first.display()
                    ),
                });
            }
            _ => {}
        }
        let t = Instant::now();
        let out = crate::decode::decode(&stack, &config, gpu, &mut Timings::default())?;
        timings.decode_s += t.elapsed().as_secs_f64();
        crate::interrupt::check()?;
        decoded.push(PlaneMaps::of(&out, cfg.axis, &p.stack)?);
        task.inc(1);
    }
    drop(task);
    let (w, h, _) = size.expect("at least 3 planes");
    let n = (w * h) as usize;
    let codes: Vec<Vec<f32>> = decoded
        .iter_mut()
        .map(|m| std::mem::take(&mut m.code))
        .collect();
    let sigmas: Vec<Vec<f32>> = decoded
        .iter_mut()
        .map(|m| std::mem::take(&mut m.sigma))
        .collect();
    let t = Instant::now();
    let xyz: Vec<Option<Vec<f32>>> = cfg
        .planes
        .iter()
        .map(|p| p.xyz.as_ref().map(|x| read_xyz(x, w, h)).transpose())
        .collect::<Result<_>>()?;
    timings.read_s += t.elapsed().as_secs_f64();
    let fit_in: Vec<FitPlane> = cfg
        .planes
        .iter()
        .enumerate()
        .map(|(k, p)| FitPlane {
            height_mm: p.height_mm as f32,
            code: &codes[k],
            xyz: xyz[k].as_deref(),
        })
        .collect();
    let t = Instant::now();
    let (mut cal, bands) = fit_planes(w, h, &fit_in, ref_plane, gpu)?;
    drop(fit_in);
    drop(xyz);
    timings.fit_s = t.elapsed().as_secs_f64();
    timings.bands = bands;
    cal.axis = Some(cfg.axis);
    if let Some(message) = geometry::valid_pixels_error(&geometry::FitMaps {
        reason: &cal.reason,
        s_mm: &cal.s_mm,
    }) {
        return Err(Error::Calibration {
            path: config_path.to_path_buf(),
            message,
        });
    }
    let findings = sanity_checks(&cfg, &codes, &sigmas, &cal, ref_plane);
    if !findings.is_empty() && !options.force {
        return Err(Error::Calibration {
            path: config_path.to_path_buf(),
            message: format!("{} (pass --force to calibrate anyway)", findings.join("; ")),
        });
    }
    warnings.extend(findings);

    // θ and the pixel-distance form, where every plane is coded along both axes.
    let t = Instant::now();
    let both = decoded.iter().all(|m| m.other.is_some());
    let mut theta_summary = None;
    if both {
        let two: Vec<TwoAxisPlane> = decoded
            .iter()
            .zip(&codes)
            .zip(&cfg.planes)
            .map(|((m, code), p)| {
                let other = m.other.as_deref().expect("both axes");
                let (u, v) = match cfg.axis {
                    Axis::Columns => (code.as_slice(), other),
                    Axis::Rows => (other, code.as_slice()),
                };
                TwoAxisPlane {
                    height_mm: p.height_mm as f32,
                    u,
                    v,
                }
            })
            .collect();
        attach_theta(&mut cal, &two, ref_plane);
        let axis_codes: Vec<(f64, &[f32])> = cfg
            .planes
            .iter()
            .zip(&codes)
            .map(|(p, c)| (p.height_mm, c.as_slice()))
            .collect();
        theta_summary = Some(summarise_theta(&cal, &codes[ref_plane], &axis_codes));
    }
    timings.theta_s = t.elapsed().as_secs_f64();

    let counts: BTreeMap<String, u64> = CAL_REASONS
        .iter()
        .map(|&(c, name)| {
            (
                name.to_string(),
                cal.reason.iter().filter(|&&r| r == c).count() as u64,
            )
        })
        .collect();
    let (res_rms, res_max) = rms_max(
        (0..n)
            .filter(|&i| cal.reason[i] == 0)
            .map(|i| cal.residual_mm[i]),
    );
    // The maps of the planes are done with; the file is assembled next to the calibration.
    drop((codes, sigmas));
    for m in &mut decoded {
        m.other = None;
    }
    let device = gpu
        .map(|g| g.describe())
        .unwrap_or_else(|| format!("cpu ({} threads)", rayon::current_num_threads()));
    let mut summary = CalibSummary {
        output: out.display().to_string(),
        device,
        width: w,
        height: h,
        axis: cfg.axis,
        planes: cfg
            .planes
            .iter()
            .zip(&decoded)
            .map(|(p, o)| PlaneSummary {
                stack: p.stack.display().to_string(),
                height_mm: p.height_mm,
                decoded_fraction: o.decoded as f64 / n as f64,
                xyz: p.xyz.as_ref().map(|x| x.display().to_string()),
            })
            .collect(),
        valid_fraction: cal.valid_fraction(),
        counts,
        residual_rms_mm: res_rms,
        residual_max_mm: res_max,
        exploding_vectors: cal.x0_mm.is_some(),
        xyz_valid_fraction: cal
            .xyz_reason
            .as_ref()
            .map(|r| r.iter().filter(|&&x| x == 0).count() as f64 / n as f64),
        theta: theta_summary,
        warnings: warnings.clone(),
        timings_s: timings,
    };
    cal.meta = serde_json::json!({
        "created_by": format!("gcls {}", env!("CARGO_PKG_VERSION")),
        "created_unix_s": std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0),
        "config": config_path.display().to_string(),
        "mm_per_px": cfg.mm_per_px,
        "reference_plane": ref_plane,
        "sources": cfg.planes.iter().map(|p| SourcePlane {
            stack: p.stack.display().to_string(),
            height_mm: p.height_mm,
            xyz: p.xyz.as_ref().map(|x| x.display().to_string()),
        }).collect::<Vec<_>>(),
        "reasons": {
            "reason": CAL_REASONS, "xyz_reason": XYZ_REASONS,
            "theta_reason": THETA_REASONS, "pd_reason": CAL_REASONS,
        },
        "model": "h = L*S/(d+L), L = code - code_ref (projector px); X = X0 + h*V",
        "pixel_distance_model": "h = L*S/(pd_d+L), L = camera px from the pixel to its reference correspondent along theta",
        "valid_fraction": summary.valid_fraction,
        "residual_rms_mm": summary.residual_rms_mm,
        "warnings": warnings,
    });
    // The .gcal and its .json summary commit together: both or neither replace their targets.
    let t = Instant::now();
    let mut files = crate::io::OutputFiles::new();
    files.add(out, crate::io::FileKind::Magic(MAGIC), &cal.to_bytes())?;
    summary.timings_s.write_s = t.elapsed().as_secs_f64();
    summary.timings_s.total_s = t_all.elapsed().as_secs_f64();
    let mut json =
        serde_json::to_vec_pretty(&summary).map_err(|e| Error::io(&json_path, e.into()))?;
    json.push(b'\n');
    files.add(&json_path, crate::io::FileKind::Json, &json)?;
    files.commit()?;
    Ok((summary, cal))
}

/// Calibrates θ from two-axis plane codes and fits the pixel-distance form; stores both in `cal`.
pub fn attach_theta(cal: &mut Calibration, planes: &[TwoAxisPlane], ref_plane: usize) {
    let (w, h) = (cal.width, cal.height);
    let maps = calibrate_theta(w, h, planes, ref_plane);
    let heights: Vec<f32> = planes.iter().map(|p| p.height_mm).collect();
    let dist: Vec<&[f32]> = maps.distance_px.iter().map(|d| d.as_slice()).collect();
    // The pixel-distance fit on the CPU twin: L_k = distance, reference 0.
    let raw = crate::calibrate::cpu::fit(cal.pixels(), &heights, ref_plane, &dist, None);
    let pd = Calibration::from_raw(w, h, &raw, false);
    cal.theta_rad = Some(maps.theta_rad);
    cal.theta_reason = Some(maps.theta_reason);
    cal.pd_d_px = Some(pd.d_px);
    cal.pd_s_mm = Some(pd.s_mm);
    cal.pd_residual_mm = Some(pd.residual_mm);
    cal.pd_reason = Some(pd.reason);
}

/// θ statistics and the cost of an uncalibrated θ, for the summary.
pub fn summarise_theta(cal: &Calibration, u_ref: &[f32], planes: &[(f64, &[f32])]) -> ThetaSummary {
    let theta = cal.theta_rad.as_ref().expect("theta calibrated");
    let tr = cal.theta_reason.as_ref().expect("theta calibrated");
    let pr = cal.pd_reason.as_ref().expect("pd fitted");
    let n = cal.pixels();
    let valid: Vec<f64> = (0..n)
        .filter(|&i| tr[i] == 0)
        .map(|i| (theta[i] as f64).to_degrees())
        .collect();
    let m = valid.len().max(1) as f64;
    let (pd_rms, _) = rms_max(
        (0..n)
            .filter(|&i| pr[i] == 0)
            .map(|i| cal.pd_residual_mm.as_ref().expect("pd")[i]),
    );
    ThetaSummary {
        valid_fraction: valid.len() as f64 / n.max(1) as f64,
        theta_min_deg: valid.iter().copied().fold(f64::INFINITY, f64::min),
        theta_mean_deg: valid.iter().sum::<f64>() / m,
        theta_max_deg: valid.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        pd_valid_fraction: pr.iter().filter(|&&r| r == 0).count() as f64 / n.max(1) as f64,
        pd_residual_rms_mm: pd_rms,
        uncalibrated_cost: theta_cost(cal, u_ref, planes),
    }
}
