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

/// A `#[repr(C)]` struct whose bytes a kernel reads as a WGSL struct, with the layout
/// `wgsl_layout!` states (and asserts at compile time) beside it; tests/shaders.rs compares it
/// with naga's layout of the WGSL struct.
pub trait WgslStruct {
    /// The struct's name in the kernels' WGSL.
    const WGSL: &'static str;
    /// Its size (bytes).
    const SIZE: usize;
    /// Every field: its Rust name, the WGSL member it is (`"lo.w"`: a component of one) and
    /// its offset (bytes, from `offset_of!`).
    const FIELDS: &'static [(&'static str, &'static str, usize)];
}

/// States the layout of a struct shared with WGSL: its size and every field's offset (bytes),
/// asserted at compile time; every field must be listed (a destructuring pattern checks it).
/// `field as "member"` names a WGSL member called otherwise. Implements [`WgslStruct`].
///
/// ```ignore
/// wgsl_layout!(HeightParams as "Params", size 16, { band_pixels: 0, grid_width: 4, _pad: 8 });
/// ```
macro_rules! wgsl_layout {
    ($t:ident as $wgsl:literal, size $size:literal, {
        $($field:ident $(as $member:literal)?: $offset:literal),* $(,)?
    }) => {
        const _: () = assert!(::std::mem::size_of::<$t>() == $size);
        $(const _: () = assert!(::std::mem::offset_of!($t, $field) == $offset);)*
        const _: fn($t) = |v| {
            let $t { $($field: _),* } = v;
        };
        impl $crate::shaders::WgslStruct for $t {
            const WGSL: &'static str = $wgsl;
            const SIZE: usize = ::std::mem::size_of::<$t>();
            const FIELDS: &'static [(&'static str, &'static str, usize)] = &[$((
                stringify!($field),
                $crate::shaders::wgsl_layout!(@member $field $($member)?),
                ::std::mem::offset_of!($t, $field),
            )),*];
        }
    };
    (@member $field:ident) => {
        stringify!($field)
    };
    (@member $field:ident $member:literal) => {
        $member
    };
}
pub(crate) use wgsl_layout;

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
