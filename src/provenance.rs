//! What a benchmark figure was measured with: the commit gcls was built from and the machine's
//! CPU. Every benchmark report carries both, and `gcls --version` the commit.

/// The commit this build of gcls comes from: `git rev-parse --short=12 HEAD` at build time,
/// with `+local` where the compiled sources differed from it, `unknown` outside a git checkout
/// (build.rs; a packager may set `GCLS_BUILD_COMMIT` instead).
pub const BUILD_COMMIT: &str = env!("GCLS_BUILD_COMMIT");

/// The CPU's model name (`/proc/cpuinfo`), `unknown` where the system does not say.
pub fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .map(|l| l.split(':').nth(1).unwrap_or("").trim().to_string())
        })
        .unwrap_or_else(|| "unknown".into())
}

/// The CPU's model and the threads rayon runs on, as the benchmark tables print them.
pub fn machine() -> String {
    format!(
        "CPU {} ({} threads)",
        cpu_model(),
        rayon::current_num_threads()
    )
}

#[cfg(test)]
mod tests {
    use super::BUILD_COMMIT;

    #[test]
    fn the_build_commit_is_the_checkouts_head() {
        if let Ok(set) = std::env::var("GCLS_BUILD_COMMIT") {
            assert_eq!(BUILD_COMMIT, set);
            return;
        }
        let head = std::process::Command::new("git")
            .args(["rev-parse", "--short=12", "HEAD"])
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .output();
        match head {
            Ok(o) if o.status.success() => {
                let h = String::from_utf8_lossy(&o.stdout).trim().to_string();
                assert!(
                    BUILD_COMMIT == h || BUILD_COMMIT == format!("{h}+local"),
                    "built at {BUILD_COMMIT}, the checkout is at {h}"
                );
            }
            _ => assert_eq!(BUILD_COMMIT, "unknown"),
        }
    }
}
