//! Every WGSL kernel of gcls, loaded in one place. Each kernel `shaders/<stem>.wgsl` has a CPU
//! twin and a GPU host in its stage folder (`src/decode/cpu/mod.rs`, `src/synth/gpu/raycast.rs`,
//! ...) whose first line names the shader, with the same math. Functions several kernels
//! share live in `shaders/shared/`; a kernel names the ones it uses at its top (`#import
//! bvh`), and `build.rs` resolves the imports ([`preprocess`]) into the sources included here.

pub mod preprocess;

/// The resolved source of a kernel build, as `build.rs` wrote it.
macro_rules! kernel_source {
    ($name:literal) => {
        include_str!(concat!(env!("OUT_DIR"), "/shaders/", $name, ".wgsl"))
    };
}

/// One compute kernel: its stem, WGSL source and workgroup width.
#[derive(Clone, Copy, Debug)]
pub struct Kernel {
    /// The stem shared by the WGSL file, the CPU twin and the GPU host (`"decode"`).
    pub name: &'static str,
    /// The WGSL source.
    pub source: &'static str,
    /// The `@workgroup_size` x of its entry point `main` (checked by a naga test).
    pub workgroup_size: u32,
}

/// Renders one projector pattern frame, packed four 8-bit pixels per u32.
pub const PATTERN: Kernel = Kernel {
    name: "pattern",
    source: kernel_source!("pattern"),
    workgroup_size: 64,
};

/// Decodes a GCLS camera stack per pixel: Gray code, line shift, masks, uncertainty; 8-bit
/// stacks (frames in an Rgba8Uint storage texture array).
pub const DECODE: Kernel = Kernel {
    name: "decode",
    source: kernel_source!("decode"),
    workgroup_size: 64,
};

/// [`DECODE`] for stacks of more than 8 bits (frames in an Rgba16Uint storage texture array).
pub const DECODE_16: Kernel = Kernel {
    name: "decode",
    source: kernel_source!("decode_16"),
    workgroup_size: 64,
};

/// Pixels each `decode` invocation handles (`PIXELS_PER_INVOCATION` in the shader).
pub const DECODE_PIXELS_PER_INVOCATION: u32 = 4;

/// Geometry pass of scan synthesis: camera rays through the BVH, projector coordinates,
/// shadow rays, radiometric weights and ground truth.
pub const RAYCAST: Kernel = Kernel {
    name: "raycast",
    source: kernel_source!("raycast"),
    workgroup_size: 64,
};

/// Shading pass of scan synthesis: per-frame irradiance from the samples and the pattern.
pub const SHADE: Kernel = Kernel {
    name: "shade",
    source: kernel_source!("shade"),
    workgroup_size: 64,
};

/// Sensor pass of scan synthesis: camera blur, noise, quantization and packing.
pub const SENSOR: Kernel = Kernel {
    name: "sensor",
    source: kernel_source!("sensor"),
    workgroup_size: 64,
};

/// Subsurface pass of scan synthesis (`[material] subsurface`): a share of each pixel's
/// irradiance re-emitted after a Gaussian spread across the surface, rows then columns.
pub const SUBSURFACE: Kernel = Kernel {
    name: "subsurface",
    source: kernel_source!("subsurface"),
    workgroup_size: 64,
};

/// Interreflection pass of scan synthesis (`[material] interreflection`), once per pose: the
/// bounce samples of every camera pixel (cosine-weighted rays through the BVH, the projector
/// coordinates and weight of the lit point each one hits).
pub const INTERREFLECT: Kernel = Kernel {
    name: "interreflect",
    source: kernel_source!("interreflect"),
    workgroup_size: 64,
};

/// Fits the pixel-to-pixel calibration d(x,y), S(x,y) and the exploding vectors per pixel.
pub const CALIBRATE: Kernel = Kernel {
    name: "calibrate",
    source: kernel_source!("calibrate"),
    workgroup_size: 64,
};

/// Measures height h = L·S/(d + L) and the point X0 + h·V per pixel.
pub const MEASURE: Kernel = Kernel {
    name: "measure",
    source: kernel_source!("measure"),
    workgroup_size: 64,
};

/// Sensor planning: whether each facet meets every constraint (visibility by shadow rays
/// through the BVH, field of view, resolution, point density, focus, incidence) under a
/// candidate view. CPU twin: src/plan/cpu.rs.
pub const PLAN: Kernel = Kernel {
    name: "plan",
    source: kernel_source!("plan"),
    workgroup_size: 64,
};

/// All kernels, for validation and warm-up.
pub const ALL: &[Kernel] = &[
    PATTERN,
    DECODE,
    DECODE_16,
    RAYCAST,
    SHADE,
    SENSOR,
    SUBSURFACE,
    INTERREFLECT,
    CALIBRATE,
    MEASURE,
    PLAN,
];
