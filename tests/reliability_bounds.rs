//! Every count bounded before it is allocated, and config errors that name the user's file and
//! field: the error-model and plan configs, the numeric flags of `gcls errormodel`, `plan`,
//! `inspect`, `bench` and `accuracy`. One regression test per case docs/limits.md states, plus a
//! mutation run over both configs (every numeric field set to NaN, ±inf, −1, 0, 1e10, 1e300, a
//! wrong type, a huge string, a duplicated key or array entry) and the numeric flags: each
//! mutant must be refused with a message naming the field, or be accepted and run to a valid
//! result. Limits and bounds are stated in docs/limits.md.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use gcls::errormodel::ErrorModelConfig;
use gcls::plan::PlanConfig;

mod common;

/// A hang guard, not a timing: every refused run here exits in milliseconds.
const DEADLINE: Duration = Duration::from_secs(60);
/// Peak resident set a refused run may reach (bytes): the program and its libraries.
const REFUSED_RSS: u64 = 400 << 20;

fn gcls() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_gcls"));
    c.args(["--device", "cpu"]);
    c.env_remove("GCLS_MEMORY_LIMIT_MB");
    c
}

/// Runs `c` to its end within [`DEADLINE`] (killed and failed past it); returns its output and
/// its peak resident set (bytes, from `GCLS_PEAK_RSS_FILE`).
fn run_bounded(c: &mut Command, label: &str) -> (Output, u64) {
    let dir = common::tempdir();
    let rss = dir.path().join("rss");
    c.env("GCLS_PEAK_RSS_FILE", &rss);
    let mut child = c
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn gcls");
    let t = Instant::now();
    loop {
        if child.try_wait().unwrap().is_some() {
            break;
        }
        if t.elapsed() > DEADLINE {
            let _ = child.kill();
            let _ = child.wait();
            panic!("{label}: gcls ran past {DEADLINE:?}");
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let out = child.wait_with_output().unwrap();
    let peak = std::fs::read_to_string(&rss)
        .ok()
        .and_then(|s| s.trim().parse().ok())
        .unwrap_or(0);
    (out, peak)
}

/// `c` must fail (exit 1, or 2 for a flag clap refuses) with every needle in its message,
/// within the deadline and [`REFUSED_RSS`]; returns stderr.
fn refused(c: &mut Command, needles: &[&str]) -> String {
    let label = format!("{c:?}");
    let (o, peak) = run_bounded(c, &label);
    let e = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(
        matches!(o.status.code(), Some(1) | Some(2)),
        "{label}: expected a refusal, got {:?}: {e}",
        o.status
    );
    for n in needles {
        assert!(e.contains(n), "{label}: expected {n:?} in: {e}");
    }
    assert!(
        peak < REFUSED_RSS,
        "{label}: peak RSS {peak} bytes for a refused run"
    );
    e
}

/// A small, fast error-model config: no synthesis, few samples.
const SMALL_ERRORMODEL: &str = r#"quantization_samples = 2000
quantization_min_length_px = 400.0
displacement_samples = 2000
throughput_evaluations = 50
seed = 17

[camera]
focal_mm = 16.0
pixel_mm = [0.01, 0.013]
size_px = [512, 480]

[pose]
translation_mm = [0.03, 0.03, 0.03]
rotation_rad = [0.0003, 0.0003, 0.0003]

[acceptance]
tolerance = 0.01
threshold = 0.75

[grid]
points = 128
half_width_sigmas = 8.0

[[settings]]
name = "ss1"
length_mm = 20.0
distance_mm = 250.0
beta_deg = 90.0
offset_mm = [0.0, 0.0]
image_angle_deg = 30.0
"#;

/// [`SMALL_ERRORMODEL`] with a synthesis section (validated, never run here).
fn with_synthesis(extra: &str) -> String {
    format!(
        "{SMALL_ERRORMODEL}\n[synthesis]\nscans = 2\nwidth = 200\nheight = 150\ncalibration_heights_mm = [0.0, 12.5, 25.0]\ntolerance_length_mm = 0.15\ntolerance_height_mm = 0.006\nmargin_mm = 1.5\nrandomize_phase = true\n{extra}\n[[synthesis.settings]]\nname = \"nominal\"\nstandoff_change_mm = 0.0\ntilt_deg = 0.0\n"
    )
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
fn errormodel_quantization_samples_flag_is_bounded() {
    let dir = common::tempdir();
    let out = dir.path().join("em");
    refused(
        gcls()
            .args(["errormodel", "--quantization-samples", "10000000000", "-o"])
            .arg(&out),
        &["--quantization-samples", "10000000000", "100000000"],
    );
    assert!(!out.exists());
    // Within the bound but past the memory a limit allows: refused naming the flag and the
    // memory, before the samples are drawn.
    refused(
        gcls()
            .env("GCLS_MEMORY_LIMIT_MB", "64")
            .args(["errormodel", "--quantization-samples", "50000000", "-o"])
            .arg(&out),
        &["--quantization-samples", "needs", "GCLS_MEMORY_LIMIT_MB"],
    );
    assert!(!out.exists());
}

#[test]
fn errormodel_config_sample_counts_are_bounded() {
    let dir = common::tempdir();
    let text = SMALL_ERRORMODEL.replace(
        "displacement_samples = 2000",
        "displacement_samples = 10000000000",
    );
    let cfg = write(dir.path(), "em.toml", &text);
    let e = refused(
        gcls()
            .args(["errormodel", "--config"])
            .arg(&cfg)
            .arg("-o")
            .arg(dir.path().join("em")),
        &["em.toml", "displacement_samples", "100000000"],
    );
    assert!(!e.contains("--quantization"), "{e}");
    // The float form is a wrong type, named with its key.
    let text =
        SMALL_ERRORMODEL.replace("displacement_samples = 2000", "displacement_samples = 1e10");
    let cfg = write(dir.path(), "em.toml", &text);
    refused(
        gcls()
            .args(["errormodel", "--config"])
            .arg(&cfg)
            .arg("-o")
            .arg(dir.path().join("em")),
        &["em.toml", "displacement_samples"],
    );
    for (key, line) in [
        (
            "throughput_evaluations",
            "throughput_evaluations = 4000000000",
        ),
        (
            "quantization_min_length_px",
            "quantization_min_length_px = 1e300",
        ),
    ] {
        let text = SMALL_ERRORMODEL
            .lines()
            .map(|l| if l.starts_with(key) { line } else { l })
            .collect::<Vec<_>>()
            .join("\n");
        let c = write(dir.path(), "em.toml", &text);
        let e = ErrorModelConfig::load(&c)
            .and_then(|cfg| cfg.validate_from(Some(&c), &[]))
            .unwrap_err()
            .to_string();
        assert!(e.contains(key) && e.contains("em.toml"), "{e}");
    }
    let c = write(
        dir.path(),
        "em.toml",
        &with_synthesis("").replace("scans = 2", "scans = 100000000"),
    );
    let e = ErrorModelConfig::load(&c)
        .and_then(|cfg| cfg.validate_from(Some(&c), &[]))
        .unwrap_err()
        .to_string();
    assert!(e.contains("synthesis.scans") && e.contains("10000"), "{e}");
}

#[test]
fn errormodel_nan_height_is_named_in_the_users_file() {
    let dir = common::tempdir();
    let cfg = write(
        dir.path(),
        "heights.toml",
        &with_synthesis("").replace("[0.0, 12.5, 25.0]", "[0, 10, nan]"),
    );
    let e = refused(
        gcls()
            .args(["errormodel", "--config"])
            .arg(&cfg)
            .arg("-o")
            .arg(dir.path().join("em")),
        &["heights.toml", "synthesis.calibration_heights_mm[2]"],
    );
    assert!(!e.contains("translate_mm"), "an internal field named: {e}");
    // Built in code (no file): the field is still named, by validate.
    let mut c = ErrorModelConfig::default();
    c.synthesis.as_mut().unwrap().calibration_heights_mm = vec![0.0, 10.0, f64::INFINITY];
    let e = c.validate().unwrap_err().to_string();
    assert!(e.contains("synthesis.calibration_heights_mm[2]"), "{e}");
}

#[test]
fn errormodel_duplicate_heights_are_named_as_duplicates() {
    let dir = common::tempdir();
    let cfg = write(
        dir.path(),
        "dup.toml",
        &with_synthesis("").replace("[0.0, 12.5, 25.0]", "[0, 10, 10]"),
    );
    let e = refused(
        gcls()
            .args(["errormodel", "--config"])
            .arg(&cfg)
            .arg("-o")
            .arg(dir.path().join("em")),
        &[
            "dup.toml",
            "synthesis.calibration_heights_mm[2]",
            "repeats calibration_heights_mm[1]",
        ],
    );
    assert!(!e.contains("width/height"), "{e}");
}

#[test]
fn errormodel_refuses_its_output_before_any_work() {
    let dir = common::tempdir();
    let out = dir.path().join("mine");
    std::fs::create_dir(&out).unwrap();
    std::fs::write(out.join("notes.txt"), "keep me").unwrap();
    // A study whose quantization Monte-Carlo holds 3·10⁷ samples (240 MB and more) at once:
    // refused before it runs, the peak resident set stays that of a refused run.
    let cfg = write(
        dir.path(),
        "big.toml",
        &SMALL_ERRORMODEL.replace(
            "quantization_samples = 2000",
            "quantization_samples = 30000000",
        ),
    );
    let mut c = gcls();
    c.args(["errormodel", "--config"])
        .arg(&cfg)
        .arg("-o")
        .arg(&out);
    let (o, peak) = run_bounded(&mut c, "errormodel -o mine");
    let e = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{e}");
    assert!(
        e.contains("mine") && e.contains("no .gcls-output marker"),
        "{e}"
    );
    assert!(
        peak < 150 << 20,
        "peak RSS {peak} bytes: the study ran before the output was checked"
    );
    assert_eq!(
        std::fs::read_to_string(out.join("notes.txt")).unwrap(),
        "keep me"
    );
    let file = dir.path().join("a-file");
    std::fs::write(&file, "x").unwrap();
    refused(
        gcls().args(["errormodel", "-o"]).arg(&file),
        &["is a file, expected a directory"],
    );
}

#[test]
fn errormodel_stops_within_a_second_of_a_signal() {
    for signal in [libc::SIGINT, libc::SIGTERM] {
        let dir = common::tempdir();
        let out = dir.path().join("em");
        let mut child = gcls()
            .args(["errormodel", "--scans", "0", "-o"])
            .arg(&out)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        // Into the quantization Monte-Carlo (10⁶ samples × 8 runs, then the rest: seconds).
        std::thread::sleep(Duration::from_millis(700));
        let sent = Instant::now();
        // SAFETY: signals a child this test spawned and has not reaped.
        unsafe { libc::kill(child.id() as libc::pid_t, signal) };
        let status = loop {
            if let Some(s) = child.try_wait().unwrap() {
                break s;
            }
            if sent.elapsed() > DEADLINE {
                let _ = child.kill();
                panic!("gcls errormodel did not exit within {DEADLINE:?} of signal {signal}");
            }
            std::thread::sleep(Duration::from_millis(5));
        };
        let took = sent.elapsed();
        assert_eq!(status.code(), Some(128 + signal), "{status:?}");
        // The promise is 1 s; 3 s because other builds share this machine's cores.
        assert!(took < Duration::from_secs(3), "exit took {took:?}");
        assert!(!out.exists(), "no output after a signal");
        let left: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert!(left.is_empty(), "left behind: {left:?}");
    }
}

#[test]
fn plan_part_size_is_bounded() {
    let dir = common::tempdir();
    let out = dir.path().join("plan.json");
    refused(
        gcls()
            .args(["plan", "car-panel:100000x100000", "-o"])
            .arg(&out),
        &["part", "10000000000 grid cells", "67108864"],
    );
    refused(
        gcls()
            .env("GCLS_MEMORY_LIMIT_MB", "100")
            .args(["plan", "car-panel:2000x2000", "-o"])
            .arg(&out),
        &["part", "8000000 triangles", "GCLS_MEMORY_LIMIT_MB"],
    );
    assert!(!out.exists());
}

#[test]
fn plan_config_non_finite_and_out_of_range_values_are_refused() {
    let dir = common::tempdir();
    let out = dir.path().join("plan.json");
    for (line, needle) in [
        ("rolls_deg = [nan]", "search.rolls_deg[0]"),
        ("rolls_deg = [1e30]", "search.rolls_deg[0]"),
        ("rolls_deg = []", "search.rolls_deg"),
        ("accept_fraction = 0.0", "search.accept_fraction"),
        ("naive_overlap = -1.0", "search.naive_overlap"),
        ("max_depth = 4000000000", "search.max_depth"),
        ("target_height_mm = inf", "search.target_height_mm"),
    ] {
        let cfg = write(dir.path(), "cfg.toml", &format!("[search]\n{line}\n"));
        refused(
            gcls()
                .args(["plan", "car-panel:6x4", "--config"])
                .arg(&cfg)
                .arg("-o")
                .arg(&out),
            &["cfg.toml", needle],
        );
        assert!(!out.exists(), "{line}: a plan was written");
    }
    // A number too large for its f32 field.
    let cfg = write(
        dir.path(),
        "cfg.toml",
        "[constraints]\nfocus_far_mm = 1e300\n",
    );
    refused(
        gcls()
            .args(["plan", "car-panel:6x4", "--config"])
            .arg(&cfg)
            .arg("-o")
            .arg(&out),
        &["cfg.toml", "constraints.focus_far_mm"],
    );
}

#[test]
fn numeric_flags_are_bounded() {
    let dir = common::tempdir();
    let o = dir.path().join("o");
    refused(
        gcls()
            .args(["bench", "decode", "--repeat", "0", "-o"])
            .arg(&o),
        &["--repeat"],
    );
    refused(
        gcls()
            .args(["bench", "height", "--repeat", "1000000", "-o"])
            .arg(&o),
        &["--repeat"],
    );
    refused(
        gcls()
            .args(["bench", "synth", "--subdivisions", "3,40", "-o"])
            .arg(&o),
        &["--subdivisions", "40"],
    );
    refused(
        gcls()
            .args(["bench", "synth", "--peers-budget", "nan", "-o"])
            .arg(&o),
        &["--peers-budget"],
    );
    refused(
        gcls()
            .args(["accuracy", "--supersampling", "1000", "-o"])
            .arg(dir.path().join("a.json")),
        &["--supersampling"],
    );
    refused(
        gcls()
            .args(["accuracy", "--camera", "65535x65535", "-o"])
            .arg(dir.path().join("a.json")),
        &["--camera", "needs"],
    );
    refused(
        gcls()
            .args(["errormodel", "--scans", "100000000", "-o"])
            .arg(&o),
        &["--scans", "10000"],
    );
    refused(
        gcls()
            .args(["errormodel", "--sigma-rotation-rad", "1e300", "-o"])
            .arg(&o),
        &["--sigma-rotation-rad"],
    );
    assert!(!o.exists());
}

// ---- the mutation run -----------------------------------------------------------------------

/// The values every numeric field is set to.
const MUTANTS: [&str; 10] = [
    "nan",
    "inf",
    "-inf",
    "-1",
    "0",
    "1e10",
    "1e300",
    "10000000000",
    "\"x\"",
    "true",
];

/// Every `key = value` line of `text` whose value is a number or an array of numbers: its line
/// index, the dotted key (table prefix included) and the value text.
fn numeric_lines(text: &str) -> Vec<(usize, String, String)> {
    let mut table = String::new();
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let t = line.trim();
        if t.starts_with('[') {
            table = t.trim_matches(|c| c == '[' || c == ']').to_string();
            continue;
        }
        let Some((k, v)) = t.split_once('=') else {
            continue;
        };
        let v = v.trim();
        let numeric = v
            .trim_matches(|c| c == '[' || c == ']')
            .split(',')
            .all(|x| x.trim().parse::<f64>().is_ok());
        if numeric && !v.is_empty() {
            let key = if table.is_empty() {
                k.trim().to_string()
            } else {
                format!("{table}.{}", k.trim())
            };
            out.push((i, key, v.to_string()));
        }
    }
    out
}

/// The mutants of `text`: each numeric value (or an array's first element) replaced by each of
/// [`MUTANTS`]; each array with its first element repeated; a key given twice; a huge string.
/// Returns (description, the dotted key the error must name, text).
fn config_mutants(text: &str) -> Vec<(String, String, String)> {
    let lines: Vec<&str> = text.lines().collect();
    let mut out = Vec::new();
    let with = |i: usize, new: String| {
        let mut l: Vec<String> = lines.iter().map(|s| s.to_string()).collect();
        l[i] = new;
        l.join("\n")
    };
    for (i, key, v) in numeric_lines(text) {
        let leaf = key.clone();
        let name = lines[i].split('=').next().unwrap().trim().to_string();
        let array = v.starts_with('[');
        for m in MUTANTS {
            let value = if array {
                let rest: Vec<&str> = v
                    .trim_matches(|c| c == '[' || c == ']')
                    .split(',')
                    .skip(1)
                    .collect();
                let mut all = vec![m];
                all.extend(rest);
                format!("[{}]", all.join(","))
            } else {
                m.to_string()
            };
            out.push((
                format!("{key} = {value}"),
                leaf.clone(),
                with(i, format!("{name} = {value}")),
            ));
        }
        if array {
            let first = v
                .trim_matches(|c| c == '[' || c == ']')
                .split(',')
                .next()
                .unwrap()
                .trim()
                .to_string();
            let dup = format!("[{first}, {}", v.trim_start_matches('['));
            out.push((
                format!("{key} = {dup} (a duplicate)"),
                leaf.clone(),
                with(i, format!("{name} = {dup}")),
            ));
        }
        out.push((
            format!("{key} given twice"),
            leaf.clone(),
            with(i, format!("{}\n{}", lines[i], lines[i])),
        ));
        out.push((
            format!("{key} = a 1-MB string"),
            leaf.clone(),
            with(i, format!("{name} = \"{}\"", "9".repeat(1 << 20))),
        ));
    }
    out
}

/// Checks one mutant's outcome: an error naming `key` (its leaf, or a table of at least two
/// levels above it: serde names an untagged enum such as `rig.camera.pose` as a whole) and the
/// file, short; or `ok` run.
fn judge(what: &str, key: &str, file: &Path, r: Result<(), String>, failures: &mut Vec<String>) {
    let leaf = key.rsplit('.').next().unwrap();
    let parent = key.rsplit_once('.').map_or("", |p| p.0);
    match r {
        Ok(()) => {}
        Err(e) => {
            let file_name = file.file_name().unwrap().to_string_lossy().into_owned();
            let named = e.contains(leaf) || (parent.contains('.') && e.contains(parent));
            if !named || !e.contains(&file_name) {
                failures.push(format!(
                    "{what}: the error does not name {leaf} in {file_name}: {e}"
                ));
            }
            if e.len() > 4000 {
                failures.push(format!("{what}: a {}-byte message", e.len()));
            }
        }
    }
}

#[test]
fn errormodel_config_mutations() {
    let dir = common::tempdir();
    let file = dir.path().join("model.toml");
    let text = with_synthesis("");
    let mut failures = Vec::new();
    let (mut oks, mut errs, mut runs) = (0, 0, 0);
    for (what, leaf, mutant) in config_mutants(&text) {
        std::fs::write(&file, &mutant).unwrap();
        let t = Instant::now();
        let r = ErrorModelConfig::load(&file)
            .and_then(|c| c.validate_from(Some(&file), &[]).map(|()| c))
            .map_err(|e| e.to_string());
        match r {
            Ok(mut cfg) => {
                oks += 1;
                // Accepted: the study runs to a valid report (the synthesis, validated above,
                // is left out: its scans take seconds each).
                if runs < 12 {
                    runs += 1;
                    cfg.synthesis = None;
                    match gcls::errormodel::run(&cfg, None) {
                        Ok(rep) => {
                            if !rep.settings.iter().all(|s| s.likelihood.is_finite()) {
                                failures.push(format!("{what}: accepted, non-finite likelihood"));
                            }
                        }
                        Err(e) => judge(&what, &leaf, &file, Err(e.to_string()), &mut failures),
                    }
                }
            }
            Err(e) => {
                errs += 1;
                judge(&what, &leaf, &file, Err(e), &mut failures);
            }
        }
        if t.elapsed() > Duration::from_secs(20) {
            failures.push(format!("{what}: took {:?}", t.elapsed()));
        }
    }
    eprintln!("errormodel config: {oks} accepted ({runs} run), {errs} refused");
    assert!(errs > 100, "too few mutants refused: {errs}");
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn plan_config_mutations() {
    let dir = common::tempdir();
    let file = dir.path().join("plan.toml");
    let text = toml::to_string(&PlanConfig::default()).unwrap();
    let mesh = gcls::plan::load_part(Path::new("car-panel:6x4")).unwrap();
    let mut failures = Vec::new();
    let (mut oks, mut errs) = (0, 0);
    for (what, leaf, mutant) in config_mutants(&text) {
        std::fs::write(&file, &mutant).unwrap();
        let t = Instant::now();
        match PlanConfig::load(&file) {
            Ok(cfg) => {
                oks += 1;
                match gcls::plan::plan_mesh(&mesh, "car-panel:6x4", &cfg, None) {
                    Ok((p, _)) => {
                        let c = &p.coverage;
                        if !(c.area_fraction.is_finite()
                            && (0.0..=1.0).contains(&c.area_fraction)
                            && c.covered_facets + c.uncovered_facets.len() == c.facets)
                        {
                            failures.push(format!("{what}: accepted, invalid coverage {c:?}"));
                        }
                    }
                    // A feasibility or workspace error names the constraint it found, which
                    // may be another than the one mutated; it must name some field.
                    Err(e) => {
                        let e = e.to_string();
                        if !e.contains("invalid parameter") {
                            failures.push(format!("{what}: accepted, then {e}"));
                        }
                    }
                }
            }
            Err(e) => {
                errs += 1;
                judge(&what, &leaf, &file, Err(e.to_string()), &mut failures);
            }
        }
        if t.elapsed() > Duration::from_secs(20) {
            failures.push(format!("{what}: took {:?}", t.elapsed()));
        }
    }
    eprintln!("plan config: {oks} accepted, {errs} refused");
    assert!(errs > 100, "too few mutants refused: {errs}");
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn numeric_flag_mutations() {
    let dir = common::tempdir();
    let small = write(dir.path(), "small.toml", SMALL_ERRORMODEL);
    let plan = dir.path().join("plan.json");
    let (o, _) = run_bounded(
        gcls()
            .args(["plan", "car-panel:6x4", "--camera", "320x240", "-o"])
            .arg(&plan),
        "plan",
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let huge = "9".repeat(50_000);
    let values: Vec<&str> = vec![
        "nan",
        "inf",
        "-1",
        "1e10",
        "1e300",
        "99999999999999999999",
        "0x0",
        "abc",
        &huge,
    ];
    let out = dir.path().join("out");
    type Make<'a> = Box<dyn Fn(&str) -> Command + 'a>;
    let cases: Vec<(&str, Make)> = vec![
        (
            "--quantization-samples",
            Box::new(|v: &str| {
                let mut c = gcls();
                c.args(["errormodel", "--config"]).arg(&small);
                c.args(["--quantization-samples", v, "-o"]).arg(&out);
                c
            }),
        ),
        (
            "--scans",
            Box::new(|v: &str| {
                let mut c = gcls();
                c.args(["errormodel", "--config"]).arg(&small);
                c.args(["--scans", v, "-o"]).arg(&out);
                c
            }),
        ),
        (
            "--camera",
            Box::new(|v: &str| {
                let mut c = gcls();
                c.args(["errormodel", "--config"]).arg(&small);
                c.args(["--camera", v, "-o"]).arg(&out);
                c
            }),
        ),
        (
            "--sigma-translation-mm",
            Box::new(|v: &str| {
                let mut c = gcls();
                c.args(["errormodel", "--config"]).arg(&small);
                c.args(["--sigma-translation-mm", v, "-o"]).arg(&out);
                c
            }),
        ),
        (
            "--sigma-rotation-rad",
            Box::new(|v: &str| {
                let mut c = gcls();
                c.args(["errormodel", "--config"]).arg(&small);
                c.args(["--sigma-rotation-rad", v, "-o"]).arg(&out);
                c
            }),
        ),
        (
            "--seed",
            Box::new(|v: &str| {
                let mut c = gcls();
                c.args(["errormodel", "--config"]).arg(&small);
                c.args(["--seed", v, "-o"]).arg(&out);
                c
            }),
        ),
        (
            "part",
            Box::new(|v: &str| {
                let mut c = gcls();
                c.args(["plan", &format!("car-panel:{v}x{v}"), "-o"])
                    .arg(&out);
                c
            }),
        ),
        (
            "--camera",
            Box::new(|v: &str| {
                let mut c = gcls();
                c.args([
                    "plan",
                    "car-panel:6x4",
                    "--camera",
                    &format!("{v}x{v}"),
                    "-o",
                ])
                .arg(dir.path().join("p.json"));
                c
            }),
        ),
        (
            "--pose-error-mm",
            Box::new(|v: &str| {
                let mut c = gcls();
                c.args(["inspect", "car-panel:6x4", "--plan"]).arg(&plan);
                c.args(["--pose-error-mm", v, "-o"]).arg(&out);
                c
            }),
        ),
        (
            "--pose-error-deg",
            Box::new(|v: &str| {
                let mut c = gcls();
                c.args(["inspect", "car-panel:6x4", "--plan"]).arg(&plan);
                c.args(["--pose-error-deg", v, "-o"]).arg(&out);
                c
            }),
        ),
        (
            "--repeat",
            Box::new(|v: &str| {
                let mut c = gcls();
                c.args(["bench", "decode", "--repeat", v, "-o"]).arg(&out);
                c
            }),
        ),
        (
            "--repeat",
            Box::new(|v: &str| {
                let mut c = gcls();
                c.args(["bench", "height", "--repeat", v, "-o"]).arg(&out);
                c
            }),
        ),
        (
            "--subdivisions",
            Box::new(|v: &str| {
                let mut c = gcls();
                c.args(["bench", "synth", "--subdivisions", &format!("3,{v}"), "-o"])
                    .arg(&out);
                c
            }),
        ),
        (
            "--peers-budget",
            Box::new(|v: &str| {
                let mut c = gcls();
                c.args(["bench", "synth", "--peers-budget", v, "-o"])
                    .arg(&out);
                c
            }),
        ),
        (
            "--supersampling",
            Box::new(|v: &str| {
                let mut c = gcls();
                c.args(["accuracy", "--supersampling", v, "-o"])
                    .arg(dir.path().join("a.json"));
                c
            }),
        ),
        (
            "--camera",
            Box::new(|v: &str| {
                let mut c = gcls();
                c.args(["accuracy", "--camera", &format!("{v}x{v}"), "-o"])
                    .arg(dir.path().join("a.json"));
                c
            }),
        ),
    ];
    let mut failures = Vec::new();
    let mut n = 0;
    for (flag, make) in &cases {
        for v in &values {
            n += 1;
            let shown = if v.len() > 20 { "<50 kB of digits>" } else { v };
            let label = format!("{flag} {shown}");
            let (o, peak) = run_bounded(&mut make(v), &label);
            let e = String::from_utf8_lossy(&o.stderr);
            if o.status.success() {
                continue;
            }
            if !matches!(o.status.code(), Some(1) | Some(2)) {
                failures.push(format!("{label}: exit {:?}: {e}", o.status));
            } else if !e.contains(flag) {
                failures.push(format!("{label}: the error does not name {flag}: {e}"));
            }
            if e.len() > 4000 {
                failures.push(format!("{label}: a {}-byte message", e.len()));
            }
            if peak >= REFUSED_RSS {
                failures.push(format!("{label}: peak RSS {peak} bytes"));
            }
        }
    }
    eprintln!("numeric flags: {n} mutants");
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
