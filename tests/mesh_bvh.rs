//! Meshes and the BVH: OBJ loading and its errors, watertight procedural parts with their
//! analytic volumes, and every BVH query (closest hit, any hit, closest point with sign)
//! against a brute-force loop over all triangles.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use gcls::bvh::{
    closest_point_on_triangle, Bvh, BvhTriangle, Hit, PacketIsa, RayPacket, MAX_LEAF_TRIANGLES,
    PACKET_LANES, STACK_SIZE,
};
use gcls::mesh::{GaugeSpec, Mesh, SteppedSpec};
use gcls::Error;
use glam::{Mat4, Vec3};
use rayon::prelude::*;

/// splitmix64: a small deterministic generator, so failures reproduce.
struct Rng(u64);

impl Rng {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    fn f(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }
    fn range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.f()
    }
    fn in_box(&mut self, lo: Vec3, hi: Vec3) -> Vec3 {
        Vec3::new(
            self.range(lo.x, hi.x),
            self.range(lo.y, hi.y),
            self.range(lo.z, hi.z),
        )
    }
    fn index(&mut self, n: usize) -> usize {
        (self.next_u64() % n as u64) as usize
    }
}

fn bunny_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/bunny.obj")
}

fn bunny() -> Mesh {
    Mesh::load_obj(&bunny_path()).expect("assets/bunny.obj loads")
}

fn gauge() -> Mesh {
    Mesh::gauge_block(&GaugeSpec::default()).unwrap()
}

// ---------------------------------------------------------------------------------------------
// Brute-force references.

fn brute_intersect(mesh: &Mesh, o: Vec3, d: Vec3, t_min: f32, t_max: f32) -> Option<Hit> {
    let mut best = None;
    let mut t_best = t_max;
    for i in 0..mesh.triangles.len() {
        if let Some((t, u, v)) = BvhTriangle::from_mesh(mesh, i).intersect(o, d, t_min, t_best) {
            t_best = t;
            best = Some(Hit {
                t,
                u,
                v,
                triangle: i as u32,
                leaf: u32::MAX, // no BVH here; compared by `triangle`
            });
        }
    }
    best
}

/// Closest distance (mm) over all triangles.
fn brute_distance(mesh: &Mesh, p: Vec3) -> f32 {
    (0..mesh.triangles.len())
        .map(|i| {
            let [a, b, c] = BvhTriangle::from_mesh(mesh, i).vertices();
            (p - closest_point_on_triangle(p, a, b, c).0).length()
        })
        .fold(f32::INFINITY, f32::min)
}

/// Inside test by ray parity: number of crossings of a ray in an irrational-ish direction.
fn inside_by_parity(mesh: &Mesh, p: Vec3) -> bool {
    let d = Vec3::new(0.5773, 0.6123, 0.5401).normalize();
    let crossings = (0..mesh.triangles.len())
        .filter(|&i| {
            BvhTriangle::from_mesh(mesh, i)
                .intersect(p, d, 0.0, f32::INFINITY)
                .is_some()
        })
        .count();
    crossings % 2 == 1
}

// ---------------------------------------------------------------------------------------------
// Mesh checks.

/// Every directed edge appears once and its reverse once: closed, manifold, consistently
/// oriented. Also no degenerate triangles.
fn assert_watertight(mesh: &Mesh, name: &str) {
    let mut directed: HashMap<(u32, u32), u32> = HashMap::new();
    for (t, &[a, b, c]) in mesh.triangles.iter().enumerate() {
        assert!(
            a != b && b != c && c != a,
            "{name}: triangle {t} repeats a vertex"
        );
        assert!(
            mesh.face_normal(t) != Vec3::ZERO,
            "{name}: triangle {t} is degenerate"
        );
        for e in [(a, b), (b, c), (c, a)] {
            *directed.entry(e).or_default() += 1;
        }
    }
    for (&(a, b), &n) in &directed {
        assert_eq!(n, 1, "{name}: directed edge {a}->{b} used {n} times");
        assert_eq!(
            directed.get(&(b, a)),
            Some(&1),
            "{name}: edge {a}->{b} has no opposite half-edge (hole or flipped face)"
        );
    }
}

/// Signed volume (mm³) by the divergence theorem, accumulated in f64.
fn volume(mesh: &Mesh) -> f64 {
    mesh.triangles
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| mesh.positions[i as usize].as_dvec3());
            a.dot(b.cross(c)) / 6.0
        })
        .sum()
}

#[test]
fn bunny_loads_with_its_triangle_count() {
    let m = bunny();
    assert_eq!(m.triangles.len(), 3674);
    assert_eq!(m.positions.len(), 1839);
    assert!(m.uvs.is_none());
    assert_watertight(&m, "bunny");
    assert!(volume(&m) > 0.0, "bunny is wound outward");
}

#[test]
fn load_obj_errors_name_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("no-such-mesh.obj");
    let e = Mesh::load_obj(&missing).unwrap_err();
    assert!(matches!(e, Error::Io { .. }), "{e:?}");
    assert!(e.to_string().contains("no-such-mesh.obj"), "{e}");

    for (name, bytes) in [
        (
            "garbage-text.obj",
            b"this is not an OBJ file\nreally not\n".to_vec(),
        ),
        (
            "garbage-binary.obj",
            vec![0xff, 0xfe, 0x00, 0x81, 0x9c, 0x0a, 0xc3],
        ),
        (
            "bad-index.obj",
            b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n".to_vec(),
        ),
        (
            "bad-number.obj",
            b"v 0 zero 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n".to_vec(),
        ),
        ("points-only.obj", b"v 0 0 0\nv 1 0 0\n".to_vec()),
    ] {
        let path = dir.path().join(name);
        std::fs::write(&path, bytes).unwrap();
        let e = Mesh::load_obj(&path).unwrap_err();
        assert!(e.to_string().contains(name), "{name}: {e}");
    }

    // Two models, both with texcoords: merged, uvs kept.
    let path = dir.path().join("two.obj");
    std::fs::write(
        &path,
        "o a\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nf 1/1 2/2 3/3\n\
         o b\nv 0 0 1\nv 1 0 1\nv 1 1 1\nv 0 1 1\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nf 4/4 5/5 6/6 7/7\n",
    )
    .unwrap();
    let m = Mesh::load_obj(&path).unwrap();
    assert_eq!(m.triangles.len(), 3);
    assert_eq!(m.positions.len(), 7);
    assert_eq!(m.uvs.as_ref().map(Vec::len), Some(7));
    assert!(m.triangles.iter().flatten().all(|&i| i < 7));
}

/// Total volume (mm³) of boxes of widths × depth `sy` × heights (slots cut, steps added).
fn boxes(widths_mm: &[f32], heights_mm: &[f32], sy: f64) -> f64 {
    widths_mm
        .iter()
        .zip(heights_mm)
        .map(|(&w, &d)| f64::from(w) * sy * f64::from(d))
        .sum()
}

#[test]
fn procedural_parts_are_closed_with_analytic_volumes() {
    let spec = GaugeSpec::default();
    let g = Mesh::gauge_block(&spec).unwrap();
    assert_watertight(&g, "gauge");
    let [sx, sy, h] = spec.size_mm.map(f64::from);
    let expected = sx * sy * h - boxes(&spec.slot_widths_mm, &spec.slot_depths_mm, sy);
    let v = volume(&g);
    assert!(
        ((v - expected) / expected).abs() < 1e-6,
        "gauge volume {v} mm³, expected {expected} mm³"
    );
    let (lo, hi) = g.bounds();
    assert_eq!(lo, Vec3::new(-60.0, -20.0, 0.0));
    assert_eq!(hi, Vec3::new(60.0, 20.0, 20.0));

    let spec = SteppedSpec::default();
    let s = Mesh::stepped_part(&spec).unwrap();
    assert_watertight(&s, "stepped");
    let [sx, sy, h] = spec.base_mm.map(f64::from);
    let expected = sx * sy * h + boxes(&spec.step_widths_mm, &spec.step_heights_mm, sy)
        - boxes(&spec.slot_widths_mm, &spec.slot_depths_mm, sy);
    let v = volume(&s);
    assert!(
        ((v - expected) / expected).abs() < 1e-6,
        "stepped {v} vs {expected}"
    );

    // Features touching each other and the part's ends still give a closed solid.
    let touching = SteppedSpec {
        step_centres_mm: vec![-55.0, -45.0],
        step_widths_mm: vec![10.0, 10.0],
        step_heights_mm: vec![3.0, 1.0],
        slot_centres_mm: vec![-35.0, 57.5],
        slot_widths_mm: vec![10.0, 5.0],
        slot_depths_mm: vec![2.0, 9.0],
        ..SteppedSpec::default()
    };
    let t = Mesh::stepped_part(&touching).unwrap();
    assert_watertight(&t, "touching features");
    let expected = 120.0 * 60.0 * 10.0 + 60.0 * (30.0 + 10.0 - 20.0 - 45.0);
    assert!(((volume(&t) - expected) / expected).abs() < 1e-6);

    let r = 10.0f32;
    let sphere = Mesh::sphere(r, 6);
    assert_eq!(sphere.triangles.len(), 20 * 4usize.pow(6));
    assert_watertight(&sphere, "sphere");
    let exact = 4.0 / 3.0 * std::f64::consts::PI * f64::from(r).powi(3);
    let rel = (volume(&sphere) - exact) / exact;
    assert!(
        rel < 0.0 && rel > -1e-3,
        "sphere volume relative error {rel}"
    );

    let plane = Mesh::plane(40.0, 20.0);
    assert_eq!(plane.triangles.len(), 2);
    for t in 0..2 {
        assert_eq!(plane.face_normal(t), Vec3::Z);
    }
    assert_eq!(
        plane.bounds(),
        (Vec3::new(-20.0, -10.0, 0.0), Vec3::new(20.0, 10.0, 0.0))
    );
    assert_eq!(plane.uvs.as_ref().map(Vec::len), Some(4));

    // A mirror keeps the winding outward; append keeps both solids closed.
    let mirrored = g.transformed(Mat4::from_scale(Vec3::new(-1.0, 1.0, 1.0)));
    assert_watertight(&mirrored, "mirrored gauge");
    assert!(volume(&mirrored) > 0.0);
    let mut both = g.clone();
    both.append(&sphere.transformed(Mat4::from_translation(Vec3::new(0.0, 0.0, 50.0))));
    assert_watertight(&both, "gauge + sphere");
    assert!(both.uvs.is_none());
    assert!(((volume(&both) - volume(&g) - volume(&sphere)) / volume(&both)).abs() < 1e-9);
}

#[test]
fn spec_validation_names_the_field() {
    let param = |r: gcls::Result<Mesh>| match r {
        Err(Error::Param { name, message }) => format!("{name}: {message}"),
        other => panic!("expected a parameter error, got {other:?}"),
    };
    let g = GaugeSpec::default();
    let e = param(Mesh::gauge_block(&GaugeSpec {
        slot_depths_mm: vec![0.032, 20.0, 0.014, 0.006],
        ..g.clone()
    }));
    assert!(e.starts_with("GaugeSpec.slot_depths_mm"), "{e}");
    let e = param(Mesh::gauge_block(&GaugeSpec {
        slot_centres_mm: vec![-37.5, -30.0, 12.5, 37.5],
        ..g.clone()
    }));
    assert!(
        e.starts_with("GaugeSpec.slot_centres_mm") && e.contains("overlap"),
        "{e}"
    );
    let e = param(Mesh::gauge_block(&GaugeSpec {
        size_mm: [120.0, 0.0, 20.0],
        ..g.clone()
    }));
    assert!(e.starts_with("GaugeSpec.size_mm"), "{e}");
    let e = param(Mesh::gauge_block(&GaugeSpec {
        slot_widths_mm: vec![10.0, -1.0, 10.0, 10.0],
        ..g.clone()
    }));
    assert!(e.starts_with("GaugeSpec.slot_widths_mm"), "{e}");
    let e = param(Mesh::gauge_block(&GaugeSpec {
        slot_depths_mm: vec![0.032],
        ..g.clone()
    }));
    assert!(
        e.starts_with("GaugeSpec.slot_centres_mm") && e.contains("equally many"),
        "{e}"
    );
    let e = param(Mesh::gauge_block(&GaugeSpec {
        slot_centres_mm: vec![-37.5, -12.5, 12.5, 57.5],
        ..g
    }));
    assert!(e.contains("outside"), "{e}");

    let s = SteppedSpec::default();
    let e = param(Mesh::stepped_part(&SteppedSpec {
        slot_depths_mm: vec![2.0, 10.0],
        ..s.clone()
    }));
    assert!(e.starts_with("SteppedSpec.slot_depths_mm"), "{e}");
    let e = param(Mesh::stepped_part(&SteppedSpec {
        step_heights_mm: vec![0.0, 10.0],
        ..s.clone()
    }));
    assert!(e.starts_with("SteppedSpec.step_heights_mm"), "{e}");
    let e = param(Mesh::stepped_part(&SteppedSpec {
        slot_centres_mm: vec![-35.0, 40.0],
        ..s
    }));
    assert!(e.contains("overlap"), "{e}");

    // Specs round-trip through serde and fill missing fields from the default.
    let g: GaugeSpec = serde_json::from_str(r#"{"slot_depths_mm": [1, 2, 3, 4]}"#).unwrap();
    assert_eq!(g.size_mm, [120.0, 40.0, 20.0]);
    assert_eq!(g.slot_depths_mm, vec![1.0, 2.0, 3.0, 4.0]);
}

// ---------------------------------------------------------------------------------------------
// BVH.

/// Structure: every triangle in exactly one leaf, leaves ≤ 4 triangles, children inside
/// their parent's box, depth ≤ 64.
fn assert_well_formed(bvh: &Bvh, mesh: &Mesh, name: &str) {
    let mut seen = vec![false; mesh.triangles.len()];
    for t in &bvh.triangles {
        let i = t.index() as usize;
        assert!(!seen[i], "{name}: triangle {i} stored twice");
        seen[i] = true;
    }
    assert!(seen.iter().all(|&s| s), "{name}: a triangle is missing");
    let mut covered = 0;
    let mut stack = vec![0usize];
    while let Some(i) = stack.pop() {
        let n = bvh.nodes[i];
        if n.count > 0 {
            assert!(
                n.count as usize <= MAX_LEAF_TRIANGLES,
                "{name}: leaf {i} too big"
            );
            covered += n.count as usize;
        } else {
            for c in [n.left_first as usize, n.left_first as usize + 1] {
                let ch = bvh.nodes[c];
                for a in 0..3 {
                    assert!(
                        ch.min[a] >= n.min[a] && ch.max[a] <= n.max[a],
                        "{name}: node {c}"
                    );
                }
                stack.push(c);
            }
        }
    }
    assert_eq!(
        covered,
        mesh.triangles.len(),
        "{name}: leaves do not partition"
    );
    assert!(
        bvh.depth() as usize <= STACK_SIZE,
        "{name}: depth {}",
        bvh.depth()
    );
}

/// Compares one ray's BVH hit with the brute-force hit.
fn check_ray(bvh: &Bvh, mesh: &Mesh, o: Vec3, d: Vec3, t_min: f32, t_max: f32, what: &str) {
    let got = bvh.intersect(o, d, t_min, t_max);
    let want = brute_intersect(mesh, o, d, t_min, t_max);
    match (got, want) {
        (None, None) => {}
        (Some(g), Some(w)) => {
            assert!(
                (g.t - w.t).abs() <= 1e-5 * w.t.abs().max(1e-6),
                "{what}: ray {o} + t {d}: bvh t {} (tri {}), brute t {} (tri {})",
                g.t,
                g.triangle,
                w.t,
                w.triangle
            );
            // Ties (a ray through a shared edge or vertex) may pick either triangle: the
            // BVH's triangle must then hit too, at a t within f32 rounding of the best.
            if g.triangle != w.triangle {
                let other = BvhTriangle::from_mesh(mesh, g.triangle as usize)
                    .intersect(o, d, t_min, t_max)
                    .map(|h| h.0);
                assert_eq!(other, Some(g.t), "{what}: ray {o} + t {d}: {g:?} vs {w:?}");
            } else {
                assert_eq!((g.t, g.u, g.v), (w.t, w.u, w.v), "{what}: ray {o} + t {d}");
            }
        }
        _ => panic!("{what}: ray {o} + t {d} ({t_min}..{t_max}): bvh {got:?}, brute {want:?}"),
    }
    let occluded = bvh.occluded(o, d, t_min, t_max);
    assert_eq!(
        occluded,
        want.is_some(),
        "{what}: occluded, ray {o} + t {d}"
    );
}

/// ~`n` random rays through the mesh's (enlarged) bounds, a few with a finite `t_max`.
fn check_random_rays(bvh: &Bvh, mesh: &Mesh, n: usize, seed: u64, what: &str) {
    let mut rng = Rng(seed);
    let (lo, hi) = mesh.bounds();
    let pad = (hi - lo) * 0.3;
    let mut rays = Vec::with_capacity(n);
    for i in 0..n {
        let o = rng.in_box(lo - pad, hi + pad);
        let target = rng.in_box(lo, hi);
        let d = if i % 3 == 0 {
            (target - o).normalize()
        } else {
            target - o
        };
        let (t_min, t_max) = match i % 5 {
            0 => (
                0.0,
                rng.range(0.0, 1.5) * (target - o).length() / d.length(),
            ),
            1 => (-1e3, f32::INFINITY),
            _ => (0.0, f32::INFINITY),
        };
        rays.push((o, d, t_min, t_max));
    }
    rays.par_iter()
        .for_each(|&(o, d, t_min, t_max)| check_ray(bvh, mesh, o, d, t_min, t_max, what));
}

/// Axis-parallel rays (two direction components exactly zero), from origins on the mesh's
/// own vertex coordinates (grazing box faces and shared edges) and from random ones.
fn check_axis_rays(bvh: &Bvh, mesh: &Mesh, n: usize, seed: u64, what: &str) {
    let mut rng = Rng(seed);
    let (lo, hi) = mesh.bounds();
    let pad = (hi - lo) * 0.2;
    let dirs = [
        Vec3::X,
        Vec3::NEG_X,
        Vec3::Y,
        Vec3::NEG_Y,
        Vec3::Z,
        Vec3::NEG_Z,
    ];
    let mut rays = Vec::with_capacity(n);
    for i in 0..n {
        let d = dirs[i % 6];
        let mut o = rng.in_box(lo - pad, hi + pad);
        if i % 2 == 0 {
            // Snap the two free coordinates to vertex coordinates.
            let a = mesh.positions[rng.index(mesh.positions.len())];
            let b = mesh.positions[rng.index(mesh.positions.len())];
            for axis in 0..3 {
                if d[axis] == 0.0 {
                    o[axis] = if rng.f() < 0.5 { a[axis] } else { b[axis] };
                }
            }
        }
        // Start outside along the ray's axis.
        let axis = (0..3).find(|&k| d[k] != 0.0).unwrap();
        o[axis] = if d[axis] > 0.0 {
            lo[axis] - 1.0
        } else {
            hi[axis] + 1.0
        };
        rays.push((o, d));
    }
    rays.par_iter()
        .for_each(|&(o, d)| check_ray(bvh, mesh, o, d, 0.0, f32::INFINITY, what));
}

#[test]
fn bvh_rays_match_brute_force() {
    let bunny = bunny();
    let t0 = Instant::now();
    let bvh = Bvh::build(&bunny);
    println!(
        "bunny: {} triangles, BVH built in {:.2} ms, {} nodes, depth {}",
        bunny.triangles.len(),
        t0.elapsed().as_secs_f64() * 1e3,
        bvh.nodes.len(),
        bvh.depth()
    );
    assert_well_formed(&bvh, &bunny, "bunny");
    check_random_rays(&bvh, &bunny, 16_000, 1, "bunny");
    check_axis_rays(&bvh, &bunny, 4_000, 2, "bunny axis");

    let gauge = gauge();
    let bvh = Bvh::build(&gauge);
    assert_well_formed(&bvh, &gauge, "gauge");
    check_random_rays(&bvh, &gauge, 12_000, 3, "gauge");
    check_axis_rays(&bvh, &gauge, 8_000, 4, "gauge axis");

    // Straight down into each slot: the floor, at height - depth.
    let spec = GaugeSpec::default();
    for (&c, &d) in spec.slot_centres_mm.iter().zip(&spec.slot_depths_mm) {
        let hit = bvh
            .intersect(Vec3::new(c, 0.0, 21.0), Vec3::NEG_Z, 0.0, f32::INFINITY)
            .unwrap();
        // 1 mm above the top face to the floor: 1 + depth, up to f32 rounding of z near 20.
        assert!(
            (hit.t - (1.0 + d)).abs() < 3e-6,
            "slot at {c}: t = {}",
            hit.t
        );
    }
    // Rays along the top face plane and down a slot wall plane.
    check_ray(
        &bvh,
        &gauge,
        Vec3::new(-100.0, 0.0, 20.0),
        Vec3::X,
        0.0,
        f32::INFINITY,
        "top",
    );
    check_ray(
        &bvh,
        &gauge,
        Vec3::new(-42.5, 0.0, 50.0),
        Vec3::NEG_Z,
        0.0,
        1e9,
        "wall",
    );

    let stepped = Mesh::stepped_part(&SteppedSpec::default()).unwrap();
    let bvh = Bvh::build(&stepped);
    assert_well_formed(&bvh, &stepped, "stepped");
    check_random_rays(&bvh, &stepped, 3_000, 5, "stepped");
    check_axis_rays(&bvh, &stepped, 3_000, 6, "stepped axis");

    // Empty mesh: nothing is hit.
    let empty = Bvh::build(&Mesh::default());
    assert!(empty.intersect(Vec3::ZERO, Vec3::X, 0.0, 1.0).is_none());
    assert!(!empty.occluded(Vec3::ZERO, Vec3::X, 0.0, 1.0));
    assert_eq!(empty.depth(), 0);
}

/// Every lane of [`Bvh::intersect_packet`] and [`Bvh::occluded_packet`] against the
/// single-ray traversal of the same ray, exactly (the same triangle, t, u and v; bit for bit),
/// on every instruction set this CPU runs.
fn check_packets(bvh: &Bvh, mesh: &Mesh, packets: usize, seed: u64, what: &str) {
    let mut isas = vec![PacketIsa::Portable];
    if PacketIsa::detect() != PacketIsa::Portable {
        isas.push(PacketIsa::detect());
    }
    let mut rng = Rng(seed);
    let (lo, hi) = mesh.bounds();
    let pad = (hi - lo) * 0.3;
    let axes = [Vec3::X, Vec3::NEG_Y, Vec3::Z, Vec3::NEG_Z];
    for k in 0..packets {
        let mut rays = RayPacket::default();
        // Kinds: coherent (one origin, neighbouring targets, as camera rays), coherent towards
        // one point (as shadow rays), incoherent, and mixed with axis-parallel rays; some
        // packets partly filled.
        let kind = k % 4;
        let eye = rng.in_box(lo - pad, hi + pad);
        let target = rng.in_box(lo, hi);
        let spread = (hi - lo).length() * 0.02;
        let lanes = if k % 7 == 3 {
            1 + rng.index(PACKET_LANES)
        } else {
            PACKET_LANES
        };
        for l in 0..lanes {
            let jitter = Vec3::new(rng.range(-1.0, 1.0), rng.range(-1.0, 1.0), 0.0) * spread;
            let (o, d) = match kind {
                0 => (eye, (target + jitter - eye).normalize()),
                1 => {
                    let o = rng.in_box(lo, hi);
                    (o, (eye - o).normalize())
                }
                2 => {
                    let o = rng.in_box(lo - pad, hi + pad);
                    (o, rng.in_box(lo, hi) - o)
                }
                _ if l % 2 == 0 => {
                    let d = axes[rng.index(axes.len())];
                    let a = mesh.positions[rng.index(mesh.positions.len())];
                    (a - d * (hi - lo).length(), d)
                }
                _ => (eye, target + jitter - eye),
            };
            let (t_min, t_max) = match l % 3 {
                0 => (0.0, f32::INFINITY),
                1 => (-1e3, 3.0e38),
                _ => (
                    0.0,
                    rng.range(0.2, 1.2) * (target - o).length() / d.length(),
                ),
            };
            rays.set(l, o, d, t_min, t_max);
        }
        for &isa in &isas {
            let hits = bvh.trace_packet_on(isa, &rays, false);
            let any = bvh.trace_packet_on(isa, &rays, true).found;
            for l in 0..PACKET_LANES {
                let o = Vec3::new(rays.origin[0][l], rays.origin[1][l], rays.origin[2][l]);
                let d = Vec3::new(rays.dir[0][l], rays.dir[1][l], rays.dir[2][l]);
                let (t_min, t_max) = (rays.t_min[l], rays.t_max[l]);
                if l >= lanes {
                    assert_eq!(hits.found >> l & 1, 0, "{what}: inactive lane {l} hit");
                    assert_eq!(any >> l & 1, 0, "{what}: inactive lane {l} occluded");
                    continue;
                }
                let want = bvh.intersect(o, d, t_min, t_max);
                assert_eq!(
                    hits.hit(bvh, l),
                    want,
                    "{what} ({isa:?}), packet {k} lane {l}: ray {o} + t {d}"
                );
                assert_eq!(
                    any >> l & 1 == 1,
                    bvh.occluded(o, d, t_min, t_max),
                    "{what} ({isa:?}), packet {k} lane {l}: occlusion of {o} + t {d}"
                );
            }
        }
    }
}

#[test]
fn packet_traversal_gives_every_lane_the_single_ray_hit() {
    let bunny = bunny();
    check_packets(&Bvh::build(&bunny), &bunny, 3_000, 11, "bunny");
    let gauge = gauge();
    check_packets(&Bvh::build(&gauge), &gauge, 3_000, 12, "gauge");
    let sphere = Mesh::sphere(40.0, 4);
    check_packets(&Bvh::build(&sphere), &sphere, 2_000, 13, "sphere");
    let empty = Bvh::build(&Mesh::default());
    let mut rays = RayPacket::default();
    rays.set(0, Vec3::ZERO, Vec3::X, 0.0, 1.0);
    assert_eq!(empty.intersect_packet(&rays).found, 0);
    assert_eq!(empty.occluded_packet(&rays), 0);
}

#[test]
fn closest_point_matches_brute_force_and_signs_are_right() {
    // Bunny: distance against brute force; sign against ray parity.
    let bunny = bunny();
    let bvh = Bvh::build(&bunny).with_pseudo_normals(&bunny);
    let mut rng = Rng(7);
    let (lo, hi) = bunny.bounds();
    let pad = (hi - lo) * 0.2;
    for i in 0..2_000 {
        let p = if i % 2 == 0 {
            rng.in_box(lo - pad, hi + pad)
        } else {
            // Near the surface.
            let v = bunny.positions[rng.index(bunny.positions.len())];
            v + Vec3::new(
                rng.range(-0.1, 0.1),
                rng.range(-0.1, 0.1),
                rng.range(-0.1, 0.1),
            )
        };
        let cp = bvh.closest_point(p);
        let want = brute_distance(&bunny, p);
        assert!(
            (cp.distance_mm - want).abs() <= 1e-5 * want.max(1.0),
            "bunny point {p}: bvh {} brute {want}",
            cp.distance_mm
        );
        assert!(((cp.point - p).length() - cp.distance_mm).abs() <= 1e-5 * want.max(1.0));
        let [a, b, c] = BvhTriangle::from_mesh(&bunny, cp.triangle as usize).vertices();
        let own = (p - closest_point_on_triangle(p, a, b, c).0).length();
        assert!((own - cp.distance_mm).abs() <= 1e-5 * want.max(1.0));
        assert_eq!(cp.signed_distance_mm.abs(), cp.distance_mm);
        if cp.distance_mm > 1e-3 {
            assert_eq!(
                cp.signed_distance_mm < 0.0,
                inside_by_parity(&bunny, p),
                "bunny point {p}: signed distance {}",
                cp.signed_distance_mm
            );
        }
    }

    // Sphere: inside below the inscribed radius, outside beyond the circumscribed one.
    let r = 10.0;
    let sphere = Mesh::sphere(r, 4);
    let bvh = Bvh::build(&sphere).with_pseudo_normals(&sphere);
    for _ in 0..2_000 {
        let dir = Vec3::new(
            rng.range(-1.0, 1.0),
            rng.range(-1.0, 1.0),
            rng.range(-1.0, 1.0),
        );
        if dir.length() < 1e-3 {
            continue;
        }
        let dir = dir.normalize();
        let inside = bvh.closest_point(dir * rng.range(0.0, 0.99 * r));
        assert!(inside.signed_distance_mm < 0.0, "{inside:?}");
        let outside = bvh.closest_point(dir * rng.range(1.001 * r, 3.0 * r));
        assert!(outside.signed_distance_mm > 0.0, "{outside:?}");
    }
    let centre = bvh.closest_point(Vec3::ZERO);
    assert!(centre.signed_distance_mm < -0.99 * r && centre.signed_distance_mm > -r);

    // Gauge: sign inside/outside, brute force, and the slot depths recovered.
    let spec = GaugeSpec::default();
    let gauge = gauge();
    let bvh = Bvh::build(&gauge).with_pseudo_normals(&gauge);
    for i in 0..3_000 {
        let p = rng.in_box(Vec3::new(-70.0, -30.0, -10.0), Vec3::new(70.0, 30.0, 30.0));
        let cp = bvh.closest_point(p);
        let want = brute_distance(&gauge, p);
        assert!(
            (cp.distance_mm - want).abs() <= 1e-5 * want.max(1.0),
            "{p}: {cp:?} vs {want}"
        );
        let inside = p.x.abs() < 60.0 && p.y.abs() < 20.0 && p.z > 0.0 && p.z < 19.9;
        let outside = p.x.abs() > 60.0 || p.y.abs() > 20.0 || p.z < 0.0 || p.z > 20.0;
        if inside {
            assert!(cp.signed_distance_mm < 0.0, "gauge point {i} {p}: {cp:?}");
        } else if outside {
            assert!(cp.signed_distance_mm > 0.0, "gauge point {i} {p}: {cp:?}");
        }
    }
    for (&c, &d) in spec.slot_centres_mm.iter().zip(&spec.slot_depths_mm) {
        for y in [-15.0, 0.0, 7.3] {
            let floor = bvh.closest_point(Vec3::new(c, y, 20.0 - d));
            assert!(floor.distance_mm < 1e-5, "slot {c}: {floor:?}");
            let top = bvh.closest_point(Vec3::new(c + 1.0, y, 20.0));
            assert!(
                (top.signed_distance_mm - d).abs() < 4e-6,
                "slot {c}: nominal top is {} mm above the floor, depth {d}",
                top.signed_distance_mm
            );
            let below = bvh.closest_point(Vec3::new(c, y, 20.0 - d - 0.01));
            assert!(below.signed_distance_mm < 0.0 && (below.distance_mm - 0.01).abs() < 4e-6);
        }
    }
    // Next to an edge and a corner, outside and inside.
    assert!(
        bvh.closest_point(Vec3::new(61.0, 21.0, 21.0))
            .signed_distance_mm
            > 0.0
    );
    assert!(
        bvh.closest_point(Vec3::new(59.9, 19.9, 19.9))
            .signed_distance_mm
            < 0.0
    );
    assert!(
        bvh.closest_point(Vec3::new(-43.0, 0.0, 19.99))
            .signed_distance_mm
            < 0.0
    );
    assert!(
        bvh.closest_point(Vec3::new(-42.0, 0.0, 19.99))
            .signed_distance_mm
            > 0.0
    );
}

#[test]
fn bvh_depth_is_bounded() {
    let bvh = Bvh::build(&bunny());
    assert!(bvh.depth() <= STACK_SIZE as u32);

    // Many coincident triangles (identical centroids): SAH cannot split, halving must.
    let mut pile = Mesh::default();
    let tri = Mesh {
        positions: vec![Vec3::ZERO, Vec3::X, Vec3::Y],
        triangles: vec![[0, 1, 2]],
        uvs: None,
    };
    for _ in 0..20_000 {
        pile.append(&tri);
    }
    let bvh = Bvh::build(&pile);
    assert_well_formed(&bvh, &pile, "pile");
    assert!(bvh
        .intersect(Vec3::new(0.2, 0.2, 1.0), Vec3::NEG_Z, 0.0, 2.0)
        .is_some());

    // Geometric progression along x: lopsided SAH splits, the depth cap must hold.
    let mut skewed = Mesh::default();
    for i in 0..3_000 {
        let x = 1.01f32.powi(i);
        let s = 0.3 * x;
        skewed.append(&Mesh {
            positions: vec![
                Vec3::new(x, 0.0, 0.0),
                Vec3::new(x + s, 0.0, 0.0),
                Vec3::new(x, s, 0.0),
            ],
            triangles: vec![[0, 1, 2]],
            uvs: None,
        });
    }
    let bvh = Bvh::build(&skewed);
    assert_well_formed(&bvh, &skewed, "skewed");
}

/// 1.3 M (sphere) and 1.0 M (plane) triangles: build time and depth. Run with
/// `cargo test --release --test mesh_bvh -- --ignored --nocapture`.
#[test]
#[ignore = "large: about a second per build in release"]
fn bvh_million_triangles() {
    for (name, mesh) in [
        ("sphere s=8", Mesh::sphere(50.0, 8)),
        ("grid 708x707", Mesh::grid(100.0, 100.0, 708, 707)),
    ] {
        let t0 = Instant::now();
        let bvh = Bvh::build(&mesh);
        let dt = t0.elapsed().as_secs_f64();
        println!(
            "{name}: {} triangles, build {dt:.2} s, {} nodes, depth {}",
            mesh.triangles.len(),
            bvh.nodes.len(),
            bvh.depth()
        );
        assert_well_formed(&bvh, &mesh, name);
        let mut rng = Rng(9);
        let (lo, hi) = mesh.bounds();
        for _ in 0..200 {
            let o = rng.in_box(lo * 1.5 - 1.0, hi * 1.5 + 1.0);
            let d = rng.in_box(lo, hi) - o;
            check_ray(&bvh, &mesh, o, d, 0.0, f32::INFINITY, name);
        }
    }
}
