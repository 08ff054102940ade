//! CPU twin of shaders/plan_visibility.wgsl. It lives with its stage in src/plan/cpu.rs; this
//! module gives it the stem every kernel's twin has under src/cpu/.

pub use crate::plan::cpu::*;
