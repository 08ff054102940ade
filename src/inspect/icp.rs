//! Point-to-plane ICP of a view's cloud against the CAD. The CAD is sampled (each facet's
//! centroid and the three points a third of the way from it to its vertices) into an R*-tree
//! (`rstar`); a measured point's correspondent is the plane of the facet of its nearest
//! sample.

use glam::{DMat4, DVec3};
use rstar::primitives::GeomWithData;
use rstar::RTree;

use crate::mesh::Mesh;

/// The CAD's samples and facet planes.
pub struct CadSamples {
    tree: RTree<GeomWithData<[f64; 3], u32>>,
    normals: Vec<DVec3>,
}

impl CadSamples {
    /// Samples `mesh` (degenerate facets left out).
    pub fn new(mesh: &Mesh) -> CadSamples {
        let mut pts = Vec::with_capacity(mesh.triangles.len() * 4);
        let mut normals = Vec::with_capacity(mesh.triangles.len());
        for (i, t) in mesh.triangles.iter().enumerate() {
            let [a, b, c] = t.map(|k| mesh.positions[k as usize].as_dvec3());
            let n = (b - a).cross(c - a).normalize_or_zero();
            normals.push(n);
            if n == DVec3::ZERO {
                continue;
            }
            let ctr = (a + b + c) / 3.0;
            pts.push(GeomWithData::new(ctr.to_array(), i as u32));
            for v in [a, b, c] {
                pts.push(GeomWithData::new(
                    ((2.0 * ctr + v) / 3.0).to_array(),
                    i as u32,
                ));
            }
        }
        CadSamples {
            tree: RTree::bulk_load(pts),
            normals,
        }
    }

    /// The nearest sample to `q` and its facet's unit normal.
    pub fn nearest(&self, q: DVec3) -> Option<(DVec3, DVec3)> {
        self.tree
            .nearest_neighbor(&q.to_array())
            .map(|s| (DVec3::from(*s.geom()), self.normals[s.data as usize]))
    }
}

/// Solves the 6×6 system `a x = b` by Gaussian elimination with partial pivoting; `None`
/// when singular.
fn solve6(mut a: [[f64; 6]; 6], mut b: [f64; 6]) -> Option<[f64; 6]> {
    for c in 0..6 {
        let p = (c..6).max_by(|&i, &j| a[i][c].abs().total_cmp(&a[j][c].abs()))?;
        if a[p][c].abs() < 1e-300 {
            return None;
        }
        a.swap(c, p);
        b.swap(c, p);
        for r in c + 1..6 {
            let f = a[r][c] / a[c][c];
            for k in c..6 {
                a[r][k] -= f * a[c][k];
            }
            b[r] -= f * b[c];
        }
    }
    let mut x = [0.0; 6];
    for r in (0..6).rev() {
        let s: f64 = (r + 1..6).map(|k| a[r][k] * x[k]).sum();
        x[r] = (b[r] - s) / a[r][r];
    }
    Some(x)
}

/// Correspondences farther than this from their CAD sample are left out (mm).
pub const MAX_CORRESPONDENCE_MM: f64 = 5.0;

/// The rigid correction `T` (part frame) that brings `pts` onto the CAD, point to plane,
/// linearised per iteration (small-angle rotation and translation, Levenberg-damped so that
/// directions a surface does not constrain stay put), on at most 4,000 of the points; and the
/// iterations run.
pub fn register(cad: &CadSamples, pts: &[DVec3], max_iterations: u32) -> (DMat4, u32) {
    let step = (pts.len() / 4000).max(1);
    let sample: Vec<DVec3> = pts.iter().step_by(step).copied().collect();
    let mut t = DMat4::IDENTITY;
    let mut it = 0;
    while it < max_iterations {
        it += 1;
        let mut a = [[0f64; 6]; 6];
        let mut b = [0f64; 6];
        for &p in &sample {
            let q = t.transform_point3(p);
            let Some((s, n)) = cad.nearest(q) else {
                continue;
            };
            if (q - s).length() > MAX_CORRESPONDENCE_MM {
                continue;
            }
            let r = (q - s).dot(n);
            let c = q.cross(n);
            let j = [c.x, c.y, c.z, n.x, n.y, n.z];
            for u in 0..6 {
                for v in 0..6 {
                    a[u][v] += j[u] * j[v];
                }
                b[u] -= j[u] * r;
            }
        }
        let trace: f64 = (0..6).map(|k| a[k][k]).sum();
        for (k, row) in a.iter_mut().enumerate() {
            row[k] += 1e-9 * trace.max(1e-12);
        }
        let Some(x) = solve6(a, b) else { break };
        let w = DVec3::new(x[0], x[1], x[2]);
        let tr = DVec3::new(x[3], x[4], x[5]);
        let rot = if w.length() > 0.0 {
            DMat4::from_axis_angle(w.normalize(), w.length())
        } else {
            DMat4::IDENTITY
        };
        t = DMat4::from_translation(tr) * rot * t;
        if w.length() < 1e-9 && tr.length() < 1e-7 {
            break;
        }
    }
    (t, it)
}
