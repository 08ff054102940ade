//! Every WGSL kernel parses and validates with naga, its workgroup size matches the Rust
//! constant, and the parameter structs shared with Rust have the sizes the Rust side asserts.

use gcls::shaders::{Kernel, ALL};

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

fn struct_size(module: &naga::Module, name: &str) -> u32 {
    let mut layouter = naga::proc::Layouter::default();
    layouter.update(module.to_ctx()).unwrap();
    let (handle, _) = module
        .types
        .iter()
        .find(|(_, t)| t.name.as_deref() == Some(name))
        .unwrap_or_else(|| panic!("struct {name} not found"));
    layouter[handle].size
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

/// The `const NAME: u32 = Nu;` constants of a WGSL file, by name.
fn wgsl_u32_constants(file: &str) -> std::collections::BTreeMap<String, u32> {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(file);
    let text = std::fs::read_to_string(&path).unwrap();
    text.lines()
        .filter_map(|l| {
            let rest = l.trim().strip_prefix("const ")?;
            let (name, value) = rest.split_once(": u32 =")?;
            let value = value.trim().trim_end_matches(';').trim_end_matches('u');
            let value = match value.strip_prefix("0x") {
                Some(hex) => u32::from_str_radix(hex, 16).ok()?,
                None => value.parse().ok()?,
            };
            Some((name.trim().to_string(), value))
        })
        .collect()
}

#[test]
fn decode_mask_reasons_match_the_wgsl_constants() {
    use gcls::decode::MaskReason;
    let wgsl = wgsl_u32_constants("shaders/decode.wgsl");
    for reason in MaskReason::ALL {
        assert_eq!(
            wgsl.get(reason.kernel_name()),
            Some(&reason.code()),
            "shaders/decode.wgsl const {} against MaskReason::{reason:?}",
            reason.kernel_name()
        );
    }
    assert_eq!(
        wgsl.get("NO_STRIPE"),
        Some(&gcls::decode::params::NO_STRIPE)
    );
    assert_eq!(
        wgsl.get("UNSETTLED_STRIPE"),
        Some(&gcls::decode::params::UNSETTLED_STRIPE)
    );
    // Codes are 0.. in order, as masks and summary counts index by them.
    for (i, (code, name)) in gcls::decode::MASK_REASONS.iter().enumerate() {
        assert_eq!(*code as usize, i, "{name}");
        assert_eq!(*name, MaskReason::ALL[i].name());
    }
}

#[test]
fn pattern_kinds_match_the_wgsl_constants() {
    use gcls::pattern::params::{KIND_BLACK, KIND_GRAY, KIND_LINE, KIND_WHITE};
    let wgsl = wgsl_u32_constants("shaders/pattern.wgsl");
    for (name, value) in [
        ("KIND_WHITE", KIND_WHITE),
        ("KIND_BLACK", KIND_BLACK),
        ("KIND_GRAY", KIND_GRAY),
        ("KIND_LINE", KIND_LINE),
    ] {
        assert_eq!(
            wgsl.get(name),
            Some(&value),
            "shaders/pattern.wgsl const {name}"
        );
    }
}

#[test]
fn shared_structs_match_rust_layout() {
    let (m, _) = module(&gcls::shaders::PATTERN);
    assert_eq!(
        struct_size(&m, "Params") as usize,
        std::mem::size_of::<gcls::pattern::gpu::PatternRenderParams>()
    );
    let (m, _) = module(&gcls::shaders::DECODE);
    assert_eq!(
        struct_size(&m, "Params") as usize,
        std::mem::size_of::<gcls::decode::gpu::DecodeParams>()
    );
    assert_eq!(
        struct_size(&m, "AxisParams") as usize,
        std::mem::size_of::<gcls::decode::gpu::AxisParams>()
    );
    let (m, _) = module(&gcls::shaders::CALIBRATE);
    assert_eq!(
        struct_size(&m, "Params") as usize,
        std::mem::size_of::<gcls::calibrate::gpu::CalibrateParams>()
    );
    let (m, _) = module(&gcls::shaders::SHADE);
    assert_eq!(
        struct_size(&m, "ShadeParams") as usize,
        std::mem::size_of::<gcls::synth::gpu::shade::ShadeParams>()
    );
    let (m, _) = module(&gcls::shaders::SENSOR);
    assert_eq!(
        struct_size(&m, "Params") as usize,
        std::mem::size_of::<gcls::synth::gpu::sensor::SensorParams>()
    );
    assert_eq!(
        struct_size(&m, "ShadeParams") as usize,
        std::mem::size_of::<gcls::synth::gpu::shade::ShadeParams>()
    );
    let (m, _) = module(&gcls::shaders::RAYCAST);
    assert_eq!(
        struct_size(&m, "Params") as usize,
        std::mem::size_of::<gcls::synth::gpu::raycast::RaycastParams>()
    );
    let (m, _) = module(&gcls::shaders::MEASURE);
    assert_eq!(
        struct_size(&m, "Params") as usize,
        std::mem::size_of::<gcls::measure::gpu::HeightParams>()
    );
}
