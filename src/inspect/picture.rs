//! Pictures of the mesh coloured by its per-vertex error: an orthographic software
//! rasteriser with a depth buffer, facets shaded by their angle to the viewer.

use glam::Vec3;

use crate::mesh::Mesh;
use crate::preview::Canvas;

/// A viewing direction: azimuth about +Z from +X and elevation above the XY plane (degrees).
#[derive(Clone, Copy, Debug)]
pub struct ViewAngle {
    /// Azimuth about +Z from +X (degrees).
    pub azimuth_deg: f32,
    /// Elevation above the XY plane (degrees).
    pub elevation_deg: f32,
}

/// From above.
pub const TOP: ViewAngle = ViewAngle {
    azimuth_deg: -90.0,
    elevation_deg: 89.0,
};
/// From the front (−Y), 35° up.
pub const FRONT: ViewAngle = ViewAngle {
    azimuth_deg: -90.0,
    elevation_deg: 35.0,
};
/// From the side (+X, a little to −Y), 30° up.
pub const SIDE: ViewAngle = ViewAngle {
    azimuth_deg: -20.0,
    elevation_deg: 30.0,
};

/// Colour of an error `e` (mm) on the ±`limit_mm` diverging scale; grey without a value.
pub fn colour(e: f32, limit_mm: f64) -> [u8; 3] {
    if e.is_finite() {
        crate::errormap::diverging((e as f64 / limit_mm) as f32)
    } else {
        [150, 150, 150]
    }
}

/// Renders `mesh` coloured by `vertex_error` (mm) over ±`limit_mm`, seen from `view`.
pub fn render(
    mesh: &Mesh,
    vertex_error: &[f32],
    limit_mm: f64,
    view: ViewAngle,
    title: &str,
) -> Canvas {
    let (w, h, bar) = (800u32, 600u32, 60u32);
    let (az, el) = (
        view.azimuth_deg.to_radians(),
        view.elevation_deg.to_radians(),
    );
    let toward = Vec3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin());
    let right = Vec3::Z.cross(toward).normalize_or_zero();
    let right = if right == Vec3::ZERO { Vec3::X } else { right };
    let up = toward.cross(right);
    let proj: Vec<Vec3> = mesh
        .positions
        .iter()
        .map(|p| Vec3::new(p.dot(right), p.dot(up), p.dot(toward)))
        .collect();
    let (lo, hi) = proj.iter().fold(
        (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)),
        |(l, u), p| (l.min(*p), u.max(*p)),
    );
    let scale =
        ((w - 20) as f32 / (hi.x - lo.x).max(1e-6)).min((h - 20) as f32 / (hi.y - lo.y).max(1e-6));
    let ox = (w as f32 - (hi.x - lo.x) * scale) / 2.0;
    let oy = (h as f32 - (hi.y - lo.y) * scale) / 2.0;
    let screen = |p: Vec3| {
        Vec3::new(
            ox + (p.x - lo.x) * scale,
            h as f32 - oy - (p.y - lo.y) * scale,
            p.z,
        )
    };
    let mut c = Canvas::new(w, h + bar, [32, 32, 32]);
    let mut depth = vec![f32::NEG_INFINITY; (w * h) as usize];
    for t in &mesh.triangles {
        let [a, b, cc] = t.map(|k| mesh.positions[k as usize]);
        let n = (b - a).cross(cc - a).normalize_or_zero();
        let shade = 0.35 + 0.65 * n.dot(toward).abs();
        let errs: Vec<f32> = t
            .iter()
            .map(|&k| vertex_error[k as usize])
            .filter(|e| e.is_finite())
            .collect();
        let e = if errs.is_empty() {
            f32::NAN
        } else {
            errs.iter().sum::<f32>() / errs.len() as f32
        };
        let col = colour(e, limit_mm).map(|x| (x as f32 * shade) as u8);
        let [p0, p1, p2] = t.map(|k| screen(proj[k as usize]));
        let area = (p1.x - p0.x) * (p2.y - p0.y) - (p2.x - p0.x) * (p1.y - p0.y);
        if area.abs() < 1e-12 {
            continue;
        }
        let x0 = p0.x.min(p1.x).min(p2.x).floor().max(0.0) as u32;
        let x1 = (p0.x.max(p1.x).max(p2.x).ceil() as u32).min(w - 1);
        let y0 = p0.y.min(p1.y).min(p2.y).floor().max(0.0) as u32;
        let y1 = (p0.y.max(p1.y).max(p2.y).ceil() as u32).min(h - 1);
        for y in y0..=y1 {
            for x in x0..=x1 {
                let (px, py) = (x as f32 + 0.5, y as f32 + 0.5);
                let w0 = ((p1.x - px) * (p2.y - py) - (p2.x - px) * (p1.y - py)) / area;
                let w1 = ((p2.x - px) * (p0.y - py) - (p0.x - px) * (p2.y - py)) / area;
                let w2 = 1.0 - w0 - w1;
                if w0 < 0.0 || w1 < 0.0 || w2 < 0.0 {
                    continue;
                }
                let z = w0 * p0.z + w1 * p1.z + w2 * p2.z;
                let k = (y * w + x) as usize;
                if z > depth[k] {
                    depth[k] = z;
                    c.put(x, y, col);
                }
            }
        }
    }
    // Colour bar.
    let (unit, f) = crate::errormap::units(limit_mm);
    let bw = w - 200;
    for x in 0..bw {
        let t = 2.0 * x as f32 / (bw - 1) as f32 - 1.0;
        c.rect(100 + x, h + 8, 1, 14, crate::errormap::diverging(t));
    }
    let white = [255, 255, 255];
    c.text(20, h + 11, &format!("-{:.0}", limit_mm * f), white);
    c.text(
        110 + bw,
        h + 11,
        &format!("+{:.0} {unit}", limit_mm * f),
        white,
    );
    c.text(
        100,
        h + 32,
        &format!("{title}: signed error, grey = no point"),
        white,
    );
    c
}
