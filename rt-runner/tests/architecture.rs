//! The codemap's rules, checked on the source (ARCHITECTURE.md, "Invariants"):
//! - no import cycle between the top-level modules of `rt-runner/src` (non-test code,
//!   `crate::` paths outside comments);
//! - the leaves stay leaves: `process` imports nothing from the crate, and nothing below
//!   `cmd/` imports `cmd` or `cli`;
//! - no non-test function over 150 lines and no non-test file over 900 lines in any crate
//!   of the workspace, unless a `// length: REASON` line stands right above the function
//!   (its doc comment and attributes) or a `//! length: REASON` line in the file's header.
//!
//! A plain text scan, not a parser: a function is counted from its `fn` line to the line
//! where its braces balance, a file up to its `#[cfg(test)] mod tests`.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

const MAX_FN_LINES: usize = 150;
const MAX_FILE_LINES: usize = 900;

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// The lines before the file's unit-test module.
fn non_test_lines(src: &str) -> Vec<&str> {
    let lines: Vec<&str> = src.lines().collect();
    let end = lines
        .windows(2)
        .position(|w| w[0].trim() == "#[cfg(test)]" && w[1].trim_start().starts_with("mod tests"))
        .unwrap_or(lines.len());
    lines[..end].to_vec()
}

/// `crate::MODULE` references outside comments.
fn crate_refs(lines: &[&str]) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    for l in lines {
        let code = l.split("//").next().unwrap_or("");
        let mut rest = code;
        while let Some(i) = rest.find("crate::") {
            rest = &rest[i + "crate::".len()..];
            let name: String = rest
                .chars()
                .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
                .collect();
            if !name.is_empty() {
                out.insert(name);
            }
        }
    }
    out
}

/// The top-level module a file of `rt-runner/src` belongs to.
fn top_module(src_dir: &Path, file: &Path) -> String {
    let rel = file.strip_prefix(src_dir).unwrap();
    let first = rel
        .components()
        .next()
        .unwrap()
        .as_os_str()
        .to_string_lossy();
    first.trim_end_matches(".rs").to_string()
}

fn find_cycle(graph: &BTreeMap<String, BTreeSet<String>>) -> Option<Vec<String>> {
    fn visit(
        v: &str,
        graph: &BTreeMap<String, BTreeSet<String>>,
        state: &mut BTreeMap<String, u8>,
        path: &mut Vec<String>,
    ) -> Option<Vec<String>> {
        state.insert(v.to_string(), 1);
        path.push(v.to_string());
        for w in graph.get(v).into_iter().flatten() {
            if !graph.contains_key(w) {
                continue;
            }
            match state.get(w.as_str()) {
                Some(1) => {
                    let start = path.iter().position(|p| p == w).unwrap();
                    let mut cycle = path[start..].to_vec();
                    cycle.push(w.clone());
                    return Some(cycle);
                }
                Some(_) => {}
                None => {
                    if let Some(c) = visit(w, graph, state, path) {
                        return Some(c);
                    }
                }
            }
        }
        path.pop();
        state.insert(v.to_string(), 2);
        None
    }
    let mut state = BTreeMap::new();
    for v in graph.keys() {
        if !state.contains_key(v) {
            if let Some(c) = visit(v, graph, &mut state, &mut Vec::new()) {
                return Some(c);
            }
        }
    }
    None
}

#[test]
fn no_import_cycle_between_the_top_level_modules() {
    let src_dir = workspace().join("rt-runner/src");
    let mut files = Vec::new();
    rust_files(&src_dir, &mut files);
    let mut graph: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for f in &files {
        let me = top_module(&src_dir, f);
        if me == "lib" || me == "main" {
            continue;
        }
        let src = std::fs::read_to_string(f).unwrap();
        let refs = crate_refs(&non_test_lines(&src));
        let deps = graph.entry(me.clone()).or_default();
        deps.extend(refs.into_iter().filter(|r| *r != me));
    }
    assert!(graph.len() > 10, "found only {:?}", graph.keys());
    if let Some(c) = find_cycle(&graph) {
        panic!("import cycle: {}", c.join(" → "));
    }
    let process = &graph["process"];
    assert!(process.is_empty(), "process imports {process:?}");
    for (m, deps) in &graph {
        if m != "cli" && m != "cmd" {
            assert!(
                !deps.contains("cmd") && !deps.contains("cli"),
                "{m} imports cmd or cli: {deps:?}"
            );
        }
    }
}

#[test]
fn the_cycle_finder_finds_a_cycle() {
    let mut g: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    g.insert("a".into(), ["b".to_string()].into());
    g.insert("b".into(), ["c".to_string()].into());
    g.insert("c".into(), ["a".to_string()].into());
    assert_eq!(find_cycle(&g).map(|c| c.len()), Some(4));
    g.insert("c".into(), BTreeSet::new());
    assert_eq!(find_cycle(&g), None);
}

/// Whether a `// length:` reason stands above line `i` (skipping its doc comment and
/// attributes).
fn has_reason(lines: &[&str], i: usize) -> bool {
    let mut j = i;
    while j > 0 {
        j -= 1;
        let t = lines[j].trim();
        if t.starts_with("// length:") {
            return true;
        }
        if !(t.starts_with("///") || t.starts_with("#[") || t.starts_with("//")) {
            return false;
        }
    }
    false
}

/// Functions over the limit: (line, name, length).
fn long_functions(lines: &[&str]) -> Vec<(usize, String, usize)> {
    let mut out = Vec::new();
    let mut i = 0;
    while i < lines.len() {
        let t = lines[i].trim_start();
        let is_fn = t
            .split_whitespace()
            .take_while(|w| !w.starts_with("fn"))
            .all(|w| {
                w == "pub"
                    || w.starts_with("pub(")
                    || w == "const"
                    || w == "unsafe"
                    || w == "async"
                    || w == "extern"
                    || w == "\"C\""
            })
            && t.split_whitespace().any(|w| w == "fn")
            && !t.starts_with("//");
        if !is_fn {
            i += 1;
            continue;
        }
        let name: String = t[t.find("fn ").map_or(0, |k| k + 3)..]
            .chars()
            .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
            .collect();
        let (mut depth, mut opened, mut j) = (0i64, false, i);
        while j < lines.len() {
            let code = lines[j].split("//").next().unwrap_or("");
            depth += code.matches('{').count() as i64 - code.matches('}').count() as i64;
            opened |= code.contains('{');
            if opened && depth <= 0 {
                break;
            }
            if !opened && code.trim_end().ends_with(';') {
                break;
            }
            j += 1;
        }
        let len = j - i + 1;
        if len > MAX_FN_LINES && !has_reason(lines, i) {
            out.push((i + 1, name, len));
        }
        i = if opened { j + 1 } else { i + 1 };
    }
    out
}

#[test]
fn no_long_function_or_file_without_its_reason() {
    let root = workspace();
    let mut files = Vec::new();
    for krate in [
        "plant/src",
        "controller/src",
        "can-protocol/src",
        "rt-runner/src",
    ] {
        rust_files(&root.join(krate), &mut files);
    }
    let mut problems = Vec::new();
    for f in &files {
        let src = std::fs::read_to_string(f).unwrap();
        let lines = non_test_lines(&src);
        let rel = f.strip_prefix(&root).unwrap().display().to_string();
        let file_reason = lines
            .iter()
            .take_while(|l| l.starts_with("//!") || l.trim().is_empty())
            .any(|l| l.starts_with("//! length:"));
        if lines.len() > MAX_FILE_LINES && !file_reason {
            problems.push(format!("{rel}: {} lines before its tests", lines.len()));
        }
        for (line, name, len) in long_functions(&lines) {
            problems.push(format!("{rel}:{line}: fn {name} has {len} lines"));
        }
    }
    assert!(files.len() > 50, "found only {} files", files.len());
    assert!(
        problems.is_empty(),
        "over {MAX_FN_LINES} lines a function or {MAX_FILE_LINES} a file, with no \
         `// length:` reason:\n{}",
        problems.join("\n")
    );
}

#[test]
fn the_length_scan_counts_a_long_function() {
    let mut src = vec!["pub fn long() {"];
    src.extend(std::iter::repeat_n("    x += 1; // {", 160));
    src.push("}");
    src.push("fn short() {}");
    let found = long_functions(&src);
    assert_eq!(found.len(), 1, "{found:?}");
    assert_eq!(found[0].1, "long");
    let mut with_reason = vec!["// length: a table", "#[inline]"];
    with_reason.extend(src);
    assert!(long_functions(&with_reason).is_empty());
}
