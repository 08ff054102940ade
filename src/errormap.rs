//! Error maps (paper 002, Fig. 1, "error map generation"): the signed distance of every measured
//! point to the part's nominal mesh, by the BVH's closest-point query ([`Bvh::closest_point`],
//! multi-threaded on the CPU). Positive errors lie outside the closed mesh (material missing is
//! negative, material in excess positive); the sign comes from the angle-weighted pseudo-normal of
//! the closest feature, so open meshes (a bare plane) count their front side as outside.
//!
//! `gcls errormap POINTS --mesh MESH -o OUT`:
//! - `POINTS` is a PLY point cloud (ascii or binary, vertex properties `x y z` of any numeric
//!   type, others ignored), or the output directory of `gcls measure`: its `points.ply` and pixel
//!   grid (`xyz.npy`, else `mask.png`), so the error map is an image, one value per camera pixel.
//! - `MESH` is a scene file (`.toml`, all its meshes merged in world coordinates, as the renderer
//!   sees them) or a Wavefront OBJ (`.obj`, mm).
//!
//! Outputs, assembled atomically in `OUT`: `errors.npy` / `errors.tiff` (f32 mm, NaN where no
//! point; H×W from a measure directory, else one value per PLY vertex in file order: shape `[N]`,
//! a 1-row TIFF), `errormap.png` (false colour, symmetric colour bar, pixels without a point grey;
//! a bare PLY is drawn top-down, the mean error per cell), `histogram.png` and `errormap.json`
//! (count, mean = bias, standard deviation, RMS, extremes, max |e|, percentiles of e and |e|).

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::time::Instant;

use glam::Vec3;
use rayon::prelude::*;
use serde::Serialize;

use crate::bvh::Bvh;
use crate::error::{Error, Result};
use crate::mesh::Mesh;
use crate::preview::Canvas;

// ---------------------------------------------------------------------------------------------
// Distances and statistics.

/// Signed distance (mm, + outside) of each point to the mesh of `bvh` (which must carry its
/// pseudo-normals); NaN for a non-finite point or an empty mesh.
pub fn signed_distances(bvh: &Bvh, points: &[[f32; 3]]) -> Vec<f32> {
    points
        .par_iter()
        .with_min_len(256)
        .map(|p| {
            let v = Vec3::from(*p);
            if !v.is_finite() {
                return f32::NAN;
            }
            let c = bvh.closest_point(v);
            if c.signed_distance_mm.is_finite() {
                c.signed_distance_mm
            } else {
                f32::NAN
            }
        })
        .collect()
}

/// Builds the closest-point BVH of `mesh`.
pub fn distance_bvh(mesh: &Mesh) -> Bvh {
    Bvh::build(mesh).with_pseudo_normals(mesh)
}

/// Statistics of an error sample (mm); NaN values are left out.
#[derive(Clone, Debug, Default, Serialize)]
pub struct ErrorStats {
    /// Finite errors.
    pub count: u64,
    /// Mean error, the bias (mm).
    pub mean_mm: f64,
    /// Standard deviation about the mean (mm).
    pub std_mm: f64,
    /// Root mean square (mm).
    pub rms_mm: f64,
    /// Smallest and largest error (mm).
    pub min_mm: f64,
    /// Largest error (mm).
    pub max_mm: f64,
    /// Largest |e| (mm).
    pub max_abs_mm: f64,
    /// Percentiles of e (mm): p1, p5, p25, p50, p75, p95, p99 (linear interpolation).
    pub percentiles_mm: BTreeMap<String, f64>,
    /// Percentiles of |e| (mm): p50, p90, p95, p99.
    pub abs_percentiles_mm: BTreeMap<String, f64>,
}

/// The `q`-quantile (0..1) of sorted values, linearly interpolated.
pub fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let x = q.clamp(0.0, 1.0) * (sorted.len() - 1) as f64;
    let (i, f) = (x.floor() as usize, x - x.floor());
    let j = (i + 1).min(sorted.len() - 1);
    sorted[i] + f * (sorted[j] - sorted[i])
}

impl ErrorStats {
    /// The statistics of the finite values of `errors`.
    pub fn of(errors: &[f32]) -> ErrorStats {
        let mut e: Vec<f64> = errors
            .iter()
            .filter(|v| v.is_finite())
            .map(|&v| v as f64)
            .collect();
        if e.is_empty() {
            return ErrorStats::default();
        }
        let n = e.len() as f64;
        let mean = e.iter().sum::<f64>() / n;
        let var = e.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n;
        let ms = e.iter().map(|v| v * v).sum::<f64>() / n;
        e.par_sort_unstable_by(f64::total_cmp);
        let mut a: Vec<f64> = e.iter().map(|v| v.abs()).collect();
        a.par_sort_unstable_by(f64::total_cmp);
        let pct = |s: &[f64], qs: &[u32]| {
            qs.iter()
                .map(|&q| (format!("p{q}"), quantile(s, q as f64 / 100.0)))
                .collect()
        };
        ErrorStats {
            count: e.len() as u64,
            mean_mm: mean,
            std_mm: var.sqrt(),
            rms_mm: ms.sqrt(),
            min_mm: e[0],
            max_mm: e[e.len() - 1],
            max_abs_mm: a[a.len() - 1],
            percentiles_mm: pct(&e, &[1, 5, 25, 50, 75, 95, 99]),
            abs_percentiles_mm: pct(&a, &[50, 90, 95, 99]),
        }
    }

    /// The named percentile of |e|, if listed.
    pub fn abs_percentile(&self, name: &str) -> Option<f64> {
        self.abs_percentiles_mm.get(name).copied()
    }
}

// ---------------------------------------------------------------------------------------------
// Inputs.

/// Loads the nominal mesh: a scene file (`.toml`: all meshes merged, world mm) or an OBJ.
pub fn load_mesh(path: &Path) -> Result<Mesh> {
    crate::io::note_input(path);
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    let mesh = match ext.as_deref() {
        Some("toml") => crate::scene::Scene::load(path)?.mesh,
        Some("obj") => Mesh::load_obj(path)?,
        _ => {
            return Err(Error::Mesh {
                path: path.to_path_buf(),
                message: "expected a scene file (.toml) or a Wavefront OBJ (.obj)".into(),
            })
        }
    };
    if mesh.triangles.is_empty() {
        return Err(Error::Mesh {
            path: path.to_path_buf(),
            message: "the mesh has no triangles".into(),
        });
    }
    Ok(mesh)
}

/// A point cloud read from a PLY file.
#[derive(Clone, Debug, Default)]
pub struct PlyPoints {
    /// Vertex positions, in file order.
    pub xyz: Vec<[f32; 3]>,
    /// The header's comment lines.
    pub comments: Vec<String>,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum PlyType {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl PlyType {
    fn parse(s: &str) -> Option<PlyType> {
        Some(match s {
            "char" | "int8" => PlyType::I8,
            "uchar" | "uint8" => PlyType::U8,
            "short" | "int16" => PlyType::I16,
            "ushort" | "uint16" => PlyType::U16,
            "int" | "int32" => PlyType::I32,
            "uint" | "uint32" => PlyType::U32,
            "float" | "float32" => PlyType::F32,
            "double" | "float64" => PlyType::F64,
            _ => return None,
        })
    }
    fn name(self) -> &'static str {
        match self {
            PlyType::I8 => "char",
            PlyType::U8 => "uchar",
            PlyType::I16 => "short",
            PlyType::U16 => "ushort",
            PlyType::I32 => "int",
            PlyType::U32 => "uint",
            PlyType::F32 => "float",
            PlyType::F64 => "double",
        }
    }
    /// Whether an ascii value fits the type: integers in range, floats finite in range.
    fn holds(self, x: f64) -> bool {
        let int = |lo: f64, hi: f64| x.fract() == 0.0 && (lo..=hi).contains(&x);
        match self {
            PlyType::I8 => int(i8::MIN as f64, i8::MAX as f64),
            PlyType::U8 => int(0.0, u8::MAX as f64),
            PlyType::I16 => int(i16::MIN as f64, i16::MAX as f64),
            PlyType::U16 => int(0.0, u16::MAX as f64),
            PlyType::I32 => int(i32::MIN as f64, i32::MAX as f64),
            PlyType::U32 => int(0.0, u32::MAX as f64),
            PlyType::F32 => x.is_finite() && x.abs() <= f32::MAX as f64,
            PlyType::F64 => x.is_finite(),
        }
    }
    fn size(self) -> usize {
        match self {
            PlyType::I8 | PlyType::U8 => 1,
            PlyType::I16 | PlyType::U16 => 2,
            PlyType::I32 | PlyType::U32 | PlyType::F32 => 4,
            PlyType::F64 => 8,
        }
    }
    fn read(self, b: &[u8], little: bool) -> f64 {
        macro_rules! num {
            ($t:ty, $n:expr) => {{
                let a: [u8; $n] = b[..$n].try_into().expect("size");
                (if little {
                    <$t>::from_le_bytes(a)
                } else {
                    <$t>::from_be_bytes(a)
                }) as f64
            }};
        }
        match self {
            PlyType::I8 => b[0] as i8 as f64,
            PlyType::U8 => b[0] as f64,
            PlyType::I16 => num!(i16, 2),
            PlyType::U16 => num!(u16, 2),
            PlyType::I32 => num!(i32, 4),
            PlyType::U32 => num!(u32, 4),
            PlyType::F32 => num!(f32, 4),
            PlyType::F64 => num!(f64, 8),
        }
    }
}

/// A header element: name, count, properties (name, type; `None` for a list).
type PlyElement = (String, u64, Vec<(String, Option<PlyType>)>);

/// Reads the vertices of a PLY file (ascii, binary little- or big-endian). The vertex element
/// must have scalar `x`, `y` and `z` properties; other properties and elements after the vertices
/// are ignored. Errors name the file and what is wrong.
pub fn read_ply(path: &Path) -> Result<PlyPoints> {
    let bad = |message: String| Error::Manifest {
        path: path.to_path_buf(),
        message,
    };
    crate::limits::check_regular_file(path, "the PLY point cloud")?;
    let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let file_len = file.metadata().map_err(|e| Error::io(path, e))?.len();
    let mut r = BufReader::new(file);
    let mut line = String::new();
    let next_line = |r: &mut BufReader<std::fs::File>, line: &mut String| -> Result<bool> {
        line.clear();
        let n = r.read_line(line).map_err(|e| Error::io(path, e))?;
        Ok(n > 0)
    };
    if !next_line(&mut r, &mut line)? || line.trim_end() != "ply" {
        return Err(bad("not a PLY file (the first line is not 'ply')".into()));
    }
    let mut format = None;
    let mut comments = Vec::new();
    let mut elements: Vec<PlyElement> = Vec::new();
    let mut lineno = 1;
    loop {
        if !next_line(&mut r, &mut line)? {
            return Err(bad("the header has no end_header line".into()));
        }
        lineno += 1;
        let t = line.trim_end();
        let mut words = t.split_whitespace();
        match words.next() {
            Some("end_header") => break,
            Some("format") => format = words.next().map(str::to_string),
            Some("comment") | Some("obj_info") => {
                comments.push(t.split_once(' ').map_or("", |s| s.1).to_string())
            }
            Some("element") => {
                let name = words.next().unwrap_or("").to_string();
                let count = words
                    .next()
                    .and_then(|c| c.parse().ok())
                    .ok_or_else(|| bad(format!("line {lineno}: bad element count in '{t}'")))?;
                elements.push((name, count, Vec::new()));
            }
            Some("property") => {
                let el = elements
                    .last_mut()
                    .ok_or_else(|| bad(format!("line {lineno}: property before any element")))?;
                let ty = words.next().unwrap_or("");
                if ty == "list" {
                    let name = words.nth(2).unwrap_or("").to_string();
                    el.2.push((name, None));
                } else {
                    let ty = PlyType::parse(ty).ok_or_else(|| {
                        bad(format!("line {lineno}: unknown property type '{ty}'"))
                    })?;
                    el.2.push((words.next().unwrap_or("").to_string(), Some(ty)));
                }
            }
            Some(_) | None => {}
        }
    }
    let format = format.ok_or_else(|| bad("the header has no format line".into()))?;
    let (ascii, little) = match format.as_str() {
        "ascii" => (true, true),
        "binary_little_endian" => (false, true),
        "binary_big_endian" => (false, false),
        f => return Err(bad(format!("unsupported format '{f}'"))),
    };
    let vi = elements
        .iter()
        .position(|e| e.0 == "vertex")
        .ok_or_else(|| bad("no 'element vertex' in the header".into()))?;
    if !ascii && elements[..vi].iter().any(|e| e.1 > 0) {
        return Err(bad(
            "binary PLY with elements before the vertices is not supported".into(),
        ));
    }
    let (_, count, props) = &elements[vi];
    if props.iter().any(|p| p.1.is_none()) {
        return Err(bad(
            "list properties in the vertex element are not supported".into(),
        ));
    }
    let find = |n: &str| {
        props
            .iter()
            .position(|p| p.0 == n)
            .ok_or_else(|| bad(format!("the vertex element has no '{n}' property")))
    };
    let (ix, iy, iz) = (find("x")?, find("y")?, find("z")?);
    if *count == 0 {
        return Err(bad(
            "the header announces 0 vertices: an error map needs at least one point".into(),
        ));
    }
    let stride: u64 = props
        .iter()
        .map(|p| p.1.expect("scalar").size() as u64)
        .sum();
    // Every vertex takes at least `stride` bytes (binary) or one character and a separator per
    // property (ascii): a count beyond what the file can hold is refused before allocating.
    let per_vertex = if ascii {
        2 * props.len() as u64
    } else {
        stride
    };
    let need = count.checked_mul(per_vertex).ok_or_else(|| {
        bad(format!(
            "element vertex {count}: {count} × {per_vertex} bytes overflows"
        ))
    })?;
    if need > file_len {
        return Err(bad(format!(
            "element vertex {count} needs at least {need} bytes, but the file has {file_len} (truncated, or a corrupt count)"
        )));
    }
    crate::limits::check_memory(
        "element vertex",
        &format!("{count} PLY vertices"),
        crate::limits::product(
            "element vertex",
            &[*count, 12 + if ascii { 0 } else { stride }],
        )?,
    )?;
    let count = *count as usize;
    let types: Vec<PlyType> = props.iter().map(|p| p.1.expect("scalar")).collect();
    let mut xyz = Vec::with_capacity(count);
    if ascii {
        // Skip the lines of elements before the vertices.
        let skip: u64 = elements[..vi].iter().map(|e| e.1).sum();
        for _ in 0..skip {
            next_line(&mut r, &mut line)?;
        }
        for k in 0..count {
            if !next_line(&mut r, &mut line)? {
                return Err(bad(format!("{count} vertices announced, {k} found")));
            }
            let v: Vec<f64> = line
                .split_whitespace()
                .map(|w| w.parse::<f64>())
                .collect::<std::result::Result<_, _>>()
                .map_err(|_| bad(format!("vertex {k}: not a number in '{}'", line.trim())))?;
            if v.len() != props.len() {
                return Err(bad(format!(
                    "vertex {k}: {} values, {} properties",
                    v.len(),
                    props.len()
                )));
            }
            for (j, (&x, t)) in v.iter().zip(&types).enumerate() {
                if !t.holds(x) {
                    return Err(bad(format!(
                        "vertex {k}: {x} is not a {} (property '{}')",
                        t.name(),
                        props[j].0
                    )));
                }
            }
            xyz.push([v[ix] as f32, v[iy] as f32, v[iz] as f32]);
        }
        // Lines of the elements after the vertices, then nothing but blank lines.
        let after: u64 = elements[vi + 1..].iter().map(|e| e.1).sum();
        for _ in 0..after {
            if !next_line(&mut r, &mut line)? {
                break;
            }
        }
        let mut extra = 0u64;
        while next_line(&mut r, &mut line)? {
            if !line.trim().is_empty() {
                extra += 1;
            }
        }
        if extra > 0 {
            return Err(bad(format!(
                "{extra} lines after the {count} vertices and the elements the header announces"
            )));
        }
    } else {
        let offsets: Vec<usize> = types
            .iter()
            .scan(0, |o, t| {
                let at = *o;
                *o += t.size();
                Some(at)
            })
            .collect();
        let stride = stride as usize;
        let mut data = vec![0u8; count * stride];
        r.read_exact(&mut data).map_err(|_| {
            bad(format!(
                "truncated: {count} vertices of {stride} bytes announced"
            ))
        })?;
        // Without elements after the vertices, the file must end with them.
        if vi + 1 == elements.len() {
            let mut rest = Vec::new();
            r.read_to_end(&mut rest).map_err(|e| Error::io(path, e))?;
            if !rest.is_empty() {
                return Err(bad(format!(
                    "{} bytes after the {count} vertices the header announces",
                    rest.len()
                )));
            }
        }
        xyz = data
            .par_chunks_exact(stride)
            .map(|c| {
                let get = |k: usize| types[k].read(&c[offsets[k]..], little) as f32;
                [get(ix), get(iy), get(iz)]
            })
            .collect();
    }
    if let Some(k) = xyz.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
        return Err(bad(format!(
            "vertex {k}: ({}, {}, {}) is not finite",
            xyz[k][0], xyz[k][1], xyz[k][2]
        )));
    }
    Ok(PlyPoints { xyz, comments })
}

/// The points to map and, from a measure directory, the camera pixel of each.
#[derive(Clone, Debug)]
pub struct PointSource {
    /// The points (mm).
    pub xyz: Vec<[f32; 3]>,
    /// Camera grid (width, height) and the pixel index of each point.
    pub grid: Option<(u32, u32, Vec<u32>)>,
    /// The PLY file read.
    pub ply: PathBuf,
}

fn read_mask_png(path: &Path) -> Result<(u32, u32, Vec<u8>)> {
    crate::limits::check_regular_file(path, "the mask")?;
    let img = image::ImageReader::open(path)
        .map_err(|e| Error::io(path, e))?
        .decode()
        .map_err(|e| Error::Image {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?
        .into_luma8();
    Ok((img.width(), img.height(), img.into_raw()))
}

/// Reads `path`: a PLY file, or a `gcls measure` output directory (its `points.ply`, and the pixel
/// grid from `xyz.npy` when present, else `mask.png`: `gcls measure` writes one point per valid
/// pixel with finite X, Y, in raster order).
pub fn load_points(path: &Path) -> Result<PointSource> {
    crate::io::note_input(path);
    if !path.is_dir() {
        let ply = read_ply(path)?;
        check_world(&ply, path)?;
        return Ok(PointSource {
            xyz: ply.xyz,
            grid: None,
            ply: path.to_path_buf(),
        });
    }
    let ply_path = path.join("points.ply");
    if !ply_path.is_file() {
        return Err(Error::param(
            "POINTS",
            format!(
                "{} is a directory without points.ply; give a PLY file or a gcls measure output",
                path.display()
            ),
        ));
    }
    let ply = read_ply(&ply_path)?;
    check_world(&ply, &ply_path)?;
    let mask_path = path.join("mask.png");
    let (w, h, mask) = read_mask_png(&mask_path)?;
    let xyz_path = path.join("xyz.npy");
    let finite = if xyz_path.is_file() {
        let xyz = crate::calibrate::read_xyz(&xyz_path, w, h)?;
        Some(xyz)
    } else {
        None
    };
    let pixels: Vec<u32> = (0..(w * h) as usize)
        .filter(|&i| {
            mask[i] == 0
                && finite
                    .as_ref()
                    .is_none_or(|x| x[3 * i].is_finite() && x[3 * i + 1].is_finite())
        })
        .map(|i| i as u32)
        .collect();
    if pixels.len() != ply.xyz.len() {
        return Err(Error::Manifest {
            path: ply_path,
            message: format!(
                "{} points, but {} has {} pixels with a point; the files do not belong together",
                ply.xyz.len(),
                if finite.is_some() {
                    xyz_path.display()
                } else {
                    mask_path.display()
                },
                pixels.len()
            ),
        });
    }
    Ok(PointSource {
        xyz: ply.xyz,
        grid: Some((w, h, pixels)),
        ply: ply_path,
    })
}

/// Refuses point clouds whose x, y are camera pixels (a measure without exploding vectors).
fn check_world(ply: &PlyPoints, path: &Path) -> Result<()> {
    if ply.comments.iter().any(|c| c.contains("camera px")) {
        return Err(Error::Manifest {
            path: path.to_path_buf(),
            message: "x and y are camera pixels (the calibration has no exploding vectors); an error map needs world points in mm: calibrate with the planes' xyz".into(),
        });
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// Pictures.

/// A diverging colour map: blue (−1) through white (0) to red (+1).
pub fn diverging(t: f32) -> [u8; 3] {
    let t = t.clamp(-1.0, 1.0);
    // Moreland's cool-warm end points, linear through white.
    let (cold, warm) = ([59.0, 76.0, 192.0], [180.0, 4.0, 38.0]);
    let mix = |a: [f32; 3], s: f32| {
        [
            (255.0 + (a[0] - 255.0) * s) as u8,
            (255.0 + (a[1] - 255.0) * s) as u8,
            (255.0 + (a[2] - 255.0) * s) as u8,
        ]
    };
    if t < 0.0 {
        mix(cold, -t)
    } else {
        mix(warm, t)
    }
}

/// A "nice" symmetric range (1, 2 or 5 × 10^k mm) at least `v` (less 1 ppm, for f32 inputs).
pub fn nice_range(v: f64) -> f64 {
    if !(v > 0.0) || !v.is_finite() {
        return 1e-3;
    }
    let k = v.log10().floor();
    let base = 10f64.powf(k);
    for m in [1.0, 2.0, 5.0, 10.0] {
        if m * base >= v * (1.0 - 1e-6) {
            return m * base;
        }
    }
    10.0 * base
}

/// Units for a range of `limit_mm`: (name, factor from mm).
pub fn units(limit_mm: f64) -> (&'static str, f64) {
    if limit_mm < 1.0 {
        ("um", 1e3)
    } else {
        ("mm", 1.0)
    }
}

fn fmt_val(v: f64) -> String {
    if v == 0.0 {
        "0".into()
    } else if v.abs() >= 100.0 {
        format!("{v:.0}")
    } else if v.abs() >= 10.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.2}")
    }
}

const GREY: [u8; 3] = [128, 128, 128];
const WHITE: [u8; 3] = [255, 255, 255];

/// Draws `values` (row-major `width × height`, NaN = no point, grey) in the diverging map over
/// `[-limit, +limit]` mm, downscaled to at most 1024 px wide, with a colour bar and `title`.
pub fn error_image(values: &[f32], width: u32, height: u32, limit_mm: f64, title: &str) -> Canvas {
    let scale = width.div_ceil(1024).max(1);
    let (pw, ph) = ((width / scale).max(1), (height / scale).max(1));
    let legend_h = 72;
    let cw = pw.max(520);
    let mut c = Canvas::new(cw, ph + legend_h, [32, 32, 32]);
    for y in 0..ph {
        for x in 0..pw {
            // Mean of the finite values of the cell.
            let (mut s, mut n) = (0f64, 0u32);
            for yy in y * scale..((y + 1) * scale).min(height) {
                for xx in x * scale..((x + 1) * scale).min(width) {
                    let v = values[(yy * width + xx) as usize];
                    if v.is_finite() {
                        s += v as f64;
                        n += 1;
                    }
                }
            }
            let col = if n == 0 {
                GREY
            } else {
                diverging((s / n as f64 / limit_mm) as f32)
            };
            c.put(x, y, col);
        }
    }
    let (unit, f) = units(limit_mm);
    let bar_w = cw - 180;
    for x in 0..bar_w {
        let t = 2.0 * x as f32 / (bar_w - 1) as f32 - 1.0;
        c.rect(90 + x, ph + 8, 1, 14, diverging(t));
    }
    c.rect(90 + bar_w / 2, ph + 22, 1, 4, WHITE);
    let lo = format!("-{}", fmt_val(limit_mm * f));
    c.text(86 - 8 * lo.len() as u32, ph + 11, &lo, WHITE);
    c.text(
        94 + bar_w,
        ph + 11,
        &format!("+{}", fmt_val(limit_mm * f)),
        WHITE,
    );
    c.text(86 + bar_w / 2, ph + 28, "0", WHITE);
    c.text(
        4,
        ph + 42,
        &format!("signed distance to the mesh ({unit}, + outside); grey: no point"),
        WHITE,
    );
    c.text(4, ph + 56, title, WHITE);
    c
}

/// A histogram of the finite `errors` (mm) over `[-limit, +limit]` (values beyond go to the end
/// bins, counted in the caption), with the statistics in the caption.
pub fn histogram_image(errors: &[f32], limit_mm: f64, stats: &ErrorStats) -> Canvas {
    let (w, h) = (800u32, 440u32);
    let (x0, y0, pw, ph) = (60u32, 30u32, 700u32, 320u32);
    let bins = 100usize;
    let mut counts = vec![0u64; bins];
    let (mut below, mut above) = (0u64, 0u64);
    for &e in errors.iter().filter(|e| e.is_finite()) {
        let t = (e as f64 + limit_mm) / (2.0 * limit_mm);
        if t < 0.0 {
            below += 1;
        } else if t >= 1.0 {
            above += 1;
        }
        let k = ((t * bins as f64).floor() as i64).clamp(0, bins as i64 - 1) as usize;
        counts[k] += 1;
    }
    let max = counts.iter().copied().max().unwrap_or(0).max(1);
    let mut c = Canvas::new(w, h, [24, 24, 24]);
    let (unit, f) = units(limit_mm);
    c.text(
        x0,
        8,
        &format!("error histogram ({unit}), {} points", stats.count),
        WHITE,
    );
    let bw = pw / bins as u32;
    for (k, &n) in counts.iter().enumerate() {
        let bh = ((n as f64 / max as f64) * ph as f64).round() as u32;
        let t = (k as f32 + 0.5) / bins as f32 * 2.0 - 1.0;
        if bh > 0 {
            c.rect(
                x0 + k as u32 * bw,
                y0 + ph - bh,
                bw.max(2) - 1,
                bh,
                diverging(t),
            );
        }
    }
    // Axes, ticks and labels.
    let axis = [200, 200, 200];
    c.rect(x0, y0 + ph, pw, 1, axis);
    c.rect(x0 - 1, y0, 1, ph + 1, axis);
    for k in 0..=4 {
        let x = x0 + k * pw / 4;
        c.rect(x.min(x0 + pw - 1), y0 + ph, 1, 6, axis);
        let v = (k as f64 / 2.0 - 1.0) * limit_mm * f;
        let s = if v > 0.0 {
            format!("+{}", fmt_val(v))
        } else {
            fmt_val(v)
        };
        c.text(
            x.saturating_sub(4 * s.len() as u32),
            y0 + ph + 10,
            &s,
            WHITE,
        );
    }
    c.text(4, y0, &format!("{max}"), WHITE);
    c.text(4, y0 + ph - 8, "0", WHITE);
    // The mean as a yellow line.
    let tm = (stats.mean_mm + limit_mm) / (2.0 * limit_mm);
    if (0.0..1.0).contains(&tm) {
        c.rect(x0 + (tm * pw as f64) as u32, y0, 1, ph, [255, 220, 0]);
    }
    let line1 = format!(
        "mean (bias) {}  std {}  RMS {}  max|e| {} {unit}",
        fmt_val(stats.mean_mm * f),
        fmt_val(stats.std_mm * f),
        fmt_val(stats.rms_mm * f),
        fmt_val(stats.max_abs_mm * f)
    );
    c.text(x0, y0 + ph + 30, &line1, WHITE);
    let p = |name: &str| stats.abs_percentile(name).unwrap_or(f64::NAN) * f;
    let line2 = format!(
        "|e| p50 {}  p95 {}  p99 {} {unit}; beyond the range: {below} below, {above} above",
        fmt_val(p("p50")),
        fmt_val(p("p95")),
        fmt_val(p("p99"))
    );
    c.text(x0, y0 + ph + 46, &line2, WHITE);
    c.text(x0, y0 + ph + 62, "yellow: mean", [255, 220, 0]);
    c
}

/// Rasterizes points top-down (x right, y up) into a grid at most 1024 px wide: the mean error
/// per cell, NaN where no point falls. Returns (width, height, values).
pub fn top_down(xyz: &[[f32; 3]], errors: &[f32]) -> (u32, u32, Vec<f32>) {
    let (mut lo, mut hi) = ([f32::INFINITY; 2], [f32::NEG_INFINITY; 2]);
    for (p, e) in xyz.iter().zip(errors) {
        if e.is_finite() {
            for a in 0..2 {
                lo[a] = lo[a].min(p[a]);
                hi[a] = hi[a].max(p[a]);
            }
        }
    }
    if !lo[0].is_finite() {
        return (1, 1, vec![f32::NAN]);
    }
    let span = [(hi[0] - lo[0]).max(1e-6), (hi[1] - lo[1]).max(1e-6)];
    // Cells about as large as the mean point spacing, at most 1024 wide.
    let n = errors.iter().filter(|e| e.is_finite()).count().max(1) as f32;
    let spacing = (span[0] * span[1] / n).sqrt().max(span[0] / 1024.0);
    let w = ((span[0] / spacing).ceil() as u32).clamp(1, 1024);
    let cell = span[0] / w as f32;
    let h = ((span[1] / cell).ceil() as u32).clamp(1, 4096);
    let mut sum = vec![0f64; (w * h) as usize];
    let mut cnt = vec![0u32; (w * h) as usize];
    for (p, e) in xyz.iter().zip(errors) {
        if e.is_finite() {
            let x = (((p[0] - lo[0]) / cell) as u32).min(w - 1);
            let y = (((hi[1] - p[1]) / cell) as u32).min(h - 1);
            let i = (y * w + x) as usize;
            sum[i] += *e as f64;
            cnt[i] += 1;
        }
    }
    let v = sum
        .iter()
        .zip(&cnt)
        .map(|(&s, &c)| {
            if c > 0 {
                (s / c as f64) as f32
            } else {
                f32::NAN
            }
        })
        .collect();
    (w, h, v)
}

// ---------------------------------------------------------------------------------------------
// The command.

/// `gcls errormap` options.
#[derive(Clone, Debug, Default)]
pub struct ErrorMapOptions {
    /// Half range of the colour bar and histogram (mm); default: the 99th percentile of |e|,
    /// rounded up to 1, 2 or 5 × 10^k.
    pub range_mm: Option<f64>,
}

/// What `errormap.json` holds.
#[derive(Clone, Debug, Serialize)]
pub struct ErrorMapSummary {
    /// The points compared: a measure directory or a PLY file.
    pub points: String,
    /// The nominal mesh file.
    pub mesh: String,
    /// Triangles in the mesh.
    pub triangles: u64,
    /// `"pixels"` (a measure directory: one value per camera pixel) or `"points"` (PLY order).
    pub layout: String,
    /// Camera width (px) of a measure directory; the point count for PLY points.
    pub width: u32,
    /// Camera height (px) of a measure directory; 1 for PLY points.
    pub height: u32,
    /// What the sign of an error means, in words.
    pub sign: String,
    /// Statistics of the signed errors (mm).
    #[serde(flatten)]
    pub stats: ErrorStats,
    /// The error the colour scale's ends stand for (± mm).
    pub colour_range_mm: f64,
    /// Seconds per phase.
    pub timings_s: ErrorMapTimings,
}

/// The line `gcls errormap` prints (the output directory follows it).
impl std::fmt::Display for ErrorMapSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let s = &self.stats;
        let p = |n: &str| s.abs_percentile(n).unwrap_or(f64::NAN) * 1e3;
        write!(
            f,
            "{} points vs {} triangles: bias {:+.2} um, std {:.2} um, RMS {:.2} um, max |e| {:.2} um, |e| p95 {:.2} um, p99 {:.2} um, {:.3} s",
            s.count,
            self.triangles,
            s.mean_mm * 1e3,
            s.std_mm * 1e3,
            s.rms_mm * 1e3,
            s.max_abs_mm * 1e3,
            p("p95"),
            p("p99"),
            self.timings_s.total_s,
        )
    }
}

/// Seconds per phase.
#[derive(Clone, Debug, Default, Serialize)]
pub struct ErrorMapTimings {
    /// Reading the points and the mesh (s).
    pub read_s: f64,
    /// Building the mesh's BVH (s).
    pub bvh_s: f64,
    /// The closest-point distances (s).
    pub distance_s: f64,
    /// Writing the outputs (s).
    pub write_s: f64,
    /// The whole command (s).
    pub total_s: f64,
}

/// The whole `gcls errormap` command: reads `points` (PLY or measure directory) and `mesh_path`
/// (scene or OBJ) and writes the outputs into the directory `out_dir`.
pub fn run(
    points: &Path,
    mesh_path: &Path,
    out_dir: &Path,
    opts: &ErrorMapOptions,
) -> Result<ErrorMapSummary> {
    let t_all = Instant::now();
    let mut timings = ErrorMapTimings::default();
    if let Some(r) = opts.range_mm {
        if !(r > 0.0 && r.is_finite()) {
            return Err(Error::param("--range", "must be a positive number of mm"));
        }
    }
    let t = Instant::now();
    let src = load_points(points)?;
    let mesh = load_mesh(mesh_path)?;
    timings.read_s = t.elapsed().as_secs_f64();
    let dir = crate::io::OutputDir::create(out_dir)?;
    let t = Instant::now();
    let bvh = distance_bvh(&mesh);
    timings.bvh_s = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let errors = signed_distances(&bvh, &src.xyz);
    timings.distance_s = t.elapsed().as_secs_f64();
    crate::interrupt::check()?;

    let t = Instant::now();
    let stats = ErrorStats::of(&errors);
    let limit = opts
        .range_mm
        .unwrap_or_else(|| nice_range(stats.abs_percentile("p99").unwrap_or(0.0)));
    let title = format!(
        "n {}  bias {:+.4} mm  RMS {:.4} mm  max|e| {:.4} mm",
        stats.count, stats.mean_mm, stats.rms_mm, stats.max_abs_mm
    );
    use crate::io::*;
    let (layout, w, h) = match &src.grid {
        Some((w, h, pixels)) => {
            let mut grid = vec![f32::NAN; (*w * *h) as usize];
            for (&i, &e) in pixels.iter().zip(&errors) {
                grid[i as usize] = e;
            }
            write_npy(&dir.path("errors.npy"), *w, *h, &grid)?;
            write_tiff_f32(&dir.path("errors.tiff"), *w, *h, &grid)?;
            let c = error_image(&grid, *w, *h, limit, &title);
            write_png_rgb8(&dir.path("errormap.png"), c.width, c.height, &c.rgb)?;
            ("pixels", *w, *h)
        }
        None => {
            let n = errors.len() as u64;
            write_npy_nd(&dir.path("errors.npy"), &[n], &errors)?;
            if n > 0 {
                write_tiff_f32(&dir.path("errors.tiff"), n as u32, 1, &errors)?;
            }
            let (tw, th, v) = top_down(&src.xyz, &errors);
            let c = error_image(&v, tw, th, limit, &format!("top-down; {title}"));
            write_png_rgb8(&dir.path("errormap.png"), c.width, c.height, &c.rgb)?;
            ("points", n as u32, 1)
        }
    };
    let hist = histogram_image(&errors, limit, &stats);
    write_png_rgb8(
        &dir.path("histogram.png"),
        hist.width,
        hist.height,
        &hist.rgb,
    )?;
    timings.write_s = t.elapsed().as_secs_f64();
    timings.total_s = t_all.elapsed().as_secs_f64();
    let summary = ErrorMapSummary {
        points: crate::io::recorded_path(&src.ply),
        mesh: crate::io::recorded_path(mesh_path),
        triangles: mesh.triangles.len() as u64,
        layout: layout.into(),
        width: w,
        height: h,
        sign: "signed point-to-mesh distance, mm; + outside the mesh (along its pseudo-normals)"
            .into(),
        stats,
        colour_range_mm: limit,
        timings_s: timings,
    };
    write_json(&dir.path("errormap.json"), &summary)?;
    crate::interrupt::check()?;
    dir.commit()?;
    Ok(summary)
}
