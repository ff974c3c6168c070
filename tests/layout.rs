//! The crate's modules depend on each other one way: no source file imports a module
//! that (through any chain of imports) imports it back, and neither does any top-level
//! module (`data`, `predictor`, `experiments`, …). Imports are read from the sources:
//! `crate::…`, `super::…` and `self::…` paths outside comments and `#[cfg(test)]`.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// Module path (`predictor::training`) → source file text, tests cut off.
fn modules() -> BTreeMap<String, String> {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut out = BTreeMap::new();
    let mut stack = vec![src.clone()];
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                if !path.ends_with("bin") {
                    stack.push(path);
                }
                continue;
            }
            if path.extension().is_none_or(|e| e != "rs") {
                continue;
            }
            let rel = path.strip_prefix(&src).unwrap().with_extension("");
            let mut parts: Vec<String> = rel
                .components()
                .map(|c| c.as_os_str().to_string_lossy().into_owned())
                .collect();
            if matches!(parts.last().map(String::as_str), Some("mod" | "lib")) {
                parts.pop();
            }
            let text = std::fs::read_to_string(&path).unwrap();
            // Comments (doc links name modules too) and tests are not imports.
            let code = text
                .split("#[cfg(test)]")
                .next()
                .unwrap()
                .lines()
                .map(|l| l.split("//").next().unwrap())
                .collect::<Vec<_>>()
                .join("\n");
            out.insert(parts.join("::"), code);
        }
    }
    out
}

/// The module an import path from module `from` names: the longest known prefix.
fn resolve(from: &str, path: &[&str], known: &BTreeMap<String, String>) -> Option<String> {
    let mut base: Vec<&str> = if from.is_empty() {
        vec![]
    } else {
        from.split("::").collect()
    };
    let mut rest = path;
    match rest.first() {
        Some(&"crate") => {
            base.clear();
            rest = &rest[1..];
        }
        Some(&"super") => {
            while rest.first() == Some(&"super") {
                base.pop();
                rest = &rest[1..];
            }
        }
        Some(&"self") => rest = &rest[1..],
        _ => return None,
    }
    (0..=rest.len()).rev().find_map(|k| {
        let m = base
            .iter()
            .chain(&rest[..k])
            .copied()
            .collect::<Vec<_>>()
            .join("::");
        known.contains_key(&m).then_some(m)
    })
}

/// Module → the other modules it imports (a parent reached from its child is left
/// out: a child sits inside its parent).
fn imports(known: &BTreeMap<String, String>) -> BTreeMap<String, BTreeSet<String>> {
    let mut graph = BTreeMap::new();
    for (module, code) in known {
        let mut to = BTreeSet::new();
        let words: Vec<&str> = code
            .split(|c: char| !(c.is_alphanumeric() || c == '_' || c == ':' || c == '{'))
            .collect();
        for word in words {
            let head = word.split('{').next().unwrap();
            let path: Vec<&str> = head.split("::").filter(|s| !s.is_empty()).collect();
            if !matches!(path.first(), Some(&("crate" | "super" | "self"))) {
                continue;
            }
            let mut targets = vec![path.clone()];
            // `use super::{a, b::C}` names a and b too.
            if let Some(group) = word.split_once('{').map(|(_, g)| g) {
                for item in group.split(',') {
                    let item = item.trim().split("::").next().unwrap_or("");
                    if !item.is_empty() && item != "self" {
                        let mut p = path.clone();
                        p.push(item);
                        targets.push(p);
                    }
                }
            }
            for t in targets {
                if let Some(m) = resolve(module, &t, known) {
                    let parent = module.starts_with(&format!("{m}::")) || m.is_empty();
                    if m != *module && !parent {
                        to.insert(m);
                    }
                }
            }
        }
        graph.insert(module.clone(), to);
    }
    graph
}

/// A cycle through `start`, if any.
fn cycle_through(graph: &BTreeMap<String, BTreeSet<String>>, start: &str) -> Option<Vec<String>> {
    let mut stack = vec![(start.to_string(), vec![start.to_string()])];
    let mut seen = BTreeSet::new();
    while let Some((node, path)) = stack.pop() {
        for next in graph.get(&node).into_iter().flatten() {
            if next == start {
                let mut cycle = path.clone();
                cycle.push(start.to_string());
                return Some(cycle);
            }
            if seen.insert(next.clone()) {
                let mut p = path.clone();
                p.push(next.clone());
                stack.push((next.clone(), p));
            }
        }
    }
    None
}

#[test]
fn no_module_imports_one_that_imports_it_back() {
    let known = modules();
    let files = imports(&known);
    assert!(
        files["predictor::training"].contains("predictor::checkpoint"),
        "the import reader misses imports: {:?}",
        files["predictor::training"]
    );
    let mut top: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for (from, to) in &files {
        let a = from.split("::").next().unwrap().to_string();
        for t in to {
            let b = t.split("::").next().unwrap().to_string();
            if a != b {
                top.entry(a.clone()).or_default().insert(b);
            }
        }
    }
    assert!(top["experiments"].contains("report"), "{top:?}");
    let cycles: Vec<Vec<String>> = files
        .keys()
        .filter_map(|m| cycle_through(&files, m))
        .chain(top.keys().filter_map(|m| cycle_through(&top, m)))
        .collect();
    assert!(cycles.is_empty(), "import cycles: {cycles:#?}");
}
