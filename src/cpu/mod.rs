//! CPU twins of the WGSL kernels, one module per shader stem, multi-threaded with rayon.
//! They are the reference in tests and the fallback when no adapter exists.

pub mod calibrate;
pub mod decode;
pub mod height;
pub mod pattern_render;
pub mod plan_visibility;
pub mod raycast;
pub mod sensor;
pub mod shade;
