//! Sensor planning: the plan_visibility kernel against its CPU twin (exact: it is a mask),
//! every accepted view checked against its constraints by independent code, bad input, and
//! the inspection loop (planned coverage against decoded coverage; merged error-map bias).

mod common;

use gcls::bvh::Bvh;
use gcls::mesh::{CarPanelSpec, Mesh};
use gcls::plan::{self, fail, PlanConfig, VisParams};
use glam::{DVec3, Mat4, Vec3};

/// The car panel at 2,000-odd triangles (cells of 10 × 10 mm), with its holes and pocket.
fn small_panel() -> Mesh {
    let spec = CarPanelSpec {
        cells: [40, 25],
        ..CarPanelSpec::default()
    };
    Mesh::car_panel(&spec)
}

/// A cheap sensor: the paper's field with a 320×240 camera.
fn small_config() -> PlanConfig {
    PlanConfig::paper_scaled(320, 240)
}

#[test]
fn gpu_visibility_equals_cpu_twin() {
    let mesh = small_panel();
    let cfg = small_config();
    let rig = gcls::rig::Rig::new(&cfg.rig).unwrap();
    let facets = plan::facets_of(&mesh, "part").unwrap();
    let bvh = Bvh::build(&mesh);
    let t = cfg.constraints.thresholds().unwrap();
    // Views from straight above, tilted, rolled and off to the side: every constraint fails
    // somewhere and holds somewhere.
    let mut views = Vec::new();
    for (i, (c, n)) in [
        (Vec3::new(0.0, 0.0, -10.0), Vec3::Z),
        (Vec3::new(100.0, 0.0, -20.0), Vec3::new(0.5, 0.0, 1.0)),
        (Vec3::new(-80.0, 120.0, -30.0), Vec3::new(0.0, 1.0, 0.2)),
        (Vec3::new(80.0, -30.0, -10.0), Vec3::new(-0.3, 0.4, 1.0)),
        (Vec3::new(0.0, 0.0, 50.0), Vec3::new(0.1, 0.0, 1.0)),
    ]
    .into_iter()
    .enumerate()
    {
        let m = plan::candidate_pose(c, n.normalize(), 45.0, 30.0 * i as f32);
        views.push(plan::view_devices(&rig, &m));
    }
    let jobs: Vec<[u32; 2]> = (0..facets.len() as u32)
        .flat_map(|f| (0..views.len() as u32).map(move |v| [f, v]))
        .collect();
    let params = VisParams::new(&t, 0);
    let cpu = gcls::plan::cpu::plan_visibility(&bvh, &facets, &views, &jobs, &params);
    let mut seen = 0u32;
    for &m in &cpu {
        seen |= m;
    }
    assert!(cpu.iter().any(|&m| m == 0), "no facet passes any view");
    for (b, name) in fail::NAMES {
        if b == fail::PROJECTOR_BACKFACING {
            continue; // the projector sees what the camera sees here
        }
        assert!(
            seen & b != 0,
            "no job fails '{name}': the test views do not exercise it"
        );
    }
    let Some(ctx) = common::gpu() else { return };
    let mesh_gpu = gcls::plan::gpu::GpuPlanMesh::upload(ctx, &bvh, &facets).unwrap();
    let gpu = gcls::plan::gpu::plan_visibility(ctx, &mesh_gpu, &views, &jobs, &params).unwrap();
    // Tolerance: none. The mask is integer; the twins do the same f32 operations in order.
    let diff: Vec<usize> = (0..jobs.len()).filter(|&k| cpu[k] != gpu[k]).collect();
    assert!(
        diff.is_empty(),
        "{} of {} jobs differ; first: job {:?} cpu {:#b} gpu {:#b}",
        diff.len(),
        jobs.len(),
        jobs[diff[0]],
        cpu[diff[0]],
        gpu[diff[0]]
    );
}

/// Independent check of one facet in one view: the rig's own projection, BVH closest hits
/// from the camera and projector centres, and the constraint formulas in f64.
fn check_facet(
    mesh: &Mesh,
    bvh: &Bvh,
    tri: usize,
    rig: &gcls::rig::Rig,
    c: &gcls::plan::Constraints,
) -> Result<(), String> {
    let [a, b, cc] = mesh.triangles[tri].map(|k| mesh.positions[k as usize]);
    let p = (a + b + cc) / 3.0;
    let n = (b - a).cross(cc - a).normalize().as_dvec3();
    for (name, dev, is_cam) in [
        ("camera", &rig.camera, true),
        ("projector", &rig.projector, false),
    ] {
        let o = dev.frame.origin;
        let px = dev.project(p).ok_or_else(|| format!("behind the {name}"))?;
        let m = c.frame_margin_px;
        if px.x < m || px.y < m || px.x > dev.width as f32 - m || px.y > dev.height as f32 - m {
            return Err(format!("outside the {name} frame at {px}"));
        }
        // The closest hit from the device centre towards the facet is the facet itself.
        let dir = (p - o).normalize();
        let dist = (p - o).length();
        if let Some(h) = bvh.intersect(o, dir, 0.0, dist - 0.01) {
            return Err(format!(
                "{name} ray hits triangle {} at {} mm before the facet at {dist} mm",
                h.triangle, h.t
            ));
        }
        let v = (o - p).as_dvec3();
        let cos = n.dot(v) / v.length();
        let inc = cos.acos().to_degrees();
        if inc > c.max_incidence_deg as f64 + 1e-3 {
            return Err(format!("{name} incidence {inc:.2}°"));
        }
        let f = dev.focal_px.min_element() as f64;
        if is_cam {
            let fp = v.length() / (f * cos);
            if fp > c.max_footprint_mm as f64 * (1.0 + 1e-5) {
                return Err(format!("footprint {fp} mm"));
            }
            let depth = (p - o).dot(dev.frame.z) as f64;
            if depth < c.focus_near_mm as f64 - 1e-3 || depth > c.focus_far_mm as f64 + 1e-3 {
                return Err(format!("depth {depth} mm"));
            }
        } else {
            let density = f * f * cos / v.length_squared();
            if density < c.min_density_per_mm2 as f64 * (1.0 - 1e-5) {
                return Err(format!("density {density} px/mm²"));
            }
        }
    }
    Ok(())
}

#[test]
fn every_accepted_view_meets_its_constraints() {
    let mesh = small_panel();
    let cfg = small_config();
    let (p, ctx) = plan::plan_mesh(&mesh, "panel", &cfg, None).unwrap();
    assert!(p.views.len() >= 2, "{} views", p.views.len());
    assert!(
        p.coverage.area_fraction > 0.9,
        "coverage {}",
        p.coverage.area_fraction
    );
    let mut checked = 0;
    for (k, v) in p.views.iter().enumerate() {
        let m = Mat4::from_cols_array_2d(&v.sensor_to_part);
        let rig = plan::posed_rig(&ctx.rig, &m);
        for &f in &v.facets {
            if let Err(e) = check_facet(&mesh, &ctx.bvh, f as usize, &rig, &cfg.constraints) {
                panic!("view {k}, facet {f}: {e}");
            }
            checked += 1;
        }
        let mg = &v.margins;
        for (name, x) in [
            ("camera frame", mg.camera_frame_px),
            ("projector frame", mg.projector_frame_px),
            ("resolution", mg.resolution_mm),
            ("density", mg.density_per_mm2),
            ("focus", mg.focus_mm),
            ("incidence", mg.incidence_deg),
        ] {
            assert!(x >= -1e-3, "view {k}: {name} margin {x}");
        }
    }
    assert_eq!(checked, p.coverage.covered_facets);
    // The naive grid looks straight down: it misses the flanges (vertical) entirely.
    assert!(p.naive.coverage.area_fraction < p.coverage.area_fraction);
    // The GPU plan is the same plan.
    if let Some(g) = common::gpu() {
        let (pg, _) = plan::plan_mesh(&mesh, "panel", &cfg, Some(g)).unwrap();
        assert_eq!(pg.views.len(), p.views.len());
        for (a, b) in pg.views.iter().zip(&p.views) {
            assert_eq!(a.facets, b.facets);
        }
    }
}

#[test]
fn bad_input_gets_a_clear_error() {
    let mesh = small_panel();
    let cfg = small_config();
    let msg = |r: gcls::Result<_>| match r {
        Ok(_) => panic!("accepted"),
        Err(e) => e.to_string(),
    };
    // Inverted normals.
    let mut inv = mesh.clone();
    for t in &mut inv.triangles {
        t.swap(1, 2);
    }
    let e = msg(plan::plan_mesh(&inv, "p", &cfg, None).map(|_| ()));
    assert!(e.contains("inward"), "{e}");
    // No normals: every triangle degenerate.
    let mut flat = mesh.clone();
    for p in &mut flat.positions {
        *p = Vec3::new(p.x, 0.0, 0.0);
    }
    let e = msg(plan::plan_mesh(&flat, "p", &cfg, None).map(|_| ()));
    assert!(e.contains("no facet normals"), "{e}");
    // Larger than the workspace.
    let mut c = cfg.clone();
    c.workspace.max_mm[0] = 150.0;
    let e = msg(plan::plan_mesh(&mesh, "p", &c, None).map(|_| ()));
    assert!(e.contains("workspace") && e.contains("by 50.0 mm"), "{e}");
    // Constraints no viewpoint meets, with the shortfall.
    let mut c = cfg.clone();
    c.constraints.max_footprint_mm = 0.1;
    let e = msg(plan::plan_mesh(&mesh, "p", &c, None).map(|_| ()));
    assert!(
        e.contains("max_footprint_mm") && e.contains("too large"),
        "{e}"
    );
    let mut c = cfg.clone();
    c.constraints.max_incidence_deg = 5.0;
    let e = msg(plan::plan_mesh(&mesh, "p", &c, None).map(|_| ()));
    assert!(
        e.contains("max_incidence_deg") && e.contains("short"),
        "{e}"
    );
    let mut c = cfg.clone();
    c.constraints.min_density_per_mm2 = 500.0;
    let e = msg(plan::plan_mesh(&mesh, "p", &c, None).map(|_| ()));
    assert!(
        e.contains("min_density_per_mm2") && e.contains("short"),
        "{e}"
    );
    let mut c = cfg.clone();
    c.constraints.focus_far_mm = 300.0;
    let e = msg(plan::plan_mesh(&mesh, "p", &c, None).map(|_| ()));
    assert!(e.contains("focus_far_mm"), "{e}");
    let _ = DVec3::ZERO;
}

/// A smaller panel for the inspection loop: 200 × 120 mm, one hole, the pocket, flanges.
fn tiny_panel() -> Mesh {
    Mesh::car_panel(&CarPanelSpec {
        size_mm: [200.0, 120.0],
        flange_mm: 15.0,
        pocket_centre_mm: [40.0, 0.0],
        pocket_size_mm: [50.0, 36.0],
        pocket_depth_mm: 6.0,
        pocket_wall_mm: 6.0,
        hole_centres_mm: vec![[-50.0, 0.0]],
        hole_radius_mm: 10.0,
        cells: [50, 30],
        ..CarPanelSpec::default()
    })
}

#[test]
fn inspection_decodes_the_planned_coverage_and_merges_without_bias() {
    let mesh = tiny_panel();
    let cfg = small_config();
    let (p, _) = plan::plan_mesh(&mesh, "tiny panel", &cfg, None).unwrap();
    let opts = gcls::inspect::InspectOptions::default();
    let (r, merged, vertex_error) = gcls::inspect::inspect_mesh(&mesh, &p, &opts, None).unwrap();
    eprintln!("{}", gcls::inspect::report_markdown(&r));
    // Tolerance 5 percentage points: the plan tests each facet's centroid, the scans decode
    // pixels, so facets cut by a frame edge, a hole's rim or a flange's fold count in one and
    // not (fully) in the other; depth edges lose a pixel or two to mixed pixels.
    assert!(
        (r.decoded_area_fraction - r.planned_area_fraction).abs() <= 0.05,
        "planned {:.4}, decoded {:.4}",
        r.planned_area_fraction,
        r.decoded_area_fraction
    );
    // Bias of the merged map within the single-view noise (the smallest per-view std).
    let noise = r
        .views
        .iter()
        .filter(|v| v.points > 100)
        .map(|v| v.errors.std_mm)
        .fold(f64::INFINITY, f64::min);
    assert!(noise.is_finite() && noise > 0.0);
    assert!(
        r.merged.mean_mm.abs() <= noise,
        "merged bias {} mm, single-view noise {} mm",
        r.merged.mean_mm,
        noise
    );
    assert_eq!(merged.len(), r.merged_points);
    assert!(
        merged.iter().any(|m| m.views > 1),
        "no overlap between views"
    );
    assert_eq!(vertex_error.len(), mesh.positions.len());
    let with = vertex_error.iter().filter(|e| e.is_finite()).count();
    assert!(
        with * 10 > mesh.positions.len() * 8,
        "{with} vertices with an error"
    );
}

#[test]
fn icp_removes_a_robot_pose_error() {
    let mesh = tiny_panel();
    let cfg = small_config();
    let (p, _) = plan::plan_mesh(&mesh, "tiny panel", &cfg, None).unwrap();
    let mut opts = gcls::inspect::InspectOptions {
        pose_error_mm: 0.5,
        pose_error_deg: 0.2,
        ..Default::default()
    };
    let (raw, _, _) = gcls::inspect::inspect_mesh(&mesh, &p, &opts, None).unwrap();
    opts.icp = true;
    let (fixed, _, _) = gcls::inspect::inspect_mesh(&mesh, &p, &opts, None).unwrap();
    eprintln!("{}", gcls::inspect::report_markdown(&fixed));
    for v in &fixed.views {
        let res = v.icp_residual_pose_mm.unwrap();
        assert!(
            // Tolerance 0.3 of the pose error: point to plane leaves slides along the gently
            // curved dome (radii 800 / 1200 mm) weakly constrained; they move the points along
            // the surface, so the error map (checked below) does not see them.
            res < 0.3 * v.pose_error_mm.max(0.1),
            "view {}: pose error {} mm left {} mm after ICP",
            v.view,
            v.pose_error_mm,
            res
        );
    }
    assert!(
        fixed.merged.rms_mm < 0.5 * raw.merged.rms_mm,
        "ICP: RMS {} mm, without {} mm",
        fixed.merged.rms_mm,
        raw.merged.rms_mm
    );
}
