//! Every WGSL kernel parses and validates with naga, its workgroup size matches the Rust
//! constant, its imports resolve (and a bad one fails with the file and line), every struct it
//! shares with Rust has the Rust struct's size and member offsets, and every mask, reason and
//! kind constant it writes has the value of its Rust twin.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use gcls::shaders::{preprocess, Kernel, WgslStruct, ALL};

fn module(kernel: &Kernel) -> (naga::Module, naga::valid::ModuleInfo) {
    let module = naga::front::wgsl::parse_str(kernel.source)
        .unwrap_or_else(|e| panic!("{}: {}", kernel.name, e.emit_to_string(kernel.source)));
    let info = naga::valid::Validator::new(
        naga::valid::ValidationFlags::all(),
        naga::valid::Capabilities::all(),
    )
    .validate(&module)
    .unwrap_or_else(|e| panic!("{}: {}", kernel.name, e.emit_to_string(kernel.source)));
    (module, info)
}

/// Struct `name` of a module as naga lays it out: its size and its members' names and
/// offsets (bytes).
fn wgsl_struct(module: &naga::Module, name: &str) -> Option<(u32, Vec<(String, u32)>)> {
    let mut layouter = naga::proc::Layouter::default();
    layouter.update(module.to_ctx()).unwrap();
    let (handle, ty) = module
        .types
        .iter()
        .find(|(_, t)| t.name.as_deref() == Some(name))?;
    let naga::TypeInner::Struct { members, .. } = &ty.inner else {
        return None;
    };
    let members = members
        .iter()
        .map(|m| (m.name.clone().unwrap_or_default(), m.offset))
        .collect();
    Some((layouter[handle].size, members))
}

#[test]
fn every_shader_validates_with_naga() {
    for kernel in ALL {
        let (module, _) = module(kernel);
        let entry = module
            .entry_points
            .iter()
            .find(|e| e.name == "main")
            .unwrap_or_else(|| panic!("{}: no main", kernel.name));
        assert_eq!(
            entry.workgroup_size[0], kernel.workgroup_size,
            "{}: workgroup size",
            kernel.name
        );
    }
}

#[test]
fn every_shader_file_is_registered() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("shaders");
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            continue; // shaders/shared/: what kernels import, not kernels
        }
        let stem = path.file_stem().unwrap().to_str().unwrap().to_string();
        assert!(
            ALL.iter().any(|k| k.name == stem),
            "shaders/{stem}.wgsl is not in gcls::shaders::ALL"
        );
        // The twin is the file under src/ whose first line names the shader.
        let opening = format!("CPU twin of shaders/{stem}.wgsl");
        assert!(
            rust_files(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("src"))
                .iter()
                .any(|f| std::fs::read_to_string(f)
                    .unwrap()
                    .lines()
                    .next()
                    .is_some_and(|l| l.contains(&opening))),
            "shaders/{stem}.wgsl has no CPU twin (a file under src/ whose first line says \"{opening}\")"
        );
    }
}

fn rust_files(dir: &std::path::Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            out.extend(rust_files(&path));
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
    out
}

/// The `const` declarations of a kernel with an integer value, by name, as naga reads them.
fn wgsl_constants(kernel: &Kernel) -> BTreeMap<String, i64> {
    let (m, _) = module(kernel);
    m.constants
        .iter()
        .filter_map(|(_, c)| {
            let value = match m.global_expressions[c.init] {
                naga::Expression::Literal(naga::Literal::U32(v)) => i64::from(v),
                naga::Expression::Literal(naga::Literal::I32(v)) => i64::from(v),
                naga::Expression::Literal(naga::Literal::AbstractInt(v)) => v,
                _ => return None,
            };
            Some((c.name.clone()?, value))
        })
        .collect()
}

/// Compares the named constants of `kernel` with their Rust twins, adding a line per mismatch.
fn compare_constants(kernel: &Kernel, twins: &[(&str, u32)], problems: &mut Vec<String>) {
    let wgsl = wgsl_constants(kernel);
    for &(name, rust) in twins {
        match wgsl.get(name) {
            Some(&v) if v == i64::from(rust) => {}
            Some(&v) => problems.push(format!(
                "kernel {}: const {name} = {v} in WGSL, {rust} in Rust",
                kernel.name
            )),
            None => problems.push(format!("kernel {}: no const {name}", kernel.name)),
        }
    }
}

/// Every mask, reason and kind constant a kernel writes or reads has its Rust twin's value.
#[test]
fn mask_and_reason_constants_match_their_rust_twins() {
    use gcls::shaders::*;
    let mut problems = Vec::new();
    // decode: the mask reasons, by the kernel names of MaskReason, and the stripe flags.
    use gcls::decode::MaskReason;
    let decode: Vec<(&str, u32)> = MaskReason::ALL
        .iter()
        .map(|r| (r.kernel_name(), r.code()))
        .chain([
            ("NO_STRIPE", gcls::decode::params::NO_STRIPE),
            ("UNSETTLED_STRIPE", gcls::decode::params::UNSETTLED_STRIPE),
            (
                "PIXELS_PER_INVOCATION",
                gcls::shaders::DECODE_PIXELS_PER_INVOCATION,
            ),
        ])
        .collect();
    compare_constants(&DECODE, &decode, &mut problems);
    compare_constants(&DECODE_16, &decode, &mut problems);
    // Codes are 0.. in order, as masks and summary counts index by them.
    for (i, (code, name)) in gcls::decode::MASK_REASONS.iter().enumerate() {
        assert_eq!(*code as usize, i, "{name}");
        assert_eq!(*name, MaskReason::ALL[i].name());
    }
    {
        use gcls::pattern::params::{KIND_BLACK, KIND_GRAY, KIND_LINE, KIND_WHITE};
        let kinds = [
            ("KIND_WHITE", KIND_WHITE),
            ("KIND_BLACK", KIND_BLACK),
            ("KIND_GRAY", KIND_GRAY),
            ("KIND_LINE", KIND_LINE),
        ];
        compare_constants(&PATTERN, &kinds, &mut problems);
    }
    {
        use gcls::calibrate::cpu as c;
        let reasons = [
            ("VALID", c::VALID),
            ("REF_INVALID", c::REF_INVALID),
            ("TOO_FEW_PLANES", c::TOO_FEW_PLANES),
            ("SINGULAR", c::SINGULAR),
            ("NON_FINITE", c::NON_FINITE),
            ("XYZ_TOO_FEW", c::XYZ_TOO_FEW),
            ("TEX_WIDTH", gcls::gpu::TEX_WIDTH),
            ("TEX_SHIFT", gcls::gpu::TEX_WIDTH.trailing_zeros()),
        ];
        compare_constants(&CALIBRATE, &reasons, &mut problems);
        // The tables the outputs name the codes by.
        let cal = gcls::calibrate::CAL_REASONS;
        for (code, wgsl) in [
            c::VALID,
            c::REF_INVALID,
            c::TOO_FEW_PLANES,
            c::SINGULAR,
            c::NON_FINITE,
        ]
        .into_iter()
        .zip([
            "valid",
            "reference_invalid",
            "too_few_planes",
            "singular",
            "non_finite",
        ]) {
            assert!(
                cal.contains(&(code as u8, wgsl)),
                "CAL_REASONS lacks ({code}, {wgsl})"
            );
        }
        assert!(gcls::calibrate::XYZ_REASONS.contains(&(c::XYZ_TOO_FEW as u8, "too_few_planes")));
    }
    {
        use gcls::measure::cpu as m;
        let reasons = [
            ("VALID", m::VALID),
            ("DECODE_INVALID", m::DECODE_INVALID),
            ("CALIB_INVALID", m::CALIB_INVALID),
            ("NON_FINITE", m::NON_FINITE),
            ("TEX_WIDTH", gcls::gpu::TEX_WIDTH),
            ("TEX_SHIFT", gcls::gpu::TEX_WIDTH.trailing_zeros()),
        ];
        compare_constants(&MEASURE, &reasons, &mut problems);
        let table = gcls::measure::MEASURE_REASONS;
        for (code, name) in [m::VALID, m::DECODE_INVALID, m::CALIB_INVALID, m::NON_FINITE]
            .into_iter()
            .zip([
                "valid",
                "decode_invalid",
                "calibration_invalid",
                "non_finite",
            ])
        {
            assert!(
                table.contains(&(code as u8, name)),
                "MEASURE_REASONS lacks ({code}, {name})"
            );
        }
    }
    {
        use gcls::synth::params::{MASK_HIT, MASK_IN_FRAME, MASK_IN_FRONT, MASK_VISIBLE};
        let masks = [
            ("MASK_HIT", MASK_HIT),
            ("MASK_VISIBLE", MASK_VISIBLE),
            ("MASK_IN_FRAME", MASK_IN_FRAME),
            ("MASK_IN_FRONT", MASK_IN_FRONT),
        ];
        compare_constants(&RAYCAST, &masks, &mut problems);
        compare_constants(&SUBSURFACE, &masks[..1], &mut problems);
        compare_constants(&INTERREFLECT, &masks[..1], &mut problems);
    }
    {
        use gcls::plan::params::fail as f;
        let fails = [
            ("FAIL_CAMERA_BACKFACING", f::CAMERA_BACKFACING),
            ("FAIL_PROJECTOR_BACKFACING", f::PROJECTOR_BACKFACING),
            ("FAIL_CAMERA_OCCLUDED", f::CAMERA_OCCLUDED),
            ("FAIL_PROJECTOR_OCCLUDED", f::PROJECTOR_OCCLUDED),
            ("FAIL_CAMERA_FOV", f::CAMERA_FOV),
            ("FAIL_PROJECTOR_FOV", f::PROJECTOR_FOV),
            ("FAIL_RESOLUTION", f::RESOLUTION),
            ("FAIL_DENSITY", f::DENSITY),
            ("FAIL_FOCUS", f::FOCUS),
            ("FAIL_INCIDENCE", f::INCIDENCE),
        ];
        compare_constants(&PLAN, &fails, &mut problems);
    }
    for k in [RAYCAST, INTERREFLECT, PLAN] {
        compare_constants(
            &k,
            &[
                ("TEX_MASK", gcls::gpu::TEX_WIDTH - 1),
                ("TEX_SHIFT", gcls::gpu::TEX_WIDTH.trailing_zeros()),
            ],
            &mut problems,
        );
    }
    assert!(problems.is_empty(), "{}", problems.join("\n"));
}

/// The structs of a module that a binding holds (a uniform or storage buffer's type, its
/// arrays' elements and their members, recursively), by name.
fn bound_structs(m: &naga::Module) -> BTreeSet<String> {
    fn walk(m: &naga::Module, ty: naga::Handle<naga::Type>, out: &mut BTreeSet<String>) {
        match &m.types[ty].inner {
            naga::TypeInner::Struct { members, .. } => {
                if let Some(name) = &m.types[ty].name {
                    out.insert(name.clone());
                }
                for member in members {
                    walk(m, member.ty, out);
                }
            }
            naga::TypeInner::Array { base, .. } | naga::TypeInner::BindingArray { base, .. } => {
                walk(m, *base, out)
            }
            _ => {}
        }
    }
    let mut out = BTreeSet::new();
    for (_, g) in m.global_variables.iter() {
        if matches!(
            g.space,
            naga::AddressSpace::Uniform | naga::AddressSpace::Storage { .. }
        ) {
            walk(m, g.ty, &mut out);
        }
    }
    out
}

/// The layout checks: every Rust struct shared with WGSL, against each kernel that declares it.
struct Layouts {
    /// (kernel, WGSL struct) pairs checked.
    covered: BTreeSet<(&'static str, String)>,
    /// Rust structs checked (the last segment of the type name).
    rust: BTreeSet<String>,
    offsets: usize,
    problems: Vec<String>,
}

impl Layouts {
    fn check<T: WgslStruct>(&mut self, kernels: &[Kernel]) {
        let rust = std::any::type_name::<T>();
        let short = rust.rsplit("::").next().unwrap().to_string();
        self.rust.insert(short);
        for kernel in kernels {
            let (m, _) = module(kernel);
            let what = format!("kernel {}: struct {} ({rust})", kernel.name, T::WGSL);
            let Some((size, members)) = wgsl_struct(&m, T::WGSL) else {
                self.problems.push(format!("{what}: not in the WGSL"));
                continue;
            };
            self.covered.insert((kernel.name, T::WGSL.to_string()));
            if size as usize != T::SIZE {
                self.problems
                    .push(format!("{what}: {size} bytes in WGSL, {} in Rust", T::SIZE));
            }
            // Padding members (`_pad…`) hold no data and may be split differently.
            for (member, offset) in members.iter().filter(|(n, _)| !n.starts_with('_')) {
                match T::FIELDS.iter().find(|f| f.1 == member) {
                    None => self
                        .problems
                        .push(format!("{what}: member {member} has no Rust field")),
                    Some(&(field, _, rust_offset)) => {
                        self.offsets += 1;
                        if rust_offset != *offset as usize {
                            self.problems.push(format!(
                                "{what}: member {member} at offset {offset} in WGSL, \
                                 field {field} at {rust_offset} in Rust"
                            ));
                        }
                    }
                }
            }
            for &(field, member, rust_offset) in T::FIELDS.iter().filter(|f| !f.0.starts_with('_'))
            {
                // `"lo.w"`: component w of member lo (4-byte components).
                let (base, component) = match member.split_once('.') {
                    Some((b, c)) => (b, "xyzw".find(c).map(|i| 4 * i as u32)),
                    None => (member, Some(0)),
                };
                match (members.iter().find(|(n, _)| n == base), component) {
                    (Some((_, offset)), Some(c)) => {
                        if member.contains('.') {
                            self.offsets += 1;
                            if (offset + c) as usize != rust_offset {
                                self.problems.push(format!(
                                    "{what}: {member} at offset {} in WGSL, field {field} at \
                                     {rust_offset} in Rust",
                                    offset + c
                                ));
                            }
                        }
                    }
                    _ => self
                        .problems
                        .push(format!("{what}: field {field} has no WGSL member {member}")),
                }
            }
        }
    }
}

/// Structs declared `#[repr(C)]` under src/, by name (scanned from the text).
fn repr_c_structs() -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    for f in rust_files(&Path::new(env!("CARGO_MANIFEST_DIR")).join("src")) {
        let text = std::fs::read_to_string(&f).unwrap();
        let mut pending = false;
        for line in text.lines().map(str::trim) {
            if line.starts_with("#[repr(C") {
                pending = true;
            } else if pending && !line.starts_with("#[") && !line.starts_with("///") {
                let name = line
                    .strip_prefix("pub ")
                    .unwrap_or(line)
                    .strip_prefix("struct ")
                    .map(|r| {
                        r.split(|c: char| !c.is_alphanumeric() && c != '_')
                            .next()
                            .unwrap()
                    });
                if let Some(name) = name {
                    out.insert(name.to_string());
                }
                pending = false;
            }
        }
    }
    out
}

/// Every struct a kernel binds, and every `#[repr(C)]` struct of the crate, is checked: the
/// WGSL struct's size and each member's offset (naga's layout) against the Rust struct's
/// (`size_of`, `offset_of!`), by name.
#[test]
fn shared_structs_match_rust_layout() {
    use gcls::shaders::*;
    let mut l = Layouts {
        covered: BTreeSet::new(),
        rust: BTreeSet::new(),
        offsets: 0,
        problems: Vec::new(),
    };
    l.check::<gcls::pattern::params::PatternRenderParams>(&[PATTERN]);
    l.check::<gcls::decode::params::DecodeParams>(&[DECODE, DECODE_16]);
    l.check::<gcls::decode::params::AxisParams>(&[DECODE, DECODE_16]);
    l.check::<gcls::calibrate::params::CalibrateParams>(&[CALIBRATE]);
    l.check::<gcls::measure::params::HeightParams>(&[MEASURE]);
    l.check::<gcls::synth::params::DeviceParams>(&[RAYCAST, INTERREFLECT, PLAN]);
    l.check::<gcls::synth::params::RaycastParams>(&[RAYCAST]);
    l.check::<gcls::synth::params::ShadeParams>(&[SHADE, SENSOR]);
    l.check::<gcls::synth::params::SensorParams>(&[SENSOR]);
    l.check::<gcls::synth::params::SubsurfaceParams>(&[SUBSURFACE]);
    l.check::<gcls::synth::params::InterreflectParams>(&[INTERREFLECT]);
    l.check::<gcls::plan::params::Facet>(&[PLAN]);
    l.check::<gcls::plan::params::ViewDevices>(&[PLAN]);
    l.check::<gcls::plan::params::VisParams>(&[PLAN]);
    // Read from storage textures, a struct two or three texels long.
    l.check::<gcls::bvh::BvhNode>(&[RAYCAST, INTERREFLECT, PLAN]);
    l.check::<gcls::bvh::BvhTriangle>(&[RAYCAST, INTERREFLECT, PLAN]);
    for kernel in ALL {
        let (m, _) = module(kernel);
        for name in bound_structs(&m) {
            if !l.covered.contains(&(kernel.name, name.clone())) {
                l.problems.push(format!(
                    "kernel {}: struct {name} is bound but not checked against a Rust struct",
                    kernel.name
                ));
            }
        }
    }
    // Structs laid out for bytemuck that no kernel reads.
    const CPU_ONLY: &[&str] = &["TrianglePseudoNormals"];
    for name in repr_c_structs() {
        if !l.rust.contains(&name) && !CPU_ONLY.contains(&name.as_str()) {
            l.problems.push(format!(
                "#[repr(C)] struct {name}: not checked against a WGSL struct (or listed CPU-only)"
            ));
        }
    }
    eprintln!(
        "layout: {} Rust structs, {} (kernel, struct) pairs, {} member offsets checked",
        l.rust.len(),
        l.covered.len(),
        l.offsets
    );
    assert!(l.problems.is_empty(), "{}", l.problems.join("\n"));
}

fn shaders_dir() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("shaders")
}

/// The registry's sources are the kernels resolved from the files now (`build.rs` ran on them).
#[test]
fn every_kernel_is_its_file_with_the_imports_resolved() {
    let shared = shaders_dir().join("shared");
    for kernel in ALL {
        let file = shaders_dir().join(format!("{}.wgsl", kernel.name));
        // Each kernel's plain build, or its build with the 16-bit frames (decode).
        let builds = [&[][..], &["frames16"][..]].map(|d| preprocess::resolve(&file, &shared, d));
        let (source, read) = builds
            .iter()
            .flatten()
            .find(|(s, _)| s == kernel.source)
            .unwrap_or_else(|| panic!("{}: not the resolved shaders/{0}.wgsl", kernel.name));
        assert!(
            !source.lines().any(|l| l.trim_start().starts_with('#')),
            "{}: a directive left",
            kernel.name
        );
        let unique: BTreeSet<_> = read.iter().collect();
        assert_eq!(
            unique.len(),
            read.len(),
            "{}: a file read twice",
            kernel.name
        );
    }
    // Two builds of decode: the 8-bit and 16-bit frames.
    assert!(gcls::shaders::DECODE.source.contains("rgba8uint"));
    assert!(gcls::shaders::DECODE_16.source.contains("rgba16uint"));
    assert!(!gcls::shaders::DECODE_16.source.contains("rgba8uint"));
}

/// Writes `files` (name, text) into a fresh folder with a `shared/` beside them.
fn scratch(files: &[(&str, &str)]) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir(dir.path().join("shared")).unwrap();
    for (name, text) in files {
        std::fs::write(dir.path().join(name), text).unwrap();
    }
    dir
}

#[test]
fn a_missing_import_fails_with_the_file_and_line() {
    let dir = scratch(&[("k.wgsl", "// a kernel\n#import bvh_typo\nfn main() {}\n")]);
    let err = preprocess::resolve(&dir.path().join("k.wgsl"), &dir.path().join("shared"), &[])
        .unwrap_err();
    let at = format!("{}:2:", dir.path().join("k.wgsl").display());
    assert!(err.starts_with(&at), "{err}");
    assert!(
        err.contains("#import bvh_typo") && err.contains("bvh_typo.wgsl"),
        "{err}"
    );
    // The same in an imported file names that file.
    let dir = scratch(&[
        ("k.wgsl", "#import a\nfn main() {}\n"),
        ("shared/a.wgsl", "// a\n\n#import gone\nfn a() {}\n"),
    ]);
    let err = preprocess::resolve(&dir.path().join("k.wgsl"), &dir.path().join("shared"), &[])
        .unwrap_err();
    let at = format!("{}:3:", dir.path().join("shared/a.wgsl").display());
    assert!(err.starts_with(&at), "{err}");
}

#[test]
fn imports_resolve_once_each_and_a_cycle_fails() {
    let dir = scratch(&[
        ("k.wgsl", "#import a\n#import b\n#import a\nfn main() {}\n"),
        ("shared/a.wgsl", "fn a() {}\n"),
        ("shared/b.wgsl", "#import a\nfn b() {}\n"),
    ]);
    let (source, read) =
        preprocess::resolve(&dir.path().join("k.wgsl"), &dir.path().join("shared"), &[]).unwrap();
    assert_eq!(source, "fn a() {}\nfn b() {}\nfn main() {}\n");
    assert_eq!(read.len(), 3);
    let dir = scratch(&[
        ("k.wgsl", "#import a\nfn main() {}\n"),
        ("shared/a.wgsl", "#import b\nfn a() {}\n"),
        ("shared/b.wgsl", "// b\n#import a\nfn b() {}\n"),
    ]);
    let err = preprocess::resolve(&dir.path().join("k.wgsl"), &dir.path().join("shared"), &[])
        .unwrap_err();
    let at = format!("{}:2:", dir.path().join("shared/b.wgsl").display());
    assert!(err.starts_with(&at), "{err}");
    assert!(err.contains("import cycle a -> b -> a"), "{err}");
}

#[test]
fn imports_go_at_the_top_and_ifdef_picks_lines() {
    let dir = scratch(&[
        ("k.wgsl", "// k\nfn main() {}\n#import a\n"),
        ("shared/a.wgsl", "fn a() {}\n"),
        (
            "v.wgsl",
            "#ifdef wide\n#import a\n#else\nfn narrow() {}\n#endif\nfn main() {}\n",
        ),
        ("open.wgsl", "#ifndef x\nfn main() {}\n"),
    ]);
    let shared = dir.path().join("shared");
    let err = preprocess::resolve(&dir.path().join("k.wgsl"), &shared, &[]).unwrap_err();
    assert!(
        err.contains("k.wgsl:3:") && err.contains("at the top"),
        "{err}"
    );
    let (wide, _) = preprocess::resolve(&dir.path().join("v.wgsl"), &shared, &["wide"]).unwrap();
    assert_eq!(wide, "fn a() {}\nfn main() {}\n");
    let (narrow, _) = preprocess::resolve(&dir.path().join("v.wgsl"), &shared, &[]).unwrap();
    assert_eq!(narrow, "fn narrow() {}\nfn main() {}\n");
    let err = preprocess::resolve(&dir.path().join("open.wgsl"), &shared, &[]).unwrap_err();
    assert!(
        err.contains("open.wgsl:1:") && err.contains("without #endif"),
        "{err}"
    );
}
