//! Triangle meshes: the parts a scan looks at. Loaded from OBJ files or built procedurally
//! (reference plane, slotted gauge block, stepped part, icosphere). Units are millimetres,
//! world Z is up and the reference plane is Z = 0. Every procedural part is closed and
//! watertight (vertices are shared, every edge has exactly two faces) with outward CCW winding.

use std::collections::HashMap;
use std::io::BufReader;
use std::path::Path;

use glam::{Mat4, Vec2, Vec3};
use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// An indexed triangle mesh.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Mesh {
    /// Vertex positions (mm).
    pub positions: Vec<Vec3>,
    /// Vertex indices of each triangle, counter-clockwise seen from outside.
    pub triangles: Vec<[u32; 3]>,
    /// Texture coordinates per vertex (0..1), if the mesh has them.
    pub uvs: Option<Vec<Vec2>>,
}

/// The slotted gauge block of the paper: a box whose top face has rectangular grooves running
/// across its full y extent.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct GaugeSpec {
    /// Block size x × y × height (mm); the block is centred on the origin in x and y and
    /// stands on z = 0.
    pub size_mm: [f32; 3],
    /// x of each slot's centre line (mm).
    pub slot_centres_mm: Vec<f32>,
    /// Width of each slot along x (mm).
    pub slot_widths_mm: Vec<f32>,
    /// Depth of each slot below the top face (mm).
    pub slot_depths_mm: Vec<f32>,
}

impl Default for GaugeSpec {
    /// The paper's gauge: 120 × 40 × 20 mm with four 10 mm wide slots, 0.032, 0.024, 0.014 and
    /// 0.006 mm deep, centred at x = -37.5, -12.5, 12.5, 37.5 mm.
    fn default() -> Self {
        GaugeSpec {
            size_mm: [120.0, 40.0, 20.0],
            slot_centres_mm: vec![-37.5, -12.5, 12.5, 37.5],
            slot_widths_mm: vec![10.0; 4],
            slot_depths_mm: vec![0.032, 0.024, 0.014, 0.006],
        }
    }
}

/// A stepped part: a base block whose top face carries raised steps (plateaus) and slots
/// (grooves). Steps and slots run across the full y extent.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct SteppedSpec {
    /// Base size x × y × height (mm); centred on the origin in x and y, standing on z = 0.
    pub base_mm: [f32; 3],
    /// x of each step's centre (mm).
    pub step_centres_mm: Vec<f32>,
    /// Width of each step along x (mm).
    pub step_widths_mm: Vec<f32>,
    /// Height of each step above the base's top face (mm).
    pub step_heights_mm: Vec<f32>,
    /// x of each slot's centre line (mm).
    pub slot_centres_mm: Vec<f32>,
    /// Width of each slot along x (mm).
    pub slot_widths_mm: Vec<f32>,
    /// Depth of each slot below the base's top face (mm).
    pub slot_depths_mm: Vec<f32>,
}

impl Default for SteppedSpec {
    /// A 120 × 60 × 10 mm base with steps of +5 mm (x ∈ [-50, -30]) and +10 mm (x ∈ [0, 20])
    /// and slots 2 mm deep (x ∈ [-18, -12]) and 4 mm deep (x ∈ [35, 45]).
    fn default() -> Self {
        SteppedSpec {
            base_mm: [120.0, 60.0, 10.0],
            step_centres_mm: vec![-40.0, 10.0],
            step_widths_mm: vec![20.0, 20.0],
            step_heights_mm: vec![5.0, 10.0],
            slot_centres_mm: vec![-15.0, 40.0],
            slot_widths_mm: vec![6.0, 10.0],
            slot_depths_mm: vec![2.0, 4.0],
        }
    }
}

impl Mesh {
    /// Loads a Wavefront OBJ file: polygons are triangulated, all models (objects/groups) are
    /// merged into one mesh, materials are ignored. Texture coordinates are kept if every model
    /// has them for every vertex. Positions are taken as millimetres. Errors name the file.
    pub fn load_obj(path: &Path) -> Result<Mesh> {
        crate::io::note_input(path);
        crate::limits::check_regular_file(path, "the OBJ mesh")?;
        let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
        let mut reader = BufReader::new(file);
        let options = tobj::LoadOptions {
            triangulate: true,
            single_index: true,
            ..Default::default()
        };
        let mesh_err = |message: String| Error::Mesh {
            path: path.to_path_buf(),
            message,
        };
        let (models, _materials) = tobj::load_obj_buf(&mut reader, &options, |_| {
            Err(tobj::LoadError::GenericFailure)
        })
        .map_err(|e| mesh_err(format!("OBJ parse error: {e}")))?;

        let mut mesh = Mesh::default();
        let mut uvs = Vec::new();
        let mut all_uvs = true;
        for model in &models {
            let m = &model.mesh;
            if m.positions.len() % 3 != 0 || m.indices.len() % 3 != 0 {
                return Err(mesh_err(format!(
                    "model '{}': {} position floats and {} indices are not multiples of 3",
                    model.name,
                    m.positions.len(),
                    m.indices.len()
                )));
            }
            let n = m.positions.len() / 3;
            let base = mesh.positions.len() as u32;
            mesh.positions.extend(
                m.positions
                    .chunks_exact(3)
                    .map(|p| Vec3::new(p[0], p[1], p[2])),
            );
            for (t, tri) in m.indices.chunks_exact(3).enumerate() {
                if let Some(&bad) = tri.iter().find(|&&i| i as usize >= n) {
                    return Err(mesh_err(format!(
                        "model '{}' triangle {t}: vertex index {bad} out of range (model has {n} vertices)",
                        model.name
                    )));
                }
                mesh.triangles
                    .push([base + tri[0], base + tri[1], base + tri[2]]);
            }
            if m.texcoords.len() == 2 * n {
                uvs.extend(m.texcoords.chunks_exact(2).map(|t| Vec2::new(t[0], t[1])));
            } else {
                all_uvs = false;
            }
        }
        if mesh.triangles.is_empty() {
            return Err(mesh_err("no triangles found".to_string()));
        }
        if let Some(i) = mesh.positions.iter().position(|p| !p.is_finite()) {
            return Err(mesh_err(format!("vertex {i} is not finite")));
        }
        if all_uvs {
            mesh.uvs = Some(uvs);
        }
        Ok(mesh)
    }

    /// A flat rectangle of `size_x_mm` × `size_y_mm` at z = 0, centred on the origin, normal +Z,
    /// two triangles, uvs 0..1 over x and y.
    pub fn plane(size_x_mm: f32, size_y_mm: f32) -> Mesh {
        Mesh::grid(size_x_mm, size_y_mm, 1, 1)
    }

    /// A flat rectangle like [`Mesh::plane`], tessellated into `cells_x` × `cells_y` quads
    /// (2 triangles each); counts below 1 are taken as 1.
    pub fn grid(size_x_mm: f32, size_y_mm: f32, cells_x: u32, cells_y: u32) -> Mesh {
        let (nx, ny) = (cells_x.max(1), cells_y.max(1));
        let mut positions = Vec::with_capacity(((nx + 1) * (ny + 1)) as usize);
        let mut uvs = Vec::with_capacity(positions.capacity());
        for j in 0..=ny {
            for i in 0..=nx {
                let uv = Vec2::new(i as f32 / nx as f32, j as f32 / ny as f32);
                positions.push(Vec3::new(
                    (uv.x - 0.5) * size_x_mm,
                    (uv.y - 0.5) * size_y_mm,
                    0.0,
                ));
                uvs.push(uv);
            }
        }
        let mut triangles = Vec::with_capacity((2 * nx * ny) as usize);
        for j in 0..ny {
            for i in 0..nx {
                let a = j * (nx + 1) + i;
                let (b, c, d) = (a + 1, a + nx + 2, a + nx + 1);
                triangles.push([a, b, c]);
                triangles.push([a, c, d]);
            }
        }
        Mesh {
            positions,
            triangles,
            uvs: Some(uvs),
        }
    }

    /// The slotted gauge block described by `spec`: a closed box from z = 0 to z = height,
    /// centred on the origin in x and y, with the slots cut into its top face across the full
    /// y extent. Uvs are the top-down projection of x and y onto 0..1.
    ///
    /// Errors ([`Error::Param`], naming the field): non-positive or non-finite sizes, widths or
    /// depths, slot lists of different lengths, a slot as deep as the block or deeper, a slot
    /// outside the block, overlapping slots (touching is allowed).
    pub fn gauge_block(spec: &GaugeSpec) -> Result<Mesh> {
        check_size("GaugeSpec.size_mm", spec.size_mm)?;
        let [sx, sy, h] = spec.size_mm;
        let slots = features(
            "GaugeSpec.slot",
            &spec.slot_centres_mm,
            &spec.slot_widths_mm,
            &spec.slot_depths_mm,
            "depths",
            sx,
        )?;
        let mut intervals = Vec::new();
        for (i, &(lo, hi, depth)) in slots.iter().enumerate() {
            if depth >= h {
                return Err(Error::param(
                    "GaugeSpec.slot_depths_mm",
                    format!("slot {i} is {depth} mm deep, the block only {h} mm high"),
                ));
            }
            intervals.push((lo, hi, h - depth));
        }
        check_overlaps("GaugeSpec.slot_centres_mm", &intervals)?;
        Ok(extruded_profile(sx, sy, h, &intervals))
    }

    /// The stepped part described by `spec`: a closed base block with raised steps and
    /// grooved slots in its top face, all running across the full y extent. Uvs as for
    /// [`Mesh::gauge_block`].
    ///
    /// Errors ([`Error::Param`], naming the field): non-positive or non-finite sizes, widths,
    /// heights or depths, lists of different lengths, a slot as deep as the base or deeper, a
    /// feature outside the base, overlapping features (touching is allowed).
    pub fn stepped_part(spec: &SteppedSpec) -> Result<Mesh> {
        check_size("SteppedSpec.base_mm", spec.base_mm)?;
        let [sx, sy, h] = spec.base_mm;
        let steps = features(
            "SteppedSpec.step",
            &spec.step_centres_mm,
            &spec.step_widths_mm,
            &spec.step_heights_mm,
            "heights",
            sx,
        )?;
        let slots = features(
            "SteppedSpec.slot",
            &spec.slot_centres_mm,
            &spec.slot_widths_mm,
            &spec.slot_depths_mm,
            "depths",
            sx,
        )?;
        let mut intervals: Vec<_> = steps.iter().map(|&(lo, hi, d)| (lo, hi, h + d)).collect();
        for (i, &(lo, hi, depth)) in slots.iter().enumerate() {
            if depth >= h {
                return Err(Error::param(
                    "SteppedSpec.slot_depths_mm",
                    format!("slot {i} is {depth} mm deep, the base only {h} mm high"),
                ));
            }
            intervals.push((lo, hi, h - depth));
        }
        check_overlaps("SteppedSpec step/slot centres", &intervals)?;
        Ok(extruded_profile(sx, sy, h, &intervals))
    }

    /// An icosphere of `radius_mm` centred on the origin: an icosahedron whose faces are split
    /// into 4 `subdivisions` times (20·4^s triangles), vertices pushed onto the sphere. No uvs.
    /// `subdivisions` is clamped to 10 (21 M triangles).
    pub fn sphere(radius_mm: f32, subdivisions: u32) -> Mesh {
        let t = (1.0 + 5f32.sqrt()) / 2.0;
        let mut positions: Vec<Vec3> = [
            [-1.0, t, 0.0],
            [1.0, t, 0.0],
            [-1.0, -t, 0.0],
            [1.0, -t, 0.0],
            [0.0, -1.0, t],
            [0.0, 1.0, t],
            [0.0, -1.0, -t],
            [0.0, 1.0, -t],
            [t, 0.0, -1.0],
            [t, 0.0, 1.0],
            [-t, 0.0, -1.0],
            [-t, 0.0, 1.0],
        ]
        .iter()
        .map(|&p| Vec3::from(p).normalize())
        .collect();
        let mut triangles: Vec<[u32; 3]> = vec![
            [0, 11, 5],
            [0, 5, 1],
            [0, 1, 7],
            [0, 7, 10],
            [0, 10, 11],
            [1, 5, 9],
            [5, 11, 4],
            [11, 10, 2],
            [10, 7, 6],
            [7, 1, 8],
            [3, 9, 4],
            [3, 4, 2],
            [3, 2, 6],
            [3, 6, 8],
            [3, 8, 9],
            [4, 9, 5],
            [2, 4, 11],
            [6, 2, 10],
            [8, 6, 7],
            [9, 8, 1],
        ];
        for _ in 0..subdivisions.min(10) {
            let mut midpoints: HashMap<(u32, u32), u32> =
                HashMap::with_capacity(triangles.len() * 3 / 2);
            let mut next = Vec::with_capacity(triangles.len() * 4);
            let mut mid = |a: u32, b: u32, positions: &mut Vec<Vec3>| {
                *midpoints.entry((a.min(b), a.max(b))).or_insert_with(|| {
                    let p = (positions[a as usize] + positions[b as usize]).normalize();
                    positions.push(p);
                    positions.len() as u32 - 1
                })
            };
            for &[a, b, c] in &triangles {
                let ab = mid(a, b, &mut positions);
                let bc = mid(b, c, &mut positions);
                let ca = mid(c, a, &mut positions);
                next.extend([[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]);
            }
            triangles = next;
        }
        for p in &mut positions {
            *p *= radius_mm;
        }
        Mesh {
            positions,
            triangles,
            uvs: None,
        }
    }

    /// A copy with every position transformed by the affine matrix `m` (mm → mm). A mirroring
    /// matrix (negative determinant) also reverses the winding, so faces stay CCW from outside.
    pub fn transformed(&self, m: Mat4) -> Mesh {
        let positions = self
            .positions
            .iter()
            .map(|&p| m.transform_point3(p))
            .collect();
        let triangles = if m.determinant() < 0.0 {
            self.triangles.iter().map(|&[a, b, c]| [a, c, b]).collect()
        } else {
            self.triangles.clone()
        };
        Mesh {
            positions,
            triangles,
            uvs: self.uvs.clone(),
        }
    }

    /// Appends `other`'s vertices and triangles. Uvs survive only if both meshes have them (or
    /// `self` was empty).
    pub fn append(&mut self, other: &Mesh) {
        let base = self.positions.len() as u32;
        self.uvs = match (self.positions.is_empty(), self.uvs.take(), &other.uvs) {
            (true, _, o) => o.clone(),
            (false, Some(mut mine), Some(o)) => {
                mine.extend_from_slice(o);
                Some(mine)
            }
            _ => None,
        };
        self.positions.extend_from_slice(&other.positions);
        self.triangles.extend(
            other
                .triangles
                .iter()
                .map(|t| [t[0] + base, t[1] + base, t[2] + base]),
        );
    }

    /// Axis-aligned bounds (min, max) of all vertices (mm); (+∞, -∞) for an empty mesh.
    pub fn bounds(&self) -> (Vec3, Vec3) {
        self.positions.iter().fold(
            (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)),
            |(lo, hi), &p| (lo.min(p), hi.max(p)),
        )
    }

    /// Unit normal of triangle `tri` from its CCW winding (outward); zero if degenerate.
    pub fn face_normal(&self, tri: usize) -> Vec3 {
        let [a, b, c] = self.triangles[tri].map(|i| self.positions[i as usize]);
        (b - a).cross(c - a).normalize_or_zero()
    }
}

/// Checks a box size: all three components finite and > 0.
fn check_size(field: &str, size: [f32; 3]) -> Result<()> {
    if size.iter().all(|&s| s.is_finite() && s > 0.0) {
        Ok(())
    } else {
        Err(Error::param(
            field,
            format!("{size:?}: every size must be finite and > 0 mm"),
        ))
    }
}

/// Validates parallel lists of feature centres, widths and `value_name` (heights or depths, all
/// mm) against a part of width `size_x` and returns the features as (x_lo, x_hi, value).
fn features(
    prefix: &str,
    centres: &[f32],
    widths: &[f32],
    values: &[f32],
    value_name: &str,
    size_x: f32,
) -> Result<Vec<(f32, f32, f32)>> {
    let kind = prefix.rsplit('.').next().unwrap_or(prefix);
    let value_field = format!("{prefix}_{value_name}_mm");
    if centres.len() != widths.len() || centres.len() != values.len() {
        return Err(Error::param(
            &format!("{prefix}_centres_mm"),
            format!(
                "{} {kind} centres, {} widths and {} {value_name} must be equally many",
                centres.len(),
                widths.len(),
                values.len(),
            ),
        ));
    }
    let half = size_x / 2.0;
    let mut out = Vec::with_capacity(centres.len());
    for i in 0..centres.len() {
        let (c, w, v) = (centres[i], widths[i], values[i]);
        if !(w.is_finite() && w > 0.0) {
            return Err(Error::param(
                &format!("{prefix}_widths_mm"),
                format!("{kind} {i}: width {w} must be finite and > 0 mm"),
            ));
        }
        if !(v.is_finite() && v > 0.0) {
            return Err(Error::param(
                &value_field,
                format!("{kind} {i}: {v} must be finite and > 0 mm"),
            ));
        }
        let (lo, hi) = (c - w / 2.0, c + w / 2.0);
        if !c.is_finite() || lo < -half || hi > half {
            return Err(Error::param(
                &format!("{prefix}_centres_mm"),
                format!(
                    "{kind} {i} spans x = {lo}..{hi} mm, outside the part's x = {}..{half} mm",
                    -half
                ),
            ));
        }
        out.push((lo, hi, v));
    }
    Ok(out)
}

/// Rejects overlapping x intervals (touching ones are fine).
fn check_overlaps(field: &str, intervals: &[(f32, f32, f32)]) -> Result<()> {
    for i in 0..intervals.len() {
        for j in i + 1..intervals.len() {
            let (a, b) = (intervals[i], intervals[j]);
            if a.0 < b.1 && b.0 < a.1 {
                return Err(Error::param(
                    field,
                    format!(
                        "features {i} (x = {}..{} mm) and {j} (x = {}..{} mm) overlap",
                        a.0, a.1, b.0, b.1
                    ),
                ));
            }
        }
    }
    Ok(())
}

/// Vertex store that shares vertices with bit-identical positions.
struct VertexPool {
    positions: Vec<Vec3>,
    index: HashMap<[u32; 3], u32>,
    triangles: Vec<[u32; 3]>,
}

impl VertexPool {
    fn new() -> Self {
        VertexPool {
            positions: Vec::new(),
            index: HashMap::new(),
            triangles: Vec::new(),
        }
    }

    fn vertex(&mut self, p: Vec3) -> u32 {
        let key = p.to_array().map(|c| (c + 0.0).to_bits()); // + 0.0 folds -0 into +0
        *self.index.entry(key).or_insert_with(|| {
            self.positions.push(p);
            self.positions.len() as u32 - 1
        })
    }

    /// Adds triangle (a, b, c), flipped if needed so that its normal points along `outward`.
    fn triangle(&mut self, a: Vec3, b: Vec3, c: Vec3, outward: Vec3) {
        let (ia, ib, ic) = (self.vertex(a), self.vertex(b), self.vertex(c));
        if (b - a).cross(c - a).dot(outward) >= 0.0 {
            self.triangles.push([ia, ib, ic]);
        } else {
            self.triangles.push([ia, ic, ib]);
        }
    }

    /// Adds the planar quad a-b-c-d (in order around its boundary) facing `outward`.
    fn quad(&mut self, a: Vec3, b: Vec3, c: Vec3, d: Vec3, outward: Vec3) {
        self.triangle(a, b, c, outward);
        self.triangle(a, c, d, outward);
    }
}

/// A closed solid over x ∈ [-sx/2, sx/2], y ∈ [-sy/2, sy/2], from z = 0 up to a piecewise
/// constant top height: `base_h` except on the disjoint x intervals `(lo, hi, height)`.
fn extruded_profile(sx: f32, sy: f32, base_h: f32, intervals: &[(f32, f32, f32)]) -> Mesh {
    // Breakpoints xs[0] < ... < xs[n] and the top height hs[k] over [xs[k], xs[k+1]].
    let mut sorted = intervals.to_vec();
    sorted.sort_by(|a, b| a.0.total_cmp(&b.0));
    let (x0, x1) = (-sx / 2.0, sx / 2.0);
    let mut xs = vec![x0];
    let mut hs: Vec<f32> = Vec::new();
    let push = |xs: &mut Vec<f32>, hs: &mut Vec<f32>, to: f32, h: f32| {
        let from = *xs.last().unwrap();
        if to <= from {
            return;
        }
        if hs.last() == Some(&h) {
            *xs.last_mut().unwrap() = to;
        } else {
            xs.push(to);
            hs.push(h);
        }
    };
    for &(lo, hi, h) in &sorted {
        push(&mut xs, &mut hs, lo, base_h);
        push(&mut xs, &mut hs, hi, h);
    }
    push(&mut xs, &mut hs, x1, base_h);
    let n = hs.len();
    let (y0, y1) = (-sy / 2.0, sy / 2.0);

    let mut pool = VertexPool::new();
    for k in 0..n {
        let (xa, xb, h) = (xs[k], xs[k + 1], hs[k]);
        // Bottom and top strips.
        pool.quad(
            Vec3::new(xa, y0, 0.0),
            Vec3::new(xb, y0, 0.0),
            Vec3::new(xb, y1, 0.0),
            Vec3::new(xa, y1, 0.0),
            Vec3::NEG_Z,
        );
        pool.quad(
            Vec3::new(xa, y0, h),
            Vec3::new(xb, y0, h),
            Vec3::new(xb, y1, h),
            Vec3::new(xa, y1, h),
            Vec3::Z,
        );
        // End caps (y = y0 and y = y1): the column over [xa, xb] as a ladder between its left
        // and right vertical chains, which include the corners of neighbouring walls so that
        // no vertex sits on another triangle's edge.
        let left_prev = if k > 0 { hs[k - 1] } else { 0.0 };
        let right_next = if k + 1 < n { hs[k + 1] } else { 0.0 };
        let mut left = vec![0.0];
        if left_prev > 0.0 && left_prev < h {
            left.push(left_prev);
        }
        left.push(h);
        let mut right = vec![0.0];
        if right_next > 0.0 && right_next < h {
            right.push(right_next);
        }
        right.push(h);
        for (y, outward) in [(y0, Vec3::NEG_Y), (y1, Vec3::Y)] {
            let (mut i, mut j) = (0, 0);
            while i + 1 < left.len() || j + 1 < right.len() {
                let l = Vec3::new(xa, y, left[i]);
                let r = Vec3::new(xb, y, right[j]);
                // Advance the chain whose next vertex is lower (left first on ties).
                if j + 1 >= right.len() || (i + 1 < left.len() && left[i + 1] <= right[j + 1]) {
                    pool.triangle(l, r, Vec3::new(xa, y, left[i + 1]), outward);
                    i += 1;
                } else {
                    pool.triangle(l, r, Vec3::new(xb, y, right[j + 1]), outward);
                    j += 1;
                }
            }
        }
        // Vertical wall on the left of this column: the outer end wall, or the step between
        // the previous column's height and this one's.
        let (lo, hi) = (left_prev.min(h), left_prev.max(h));
        if hi > lo {
            let outward = if h > left_prev { Vec3::NEG_X } else { Vec3::X };
            pool.quad(
                Vec3::new(xa, y0, lo),
                Vec3::new(xa, y1, lo),
                Vec3::new(xa, y1, hi),
                Vec3::new(xa, y0, hi),
                outward,
            );
        }
    }
    // The outer end wall at x1.
    pool.quad(
        Vec3::new(x1, y0, 0.0),
        Vec3::new(x1, y1, 0.0),
        Vec3::new(x1, y1, hs[n - 1]),
        Vec3::new(x1, y0, hs[n - 1]),
        Vec3::X,
    );

    let uvs = pool
        .positions
        .iter()
        .map(|p| Vec2::new((p.x - x0) / sx, (p.y - y0) / sy))
        .collect();
    Mesh {
        positions: pool.positions,
        triangles: pool.triangles,
        uvs: Some(uvs),
    }
}

/// A procedural car-body-like part for sensor planning: a doubly curved panel (a dome,
/// convex towards +Z, top at Z = 0) with a flange bent down along both long edges, a pocket
/// with sloped walls and round holes through it. An open shell, normals outward (+Z on the
/// panel, ±Y on the flanges).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CarPanelSpec {
    /// Panel size along X and Y (mm).
    pub size_mm: [f32; 2],
    /// Radii of curvature along X and Y (mm).
    pub radius_mm: [f32; 2],
    /// Flange height, down from the panel's long edges (mm).
    pub flange_mm: f32,
    /// Pocket centre (x, y), size (x, y) at its rim, depth and wall width (mm).
    pub pocket_centre_mm: [f32; 2],
    /// Pocket size (x, y) at its rim (mm).
    pub pocket_size_mm: [f32; 2],
    /// Pocket depth (mm).
    pub pocket_depth_mm: f32,
    /// Pocket wall width (mm).
    pub pocket_wall_mm: f32,
    /// Hole centres (x, y, mm) and their radius (mm).
    pub hole_centres_mm: Vec<[f32; 2]>,
    /// Hole radius (mm).
    pub hole_radius_mm: f32,
    /// Grid cells along X and Y (2 triangles a cell, before the holes).
    pub cells: [u32; 2],
}

impl Default for CarPanelSpec {
    fn default() -> Self {
        CarPanelSpec {
            size_mm: [400.0, 250.0],
            radius_mm: [800.0, 1200.0],
            flange_mm: 25.0,
            pocket_centre_mm: [80.0, 0.0],
            pocket_size_mm: [100.0, 70.0],
            pocket_depth_mm: 10.0,
            pocket_wall_mm: 8.0,
            hole_centres_mm: vec![[-120.0, 60.0], [-120.0, -60.0], [-40.0, 0.0]],
            hole_radius_mm: 12.0,
            cells: [200, 125],
        }
    }
}

impl CarPanelSpec {
    /// Height of the panel's surface at (x, y) (mm).
    pub fn height_mm(&self, x: f32, y: f32) -> f32 {
        let [rx, ry] = self.radius_mm;
        let dome =
            -(rx - (rx * rx - x * x).max(0.0).sqrt()) - (ry - (ry * ry - y * y).max(0.0).sqrt());
        // Pocket: a smooth step over the wall width on each side of the rim.
        let step = |d: f32| {
            let t = (d / self.pocket_wall_mm.max(1e-3)).clamp(0.0, 1.0);
            t * t * (3.0 - 2.0 * t)
        };
        let dx = self.pocket_size_mm[0] / 2.0 - (x - self.pocket_centre_mm[0]).abs();
        let dy = self.pocket_size_mm[1] / 2.0 - (y - self.pocket_centre_mm[1]).abs();
        dome - self.pocket_depth_mm * step(dx) * step(dy)
    }
}

impl Mesh {
    /// The car-body-like panel of `spec` (see [`CarPanelSpec`]).
    pub fn car_panel(spec: &CarPanelSpec) -> Mesh {
        let [nx, ny] = spec.cells.map(|c| c.max(2));
        let [sx, sy] = spec.size_mm;
        let mut positions = Vec::new();
        let idx = |i: u32, j: u32| j * (nx + 1) + i;
        for j in 0..=ny {
            for i in 0..=nx {
                let x = -sx / 2.0 + sx * i as f32 / nx as f32;
                let y = -sy / 2.0 + sy * j as f32 / ny as f32;
                positions.push(Vec3::new(x, y, spec.height_mm(x, y)));
            }
        }
        let mut triangles = Vec::new();
        let r2 = spec.hole_radius_mm * spec.hole_radius_mm;
        for j in 0..ny {
            for i in 0..nx {
                let c =
                    (positions[idx(i, j) as usize] + positions[idx(i + 1, j + 1) as usize]) / 2.0;
                let in_hole = spec.hole_centres_mm.iter().any(|h| {
                    let (dx, dy) = (c.x - h[0], c.y - h[1]);
                    dx * dx + dy * dy < r2
                });
                if in_hole {
                    continue;
                }
                let (a, b, cc, d) = (idx(i, j), idx(i + 1, j), idx(i + 1, j + 1), idx(i, j + 1));
                triangles.push([a, b, cc]);
                triangles.push([a, cc, d]);
            }
        }
        // Flanges along y = ±sy/2, facing ±Y.
        let rows = (spec.flange_mm / (sy / ny as f32)).ceil().max(1.0) as u32;
        for side in [1.0f32, -1.0] {
            let j_edge = if side > 0.0 { ny } else { 0 };
            let base = positions.len() as u32;
            for k in 1..=rows {
                for i in 0..=nx {
                    let top = positions[idx(i, j_edge) as usize];
                    positions.push(top - Vec3::Z * spec.flange_mm * k as f32 / rows as f32);
                }
            }
            let at = |i: u32, k: u32| {
                if k == 0 {
                    idx(i, j_edge)
                } else {
                    base + (k - 1) * (nx + 1) + i
                }
            };
            for k in 0..rows {
                for i in 0..nx {
                    let (a, b, c, d) = (at(i, k), at(i, k + 1), at(i + 1, k + 1), at(i + 1, k));
                    if side > 0.0 {
                        triangles.push([a, d, c]);
                        triangles.push([a, c, b]);
                    } else {
                        triangles.push([a, b, c]);
                        triangles.push([a, c, d]);
                    }
                }
            }
        }
        Mesh {
            positions,
            triangles,
            uvs: None,
        }
    }
}
