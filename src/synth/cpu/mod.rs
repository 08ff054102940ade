//! CPU twins of the synthesis kernels, one module per shader stem, multi-threaded with rayon.

pub mod interreflect;
pub mod raycast;
pub mod sensor;
pub mod shade;
pub mod subsurface;
