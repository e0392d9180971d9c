//! The modules of `kovacs-run` depend on each other in one direction: a module that names
//! another (`crate::other`, `super::other` at the top level) must not be named back, through
//! any path. Read from the sources, so a new import that closes a circle fails here.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// The top-level modules and the files of each.
fn modules(src: &Path) -> BTreeMap<String, Vec<PathBuf>> {
    let mut out = BTreeMap::new();
    for entry in std::fs::read_dir(src).unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_stem().unwrap().to_string_lossy().to_string();
        if name == "lib" || name == "testing" {
            continue;
        }
        let files = if path.is_dir() {
            let mut files = Vec::new();
            let mut stack = vec![path.clone()];
            while let Some(dir) = stack.pop() {
                for e in std::fs::read_dir(dir).unwrap() {
                    let p = e.unwrap().path();
                    if p.is_dir() {
                        stack.push(p);
                    } else if p.extension().is_some_and(|x| x == "rs") {
                        files.push(p);
                    }
                }
            }
            files
        } else {
            vec![path]
        };
        out.entry(name).or_insert_with(Vec::new).extend(files);
    }
    out
}

/// The code of a file without its `#[cfg(test)]` module and its comments: what the library
/// itself depends on.
fn library_code(text: &str) -> String {
    let code = match text.find("#[cfg(test)]\nmod tests") {
        Some(i) => &text[..i],
        None => text,
    };
    code.lines()
        .map(|l| match l.find("//") {
            Some(i) => &l[..i],
            None => l,
        })
        .collect::<Vec<_>>()
        .join("\n")
}

/// The other top-level modules that `files` name.
fn named(files: &[PathBuf], all: &BTreeSet<String>, own: &str) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    for f in files {
        let code = library_code(&std::fs::read_to_string(f).unwrap());
        for m in all {
            if m != own && code.contains(&format!("crate::{m}")) {
                out.insert(m.clone());
            }
        }
    }
    out
}

fn circle(graph: &BTreeMap<String, BTreeSet<String>>) -> Option<Vec<String>> {
    fn visit(
        m: &str,
        graph: &BTreeMap<String, BTreeSet<String>>,
        path: &mut Vec<String>,
        done: &mut BTreeSet<String>,
    ) -> Option<Vec<String>> {
        if let Some(i) = path.iter().position(|p| p == m) {
            let mut c = path[i..].to_vec();
            c.push(m.to_string());
            return Some(c);
        }
        if done.contains(m) {
            return None;
        }
        path.push(m.to_string());
        for next in &graph[m] {
            if let Some(c) = visit(next, graph, path, done) {
                return Some(c);
            }
        }
        path.pop();
        done.insert(m.to_string());
        None
    }
    let mut done = BTreeSet::new();
    for m in graph.keys() {
        if let Some(c) = visit(m, graph, &mut Vec::new(), &mut done) {
            return Some(c);
        }
    }
    None
}

#[test]
fn no_module_of_the_run_core_imports_itself_back() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let modules = modules(&src);
    let names: BTreeSet<String> = modules.keys().cloned().collect();
    assert!(names.contains("scheduler") && names.contains("executor"));
    let graph: BTreeMap<String, BTreeSet<String>> = modules
        .iter()
        .map(|(m, files)| (m.clone(), named(files, &names, m)))
        .collect();
    assert_eq!(circle(&graph), None, "an import circle: {graph:#?}");
    // Analysis is pure: it imports nothing from protocol, sequencing or recording code.
    assert!(graph["analysis"].is_empty(), "{:?}", graph["analysis"]);
    // The scheduler is the only module that spawns realizations.
    for (m, files) in &modules {
        let spawns = files
            .iter()
            .any(|f| library_code(&std::fs::read_to_string(f).unwrap()).contains("JoinSet"));
        assert!(!spawns || m == "scheduler", "{m} spawns tasks of its own");
    }
}

#[test]
fn the_circle_finder_finds_a_circle() {
    let g: BTreeMap<String, BTreeSet<String>> = [
        ("a", vec!["b"]),
        ("b", vec!["c"]),
        ("c", vec!["a"]),
        ("d", vec![]),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v.into_iter().map(String::from).collect()))
    .collect();
    assert_eq!(
        circle(&g),
        Some(vec!["a".into(), "b".into(), "c".into(), "a".into()])
    );
}
