//! gcls: structured-light scanning as GPU compute.
//!
//! A projector throws Gray-code and line-shift stripe patterns ([`pattern`]) on a part; a
//! camera records an image stack ([`stack`]); every camera pixel is decoded to the projector
//! coordinate that lit it ([`decode`]), on the GPU ([`gpu`]) or on its multi-threaded CPU
//! twin ([`cpu`]). Every WGSL kernel lives in `shaders/` ([`shaders`]) and has a CPU port with
//! the same stem and math. Outputs are written atomically ([`io`]).

pub mod bench;
pub mod cpu;
pub mod decode;
pub mod demo;
pub mod error;
pub mod gpu;
pub mod interrupt;
pub mod io;
pub mod pattern;
pub mod preview;
pub mod shaders;
pub mod stack;
pub mod synthetic;

pub use error::{Error, Result};
