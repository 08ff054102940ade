//! GPU hosts of the synthesis kernels, one module per shader stem.

pub mod interreflect;
pub mod raycast;
pub mod sensor;
pub mod shade;
pub mod subsurface;
