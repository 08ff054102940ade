//! Reliability of outputs: signals at random moments in every command (exit code, time to exit,
//! files left), outputs that alias inputs, foreign files in an output, concurrent writers,
//! stale `.partial` cleanup, long and hostile names. Every case spawns the release binary on
//! small synthesized stacks; docs/outputs.md states the rules these tests check.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

mod common;

use common::cli::{failed_with, ok, partials, plane_scans, run, scene_text, Fixture};

/// How long a process may take to exit after SIGINT/SIGTERM. The promise is 1 s; the test
/// allows 3 s because up to seven builds share this machine's two cores.
const EXIT_TOLERANCE: Duration = Duration::from_secs(3);

fn gcls(device: &str) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_gcls"));
    c.args(["--device", device]);
    c
}

fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let dir = common::tempdir();
        let root = dir.path().to_path_buf();
        plane_scans(&root, &|| gcls("cpu"));
        std::fs::write(root.join("big.toml"), scene_text(640, 480, 7.0)).unwrap();
        ok(&run(gcls("cpu")
            .arg("synth")
            .arg(root.join("big.toml"))
            .arg("-o")
            .arg(root.join("big"))));
        Fixture { _dir: dir, root }
    })
}

/// A file's inode: a replaced file gets a new one (the bytes may repeat within a second).
fn inode(p: &Path) -> u64 {
    use std::os::unix::fs::MetadataExt;
    std::fs::metadata(p).unwrap().ino()
}

/// The id in a directory's ownership marker.
fn marker_id(dir: &Path) -> Option<String> {
    let text = std::fs::read_to_string(dir.join(".gcls-output")).ok()?;
    let v: serde_json::Value = serde_json::from_str(&text).ok()?;
    Some(v["id"].as_str()?.to_string())
}

/// Sends `signal` to `child` after `delay`; returns its exit status (128 + signal for one that
/// died of it before installing the handler), how long after the signal it exited, and stderr.
fn interrupt(mut child: Child, delay: Duration, signal: i32) -> (i32, Duration, String) {
    std::thread::sleep(delay);
    let sent = Instant::now();
    // SAFETY: signals a child this test spawned and has not reaped.
    unsafe { libc::kill(child.id() as libc::pid_t, signal) };
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if sent.elapsed() > Duration::from_secs(30) {
            let _ = child.kill();
            panic!("gcls did not exit within 30 s of signal {signal}");
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    let took = sent.elapsed();
    let mut err = String::new();
    use std::io::Read;
    if let Some(mut e) = child.stderr.take() {
        let _ = e.read_to_string(&mut err);
    }
    use std::os::unix::process::ExitStatusExt;
    let code = status
        .code()
        .or_else(|| status.signal().map(|s| 128 + s))
        .unwrap();
    (code, took, err)
}

/// Runs `make_cmd(out)` with an earlier output already at `out`, signals it at `delay`, and
/// checks the outcome: exit 128 + signal with the earlier output intact and the matching
/// message, or exit 0 with the new output complete; within [`EXIT_TOLERANCE`]; no `.partial`.
fn check_interrupted(
    label: &str,
    make_cmd: &dyn Fn(&Path) -> Command,
    out_parent: &Path,
    out: &Path,
    delay: Duration,
    signal: i32,
) {
    let before = marker_id(out);
    let mut c = make_cmd(out);
    let child = c
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let (code, took, err) = interrupt(child, delay, signal);
    eprintln!("{label}: exit {code}, {took:?} after the signal");
    assert!(
        took < EXIT_TOLERANCE,
        "{label}: exited {took:?} after signal {signal} (tolerance {EXIT_TOLERANCE:?}): {err}"
    );
    match code {
        0 => {
            let after = marker_id(out);
            assert!(
                after.is_some() && after != before,
                "{label}: exit 0 but no new output: {err}"
            );
            if err.contains("interrupted") {
                panic!("{label}: exit 0 but the message says interrupted: {err}");
            }
        }
        c if c == 128 + signal => {
            assert_eq!(
                marker_id(out),
                before,
                "{label}: interrupted, but the earlier output changed: {err}"
            );
            assert!(
                err.is_empty() || err.contains("stopped before the commit point"),
                "{label}: exit {c} but the message does not say it stopped: {err}"
            );
        }
        c => panic!("{label}: exit {c} after signal {signal} at {delay:?}: {err}"),
    }
    let left = partials(out_parent);
    assert!(left.is_empty(), "{label}: left {left:?}");
}

#[test]
fn signals_at_random_moments_stop_decode_measure_synth_calibrate_cleanly() {
    let f = fixture();
    let work = common::tempdir();
    let mut rng = common::Lcg(14);
    for device in common::devices() {
        let big = f.path("big");
        let cal = f.path("cal.gcal");
        let decode = move |out: &Path| {
            let mut c = gcls(device);
            c.arg("decode").arg(&big).arg("-o").arg(out);
            c
        };
        let part = f.path("part");
        let cal2 = cal.clone();
        let measure = move |out: &Path| {
            let mut c = gcls(device);
            c.arg("measure")
                .arg(&part)
                .arg("--calib")
                .arg(&cal2)
                .arg("-o")
                .arg(out);
            c
        };
        let scene = f.path("big.toml");
        let synth = move |out: &Path| {
            let mut c = gcls(device);
            c.arg("synth").arg(&scene).arg("-o").arg(out);
            c
        };
        /// A command's name and how to build it for an output path.
        type Case<'a> = (&'a str, &'a dyn Fn(&Path) -> Command);
        let cases: [Case; 3] = [
            ("decode", &decode),
            ("measure", &measure),
            ("synth", &synth),
        ];
        for (name, cmd) in cases {
            let out = work.path().join(format!("{name}-{device}"));
            ok(&run(&mut cmd(&out)));
            for k in 0..3 {
                let delay = Duration::from_millis((rng.next() * 600.0) as u64);
                let signal = if k % 2 == 0 {
                    libc::SIGINT
                } else {
                    libc::SIGTERM
                };
                let label = format!("{name} --device {device} signal {signal} at {delay:?}");
                check_interrupted(&label, cmd, work.path(), &out, delay, signal);
            }
        }
        // calibrate writes two files; after an interrupt both are the old ones or both new.
        let cfg = f.path("cal.toml");
        let gcal = work.path().join(format!("c-{device}.gcal"));
        ok(&run(gcls(device)
            .arg("calibrate")
            .arg(&cfg)
            .arg("-o")
            .arg(&gcal)));
        let json = work.path().join(format!("c-{device}.gcal.json"));
        for k in 0..3 {
            let old = (inode(&gcal), inode(&json));
            let delay = Duration::from_millis((rng.next() * 700.0) as u64);
            let signal = if k % 2 == 0 {
                libc::SIGINT
            } else {
                libc::SIGTERM
            };
            let child = gcls(device)
                .arg("calibrate")
                .arg(&cfg)
                .arg("-o")
                .arg(&gcal)
                .stdout(Stdio::null())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap();
            let (code, took, err) = interrupt(child, delay, signal);
            assert!(took < EXIT_TOLERANCE, "calibrate: {took:?}: {err}");
            let new = (inode(&gcal), inode(&json));
            if code == 0 {
                assert!(
                    new.0 != old.0 && new.1 != old.1,
                    "calibrate exit 0, old files: {err}"
                );
            } else {
                assert_eq!(code, 128 + signal, "calibrate: {err}");
                assert!(
                    new == old,
                    "calibrate interrupted ({code}) but its files changed: {err}"
                );
            }
            assert!(partials(work.path()).is_empty(), "calibrate left partials");
        }
    }
}

#[test]
fn signals_stop_every_other_command() {
    let f = fixture();
    let work = common::tempdir();
    let w = work.path();
    let assets = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets");
    let mut rng = common::Lcg(143);
    // Commands that run for seconds or more: a signal in the first second lands before their
    // commit point, so they must exit 130/143 and write nothing.
    for device in common::devices() {
        let cases: Vec<(&str, Vec<std::ffi::OsString>, PathBuf)> = vec![
            (
                "demo",
                vec![
                    "demo".into(),
                    "--assets".into(),
                    assets.clone().into(),
                    "-o".into(),
                    w.join("demo").into(),
                ],
                w.join("demo"),
            ),
            (
                "accuracy",
                vec![
                    "accuracy".into(),
                    "--quick".into(),
                    "-o".into(),
                    w.join("acc.json").into(),
                ],
                w.join("acc.json"),
            ),
            (
                "bench",
                vec![
                    "bench".into(),
                    "decode".into(),
                    "--quick".into(),
                    "--no-peers".into(),
                    "-o".into(),
                    w.join("b.json").into(),
                ],
                w.join("b.json"),
            ),
            (
                "patterns",
                vec![
                    "patterns".into(),
                    "--projector".into(),
                    "4096x2160".into(),
                    "--axes".into(),
                    "columns,rows".into(),
                    "-o".into(),
                    w.join("pat").into(),
                ],
                w.join("pat"),
            ),
            (
                "errormap",
                vec![
                    "errormap".into(),
                    f.path("m").into(),
                    "--mesh".into(),
                    assets.join("scenes/bunny.toml").into(),
                    "-o".into(),
                    w.join("em").into(),
                ],
                w.join("em"),
            ),
        ];
        for (k, (name, args, out)) in cases.into_iter().enumerate() {
            let delay = Duration::from_millis(50 + (rng.next() * 250.0) as u64);
            let signal = if k % 2 == 0 {
                libc::SIGTERM
            } else {
                libc::SIGINT
            };
            let child = gcls(device)
                .args(&args)
                .stdout(Stdio::null())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap();
            let (code, took, err) = interrupt(child, delay, signal);
            let label = format!("{name} --device {device} signal {signal} at {delay:?}");
            eprintln!("{label}: exit {code}, {took:?} after the signal");
            assert!(took < EXIT_TOLERANCE, "{label}: {took:?}: {err}");
            if code == 0 {
                assert!(out.exists(), "{label}: exit 0 without output: {err}");
                let _ = std::fs::remove_dir_all(&out).or_else(|_| std::fs::remove_file(&out));
            } else {
                assert_eq!(code, 128 + signal, "{label}: {err}");
                assert!(
                    !out.exists(),
                    "{label}: interrupted but {out:?} exists: {err}"
                );
            }
            assert!(partials(w).is_empty(), "{label}: left {:?}", partials(w));
        }
    }
    // stack: writes DIR/stack.json; a signal leaves the old one or the complete new one.
    let dir = w.join("frames");
    std::fs::create_dir(&dir).unwrap();
    for e in std::fs::read_dir(f.path("part")).unwrap().flatten() {
        if e.path().extension().is_some_and(|x| x == "png") {
            std::fs::copy(e.path(), dir.join(e.file_name())).unwrap();
        }
    }
    // The pattern manifest of the projected set, taken from the synthesized stack.
    let stack: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(f.path("part/stack.json")).unwrap()).unwrap();
    let patterns = w.join("patterns.json");
    std::fs::write(
        &patterns,
        serde_json::json!({"format": "gcls-patterns", "version": 1, "pattern": stack["pattern"], "frames": stack["frames"]}).to_string(),
    )
    .unwrap();
    ok(&run(gcls("cpu")
        .arg("stack")
        .arg(&dir)
        .arg("--patterns")
        .arg(&patterns)));
    for k in 0..3 {
        let delay = Duration::from_millis((rng.next() * 200.0) as u64);
        let signal = if k % 2 == 0 {
            libc::SIGINT
        } else {
            libc::SIGTERM
        };
        let child = gcls("cpu")
            .arg("stack")
            .arg(&dir)
            .arg("--patterns")
            .arg(&patterns)
            .arg("--force")
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let (code, took, err) = interrupt(child, delay, signal);
        assert!(took < EXIT_TOLERANCE, "stack: {took:?}");
        assert!(
            code == 0 || code == 128 + signal,
            "stack: exit {code}: {err}"
        );
        if let Ok(text) = std::fs::read_to_string(dir.join("stack.json")) {
            serde_json::from_str::<serde_json::Value>(&text).expect("stack.json complete");
        }
        assert!(partials(&dir).is_empty(), "stack left partials");
    }
}

#[test]
fn an_output_that_aliases_an_input_is_refused() {
    let f = fixture();
    let work = common::tempdir();
    let w = work.path();
    let s = f.path("part");
    let count = |d: &Path| std::fs::read_dir(d).unwrap().count();
    let files_before = count(&s);
    let decode = |out: &Path| run(gcls("cpu").arg("decode").arg(&s).arg("-o").arg(out));
    failed_with(&decode(&s), "never writes over its inputs");
    failed_with(&decode(&s.join("sub")), "lies inside the input");
    failed_with(&decode(&s.join("truth")), "lies inside the input");
    failed_with(&decode(&f.root), "contains the input");
    // Through a symlink and through `..`.
    std::os::unix::fs::symlink(&s, w.join("link")).unwrap();
    failed_with(&decode(&w.join("link")), "is the input");
    failed_with(&decode(&s.join("truth/..")), "input");
    failed_with(&decode(&f.root.join("missing/../part")), "is the input");
    assert!(!f.root.join("missing").exists());
    failed_with(
        &run(gcls("cpu")
            .arg("measure")
            .arg(&s)
            .arg("--calib")
            .arg(f.path("cal.gcal"))
            .arg("-o")
            .arg(&s)),
        "is the input",
    );
    failed_with(
        &run(gcls("cpu")
            .arg("measure")
            .arg(w.join("link"))
            .arg("--calib")
            .arg(f.path("cal.gcal"))
            .arg("-o")
            .arg(f.path("cal.gcal"))),
        "is the input",
    );
    let m = f.path("m");
    let m_id = marker_id(&m);
    failed_with(
        &run(gcls("cpu")
            .arg("errormap")
            .arg(&m)
            .arg("--mesh")
            .arg(f.path("part.toml"))
            .arg("-o")
            .arg(&m)),
        "is the input",
    );
    assert_eq!(marker_id(&m), m_id, "errormap replaced its input");
    failed_with(
        &run(gcls("cpu")
            .arg("synth")
            .arg(f.path("part.toml"))
            .arg("-o")
            .arg(f.path("part.toml"))),
        "is the input",
    );
    let cfg = f.path("cal.toml");
    let cfg_text = std::fs::read(&cfg).unwrap();
    failed_with(
        &run(gcls("cpu").arg("calibrate").arg(&cfg).arg("-o").arg(&cfg)),
        "is the input",
    );
    failed_with(
        &run(gcls("cpu")
            .arg("calibrate")
            .arg(&cfg)
            .arg("-o")
            .arg(f.path("p00/stack.json"))),
        "input",
    );
    assert_eq!(std::fs::read(&cfg).unwrap(), cfg_text);
    assert_eq!(count(&s), files_before, "the stack lost files");
    assert!(s.join("stack.json").is_file() && s.join("truth/xyz.npy").is_file());
    assert!(partials(&f.root).is_empty() && partials(w).is_empty());
}

#[test]
fn calibrate_overwrites_only_its_own_files_and_commits_both_or_neither() {
    let f = fixture();
    let work = common::tempdir();
    let w = work.path();
    let cfg = f.path("cal.toml");
    let cal = |out: &Path| run(gcls("cpu").arg("calibrate").arg(&cfg).arg("-o").arg(out));
    // A file gcls did not write is left alone.
    let txt = w.join("notes.txt");
    std::fs::write(&txt, "my notes").unwrap();
    failed_with(&cal(&txt), "does not overwrite files it did not write");
    assert_eq!(std::fs::read_to_string(&txt).unwrap(), "my notes");
    assert!(!w.join("notes.txt.json").exists());
    // x.gcal.json a directory: refused before anything is written, no x.gcal left.
    std::fs::create_dir(w.join("x.gcal.json")).unwrap();
    failed_with(&cal(&w.join("x.gcal")), "is a directory");
    assert!(!w.join("x.gcal").exists(), "x.gcal left behind");
    // A JSON file of another kind beside the .gcal is not replaced either.
    std::fs::write(w.join("y.gcal.json"), "{\"name\": \"mine\"}").unwrap();
    failed_with(&cal(&w.join("y.gcal")), "is not a JSON report");
    assert!(!w.join("y.gcal").exists());
    // Its own earlier output is replaced.
    ok(&cal(&w.join("z.gcal")));
    ok(&cal(&w.join("z.gcal")));
    assert!(partials(w).is_empty(), "left {:?}", partials(w));
}

#[test]
fn foreign_files_in_an_output_are_named_and_kept() {
    let f = fixture();
    let work = common::tempdir();
    let w = work.path();
    let decode = |out: &Path| {
        run(gcls("cpu")
            .arg("decode")
            .arg(f.path("part"))
            .arg("-o")
            .arg(out))
    };
    // An empty marker does not make a directory gcls's.
    let fake = w.join("fake");
    std::fs::create_dir(&fake).unwrap();
    std::fs::write(fake.join(".gcls-output"), "").unwrap();
    std::fs::write(fake.join("important.doc"), "x").unwrap();
    failed_with(&decode(&fake), "not one this gcls writes");
    assert!(fake.join("important.doc").is_file());
    // A forged marker with a file list that omits the user's file.
    std::fs::write(
        fake.join(".gcls-output"),
        r#"{"format":"gcls-output","version":1,"id":"x","gcls_version":"0","created_unix_s":0,"files":[]}"#,
    )
    .unwrap();
    failed_with(&decode(&fake), "important.doc");
    assert!(fake.join("important.doc").is_file());
    // No marker at all.
    let plain = w.join("plain");
    std::fs::create_dir(&plain).unwrap();
    std::fs::write(plain.join("a.txt"), "x").unwrap();
    failed_with(&decode(&plain), "has no .gcls-output marker");
    // A real output with a file added, or a file changed: refused, naming it.
    let out = w.join("out");
    ok(&decode(&out));
    std::fs::write(out.join("my-notes.txt"), "keep me").unwrap();
    std::fs::create_dir(out.join("sub")).unwrap();
    std::fs::write(out.join("sub/also.txt"), "keep me").unwrap();
    let e = failed_with(&decode(&out), "did not write");
    assert!(
        e.contains("my-notes.txt") && e.contains("sub/also.txt"),
        "{e}"
    );
    std::fs::remove_file(out.join("my-notes.txt")).unwrap();
    std::fs::remove_dir_all(out.join("sub")).unwrap();
    std::fs::write(out.join("summary.json"), "{}").unwrap();
    failed_with(&decode(&out), "changed since gcls wrote them: summary.json");
    assert_eq!(
        std::fs::read_to_string(out.join("summary.json")).unwrap(),
        "{}"
    );
    // A file where a directory goes.
    failed_with(&decode(&w.join("fake/important.doc")), "is a file");
    assert!(partials(w).is_empty(), "left {:?}", partials(w));
}

#[test]
fn replacement_keeps_a_complete_output_and_a_unique_marker() {
    let f = fixture();
    let work = common::tempdir();
    let out = work.path().join("out");
    let decode = || {
        run(gcls("cpu")
            .arg("decode")
            .arg(f.path("part"))
            .arg("-o")
            .arg(&out))
    };
    ok(&decode());
    let first = marker_id(&out).expect("marker");
    let marker: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join(".gcls-output")).unwrap()).unwrap();
    let files = marker["files"].as_array().unwrap();
    for entry in files {
        let p = out.join(entry["path"].as_str().unwrap());
        assert_eq!(
            std::fs::metadata(&p).unwrap().len(),
            entry["bytes"].as_u64().unwrap(),
            "{p:?}"
        );
    }
    assert!(files.iter().any(|e| e["path"] == "summary.json"));
    // While another run replaces it, a watcher sees the old or the new output, never neither.
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let (s2, o2) = (stop.clone(), out.clone());
    let watcher = std::thread::spawn(move || {
        let mut missing = 0;
        while !s2.load(std::sync::atomic::Ordering::SeqCst) {
            if !o2.join("summary.json").is_file() || !o2.join(".gcls-output").is_file() {
                missing += 1;
            }
        }
        missing
    });
    ok(&decode());
    stop.store(true, std::sync::atomic::Ordering::SeqCst);
    assert_eq!(
        watcher.join().unwrap(),
        0,
        "the output was missing during replacement"
    );
    let second = marker_id(&out).expect("marker");
    assert_ne!(first, second, "each output has its own id");
    assert!(partials(work.path()).is_empty());
}

#[test]
fn concurrent_writers_give_one_output_and_a_clear_error() {
    let f = fixture();
    let work = common::tempdir();
    let out = work.path().join("out");
    for _ in 0..3 {
        let spawn = || {
            gcls("cpu")
                .arg("decode")
                .arg(f.path("big"))
                .arg("-o")
                .arg(&out)
                .stdout(Stdio::null())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap()
        };
        let (a, b) = (spawn(), spawn());
        let (a, b) = (a.wait_with_output().unwrap(), b.wait_with_output().unwrap());
        let wins = [&a, &b].iter().filter(|o| o.status.success()).count();
        assert!(wins >= 1, "neither writer succeeded");
        for o in [&a, &b] {
            if !o.status.success() {
                let e = String::from_utf8_lossy(&o.stderr);
                assert!(
                    e.contains("another gcls process") || e.contains("written by another process"),
                    "unclear error: {e}"
                );
            }
        }
        assert!(marker_id(&out).is_some() && out.join("summary.json").is_file());
        assert!(
            partials(work.path()).is_empty(),
            "left {:?}",
            partials(work.path())
        );
    }
}

#[test]
fn stale_partials_are_cleaned_and_live_ones_respected() {
    let f = fixture();
    let work = common::tempdir();
    let w = work.path();
    let out = w.join("out");
    let decode = |device: &str| {
        run(gcls(device)
            .arg("decode")
            .arg(f.path("big"))
            .arg("-o")
            .arg(&out))
    };
    // SIGKILL cannot be handled: what it leaves, the next run removes.
    let child = gcls("cpu")
        .arg("decode")
        .arg(f.path("big"))
        .arg("-o")
        .arg(&out)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let (code, _, _) = interrupt(child, Duration::from_millis(300), libc::SIGKILL);
    assert!(code == 137 || code == 0, "exit {code}");
    // Forged leftovers of dead processes: a directory, a file, an old output set aside.
    let dead = "gcls4194999-1";
    std::fs::create_dir(w.join(format!(".out.{dead}.abc123.partial"))).unwrap();
    std::fs::write(w.join(format!(".out.{dead}.abc123.partial/x.png")), "x").unwrap();
    std::fs::write(w.join(format!(".other.json.{dead}.zz9zz9.partial")), "x").unwrap();
    ok(&decode("cpu"));
    assert!(partials(w).is_empty(), "left {:?}", partials(w));
    // A partial of a live process (this test) blocks a second writer with a clear error.
    let me = std::process::id();
    let stat = std::fs::read_to_string(format!("/proc/{me}/stat")).unwrap();
    let start: u64 = stat[stat.rfind(')').unwrap() + 1..]
        .split_whitespace()
        .nth(19)
        .unwrap()
        .parse()
        .unwrap();
    let live = w.join(format!(".out.gcls{me}-{start}.qwe123.partial"));
    std::fs::create_dir(&live).unwrap();
    failed_with(&decode("cpu"), &format!("another gcls process (pid {me})"));
    assert!(live.is_dir(), "a live process's partial was removed");
    std::fs::remove_dir(&live).unwrap();
    // The same pid with another start time is a different, dead process.
    let reused = w.join(format!(".out.gcls{me}-{}.qwe123.partial", start + 1));
    std::fs::create_dir(&reused).unwrap();
    ok(&decode("cpu"));
    assert!(!reused.exists());
}

#[test]
fn symlinked_long_and_hostile_output_names() {
    let f = fixture();
    let work = common::tempdir();
    let w = work.path();
    let decode = |out: &Path| {
        run(gcls("cpu")
            .arg("decode")
            .arg(f.path("part"))
            .arg("-o")
            .arg(out))
    };
    // A dangling symlink: the output goes where it points; nothing partial is left.
    std::os::unix::fs::symlink(w.join("real/target"), w.join("dangling")).unwrap();
    ok(&decode(&w.join("dangling")));
    assert!(w.join("real/target/summary.json").is_file());
    assert!(w
        .join("dangling")
        .symlink_metadata()
        .unwrap()
        .file_type()
        .is_symlink());
    assert!(partials(w).is_empty(), "left {:?}", partials(w));
    // A 250-character name (NAME_MAX is 255): the temporary names must stay within it.
    let long = w.join("d".repeat(250));
    ok(&decode(&long));
    ok(&decode(&long));
    assert!(long.join("summary.json").is_file());
    let long_gcal = w.join(format!("{}.gcal", "c".repeat(245)));
    ok(&run(gcls("cpu")
        .arg("calibrate")
        .arg(f.path("cal.toml"))
        .arg("-o")
        .arg(&long_gcal)));
    assert!(partials(w).is_empty(), "left {:?}", partials(w));
    // Control characters in a file name are escaped in messages.
    let o = run(gcls("cpu")
        .arg("decode")
        .arg(w.join("bad\x1b[31mname\x07"))
        .arg("-o")
        .arg(w.join("o")));
    let e = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{e}");
    assert!(
        !e.contains('\x1b') && !e.contains('\x07'),
        "raw control characters: {e:?}"
    );
    assert!(e.contains("bad\\u{1b}[31mname\\u{7}"), "{e}");
}

/// Summaries record where their inputs will be, not the temporary directory an enclosing output
/// is assembled in: a measurement written inside another output (as the demo does) names the
/// committed paths.
#[test]
fn recorded_paths_name_the_committed_output() {
    use gcls::io::{recorded_path, OutputDir};
    let w = tempfile::tempdir().unwrap();
    let outer_target = w.path().join("run");
    let outer = OutputDir::create(&outer_target).unwrap();
    let stack = outer.subdir("scans/part").unwrap();
    assert!(stack.to_string_lossy().contains(".partial"), "{stack:?}");
    assert_eq!(
        recorded_path(&stack),
        outer_target.join("scans/part").display().to_string()
    );
    // An output assembled inside the first one maps through both levels.
    let inner_target = outer.path("measure/part");
    std::fs::create_dir_all(inner_target.parent().unwrap()).unwrap();
    let inner = OutputDir::create(&inner_target).unwrap();
    assert_eq!(
        recorded_path(&inner.path("points.ply")),
        outer_target
            .join("measure/part/points.ply")
            .display()
            .to_string()
    );
    inner.commit().unwrap();
    assert_eq!(
        recorded_path(&inner_target.join("points.ply")),
        outer_target
            .join("measure/part/points.ply")
            .display()
            .to_string()
    );
    outer.commit().unwrap();
    // Once committed, paths are shown as given.
    let done = outer_target.join("scans/part");
    assert_eq!(recorded_path(&done), done.display().to_string());
    assert_eq!(recorded_path(Path::new("rel/x")), "rel/x");
}
