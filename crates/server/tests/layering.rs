//! The crate's module graph, read from its source: no cycle between its modules,
//! nothing below the HTTP edge imports it, and the core knows no web framework.
//!
//! A module is a file. Its dependencies are the `crate::…`, `super::…` and
//! `self::…` paths in its code (comments and literals left out), and a `mod.rs`'s
//! (or `lib.rs`'s) paths into its own children, each resolved to the longest module
//! it names. A child that reaches a sibling through its parent's re-exports
//! (`super::Daemon`) depends on the parent, and the parent on it: a cycle. So
//! siblings name each other's modules (`super::state::Daemon`), and a parent only
//! declares and re-exports.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// Module path (`crate::daemon::hub`) of a file under `src/`.
fn module_of(src: &Path, file: &Path) -> String {
    let rel = file.strip_prefix(src).expect("a file under src/");
    let mut parts: Vec<String> = rel
        .with_extension("")
        .components()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .collect();
    if parts.last().is_some_and(|p| p == "mod" || p == "lib") {
        parts.pop();
    }
    std::iter::once("crate".to_string())
        .chain(parts)
        .collect::<Vec<_>>()
        .join("::")
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).expect("src/ is readable") {
        let path = entry.expect("a directory entry").path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// The code of a Rust file with comments, string and char literals blanked out.
fn code_only(text: &str) -> String {
    let c: Vec<char> = text.chars().collect();
    let mut out = String::with_capacity(text.len());
    let mut i = 0;
    while i < c.len() {
        let at = |j: usize| c.get(j).copied();
        match c[i] {
            '/' if at(i + 1) == Some('/') => {
                while i < c.len() && c[i] != '\n' {
                    i += 1;
                }
            }
            '/' if at(i + 1) == Some('*') => {
                let mut depth = 0;
                while i < c.len() {
                    if c[i] == '/' && at(i + 1) == Some('*') {
                        depth += 1;
                        i += 2;
                    } else if c[i] == '*' && at(i + 1) == Some('/') {
                        depth -= 1;
                        i += 2;
                        if depth == 0 {
                            break;
                        }
                    } else {
                        i += 1;
                    }
                }
                out.push(' ');
            }
            'r' if (at(i + 1) == Some('"') || at(i + 1) == Some('#'))
                && !c
                    .get(i.wrapping_sub(1))
                    .is_some_and(|p| p.is_alphanumeric() || *p == '_') =>
            {
                let mut j = i + 1;
                let mut hashes = 0;
                while c.get(j) == Some(&'#') {
                    hashes += 1;
                    j += 1;
                }
                if c.get(j) != Some(&'"') {
                    out.push(c[i]);
                    i += 1;
                    continue;
                }
                j += 1;
                loop {
                    if j >= c.len() {
                        break;
                    }
                    if c[j] == '"' && (1..=hashes).all(|h| c.get(j + h) == Some(&'#')) {
                        j += 1 + hashes;
                        break;
                    }
                    j += 1;
                }
                i = j;
                out.push_str("\"\"");
            }
            '"' => {
                i += 1;
                while i < c.len() && c[i] != '"' {
                    i += if c[i] == '\\' { 2 } else { 1 };
                }
                i += 1;
                out.push_str("\"\"");
            }
            '\'' if at(i + 1) == Some('\\') => {
                i += 2;
                while i < c.len() && c[i] != '\'' {
                    i += 1;
                }
                i += 1;
                out.push_str("' '");
            }
            '\'' if at(i + 2) == Some('\'') => {
                i += 3;
                out.push_str("' '");
            }
            ch => {
                out.push(ch);
                i += 1;
            }
        }
    }
    out
}

/// Every path in `code`, as segments: `a::b::{c, d::e}` gives `a::b::c` and
/// `a::b::d::e`.
fn paths(code: &str) -> Vec<Vec<String>> {
    fn ident(c: &[char], i: &mut usize) -> Option<String> {
        let start = *i;
        while *i < c.len() && (c[*i].is_alphanumeric() || c[*i] == '_') {
            *i += 1;
        }
        (*i > start).then(|| c[start..*i].iter().collect())
    }
    fn skip_ws(c: &[char], i: &mut usize) {
        while *i < c.len() && c[*i].is_whitespace() {
            *i += 1;
        }
    }
    /// A path from `i` (an identifier), with its `{…}` groups expanded.
    fn path(c: &[char], i: &mut usize, prefix: &[String], out: &mut Vec<Vec<String>>) {
        let mut segs = prefix.to_vec();
        loop {
            skip_ws(c, i);
            if c.get(*i) == Some(&'{') {
                *i += 1;
                loop {
                    skip_ws(c, i);
                    match c.get(*i) {
                        Some('}') => {
                            *i += 1;
                            return;
                        }
                        Some(',') => *i += 1,
                        Some(ch) if ch.is_alphanumeric() || *ch == '_' || *ch == '{' => {
                            path(c, i, &segs, out);
                        }
                        Some(_) => *i += 1,
                        None => return,
                    }
                }
            }
            let Some(id) = ident(c, i) else {
                out.push(segs);
                return;
            };
            segs.push(id);
            skip_ws(c, i);
            if c.get(*i) == Some(&':') && c.get(*i + 1) == Some(&':') {
                *i += 2;
            } else {
                out.push(segs);
                return;
            }
        }
    }
    let c: Vec<char> = code.chars().collect();
    let mut out = Vec::new();
    let mut i = 0;
    while i < c.len() {
        let boundary =
            i == 0 || !(c[i - 1].is_alphanumeric() || c[i - 1] == '_' || c[i - 1] == ':');
        if boundary && (c[i].is_alphanumeric() || c[i] == '_') {
            let mut j = i;
            let _ = ident(&c, &mut j);
            if c.get(j) == Some(&':') && c.get(j + 1) == Some(&':') {
                path(&c, &mut i, &[], &mut out);
                continue;
            }
            i = j;
        } else {
            i += 1;
        }
    }
    out
}

/// The dependency graph: module → the modules it uses.
fn graph() -> BTreeMap<String, BTreeSet<String>> {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    let modules: BTreeMap<String, PathBuf> = files
        .iter()
        .map(|f| (module_of(&src, f), f.clone()))
        .collect();
    let mut graph = BTreeMap::new();
    for (module, file) in &modules {
        let here: Vec<&str> = module.split("::").collect();
        let text = std::fs::read_to_string(file).expect("a readable source file");
        // A unit-test module (`#[cfg(test)]`, last in its file by the house style)
        // tests its module; it is not one of its dependencies.
        let text = text.split("#[cfg(test)]").next().unwrap_or_default();
        let code = code_only(text);
        let mut uses = BTreeSet::new();
        for p in paths(&code) {
            let mut abs: Vec<String> = match p.first().map(String::as_str) {
                Some("crate") => p.clone(),
                Some("self") => here
                    .iter()
                    .map(|s| s.to_string())
                    .chain(p[1..].iter().cloned())
                    .collect(),
                Some("super") => {
                    let ups = p.iter().take_while(|s| *s == "super").count();
                    let base = &here[..here.len().saturating_sub(ups)];
                    base.iter()
                        .map(|s| s.to_string())
                        .chain(p[ups..].iter().cloned())
                        .collect()
                }
                // A path into one of this module's own children (`hub::spawn_hub`
                // in daemon/mod.rs).
                Some(first) if modules.contains_key(&format!("{module}::{first}")) => here
                    .iter()
                    .map(|s| s.to_string())
                    .chain(p.iter().cloned())
                    .collect(),
                _ => continue,
            };
            while !abs.is_empty() && !modules.contains_key(&abs.join("::")) {
                abs.pop();
            }
            let target = abs.join("::");
            if !target.is_empty() && target != *module {
                uses.insert(target);
            }
        }
        graph.insert(module.clone(), uses);
    }
    graph
}

/// A cycle in `g`, if there is one, as the modules around it.
fn find_cycle(g: &BTreeMap<String, BTreeSet<String>>) -> Option<Vec<String>> {
    fn visit(
        g: &BTreeMap<String, BTreeSet<String>>,
        m: &str,
        state: &mut BTreeMap<String, u8>,
        stack: &mut Vec<String>,
    ) -> Option<Vec<String>> {
        state.insert(m.to_string(), 1);
        stack.push(m.to_string());
        for n in g.get(m).into_iter().flatten() {
            match state.get(n.as_str()).copied().unwrap_or(0) {
                1 => {
                    let from = stack.iter().position(|s| s == n).unwrap_or(0);
                    let mut cycle = stack[from..].to_vec();
                    cycle.push(n.clone());
                    return Some(cycle);
                }
                0 => {
                    if let Some(c) = visit(g, n, state, stack) {
                        return Some(c);
                    }
                }
                _ => {}
            }
        }
        stack.pop();
        state.insert(m.to_string(), 2);
        None
    }
    let mut state = BTreeMap::new();
    for m in g.keys() {
        if state.get(m.as_str()).copied().unwrap_or(0) == 0
            && let Some(c) = visit(g, m, &mut state, &mut Vec::new())
        {
            return Some(c);
        }
    }
    None
}

#[test]
fn the_reader_sees_the_dependencies_it_must() {
    // The checks below are only as good as the reading: it must find the edges
    // that are there (a `use` group, a `super::` path, a parent's own children).
    let g = graph();
    let uses = |m: &str, n: &str| g.get(m).is_some_and(|s| s.contains(n));
    assert!(
        uses("crate::http::experiments", "crate::http::error"),
        "{g:#?}"
    );
    assert!(uses("crate::http::experiments", "crate::daemon"), "{g:#?}");
    assert!(uses("crate::daemon", "crate::daemon::hub"), "{g:#?}");
    assert!(uses("crate::daemon::hub", "crate::daemon::state"), "{g:#?}");
    assert!(uses("crate", "crate::http"), "{g:#?}");
    assert!(g.len() > 20, "only {} modules found", g.len());
}

#[test]
fn no_module_depends_on_itself_through_others() {
    let g = graph();
    if let Some(cycle) = find_cycle(&g) {
        panic!("a cycle between modules: {}", cycle.join(" → "));
    }
}

#[test]
fn nothing_below_the_http_edge_imports_it() {
    for (module, uses) in graph() {
        if module == "crate" || module.starts_with("crate::http") {
            continue;
        }
        let into: Vec<&String> = uses
            .iter()
            .filter(|u| u.starts_with("crate::http"))
            .collect();
        assert!(into.is_empty(), "{module} imports the HTTP edge: {into:?}");
    }
}

#[test]
fn the_core_store_and_webhooks_know_no_web_framework() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    for f in files {
        let module = module_of(&src, &f);
        if module == "crate" || module.starts_with("crate::http") {
            continue;
        }
        let code = code_only(&std::fs::read_to_string(&f).expect("a readable source file"));
        assert!(
            !code.contains("axum::"),
            "{module} ({}) uses axum",
            f.display()
        );
    }
}
