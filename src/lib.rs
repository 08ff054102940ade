//! gcls: structured-light scanning as GPU compute.
//!
//! A projector throws Gray-code and line-shift stripe patterns ([`pattern`]) on a part; a
//! camera records an image stack ([`stack`]); every camera pixel is decoded to the projector
//! coordinate that lit it ([`decode`]), on the GPU ([`gpu`]) or on its multi-threaded CPU
//! twin ([`decode::cpu`]). Every WGSL kernel lives in `shaders/` ([`shaders`]) and has a CPU port with
//! the same stem and math. Outputs are written atomically ([`io`]).
//!
//! Scans are synthesized ([`synth`]) from scenes ([`scene`]) of triangle meshes ([`mesh`])
//! traced through a bounding-volume hierarchy ([`bvh`]) by a camera and projector ([`rig`]).

#[cfg(feature = "cli")]
pub mod app;
pub mod bvh;
pub mod calibrate;
pub mod decode;
pub mod error;
pub mod errormap;
pub mod errormodel;
pub mod gpu;
pub mod inspect;
pub mod interrupt;
pub mod io;
pub mod layout;
pub mod limits;
pub mod measure;
pub mod mem;
pub mod mesh;
pub mod pattern;
pub mod plan;
pub mod preview;
pub mod progress;
pub mod provenance;
pub mod rig;
pub mod scene;
pub mod shaders;
pub mod stack;
pub mod synth;
pub mod synthetic;

pub use error::{Error, Result};
