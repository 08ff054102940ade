//! Decides at build time whether the GPU halves of the tests run or show as ignored.
//!
//! libtest has no runtime "ignored", so the decision is a cfg: `gcls_gpu_tests` is set when
//! `GCLS_REQUIRE_GPU=1` (the README's test command, which then fails without an adapter) or
//! when a GPU driver is visible: a Vulkan ICD manifest (lavapipe's included) on the loader's
//! search path, or a Metal or DX12 target. Tests whose work is all on the GPU carry
//! `#[cfg_attr(not(gcls_gpu_tests), ignore = ...)]`. The probe only reads directories; it
//! opens no device (no wgpu here).
//!
//! It resolves every kernel's `#import`s (`src/shaders/preprocess.rs`) and writes the sources
//! to `OUT_DIR/shaders/<name>.wgsl`, which the registry (`src/shaders.rs`) includes.
//!
//! It also records the commit the crate is built from (`GCLS_BUILD_COMMIT`, see
//! [`build_commit`]), which `gcls --version` and every benchmark report carry.

use std::path::{Path, PathBuf};

#[path = "src/shaders/preprocess.rs"]
mod preprocess;

/// Builds of a kernel other than its plain one: (output name, kernel stem, defined names).
const VARIANTS: &[(&str, &str, &[&str])] = &[("decode_16", "decode", &["frames16"])];

fn main() {
    resolve_kernels();
    println!("cargo::rustc-check-cfg=cfg(gcls_gpu_tests)");
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-env-changed=GCLS_REQUIRE_GPU");
    for var in ["VK_ICD_FILENAMES", "VK_DRIVER_FILES", "XDG_DATA_DIRS"] {
        println!("cargo:rerun-if-env-changed={var}");
    }
    println!("cargo:rustc-env=GCLS_BUILD_COMMIT={}", build_commit());
    let required = std::env::var("GCLS_REQUIRE_GPU").is_ok_and(|v| v == "1");
    if required || gpu_driver_visible() {
        println!("cargo:rustc-cfg=gcls_gpu_tests");
    }
}

/// `git rev-parse --short=12 HEAD`, with `+local` where the compiled sources (src, shaders, the
/// manifests, this script) differ from that commit; `unknown` outside a git checkout; the
/// environment's `GCLS_BUILD_COMMIT` where a packager sets it.
fn build_commit() -> String {
    println!("cargo:rerun-if-env-changed=GCLS_BUILD_COMMIT");
    if let Ok(c) = std::env::var("GCLS_BUILD_COMMIT") {
        return c;
    }
    let git = |args: &[&str]| {
        std::process::Command::new("git")
            .args(args)
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
    };
    let Some(head) = git(&["rev-parse", "--short=12", "HEAD"]) else {
        return "unknown".into();
    };
    // Rerun on a new commit or checkout (HEAD, the branch's ref, packed refs) and on any
    // change to the sources (which rebuilds the crate anyway).
    for p in ["HEAD", "packed-refs"]
        .map(String::from)
        .into_iter()
        .chain(git(&["symbolic-ref", "-q", "HEAD"]))
    {
        if let Some(path) = git(&["rev-parse", "--git-path", &p]) {
            if std::path::Path::new(&path).exists() {
                println!("cargo:rerun-if-changed={path}");
            }
        }
    }
    let sources = ["src", "shaders", "Cargo.toml", "Cargo.lock", "build.rs"];
    for p in sources {
        println!("cargo:rerun-if-changed={p}");
    }
    let mut diff = vec!["diff", "--quiet", "HEAD", "--"];
    diff.extend(sources);
    match git(&diff) {
        Some(_) => head,
        None => head + "+local",
    }
}

/// Every `shaders/<stem>.wgsl` resolved as `OUT_DIR/shaders/<stem>.wgsl`, and each of
/// [`VARIANTS`]; a failed import stops the build with the file and line.
fn resolve_kernels() {
    println!("cargo:rerun-if-changed=shaders");
    println!("cargo:rerun-if-changed=src/shaders/preprocess.rs");
    let out = PathBuf::from(std::env::var_os("OUT_DIR").expect("OUT_DIR")).join("shaders");
    std::fs::create_dir_all(&out).unwrap_or_else(|e| panic!("{}: {e}", out.display()));
    let shared = Path::new("shaders/shared");
    let mut builds: Vec<(String, String, &[&str])> = Vec::new();
    let mut stems: Vec<String> = std::fs::read_dir("shaders")
        .expect("shaders/")
        .map(|e| e.expect("shaders/").path())
        .filter(|p| p.extension().is_some_and(|x| x == "wgsl"))
        .map(|p| p.file_stem().unwrap().to_string_lossy().into_owned())
        .collect();
    stems.sort();
    for stem in stems {
        builds.push((stem.clone(), stem, &[]));
    }
    for &(name, stem, defines) in VARIANTS {
        builds.push((name.to_string(), stem.to_string(), defines));
    }
    for (name, stem, defines) in builds {
        let kernel = Path::new("shaders").join(format!("{stem}.wgsl"));
        let (source, _) = preprocess::resolve(&kernel, shared, defines).unwrap_or_else(|e| {
            eprintln!("error: {e}");
            std::process::exit(1)
        });
        let path = out.join(format!("{name}.wgsl"));
        std::fs::write(&path, source).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    }
}

fn gpu_driver_visible() -> bool {
    let os = std::env::var("CARGO_CFG_TARGET_OS").unwrap_or_default();
    if os == "macos" || os == "ios" || os == "windows" {
        return true; // Metal and DX12 ship with the system
    }
    // The Vulkan loader's driver manifests: explicit files, else the ICD directories.
    for var in ["VK_DRIVER_FILES", "VK_ICD_FILENAMES"] {
        if let Ok(files) = std::env::var(var) {
            return std::env::split_paths(&files).any(|f| f.is_file());
        }
    }
    let mut dirs: Vec<PathBuf> = ["/etc/vulkan/icd.d", "/usr/local/share/vulkan/icd.d"]
        .iter()
        .map(PathBuf::from)
        .collect();
    let data =
        std::env::var("XDG_DATA_DIRS").unwrap_or_else(|_| "/usr/local/share:/usr/share".into());
    dirs.extend(std::env::split_paths(&data).map(|d| d.join("vulkan/icd.d")));
    dirs.push(PathBuf::from("/usr/share/vulkan/icd.d"));
    dirs.iter().filter(|d| d.is_dir()).any(|d| {
        // (only existing paths: cargo reruns a script on every build for a missing one)
        println!("cargo:rerun-if-changed={}", d.display());
        std::fs::read_dir(d).is_ok_and(|entries| {
            entries
                .flatten()
                .any(|e| e.path().extension().is_some_and(|x| x == "json"))
        })
    })
}
