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
            continue; // shaders/shared/: snippets prepended to kernels, not kernels
        }
        let stem = path.file_stem().unwrap().to_str().unwrap().to_string();
        assert!(
            ALL.iter().any(|k| k.name == stem),
            "shaders/{stem}.wgsl is not in gcls::shaders::ALL"
        );
        let twin =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("src/cpu/{stem}.rs"));
        assert!(
            twin.exists(),
            "shaders/{stem}.wgsl has no CPU twin src/cpu/{stem}.rs"
        );
    }
}

#[test]
fn shared_structs_match_rust_layout() {
    let (m, _) = module(&gcls::shaders::PATTERN_RENDER);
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
    let (m, _) = module(&gcls::shaders::HEIGHT);
    assert_eq!(
        struct_size(&m, "Params") as usize,
        std::mem::size_of::<gcls::measure::gpu::HeightParams>()
    );
}
