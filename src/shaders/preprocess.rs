//! The WGSL preprocessor of the kernel registry, run by `build.rs` (which includes this file)
//! and by the tests; std only.
//!
//! A kernel names what it includes at its top: a line `#import NAME` is replaced by the
//! resolved text of `shaders/shared/NAME.wgsl`, which may itself import others. Each file is
//! included once per kernel (a second `#import` of it is dropped), an import cycle is an error,
//! and so is an `#import` below the first line of WGSL code. `#ifdef NAME`, `#ifndef NAME`,
//! `#else` and `#endif` keep or drop lines by the names defined for a build of the kernel
//! (the 8-bit and 16-bit frames of `decode`). Every error names the file and line.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// Resolves the kernel `kernel` (a path such as `shaders/decode.wgsl`) with its imports from
/// the folder `shared`, for the names in `defines`. Returns the source and every file read
/// (the kernel first), or a message naming the file and line at fault.
pub fn resolve(
    kernel: &Path,
    shared: &Path,
    defines: &[&str],
) -> Result<(String, Vec<PathBuf>), String> {
    let mut state = State {
        shared,
        defines,
        done: BTreeSet::new(),
        stack: Vec::new(),
        read: Vec::new(),
        out: String::new(),
    };
    state.file(kernel, None)?;
    Ok((state.out, state.read))
}

struct State<'a> {
    shared: &'a Path,
    defines: &'a [&'a str],
    /// Imports already included, by name.
    done: BTreeSet<String>,
    /// The names being resolved, outermost first (for cycles).
    stack: Vec<String>,
    read: Vec<PathBuf>,
    out: String,
}

impl State<'_> {
    fn file(&mut self, path: &Path, name: Option<&str>) -> Result<(), String> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| format!("{}: cannot read: {e}", path.display()))?;
        self.read.push(path.to_path_buf());
        if let Some(n) = name {
            self.stack.push(n.to_string());
        }
        // Per open #ifdef: (whether its lines are kept, whether an #else was seen, its line).
        let mut open: Vec<(bool, bool, usize)> = Vec::new();
        let mut code_seen = false;
        for (i, line) in text.split_inclusive('\n').enumerate() {
            let at = |msg: String| format!("{}:{}: {msg}", path.display(), i + 1);
            let kept = open.iter().all(|o| o.0);
            let trimmed = line.trim();
            let Some(directive) = trimmed.strip_prefix('#') else {
                if kept {
                    if !trimmed.is_empty() && !trimmed.starts_with("//") {
                        code_seen = true;
                    }
                    self.out.push_str(line);
                }
                continue;
            };
            let mut words = directive.split_whitespace();
            let word = words.next().unwrap_or("");
            let arg = words.next();
            if words.next().is_some_and(|w| !w.starts_with("//")) {
                return Err(at(format!("`{trimmed}`: one name after #{word}")));
            }
            let arg = |what: &str| arg.ok_or_else(|| at(format!("#{word} needs {what}")));
            match word {
                "import" => {
                    let import = arg("the name of a file in shaders/shared/")?;
                    if !kept {
                        continue;
                    }
                    if code_seen {
                        return Err(at(format!(
                            "#import {import} below the first line of code: imports go at the top"
                        )));
                    }
                    if self.stack.iter().any(|s| s == import) {
                        let mut cycle = self.stack.clone();
                        cycle.push(import.to_string());
                        return Err(at(format!("import cycle {}", cycle.join(" -> "))));
                    }
                    if self.done.contains(import) {
                        continue;
                    }
                    let file = self.shared.join(format!("{import}.wgsl"));
                    if !file.is_file() {
                        return Err(at(format!(
                            "#import {import}: there is no {}",
                            file.display()
                        )));
                    }
                    self.file(&file, Some(import))?;
                    self.done.insert(import.to_string());
                }
                "ifdef" | "ifndef" => {
                    let defined = self.defines.contains(&arg("a name")?);
                    open.push((defined == (word == "ifdef"), false, i + 1));
                }
                "else" => match open.last_mut() {
                    Some(o) if !o.1 => *o = (!o.0, true, o.2),
                    Some(_) => return Err(at("a second #else".into())),
                    None => return Err(at("#else without #ifdef".into())),
                },
                "endif" => {
                    if open.pop().is_none() {
                        return Err(at("#endif without #ifdef".into()));
                    }
                }
                _ => return Err(at(format!("unknown directive `{trimmed}`"))),
            }
        }
        if let Some(&(_, _, line)) = open.last() {
            return Err(format!("{}:{line}: #ifdef without #endif", path.display()));
        }
        if name.is_some() {
            self.stack.pop();
        }
        Ok(())
    }
}
