//! What a user sees on stderr: progress bars on a terminal only, and no false alarms.

use std::path::Path;
use std::process::{Command, Output};

mod common;

fn gcls() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_gcls"));
    c.env_remove("GCLS_PEAK_RSS_FILE");
    c
}

/// The lines of `text` as a terminal shows them: escape sequences removed, each line the text
/// after its last carriage return (a pty ends lines with `\r\n`).
fn screen_lines(text: &str) -> Vec<String> {
    let mut plain = String::new();
    let mut chars = text.chars().peekable();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' {
            // CSI: ESC [ parameters final-byte.
            if chars.peek() == Some(&'[') {
                chars.next();
                for d in chars.by_ref() {
                    if ('@'..='~').contains(&d) {
                        break;
                    }
                }
            }
            continue;
        }
        plain.push(c);
    }
    plain
        .split('\n')
        .map(|l| {
            let l = l.trim_end_matches('\r');
            l.rsplit('\r').next().unwrap_or("").trim_end().to_string()
        })
        .filter(|l| !l.is_empty())
        .collect()
}

/// Runs `args` of gcls under a pseudo-terminal (util-linux `script`), returning everything the
/// terminal received (stdout and stderr together, as a user sees them).
fn under_pty(args: &[&str], cwd: &Path) -> Output {
    let bin = env!("CARGO_BIN_EXE_gcls");
    let line = std::iter::once(bin)
        .chain(args.iter().copied())
        .map(|a| format!("'{}'", a.replace('\'', "'\\''")))
        .collect::<Vec<_>>()
        .join(" ");
    Command::new("script")
        .args(["-qefc", &line, "/dev/null"])
        .current_dir(cwd)
        .env("COLUMNS", "160")
        .env_remove("GCLS_PEAK_RSS_FILE")
        .output()
        .expect("util-linux `script` runs (Debian: bsdutils, essential)")
}

#[test]
fn long_work_draws_a_bar_on_a_terminal_and_nothing_but_the_summary_elsewhere() {
    let dir = common::tempdir();
    let args = [
        "--device",
        "cpu",
        "patterns",
        "--projector",
        "1920x1080",
        "--axes",
        "columns,rows",
        "-o",
        "pty",
    ];
    let out = under_pty(&args, dir.path());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "gcls under a pty failed: {text}");
    // The bar's frames: label, units done and total, rate and time left.
    assert!(
        text.contains("projector frames [")
            && text.contains(" frames, ")
            && text.contains(" left)"),
        "no progress bar was drawn on the terminal: {text:?}"
    );
    let lines = screen_lines(&text);
    let last = lines.last().expect("some output");
    assert!(
        last.starts_with("wrote ") && last.contains("frames"),
        "the last line on the terminal is not the summary: {lines:?}"
    );

    // Without a terminal: the summary and nothing else; no bar text on either stream.
    let piped = gcls()
        .args(&args[..args.len() - 1])
        .arg("piped")
        .current_dir(dir.path())
        .output()
        .unwrap();
    assert!(piped.status.success());
    let stdout = String::from_utf8_lossy(&piped.stdout);
    let stderr = String::from_utf8_lossy(&piped.stderr);
    assert!(stderr.is_empty(), "stderr without a terminal: {stderr:?}");
    assert_eq!(stdout.lines().count(), 1, "stdout: {stdout:?}");
    assert!(stdout.starts_with("wrote "), "stdout: {stdout:?}");

    // --quiet draws no bar even on a terminal.
    let quiet = under_pty(
        &[
            "--quiet", args[0], args[1], args[2], args[3], args[4], args[5], args[6], args[7],
            "quiet",
        ],
        dir.path(),
    );
    let text = String::from_utf8_lossy(&quiet.stdout);
    assert!(quiet.status.success(), "{text}");
    assert!(
        !text.contains("projector frames ["),
        "--quiet drew a bar: {text:?}"
    );
}

#[test]
fn a_gpu_command_without_xdg_runtime_dir_prints_only_its_own_lines() {
    // The Vulkan instance is created; Mesa's device-select layer would make libwayland print
    // `error: XDG_RUNTIME_DIR is invalid or not set in the environment.` for each enumeration.
    // With an adapter, open it whatever its kind (auto skips a software one).
    let device = if common::gpu().is_some() {
        "gpu"
    } else {
        "auto"
    };
    let out = gcls()
        .args(["--device", device, "info"])
        .env_remove("XDG_RUNTIME_DIR")
        .env_remove(gcls::gpu::NO_DEVICE_SELECT_ENV)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "gcls info failed: {stderr}");
    for line in stderr.lines() {
        assert!(
            line.is_empty() || line.starts_with("gcls"),
            "a line on stderr that is not gcls's: {line:?} (all of stderr: {stderr:?})"
        );
        assert!(
            !line.starts_with("error:") && !line.starts_with("warning:"),
            "{line:?}"
        );
    }
    if let Some(ctx) = common::gpu() {
        // The adapter really was enumerated (not a run that skipped the GPU).
        let stdout = String::from_utf8_lossy(&out.stdout);
        let name = ctx.describe();
        let first = name.split_whitespace().next().unwrap_or("");
        assert!(
            stdout.contains(first),
            "info did not show the adapter {name}: {stdout}"
        );
    }
}
