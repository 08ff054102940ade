//! Shared test helpers: the GPU-test gate (one GPU context per test binary, which must exist
//! when `GCLS_REQUIRE_GPU=1`, the README's test command; the `gcls_gpu_tests` cfg of build.rs
//! decides at build time which GPU-only tests run), and small stack builders.
#![allow(dead_code, reason = "each test binary uses a different subset")]

pub mod cli;

use std::sync::OnceLock;

use gcls::gpu::GpuContext;

/// The shared GPU context. Panics when `GCLS_REQUIRE_GPU=1` and no adapter opens; otherwise
/// `None` means "no adapter here" and GPU comparisons are skipped with a notice.
pub fn gpu() -> Option<&'static GpuContext> {
    static CTX: OnceLock<Option<GpuContext>> = OnceLock::new();
    CTX.get_or_init(|| match GpuContext::open_required() {
        Ok(ctx) => Some(ctx),
        Err(e) if gcls::gpu::gpu_required() => panic!("GCLS_REQUIRE_GPU=1 but no GPU adapter: {e}"),
        Err(e) => {
            eprintln!("note: no GPU adapter ({e}); GPU half of the comparison skipped");
            None
        }
    })
    .as_ref()
}

/// The devices a CLI test runs `gcls --device` on: `cpu`, and `gpu` where an adapter opens
/// ([`gpu`], which panics without one under `GCLS_REQUIRE_GPU=1`).
pub fn devices() -> Vec<&'static str> {
    if gpu().is_some() {
        vec!["cpu", "gpu"]
    } else {
        vec!["cpu"]
    }
}

/// A fresh directory under the system temp dir.
pub fn tempdir() -> tempfile::TempDir {
    tempfile::tempdir().expect("temp dir")
}

/// A seeded 64-bit LCG (Knuth's MMIX constants): reproducible random test cases.
pub struct Lcg(pub u64);

impl Lcg {
    /// Uniform in [0, 1), from the top 53 bits.
    pub fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }

    /// One element of `v`, uniformly.
    pub fn pick<T: Copy>(&mut self, v: &[T]) -> T {
        v[(self.next() * v.len() as f64) as usize % v.len()]
    }
}
