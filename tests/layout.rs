//! The source layout keeps its dependencies one-way. Every file under `src/` is parsed for the
//! modules it names (`crate::`, `super::`, `self::` paths and paths through its own child
//! modules, in code, not in comments), and the test fails when
//! - modules import each other in a loop, directly or through others;
//! - the GPU context (`src/gpu.rs`) names a stage: it may use only the error type and the
//!   kernel registry;
//! - a CPU twin (`*/cpu.rs`, `*/cpu/*`) names a GPU module: the CPU path builds without wgpu
//!   hosts;
//! - a stage's `params` names its own `cpu` or `gpu`: `stage/{cpu,gpu}` -> `stage/params` ->
//!   lower stages (with the cycle rule, a twin or host may name its stage's `mod.rs` only when
//!   that names neither back).
//!
//! The crate root (`lib.rs`) declares every module; it is not part of the graph.
//!
//! A second test holds the naming rule of the README's layout section: every kernel
//! `shaders/<stem>.wgsl` has its CPU twin and GPU host at `src/<stem>/{cpu,gpu}.rs` (or
//! `{cpu,gpu}/mod.rs`) when it is its stage's one kernel, else at `src/<stage>/{cpu,gpu}/<stem>.rs`.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// A module path, `["decode", "cpu"]` for `crate::decode::cpu`.
type ModPath = Vec<String>;

struct Source {
    module: ModPath,
    #[expect(dead_code, reason = "kept for messages while debugging the parser")]
    file: PathBuf,
    /// The code with comments and string literals blanked out.
    code: String,
    /// Child modules it declares (`mod name;` or `mod name {`).
    children: BTreeSet<String>,
}

/// `src/` of this crate, or the directory `GCLS_LAYOUT_SRC` names (to take the figures of
/// another checkout with `layout_figures`).
fn src_dir() -> PathBuf {
    match std::env::var_os("GCLS_LAYOUT_SRC") {
        Some(dir) => PathBuf::from(dir),
        None => Path::new(env!("CARGO_MANIFEST_DIR")).join("src"),
    }
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let mut entries: Vec<_> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .collect();
    entries.sort();
    for path in entries {
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// The module a file defines: `src/decode/mod.rs` -> `decode`, `src/pattern/cpu.rs` ->
/// `pattern::cpu`; `None` for the crate root and the binary, and for files `include!`d by
/// another (they carry no `mod` of their own and are read as part of their includer).
fn module_of(rel: &Path) -> ModPath {
    let mut parts: Vec<String> = rel
        .iter()
        .map(|p| p.to_string_lossy().into_owned())
        .collect();
    let last = parts.pop().unwrap();
    let stem = last.trim_end_matches(".rs");
    if stem != "mod" {
        parts.push(stem.to_string());
    }
    parts
}

/// Blanks comments, string and char literals (keeping line structure), so that doc links and
/// messages are not read as imports.
fn strip(text: &str) -> String {
    let b = text.as_bytes();
    let mut out = String::with_capacity(text.len());
    let mut i = 0;
    while i < b.len() {
        let c = b[i];
        if c == b'/' && b.get(i + 1) == Some(&b'/') {
            while i < b.len() && b[i] != b'\n' {
                i += 1;
            }
        } else if c == b'/' && b.get(i + 1) == Some(&b'*') {
            let mut depth = 0;
            while i < b.len() {
                if b[i] == b'/' && b.get(i + 1) == Some(&b'*') {
                    depth += 1;
                    i += 2;
                } else if b[i] == b'*' && b.get(i + 1) == Some(&b'/') {
                    depth -= 1;
                    i += 2;
                    if depth == 0 {
                        break;
                    }
                } else {
                    if b[i] == b'\n' {
                        out.push('\n');
                    }
                    i += 1;
                }
            }
        } else if c == b'r' && (b.get(i + 1) == Some(&b'"') || b.get(i + 1) == Some(&b'#')) {
            // raw string r"..." / r#"..."#
            let mut j = i + 1;
            let mut hashes = 0;
            while b.get(j) == Some(&b'#') {
                hashes += 1;
                j += 1;
            }
            if b.get(j) != Some(&b'"') {
                out.push(c as char);
                i += 1;
                continue;
            }
            j += 1;
            loop {
                if j >= b.len() {
                    break;
                }
                if b[j] == b'"' && (0..hashes).all(|h| b.get(j + 1 + h) == Some(&b'#')) {
                    j += 1 + hashes;
                    break;
                }
                if b[j] == b'\n' {
                    out.push('\n');
                }
                j += 1;
            }
            out.push_str("\"\"");
            i = j;
        } else if c == b'"' {
            i += 1;
            while i < b.len() && b[i] != b'"' {
                if b[i] == b'\\' {
                    i += 1;
                }
                if i < b.len() && b[i] == b'\n' {
                    out.push('\n');
                }
                i += 1;
            }
            i += 1;
            out.push_str("\"\"");
        } else if c == b'\'' {
            // a char literal ('a', '\n', '\u{..}') or a lifetime ('a)
            let close = if b.get(i + 1) == Some(&b'\\') {
                (i + 2..b.len().min(i + 12)).find(|&j| b[j] == b'\'')
            } else if b.get(i + 2) == Some(&b'\'') {
                Some(i + 2)
            } else {
                None
            };
            match close {
                Some(j) => {
                    out.push_str("' '");
                    i = j + 1;
                }
                None => {
                    out.push('\'');
                    i += 1;
                }
            }
        } else {
            out.push(c as char);
            i += 1;
        }
    }
    out
}

fn is_ident(c: u8) -> bool {
    c.is_ascii_alphanumeric() || c == b'_'
}

/// Declared child modules: `mod name;` / `mod name {` (not `#[cfg(test)] mod tests`, which is
/// the file itself).
fn children_of(code: &str) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    let b = code.as_bytes();
    let mut i = 0;
    while let Some(k) = code[i..].find("mod ") {
        let at = i + k;
        i = at + 4;
        if at > 0 && is_ident(b[at - 1]) {
            continue;
        }
        let name: String = code[i..]
            .bytes()
            .take_while(|&c| is_ident(c))
            .map(|c| c as char)
            .collect();
        let rest = code[i + name.len()..].trim_start();
        if !name.is_empty() && rest.starts_with(';') {
            out.insert(name);
        }
    }
    out
}

/// Inline modules `mod name { .. }`: name and byte range of the body, outermost first.
fn inline_modules(code: &str) -> Vec<(String, usize, usize)> {
    let b = code.as_bytes();
    let mut out = Vec::new();
    let mut i = 0;
    while let Some(k) = code[i..].find("mod ") {
        let at = i + k;
        i = at + 4;
        if at > 0 && is_ident(b[at - 1]) {
            continue;
        }
        let name: String = code[i..]
            .bytes()
            .take_while(|&c| is_ident(c))
            .map(|c| c as char)
            .collect();
        let after = i + name.len();
        let rest = &code[after..];
        let open = after + (rest.len() - rest.trim_start().len());
        if name.is_empty() || b.get(open) != Some(&b'{') {
            continue;
        }
        let mut depth = 0;
        let mut end = b.len();
        for (j, &c) in b.iter().enumerate().skip(open) {
            if c == b'{' {
                depth += 1;
            } else if c == b'}' {
                depth -= 1;
                if depth == 0 {
                    end = j;
                    break;
                }
            }
        }
        out.push((name, open, end));
    }
    out
}

/// Every path in `code` of the form `head::a::b...`, with `{a, b::c}` groups expanded, for
/// `head` in `crate`, `super`, `self` or a child module. Returned as absolute module paths
/// (segments after the head, not yet resolved to a module), each with whether it is a
/// `pub use` re-export (a facade, which is no dependency of the re-exporting module).
fn paths(src: &Source) -> Vec<(ModPath, bool)> {
    let code = src.code.as_bytes();
    let inline = inline_modules(&src.code);
    let mut out = Vec::new();
    let mut i = 0;
    while i < code.len() {
        if !is_ident(code[i]) || (i > 0 && (is_ident(code[i - 1]) || code[i - 1] == b':')) {
            i += 1;
            continue;
        }
        let start = i;
        while i < code.len() && is_ident(code[i]) {
            i += 1;
        }
        let head = &src.code[start..i];
        if !src.code[i..].starts_with("::") {
            continue;
        }
        // the module this path is written in: the file's, plus any inline `mod x { .. }`
        let mut here = src.module.clone();
        for (name, from, to) in &inline {
            if (*from..*to).contains(&start) {
                here.push(name.clone());
            }
        }
        let base: ModPath = match head {
            "crate" => vec![],
            "self" => here.clone(),
            "super" => here[..here.len().saturating_sub(1)].to_vec(),
            h if here == src.module && src.children.contains(h) => {
                let mut m = src.module.clone();
                m.push(h.to_string());
                m
            }
            _ => continue,
        };
        let before = src.code[..start].trim_end();
        let facade = before.ends_with("pub use") || before.ends_with("pub(crate) use");
        let (found, end) = expand(&src.code, i + 2, base);
        out.extend(found.into_iter().map(|p| (p, facade)));
        i = end;
    }
    out
}

/// Reads `a::b::{c, d::e}` from `pos` onwards below `base`; returns the full paths and the end.
fn expand(code: &str, mut pos: usize, base: ModPath) -> (Vec<ModPath>, usize) {
    let b = code.as_bytes();
    let mut path = base;
    let mut out = Vec::new();
    loop {
        while pos < b.len() && b[pos].is_ascii_whitespace() {
            pos += 1;
        }
        if pos < b.len() && b[pos] == b'{' {
            pos += 1;
            loop {
                while pos < b.len() && (b[pos].is_ascii_whitespace() || b[pos] == b',') {
                    pos += 1;
                }
                if pos >= b.len() || b[pos] == b'}' {
                    return (out, pos + 1);
                }
                let (inner, end) = expand(code, pos, path.clone());
                out.extend(inner);
                pos = end;
            }
        }
        let start = pos;
        while pos < b.len() && is_ident(b[pos]) {
            pos += 1;
        }
        let seg = &code[start..pos];
        match seg {
            "" => {}
            "self" => {}
            "super" => {
                path.pop();
            }
            s => path.push(s.to_string()),
        }
        if code[pos..].starts_with("::") {
            pos += 2;
        } else {
            out.push(path);
            return (out, pos);
        }
    }
}

/// The longest prefix of `path` that names a module of the crate.
fn resolve(path: &ModPath, modules: &BTreeSet<ModPath>) -> Option<ModPath> {
    (1..=path.len())
        .rev()
        .map(|n| path[..n].to_vec())
        .find(|p| modules.contains(p))
}

fn name(m: &ModPath) -> String {
    if m.is_empty() {
        "crate".into()
    } else {
        m.join("::")
    }
}

/// The module graph of `src/`: module -> modules it names, and the file of each module. A
/// folder module's `pub use child::Item` re-exports are left out: they make the child's items
/// reachable, they do not make the folder depend on the child.
fn graph() -> (
    BTreeMap<ModPath, BTreeSet<ModPath>>,
    BTreeMap<ModPath, PathBuf>,
) {
    let root = src_dir();
    let mut files = Vec::new();
    rust_files(&root, &mut files);
    let texts: BTreeMap<PathBuf, String> = files
        .iter()
        .map(|f| {
            let rel = f.strip_prefix(&root).unwrap().to_path_buf();
            (rel, std::fs::read_to_string(f).unwrap())
        })
        .collect();
    // Files pulled in with include!("x.rs") belong to the module of the file that includes them.
    let mut includer: BTreeMap<PathBuf, PathBuf> = BTreeMap::new();
    for (rel, text) in &texts {
        for (k, _) in text.match_indices("include!(\"") {
            let rest = &text[k + 10..];
            let inc = rel.parent().unwrap().join(&rest[..rest.find('"').unwrap()]);
            includer.insert(inc, rel.clone());
        }
    }
    let mut sources = Vec::new();
    let mut modules: BTreeSet<ModPath> = BTreeSet::new();
    let mut file_of = BTreeMap::new();
    for (rel, text) in &texts {
        if rel == Path::new("lib.rs") || rel == Path::new("main.rs") {
            continue;
        }
        let (owner, module) = match includer.get(rel) {
            Some(by) => {
                let owner = module_of(by);
                let mut inner = owner.clone();
                inner.push("(included)".into());
                (owner, inner)
            }
            None => {
                modules.insert(module_of(rel));
                file_of.insert(module_of(rel), rel.clone());
                (module_of(rel), module_of(rel))
            }
        };
        let code = strip(text);
        sources.push((
            owner,
            Source {
                module,
                children: children_of(&code),
                file: rel.clone(),
                code,
            },
        ));
    }
    let mut edges: BTreeMap<ModPath, BTreeSet<ModPath>> = BTreeMap::new();
    for (owner, s) in &sources {
        let e = edges.entry(owner.clone()).or_default();
        for (p, facade) in paths(s) {
            if let Some(target) = resolve(&p, &modules) {
                if &target == owner || (facade && target.starts_with(owner)) {
                    continue;
                }
                e.insert(target);
            }
        }
    }
    (edges, file_of)
}

/// Strongly connected components with more than one module (Tarjan).
fn cycles(edges: &BTreeMap<ModPath, BTreeSet<ModPath>>) -> Vec<Vec<ModPath>> {
    struct T<'a> {
        edges: &'a BTreeMap<ModPath, BTreeSet<ModPath>>,
        index: BTreeMap<ModPath, usize>,
        low: BTreeMap<ModPath, usize>,
        stack: Vec<ModPath>,
        on: BTreeSet<ModPath>,
        next: usize,
        out: Vec<Vec<ModPath>>,
    }
    fn visit(t: &mut T, v: &ModPath) {
        t.index.insert(v.clone(), t.next);
        t.low.insert(v.clone(), t.next);
        t.next += 1;
        t.stack.push(v.clone());
        t.on.insert(v.clone());
        let succ: Vec<ModPath> = t
            .edges
            .get(v)
            .map(|s| s.iter().cloned().collect())
            .unwrap_or_default();
        for w in succ {
            if !t.index.contains_key(&w) {
                visit(t, &w);
                let lw = t.low[&w];
                let lv = t.low.get_mut(v).unwrap();
                *lv = (*lv).min(lw);
            } else if t.on.contains(&w) {
                let iw = t.index[&w];
                let lv = t.low.get_mut(v).unwrap();
                *lv = (*lv).min(iw);
            }
        }
        if t.low[v] == t.index[v] {
            let mut comp = Vec::new();
            loop {
                let w = t.stack.pop().unwrap();
                t.on.remove(&w);
                let done = &w == v;
                comp.push(w);
                if done {
                    break;
                }
            }
            if comp.len() > 1 {
                comp.sort();
                t.out.push(comp);
            }
        }
    }
    let mut t = T {
        edges,
        index: BTreeMap::new(),
        low: BTreeMap::new(),
        stack: Vec::new(),
        on: BTreeSet::new(),
        next: 0,
        out: Vec::new(),
    };
    let nodes: Vec<ModPath> = edges.keys().cloned().collect();
    for v in &nodes {
        if !t.index.contains_key(v) {
            visit(&mut t, v);
        }
    }
    t.out
}

fn is_cpu(m: &ModPath) -> bool {
    m.iter().any(|s| s == "cpu" || s.starts_with("cpu_"))
}

fn is_gpu(m: &ModPath) -> bool {
    m.first().is_some_and(|s| s == "gpu") || m.iter().skip(1).any(|s| s == "gpu")
}

/// Modules the GPU context may name.
const GPU_CONTEXT_MAY_USE: &[&str] = &["error", "shaders"];

/// Rule violations, as readable lines.
fn violations() -> Vec<String> {
    let (edges, file_of) = graph();
    let file = |m: &ModPath| {
        file_of
            .get(m)
            .map_or(name(m), |f| format!("src/{}", f.display()))
    };
    let mut out = Vec::new();
    for comp in cycles(&edges) {
        let names: Vec<String> = comp.iter().map(&file).collect();
        out.push(format!("import cycle among {}", names.join(", ")));
    }
    for (from, tos) in &edges {
        for to in tos {
            let edge = format!("{} names {}", file(from), file(to));
            if from.first().is_some_and(|s| s == "gpu")
                && !GPU_CONTEXT_MAY_USE.contains(&to[0].as_str())
            {
                out.push(format!("GPU context imports a stage: {edge}"));
            }
            if is_cpu(from) && is_gpu(to) {
                out.push(format!("CPU twin imports GPU code: {edge}"));
            }
            let stage = &from[..1];
            if from.last().is_some_and(|s| s == "params")
                && to.starts_with(stage)
                && (is_cpu(to) || is_gpu(to))
            {
                out.push(format!("params imports its stage's twin or host: {edge}"));
            }
        }
    }
    out
}

#[test]
fn imports_point_one_way() {
    let v = violations();
    assert!(
        v.is_empty(),
        "{} layout violation(s):\n{}",
        v.len(),
        v.join("\n")
    );
}

#[test]
fn the_parser_sees_grouped_and_relative_imports() {
    let src = Source {
        module: vec!["decode".into(), "cpu".into()],
        file: PathBuf::from("decode/cpu.rs"),
        code: strip(
            "use crate::{stack::{Samples, Stack}, error::Result};\n\
             // use crate::gpu::GpuContext;\n\
             let s = \"crate::measure\";\n\
             use super::params::DecodeParams;\n\
             fn f() { lanes::run(); }\n\
             mod lanes;\n",
        ),
        children: BTreeSet::new(),
    };
    let src = Source {
        children: children_of(&src.code),
        ..src
    };
    let got: BTreeSet<String> = paths(&src).iter().map(|(p, _)| name(p)).collect();
    let want: BTreeSet<String> = [
        "stack::Samples",
        "stack::Stack",
        "error::Result",
        "decode::params::DecodeParams",
        "decode::cpu::lanes::run",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    assert_eq!(got, want);
    let edges: BTreeMap<ModPath, BTreeSet<ModPath>> = [
        (vec!["a".to_string()], [vec!["b".to_string()]].into()),
        (vec!["b".to_string()], [vec!["c".to_string()]].into()),
        (vec!["c".to_string()], [vec!["a".to_string()]].into()),
    ]
    .into();
    assert_eq!(cycles(&edges).len(), 1, "a -> b -> c -> a is one cycle");
}

/// Prints the module graph's figures (run with `--nocapture`): modules, edges, cycles,
/// violations, the largest source file and lines per top-level module.
#[test]
fn layout_figures() {
    let (edges, _) = graph();
    let n_edges: usize = edges.values().map(|s| s.len()).sum();
    let cyc = cycles(&edges);
    let in_cycles: usize = cyc.iter().map(|c| c.len()).sum();
    eprintln!(
        "layout: {} modules, {} import edges, {} import cycle(s) over {} modules, {} violation(s)",
        edges.len(),
        n_edges,
        cyc.len(),
        in_cycles,
        violations().len()
    );
    let root = src_dir();
    let mut files = Vec::new();
    rust_files(&root, &mut files);
    let mut per: BTreeMap<String, usize> = BTreeMap::new();
    let mut largest = (0, PathBuf::new());
    for f in &files {
        let lines = std::fs::read_to_string(f).unwrap().lines().count();
        let rel = f.strip_prefix(&root).unwrap();
        let top = rel.iter().next().unwrap().to_string_lossy();
        *per.entry(top.trim_end_matches(".rs").to_string())
            .or_default() += lines;
        if lines > largest.0 {
            largest = (lines, rel.to_path_buf());
        }
    }
    eprintln!(
        "layout: largest file src/{} ({} lines)",
        largest.1.display(),
        largest.0
    );
    for (m, l) in per {
        eprintln!("layout: {m:>12} {l:>6} lines");
    }
}

/// The twin or host of kernel `stem` in stage folder `stage` of `src`, by the naming rule: a
/// stage with one kernel names it `cpu.rs`/`gpu.rs` (or `cpu/mod.rs`, `gpu/mod.rs` where it
/// spans files); a stage with several files each under `cpu/<kernel>.rs`/`gpu/<kernel>.rs`.
fn twin_or_host(src: &Path, stage: &str, stem: &str, side: &str) -> Option<PathBuf> {
    let candidates = if stage == stem {
        vec![
            format!("{stage}/{side}.rs"),
            format!("{stage}/{side}/mod.rs"),
        ]
    } else {
        vec![format!("{stage}/{side}/{stem}.rs")]
    };
    candidates
        .into_iter()
        .map(|c| src.join(c))
        .find(|p| p.is_file())
}

/// Every kernel `shaders/<stem>.wgsl` has its CPU twin and GPU host where the naming rule of
/// the README's layout section puts them, and each says which shader it follows in its first
/// line; every registered kernel's name is a shader's stem; a stage folder with `cpu/<x>.rs`
/// files holds no `cpu.rs`, and each such file (but `mod.rs`) is a kernel's twin.
#[test]
fn kernels_twins_and_hosts_share_one_name() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let src = root.join("src");
    let mut stems: Vec<String> = std::fs::read_dir(root.join("shaders"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "wgsl"))
        .map(|p| p.file_stem().unwrap().to_string_lossy().into_owned())
        .collect();
    stems.sort();
    assert!(stems.len() >= 10, "kernels found: {stems:?}");
    let stages: Vec<String> = std::fs::read_dir(&src)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_dir())
        .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    let mut problems = Vec::new();
    for stem in &stems {
        let stage = if stages.contains(stem) {
            Some(stem.clone())
        } else {
            stages
                .iter()
                .find(|s| src.join(s).join("cpu").join(format!("{stem}.rs")).is_file())
                .cloned()
        };
        let Some(stage) = stage else {
            problems.push(format!(
                "shaders/{stem}.wgsl: no stage folder src/{stem}/ and no src/<stage>/cpu/{stem}.rs"
            ));
            continue;
        };
        for (side, first) in [
            ("cpu", format!("CPU twin of shaders/{stem}.wgsl")),
            ("gpu", format!("GPU host of the `{stem}` kernel")),
        ] {
            match twin_or_host(&src, &stage, stem, side) {
                None => problems.push(format!(
                    "shaders/{stem}.wgsl: no {side} module in src/{stage}/ by the naming rule"
                )),
                Some(p) => {
                    let text = std::fs::read_to_string(&p).unwrap();
                    let line = text.lines().next().unwrap_or("");
                    if !line.contains(&first) {
                        problems.push(format!(
                            "{}: first line does not say \"{first}\": {line:?}",
                            p.display()
                        ));
                    }
                }
            }
        }
    }
    for stage in &stages {
        let dir = src.join(stage).join("cpu");
        if !dir.is_dir() || dir.join("mod.rs").is_file() && stems.contains(stage) {
            continue;
        }
        if src.join(stage).join("cpu.rs").is_file() {
            problems.push(format!("src/{stage}/: both cpu.rs and cpu/"));
        }
        for e in std::fs::read_dir(&dir).unwrap() {
            let p = e.unwrap().path();
            let name = p.file_stem().unwrap().to_string_lossy().into_owned();
            if name != "mod" && !stems.contains(&name) {
                problems.push(format!("{}: not the twin of a kernel", p.display()));
            }
        }
    }
    for k in gcls::shaders::ALL {
        if !stems.iter().any(|s| s == k.name) {
            problems.push(format!(
                "registered kernel {:?} has no shaders/{0}.wgsl",
                k.name
            ));
        }
    }
    assert!(problems.is_empty(), "{}", problems.join("\n"));
}
