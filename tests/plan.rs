//! Sensor planning: the plan kernel against its CPU twin (exact: it is a mask),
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
    assert!(cpu.contains(&0), "no facet passes any view");
    for (b, name) in fail::NAMES {
        if b == fail::PROJECTOR_BACKFACING {
            continue; // the projector sees what the camera sees here
        }
        if b == fail::ERROR {
            continue; // set by the host's error model after the kernel, never by the kernel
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

/// The plan config with the error model reporting only (no bound), or bounded by `max_mm`.
fn with_error(mut cfg: PlanConfig, max_mm: Option<f64>) -> PlanConfig {
    cfg.constraints.predicted_error = Some(plan::PredictedError {
        max_mm,
        ..Default::default()
    });
    cfg
}

/// P(|e_q + e_d| ≤ a) of a facet's segment recomputed independently of the planner: the end
/// points from the mesh triangle and the posed rig's camera frame (f64), the quantization law of
/// eq. 4 and the correlated displacement σ from the error model's own types, and the
/// convolution by Simpson's rule on 2,000 intervals (the planner uses a second-order expansion).
fn recomputed_probability(
    mesh: &Mesh,
    tri: usize,
    cam: &gcls::rig::Pinhole,
    pe: &plan::PredictedError,
    a_mm: f64,
) -> f64 {
    use gcls::errormodel::displacement::SegmentDisplacement;
    use gcls::errormodel::params::CameraModel;
    use gcls::errormodel::quantization::Quantization2d;
    use gcls::errormodel::stats::normal_cdf;
    let [a, b, c] = mesh.triangles[tri].map(|k| mesh.positions[k as usize].as_dvec3());
    let p = (a + b + c) / 3.0;
    let n = (b - a).cross(c - a).normalize();
    let f = cam.frame;
    let (o, ax, ay, az) = (
        f.origin.as_dvec3(),
        f.x.as_dvec3(),
        f.y.as_dvec3(),
        f.z.as_dvec3(),
    );
    let v = o - p;
    let t = v - n * n.dot(v);
    let dir = if t.length() > 1e-6 * v.length() {
        t.normalize()
    } else {
        (ax - n * n.dot(ax)).normalize()
    };
    let local = |q: DVec3| [(q - o).dot(ax), (q - o).dot(ay), (q - o).dot(az)];
    let h = 0.5 * pe.segment_mm;
    let (p1, p2) = (local(p - dir * h), local(p + dir * h));
    let (fx, fy) = (cam.focal_px.x as f64, cam.focal_px.y as f64);
    let model = CameraModel {
        focal_mm: fx,
        pixel_mm: [1.0, fx / fy],
        size_px: [cam.width, cam.height],
    };
    let seg = SegmentDisplacement::new(&model, &pe.pose, p1, p2);
    let q = Quantization2d::new(seg.gamma_rad, 1.0, fx / fy).unwrap();
    let s = seg.correlated_sigma();
    // The bound on the image plane: a_mm · L / L_w.
    let a = a_mm * seg.image_length_mm / pe.segment_mm;
    let hr = q.half_range();
    let steps = 2000;
    let dx = 2.0 * hr / steps as f64;
    let g = |x: f64| {
        let w = if s > 0.0 {
            normal_cdf((a - x) / s) - normal_cdf((-a - x) / s)
        } else if x.abs() <= a {
            1.0
        } else {
            0.0
        };
        q.pdf(x) * w
    };
    let mut acc = g(-hr) + g(hr);
    for k in 1..steps {
        acc += if k % 2 == 1 { 4.0 } else { 2.0 } * g(-hr + k as f64 * dx);
    }
    acc * dx / 3.0
}

#[test]
fn a_tight_error_bound_adds_views_and_holds_on_every_covered_facet() {
    let mesh = small_panel();
    let (loose, _) =
        plan::plan_mesh(&mesh, "panel", &with_error(small_config(), None), None).unwrap();
    let stats = loose
        .predicted_error
        .clone()
        .expect("reported without a bound");
    let naive = loose.naive.predicted_error.clone().expect("naive reported");
    assert!(stats.facets == loose.coverage.covered_facets && naive.facets > 0);
    assert!(stats.mean_mm > 0.0 && stats.mean_mm <= stats.p95_mm && stats.p95_mm <= stats.max_mm);
    // Every reported error is the facet's in its view, and no bound means no margin.
    for v in &loose.views {
        let e = v.predicted_error_mm.as_ref().unwrap();
        assert_eq!(e.len(), v.facets.len());
        assert!(v.margins.predicted_error_mm.is_none());
    }
    // A bound at the loose plan's mean: half the area needs a closer or straighter view.
    let bound = stats.mean_mm;
    let cfg = with_error(small_config(), Some(bound));
    let (tight, ctx) = plan::plan_mesh(&mesh, "panel", &cfg, None).unwrap();
    eprintln!("{loose}\n{tight}");
    assert!(
        tight.views.len() > loose.views.len()
            || tight.coverage.area_fraction < loose.coverage.area_fraction,
        "bound {bound} mm: {} views, {:.4} covered; without: {} views, {:.4}",
        tight.views.len(),
        tight.coverage.area_fraction,
        loose.views.len(),
        loose.coverage.area_fraction
    );
    let pe = cfg.constraints.predicted_error.as_ref().unwrap();
    let mut checked = 0;
    for (k, v) in tight.views.iter().enumerate() {
        let m = Mat4::from_cols_array_2d(&v.sensor_to_part);
        let rig = plan::posed_rig(&ctx.rig, &m);
        let errors = v.predicted_error_mm.as_ref().unwrap();
        // Tolerance 1e-6 mm: the errors are written as f32.
        assert!(v.margins.predicted_error_mm.unwrap() >= -1e-6);
        for (&f, &e) in v.facets.iter().zip(errors) {
            assert!(
                e as f64 <= bound + 1e-6,
                "view {k}, facet {f}: {e} mm > {bound} mm"
            );
            let p = recomputed_probability(&mesh, f as usize, &rig.camera, pe, bound);
            // Tolerance 1e-4: the planner's second-order expansion in σ_d/h (error of order
            // (σ_d/h)⁴) and the f32 facet and pose against this f64 recomputation.
            assert!(
                p >= pe.confidence - 1e-4,
                "view {k}, facet {f}: P(|e| ≤ {bound} mm) = {p} < {}",
                pe.confidence
            );
            checked += 1;
        }
    }
    assert_eq!(checked, tight.coverage.covered_facets);
    assert!(tight.predicted_error.as_ref().unwrap().max_mm <= bound + 1e-9);
    // Where the search may not split far enough (max_depth 2), what the bound leaves
    // uncovered is reported under `error`, some of it failing nothing else.
    let mut shallow = cfg.clone();
    shallow.search.max_depth = 2;
    let (p, _) = plan::plan_mesh(&mesh, "panel", &shallow, None).unwrap();
    let by_error = p
        .coverage
        .uncovered_area_by_reason_mm2
        .iter()
        .find(|(n, _)| n.starts_with("error"));
    assert!(
        by_error.is_some_and(|(_, a)| *a > 0.0),
        "{:?}",
        p.coverage.uncovered_area_by_reason_mm2
    );
    assert!(p.coverage.uncovered_masks.contains(&fail::ERROR));
}

#[test]
fn the_error_model_unset_leaves_the_plan_unchanged() {
    let mesh = small_panel();
    let (plain, _) = plan::plan_mesh(&mesh, "panel", &small_config(), None).unwrap();
    let text = serde_json::to_string_pretty(&plain).unwrap();
    assert!(
        !text.contains("predicted_error") && !text.contains("error_s"),
        "new fields in a plan without the error model"
    );
    // Reported without a bound, or with a bound every facet meets: the same plan, byte for
    // byte once the new fields and the timings are taken out.
    let strip = |mut p: plan::Plan| {
        p.timings = Default::default();
        p.config.constraints.predicted_error = None;
        p.predicted_error = None;
        p.naive.predicted_error = None;
        for v in &mut p.views {
            v.predicted_error_mm = None;
            v.margins.predicted_error_mm = None;
        }
        serde_json::to_string_pretty(&p).unwrap()
    };
    let base = strip(plain);
    for max in [None, Some(1e3)] {
        let (p, _) =
            plan::plan_mesh(&mesh, "panel", &with_error(small_config(), max), None).unwrap();
        assert!(p.predicted_error.is_some() && p.timings.error_s.is_some());
        assert_eq!(
            max.is_some(),
            p.views[0].margins.predicted_error_mm.is_some()
        );
        assert!(strip(p) == base, "the plan changed with max_mm = {max:?}");
    }
}

#[test]
fn an_error_bound_no_view_meets_names_the_constraint_and_the_shortfall() {
    let mesh = small_panel();
    let e = match plan::plan_mesh(&mesh, "p", &with_error(small_config(), Some(1e-6)), None) {
        Ok(_) => panic!("a 1 nm bound accepted"),
        Err(e) => e.to_string(),
    };
    assert!(
        e.contains("constraints.predicted_error.max_mm") && e.contains("mm too large"),
        "{e}"
    );
    let mut cfg = with_error(small_config(), Some(0.5));
    cfg.constraints.predicted_error.as_mut().unwrap().confidence = 1.5;
    let e = plan::plan_mesh(&mesh, "p", &cfg, None)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("constraints.predicted_error.confidence"), "{e}");
    let mut cfg = with_error(small_config(), Some(0.5));
    cfg.constraints
        .predicted_error
        .as_mut()
        .unwrap()
        .pose
        .rotation_rad[1] = -1.0;
    let e = plan::plan_mesh(&mesh, "p", &cfg, None)
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("constraints.predicted_error.pose.rotation_rad[1]"),
        "{e}"
    );
}

#[test]
fn the_plan_config_reader_refuses_what_is_not_a_config_file() {
    let dir = common::tempdir();
    let load = |p: &std::path::Path| match PlanConfig::load(p) {
        Ok(_) => panic!("{} accepted", p.display()),
        Err(e) => e.to_string(),
    };
    // A directory.
    let e = load(dir.path());
    assert!(
        e.contains(&dir.path().display().to_string()) && e.contains("directory"),
        "{e}"
    );
    // A FIFO: refused before it is opened (opening one would block).
    let fifo = dir.path().join("fifo.toml");
    let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
    // SAFETY: mkfifo reads the NUL-terminated path and creates the node.
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
    let e = load(&fifo);
    assert!(e.contains("fifo.toml") && e.contains("FIFO"), "{e}");
    // A huge file (sparse: no disk used).
    let huge = dir.path().join("huge.toml");
    std::fs::File::create(&huge)
        .unwrap()
        .set_len(gcls::limits::MAX_CONFIG_BYTES + 1)
        .unwrap();
    let e = load(&huge);
    assert!(e.contains("huge.toml") && e.contains("more than"), "{e}");
    // Not UTF-8.
    let bin = dir.path().join("bin.toml");
    std::fs::write(&bin, b"[constraints]\n\xff\xfe").unwrap();
    let e = load(&bin);
    assert!(e.contains("bin.toml") && e.contains("UTF-8"), "{e}");
    // A good one, with the error model.
    let good = dir.path().join("good.toml");
    std::fs::write(
        &good,
        "[constraints.predicted_error]\nmax_mm = 0.2\nconfidence = 0.9\n",
    )
    .unwrap();
    let c = PlanConfig::load(&good).unwrap();
    let pe = c.constraints.predicted_error.unwrap();
    assert_eq!(
        (pe.max_mm, pe.confidence, pe.segment_mm),
        (Some(0.2), 0.9, 20.0)
    );
}
