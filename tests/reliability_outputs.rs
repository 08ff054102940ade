//! Reliability of every writer: `gcls plan`'s output, the file `GCLS_PEAK_RSS_FILE` names,
//! reports written twice, a file size limit, a full disk, a symlink loop, outputs refused
//! before any work, signals to benchmarks and the accuracy study (and their temporary data),
//! long echoed values, and a mutation run of hostile output targets across the commands.
//! Every case spawns the release binary on tiny synthesized inputs; docs/outputs.md states
//! the rules these tests check.

use std::os::unix::fs::FileTypeExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

mod common;

use common::cli::{failed_with, ok, partials, plane_scans, run, Fixture};

/// How long a process may take to exit after SIGINT/SIGTERM. The promise is 1 s; the test
/// allows 3 s because several builds share this machine's cores.
const EXIT_TOLERANCE: Duration = Duration::from_secs(3);

/// The binary under test: this build's, or the one `GCLS_TEST_BIN` names (to see a case fail
/// on a build without its fix).
fn bin() -> PathBuf {
    std::env::var_os("GCLS_TEST_BIN")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_BIN_EXE_gcls")))
}

fn gcls() -> Command {
    let mut c = Command::new(bin());
    c.args(["--device", "cpu"]);
    c.env_remove("GCLS_PEAK_RSS_FILE");
    c
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A 100 × 100 mm square (two triangles) as a Wavefront OBJ.
const SQUARE_OBJ: &str = "v -50 -50 0\nv 50 -50 0\nv 50 50 0\nv -50 50 0\nf 1 2 3\nf 1 3 4\n";

fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let dir = common::tempdir();
        let root = dir.path().to_path_buf();
        plane_scans(&root, &gcls);
        std::fs::write(root.join("square.obj"), SQUARE_OBJ).unwrap();
        std::fs::write(root.join("plan.toml"), "[search]\n").unwrap();
        ok(&run(gcls()
            .arg("plan")
            .arg(root.join("square.obj"))
            .arg("--config")
            .arg(root.join("plan.toml"))
            .arg("-o")
            .arg(root.join("plan.json"))));
        Fixture { _dir: dir, root }
    })
}

/// What is at `p`, to compare before and after: the type, a symlink's target, a file's bytes,
/// a directory's sorted entries (recursively, with sizes).
fn snapshot(p: &Path) -> String {
    let Ok(m) = std::fs::symlink_metadata(p) else {
        return "missing".into();
    };
    let t = m.file_type();
    if t.is_symlink() {
        format!("symlink to {:?}", std::fs::read_link(p).unwrap())
    } else if t.is_file() {
        format!("file {:?}", std::fs::read(p).unwrap())
    } else if t.is_dir() {
        let mut names: Vec<String> = std::fs::read_dir(p)
            .unwrap()
            .flatten()
            .map(|e| format!("{:?}: {}", e.file_name(), snapshot(&e.path())))
            .collect();
        names.sort();
        format!("dir [{}]", names.join(", "))
    } else if t.is_fifo() {
        "fifo".into()
    } else if t.is_char_device() {
        use std::os::unix::fs::MetadataExt;
        format!("char device {}", m.rdev())
    } else {
        "other".into()
    }
}

fn mkfifo(p: &Path) {
    use std::os::unix::ffi::OsStrExt;
    let c = std::ffi::CString::new(p.as_os_str().as_bytes()).unwrap();
    // SAFETY: a NUL-terminated path that lives across the call.
    assert_eq!(
        unsafe { libc::mkfifo(c.as_ptr(), 0o644) },
        0,
        "mkfifo {p:?}"
    );
}

/// A character device node like /dev/null (1, 3) at `p`; false where this user may not make one.
fn mknod_null(p: &Path) -> bool {
    use std::os::unix::ffi::OsStrExt;
    let c = std::ffi::CString::new(p.as_os_str().as_bytes()).unwrap();
    // SAFETY: a NUL-terminated path that lives across the call.
    unsafe { libc::mknod(c.as_ptr(), libc::S_IFCHR | 0o666, libc::makedev(1, 3)) == 0 }
}

#[test]
fn plan_writes_only_over_a_plan_it_wrote() {
    let f = fixture();
    let work = common::tempdir();
    let w = work.path();
    let obj = w.join("part.obj");
    std::fs::write(&obj, SQUARE_OBJ).unwrap();
    let config = w.join("plan.toml");
    std::fs::write(&config, "[search]\n").unwrap();
    let notes = w.join("notes.txt");
    std::fs::write(&notes, "my notes\n").unwrap();
    let png = w.join("picture.png");
    std::fs::copy(f.path("part/f000_white.png"), &png)
        .or_else(|_| {
            let any = std::fs::read_dir(f.path("part"))
                .unwrap()
                .flatten()
                .find(|e| e.path().extension().is_some_and(|x| x == "png"))
                .unwrap();
            std::fs::copy(any.path(), &png)
        })
        .unwrap();
    let fifo = w.join("fifo");
    mkfifo(&fifo);
    let mut targets = vec![
        (notes.clone(), "notes.txt"),
        (obj.clone(), "part.obj"),
        (config.clone(), "plan.toml"),
        (png.clone(), "picture.png"),
        (fifo.clone(), "FIFO"),
        (obj.join("plan.json"), "part.obj/plan.json"),
    ];
    let dev = w.join("null-device");
    if mknod_null(&dev) {
        targets.push((dev.clone(), "character device"));
    } else {
        eprintln!("note: cannot make a device node here; that case skipped");
    }
    for (target, what) in targets {
        let before = snapshot(&target);
        let o = run(gcls()
            .arg("plan")
            .arg(&obj)
            .arg("--config")
            .arg(&config)
            .arg("-o")
            .arg(&target));
        let e = failed_with(&o, &target.display().to_string());
        assert_eq!(snapshot(&target), before, "{what}: the target changed: {e}");
        assert!(partials(w).is_empty(), "{what}: left {:?}", partials(w));
    }
    // A plan gcls wrote is replaced.
    let plan = w.join("plan.json");
    ok(&run(gcls().arg("plan").arg(&obj).arg("-o").arg(&plan)));
    ok(&run(gcls().arg("plan").arg(&obj).arg("-o").arg(&plan)));
    assert!(partials(w).is_empty(), "left {:?}", partials(w));
}

#[test]
fn the_peak_memory_file_is_an_output_like_any_other() {
    let f = fixture();
    let work = common::tempdir();
    let w = work.path();
    let stack = w.join("S");
    let o = run(Command::new("cp").arg("-r").arg(f.path("part")).arg(&stack));
    ok(&o);
    let manifest = stack.join("stack.json");
    let before = snapshot(&manifest);
    // The command's own input.
    let o = run(gcls()
        .env("GCLS_PEAK_RSS_FILE", &manifest)
        .arg("decode")
        .arg(&stack)
        .arg("-o")
        .arg(w.join("o1")));
    let e = failed_with(&o, "GCLS_PEAK_RSS_FILE");
    assert!(e.contains(&manifest.display().to_string()), "{e}");
    assert_eq!(snapshot(&manifest), before);
    // A file gcls did not write: refused before any work (no output).
    let notes = w.join("notes.txt");
    std::fs::write(&notes, "my notes\n").unwrap();
    let o = run(gcls()
        .env("GCLS_PEAK_RSS_FILE", &notes)
        .arg("decode")
        .arg(&stack)
        .arg("-o")
        .arg(w.join("o2")));
    failed_with(&o, "notes.txt");
    assert_eq!(std::fs::read_to_string(&notes).unwrap(), "my notes\n");
    assert!(!w.join("o2").exists(), "the decode ran");
    // A FIFO and a directory.
    let fifo = w.join("fifo");
    mkfifo(&fifo);
    failed_with(
        &run(gcls()
            .env("GCLS_PEAK_RSS_FILE", &fifo)
            .arg("decode")
            .arg(&stack)
            .arg("-o")
            .arg(w.join("o3"))),
        "FIFO",
    );
    failed_with(
        &run(gcls()
            .env("GCLS_PEAK_RSS_FILE", w)
            .arg("decode")
            .arg(&stack)
            .arg("-o")
            .arg(w.join("o3"))),
        "is a directory",
    );
    // A fresh file, then the same file again: its own figure is replaced.
    let rss = w.join("rss.txt");
    for out in ["o4", "o5"] {
        ok(&run(gcls()
            .env("GCLS_PEAK_RSS_FILE", &rss)
            .arg("decode")
            .arg(&stack)
            .arg("-o")
            .arg(w.join(out))));
        let text = std::fs::read_to_string(&rss).unwrap();
        assert!(text.trim().parse::<u64>().unwrap() > 0, "{text:?}");
    }
    assert!(partials(w).is_empty(), "left {:?}", partials(w));
}

#[test]
fn a_file_size_limit_is_an_error_naming_the_file() {
    let f = fixture();
    let work = common::tempdir();
    let w = work.path();
    let bin = bin();
    // bash's `ulimit -f` counts 1024-byte blocks: 20 KiB, less than one 160x120 f32 map.
    let cases: Vec<(&str, Vec<PathBuf>, PathBuf)> = vec![
        (
            "decode",
            vec![f.path("part"), "-o".into(), w.join("o")],
            w.join("o"),
        ),
        (
            "calibrate",
            vec![f.path("cal.toml"), "-o".into(), w.join("c.gcal")],
            w.join("c.gcal"),
        ),
    ];
    for (cmd, args, out) in cases {
        let o = run(Command::new("bash")
            .arg("-c")
            .arg("ulimit -f 20; exec \"$@\"")
            .arg("bash")
            .arg(&bin)
            .args(["--device", "cpu", cmd])
            .args(&args));
        let e = failed_with(&o, "file size limit exceeded");
        assert!(
            e.contains(&w.display().to_string()),
            "{cmd}: no file named: {e}"
        );
        assert!(
            !e.contains(".partial"),
            "{cmd}: names a temporary file: {e}"
        );
        assert!(!out.exists(), "{cmd}: {out:?} exists");
        assert!(partials(w).is_empty(), "{cmd}: left {:?}", partials(w));
    }
}

/// Mounts a tmpfs of `kib` KiB at `dir`; false where this user may not.
fn mount_tmpfs(dir: &Path, kib: u32) -> bool {
    Command::new("mount")
        .args(["-t", "tmpfs", "-o", &format!("size={kib}k"), "tmpfs"])
        .arg(dir)
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

#[test]
fn a_full_disk_is_called_disk_full() {
    let f = fixture();
    let work = common::tempdir();
    let disk = work.path().join("disk");
    std::fs::create_dir(&disk).unwrap();
    if !mount_tmpfs(&disk, 64) {
        eprintln!("note: cannot mount a tmpfs here; the full-disk case skipped");
        return;
    }
    struct Unmount<'a>(&'a Path);
    impl Drop for Unmount<'_> {
        fn drop(&mut self) {
            let _ = Command::new("umount").arg(self.0).status();
        }
    }
    let _unmount = Unmount(&disk);
    // PNG frames (synth), maps (decode), a calibration file.
    let cases: Vec<Vec<std::ffi::OsString>> = vec![
        vec![
            "synth".into(),
            f.path("part.toml").into(),
            "-o".into(),
            disk.join("s").into(),
        ],
        vec![
            "decode".into(),
            f.path("part").into(),
            "-o".into(),
            disk.join("d").into(),
        ],
        vec![
            "calibrate".into(),
            f.path("cal.toml").into(),
            "-o".into(),
            disk.join("c.gcal").into(),
        ],
    ];
    for args in cases {
        let o = run(gcls().args(&args));
        let e = failed_with(&o, "disk full");
        assert!(!e.contains("cannot decode image"), "{e}");
        assert!(
            e.contains(&disk.display().to_string()),
            "no file named: {e}"
        );
        assert!(partials(&disk).is_empty(), "left {:?}", partials(&disk));
        assert_eq!(
            std::fs::read_dir(&disk).unwrap().count(),
            0,
            "{args:?} left files on the full disk"
        );
    }
}

#[test]
fn a_symlink_loop_is_called_a_symlink_loop() {
    let f = fixture();
    let work = common::tempdir();
    let w = work.path();
    std::os::unix::fs::symlink("loop", w.join("loop")).unwrap();
    std::os::unix::fs::symlink("b", w.join("a")).unwrap();
    std::os::unix::fs::symlink("a", w.join("b")).unwrap();
    for target in [w.join("loop"), w.join("a")] {
        let o = run(gcls()
            .arg("decode")
            .arg(f.path("part"))
            .arg("-o")
            .arg(&target));
        let e = failed_with(&o, "symlink loop");
        assert!(!e.contains("is a file"), "{e}");
        assert!(e.contains(&target.display().to_string()), "{e}");
        let o = run(gcls()
            .arg("calibrate")
            .arg(f.path("cal.toml"))
            .arg("-o")
            .arg(&target));
        failed_with(&o, "symlink loop");
    }
    assert!(partials(w).is_empty(), "left {:?}", partials(w));
}

#[test]
fn inspect_and_bench_refuse_their_output_before_any_work() {
    let f = fixture();
    let work = common::tempdir();
    let w = work.path();
    // Inspect: a plan without views fails once the work starts; a foreign output directory
    // must be refused first.
    let mut plan: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(f.path("plan.json")).unwrap()).unwrap();
    plan["views"] = serde_json::json!([]);
    let plan_path = w.join("empty-plan.json");
    std::fs::write(&plan_path, plan.to_string()).unwrap();
    let foreign = w.join("foreign");
    std::fs::create_dir(&foreign).unwrap();
    std::fs::write(foreign.join("keep.txt"), "mine").unwrap();
    let o = run(gcls()
        .arg("inspect")
        .arg(f.path("square.obj"))
        .arg("--plan")
        .arg(&plan_path)
        .arg("-o")
        .arg(&foreign));
    let e = failed_with(&o, "no .gcls-output marker");
    assert!(e.contains(&foreign.display().to_string()), "{e}");
    assert!(!e.contains("no views"), "{e}");
    // Bench: refused before the first stage prints.
    let notes = w.join("notes.txt");
    std::fs::write(&notes, "my notes\n").unwrap();
    for args in [
        vec!["bench", "decode", "--quick", "--no-peers"],
        vec!["bench", "height", "--camera", "64x48"],
        vec!["bench", "synth", "--quick", "--no-peers", "--no-cpu"],
    ] {
        let o = run(gcls().args(&args).arg("-o").arg(&notes));
        let e = failed_with(&o, "notes.txt");
        assert!(
            !e.contains("gcls bench:"),
            "{args:?}: the bench ran first: {e}"
        );
        assert_eq!(std::fs::read_to_string(&notes).unwrap(), "my notes\n");
    }
    let o = run(gcls().args(["bench", "--quick", "-o"]).arg(&foreign));
    let e = failed_with(&o, "no .gcls-output marker");
    assert!(!e.contains("gcls bench:"), "the suite ran first: {e}");
    // Synth: refused before the rendering.
    let o = run(gcls()
        .arg("synth")
        .arg(f.path("part.toml"))
        .arg("-o")
        .arg(&foreign));
    failed_with(&o, "no .gcls-output marker");
    assert_eq!(
        snapshot(&foreign.join("keep.txt")),
        "file [109, 105, 110, 101]"
    );
}

#[test]
fn a_report_written_twice_is_replaced() {
    let work = common::tempdir();
    let w = work.path();
    let out = w.join("a.json");
    let md = w.join("a.md");
    let acc = || {
        run(gcls()
            .args(["accuracy", "--quick", "--nominal-only", "-o"])
            .arg(&out))
    };
    ok(&acc());
    // The table's first line holds the run time: another run takes another time.
    let text = std::fs::read_to_string(&md).unwrap();
    let (first, rest) = text.split_once('\n').unwrap();
    let open = first.rfind('(').unwrap();
    let changed = format!("{}(98765 s)\n{rest}", &first[..open]);
    std::fs::write(&md, &changed).unwrap();
    ok(&acc());
    assert_ne!(std::fs::read_to_string(&md).unwrap(), changed);
    // A Markdown file that is not the study's table is not replaced.
    std::fs::write(&md, "# my notes\n").unwrap();
    let o = acc();
    failed_with(&o, "a.md");
    assert_eq!(std::fs::read_to_string(&md).unwrap(), "# my notes\n");
    assert!(partials(w).is_empty(), "left {:?}", partials(w));
}

/// The scratch directories of benchmarks under `tmp`.
fn scratch_dirs(tmp: &Path) -> Vec<PathBuf> {
    std::fs::read_dir(tmp)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            let n = p.file_name().unwrap().to_string_lossy();
            n.starts_with(".gcls-scratch.") && n.ends_with(".partial")
        })
        .collect()
}

/// Waits until a benchmark's scratch directory under `tmp` (not one of `old`) holds its
/// stack's manifest.
fn wait_for_scratch_stack(child: &mut Child, tmp: &Path, old: &[PathBuf]) {
    let t = Instant::now();
    loop {
        if scratch_dirs(tmp)
            .iter()
            .any(|d| !old.contains(d) && d.join("stack/stack.json").is_file())
        {
            return;
        }
        if let Some(s) = child.try_wait().unwrap() {
            panic!("the bench exited ({s}) before writing its stack");
        }
        assert!(
            t.elapsed() < Duration::from_secs(600),
            "no stack after 600 s"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Sends `signal` to `child` now; returns its exit code and how long it took to exit.
fn signal_and_wait(child: &mut Child, signal: i32) -> (i32, Duration) {
    let sent = Instant::now();
    // SAFETY: signals a child this test spawned and has not reaped.
    unsafe { libc::kill(child.id() as libc::pid_t, signal) };
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if sent.elapsed() > Duration::from_secs(60) {
            let _ = child.kill();
            panic!("gcls did not exit within 60 s of signal {signal}");
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    use std::os::unix::process::ExitStatusExt;
    let code = status
        .code()
        .or_else(|| status.signal().map(|s| 128 + s))
        .unwrap();
    (code, sent.elapsed())
}

fn read_stderr(child: &mut Child) -> String {
    let mut err = String::new();
    use std::io::Read;
    if let Some(mut e) = child.stderr.take() {
        let _ = e.read_to_string(&mut err);
    }
    err
}

#[test]
fn signals_stop_benchmarks_and_remove_their_temporary_data() {
    let work = common::tempdir();
    let w = work.path();
    let tmp = w.join("tmp");
    std::fs::create_dir(&tmp).unwrap();
    let bench = |args: &[&str], out: &Path| {
        gcls()
            .env("TMPDIR", &tmp)
            .args(args)
            .arg("-o")
            .arg(out)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    };
    let cases: [(&[&str], PathBuf, i32); 2] = [
        (
            &["bench", "decode", "--quick", "--no-peers", "--repeat", "1"],
            w.join("b.json"),
            libc::SIGINT,
        ),
        (&["bench", "--quick"], w.join("suite"), libc::SIGTERM),
    ];
    for (args, out, signal) in cases {
        let mut child = bench(args, &out);
        wait_for_scratch_stack(&mut child, &tmp, &[]);
        let (code, took) = signal_and_wait(&mut child, signal);
        let err = read_stderr(&mut child);
        let label = format!("{args:?} signal {signal}");
        assert!(
            took < EXIT_TOLERANCE,
            "{label}: exited {took:?} after: {err}"
        );
        assert_eq!(code, 128 + signal, "{label}: {err}");
        assert!(!err.contains("committed"), "{label}: {err}");
        assert!(!out.exists(), "{label}: {out:?} exists");
        assert!(
            scratch_dirs(&tmp).is_empty(),
            "{label}: left {:?}",
            scratch_dirs(&tmp)
        );
        assert!(partials(w).is_empty(), "{label}: left {:?}", partials(w));
    }
    // SIGKILL leaves the scratch directory; the next bench removes it.
    let mut child = bench(
        &["bench", "decode", "--quick", "--no-peers"],
        &w.join("k.json"),
    );
    wait_for_scratch_stack(&mut child, &tmp, &[]);
    child.kill().unwrap();
    child.wait().unwrap();
    let stale = scratch_dirs(&tmp);
    assert_eq!(stale.len(), 1, "{stale:?}");
    let mut child = bench(
        &["bench", "decode", "--quick", "--no-peers"],
        &w.join("k.json"),
    );
    wait_for_scratch_stack(&mut child, &tmp, &stale);
    assert!(
        !stale[0].exists(),
        "the stale scratch {stale:?} is still there"
    );
    let (code, _) = signal_and_wait(&mut child, libc::SIGINT);
    assert_eq!(code, 130);
    assert!(
        scratch_dirs(&tmp).is_empty(),
        "left {:?}",
        scratch_dirs(&tmp)
    );
}

#[test]
fn signals_stop_the_accuracy_study() {
    let work = common::tempdir();
    let w = work.path();
    for (k, signal) in [libc::SIGINT, libc::SIGTERM].into_iter().enumerate() {
        let out = w.join("acc.json");
        let mut child = gcls()
            .env("TMPDIR", w)
            // A study that runs for seconds even on an idle machine (`--quick` ends in half a
            // second), so that both signals come while it works.
            .args(["accuracy", "--camera", "2560x1920", "-o"])
            .arg(&out)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        std::thread::sleep(Duration::from_millis(300 + 700 * k as u64));
        let (code, took) = signal_and_wait(&mut child, signal);
        let err = read_stderr(&mut child);
        assert!(
            took < EXIT_TOLERANCE,
            "exited {took:?} after signal {signal}: {err}"
        );
        assert_eq!(code, 128 + signal, "{err}");
        assert!(!out.exists() && !w.join("acc.md").exists(), "{err}");
        assert!(partials(w).is_empty(), "left {:?}", partials(w));
    }
}

#[test]
fn a_long_echoed_value_is_cut() {
    let f = fixture();
    let work = common::tempdir();
    let w = work.path();
    let stack = w.join("S");
    ok(&run(Command::new("cp")
        .arg("-r")
        .arg(f.path("part"))
        .arg(&stack)));
    let manifest = stack.join("stack.json");
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&manifest).unwrap()).unwrap();
    v["format"] = serde_json::Value::String("F".repeat(10_000_000));
    std::fs::write(&manifest, v.to_string()).unwrap();
    let o = run(gcls().arg("decode").arg(&stack).arg("-o").arg(w.join("o")));
    let e = failed_with(&o, "format");
    assert!(e.len() < 10_000, "{} bytes of message", e.len());
    assert!(
        e.contains("characters left out"),
        "{}",
        &e[..e.len().min(3000)]
    );
    assert!(e.contains("stack.json"), "{}", &e[..e.len().min(3000)]);
}

/// Every command against every kind of hostile output target: exit 1, a message naming the
/// target, the target as it was, no `.partial` anywhere.
#[test]
fn mutation_run_over_output_targets() {
    let f = fixture();
    let work = common::tempdir();
    let w = work.path();
    // Private copies of the inputs, so that a failure cannot spoil the fixture.
    for name in ["part", "m", "p00", "p10", "p20"] {
        ok(&run(Command::new("cp")
            .arg("-r")
            .arg(f.path(name))
            .arg(w.join(name))));
    }
    for name in ["part.toml", "square.obj", "plan.toml"] {
        std::fs::copy(f.path(name), w.join(name)).unwrap();
    }
    let cfg = std::fs::read_to_string(f.path("cal.toml")).unwrap();
    std::fs::write(w.join("cal.toml"), cfg).unwrap();
    std::fs::copy(f.path("cal.gcal"), w.join("cal.gcal")).unwrap();

    struct Cmd {
        name: &'static str,
        args: Vec<std::ffi::OsString>,
        /// The input a symlink points to, "the input itself" and the directory or file an
        /// output inside an input lies in.
        input: PathBuf,
        /// Whether the command checks only the output's kind, not inputs (no inputs of its own).
        no_inputs: bool,
    }
    let cmd = |name, args: &[&dyn AsRef<std::ffi::OsStr>], input: PathBuf| Cmd {
        name,
        args: args.iter().map(|a| a.as_ref().to_os_string()).collect(),
        input,
        no_inputs: false,
    };
    let (part, m, cal_toml, gcal, scene, obj, plan_toml) = (
        w.join("part"),
        w.join("m"),
        w.join("cal.toml"),
        w.join("cal.gcal"),
        w.join("part.toml"),
        w.join("square.obj"),
        w.join("plan.toml"),
    );
    let mesh_toml = f.path("part.toml");
    let mut commands = vec![
        cmd("decode", &[&"decode", &part], part.clone()),
        cmd(
            "measure",
            &[&"measure", &part, &"--calib", &gcal],
            part.clone(),
        ),
        cmd("calibrate", &[&"calibrate", &cal_toml], cal_toml.clone()),
        cmd(
            "plan",
            &[&"plan", &obj, &"--config", &plan_toml],
            obj.clone(),
        ),
        cmd("synth", &[&"synth", &scene], scene.clone()),
        cmd(
            "errormap",
            &[&"errormap", &m, &"--mesh", &mesh_toml],
            m.clone(),
        ),
    ];
    for (name, args) in [
        ("accuracy", vec!["accuracy", "--quick"]),
        (
            "bench decode",
            vec!["bench", "decode", "--quick", "--no-peers"],
        ),
    ] {
        commands.push(Cmd {
            name,
            args: args.into_iter().map(Into::into).collect(),
            input: PathBuf::new(),
            no_inputs: true,
        });
    }

    let targets = w.join("targets");
    std::fs::create_dir(&targets).unwrap();
    let notes = targets.join("notes.txt");
    std::fs::write(&notes, "not gcls\n").unwrap();
    let dir = targets.join("dir");
    std::fs::create_dir(&dir).unwrap();
    std::fs::write(dir.join("keep.txt"), "mine").unwrap();
    let fifo = targets.join("fifo");
    mkfifo(&fifo);
    let dev = targets.join("null-device");
    let has_dev = mknod_null(&dev);
    let lp = targets.join("loop");
    std::os::unix::fs::symlink("loop", &lp).unwrap();

    let mut cases = 0;
    for c in &commands {
        let mut list: Vec<(String, PathBuf)> = vec![
            ("a file gcls did not write".into(), notes.clone()),
            ("a directory gcls did not write".into(), dir.clone()),
            ("a FIFO".into(), fifo.clone()),
            ("a symlink loop".into(), lp.clone()),
        ];
        if has_dev {
            list.push(("a device node".into(), dev.clone()));
        }
        if !c.no_inputs {
            let link = targets.join(format!("link-{}", c.name));
            let _ = std::fs::remove_file(&link);
            std::os::unix::fs::symlink(&c.input, &link).unwrap();
            list.push(("a symlink to an input".into(), link));
            list.push(("a path inside an input".into(), c.input.join("out")));
            list.push(("the input itself".into(), c.input.clone()));
        }
        for (what, target) in list {
            let label = format!("{} -o {what} ({})", c.name, target.display());
            // The input a target lies in is the thing to keep as it was.
            let watched = if target.starts_with(&c.input) && !c.input.as_os_str().is_empty() {
                c.input.clone()
            } else {
                target.clone()
            };
            let before = snapshot(&watched);
            let before_input = if c.no_inputs {
                String::new()
            } else {
                snapshot(&c.input)
            };
            let o = run(gcls().args(&c.args).arg("-o").arg(&target));
            let e = stderr(&o);
            assert_eq!(o.status.code(), Some(1), "{label}: {e}");
            assert!(
                e.contains(&target.display().to_string()),
                "{label}: the message does not name the target: {e}"
            );
            assert_eq!(snapshot(&watched), before, "{label}: changed: {e}");
            if !c.no_inputs {
                assert_eq!(
                    snapshot(&c.input),
                    before_input,
                    "{label}: input changed: {e}"
                );
            }
            assert!(partials(w).is_empty(), "{label}: left {:?}", partials(w));
            cases += 1;
        }
    }
    eprintln!("{cases} hostile output targets refused");
}
