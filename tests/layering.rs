//! The one-way rule of the architecture, checked on the source: every module of `src/` imports
//! only modules below it in [`LAYERS`], and no file imports another that imports it back
//! (directly or through others).
//!
//! Imports are read from the text: every `crate::a::b` and `super::a` path (in `use` lines and
//! inline). A path resolves to the deepest module file it names. A module's own `mod.rs` (or
//! `lib.rs`) declaring and re-exporting its children is not counted as importing them.
//!
//! To see the graph: `cargo test --test layering -- --nocapture` prints every module's imports,
//! layer by layer.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// The top-level modules from the bottom layer up. A module may import those before it.
const LAYERS: &[&str] = &[
    "experiment",
    "dsp",
    "resample",
    "kinematics",
    "mocap",
    "flow",
    "segment",
    "align",
    "pipeline",
    "features",
    "infer",
    "service",
    "session",
    "synth",
    "eval",
    "dataset",
    "plot",
    "cli",
];

/// Module path (`["yarp", "net", "port"]`) of a source file.
fn module_of(src: &Path, file: &Path) -> Vec<String> {
    let rel = file.strip_prefix(src).unwrap();
    let mut parts: Vec<String> = rel
        .iter()
        .map(|p| p.to_string_lossy().into_owned())
        .collect();
    let last = parts.pop().unwrap();
    let stem = last.trim_end_matches(".rs");
    if stem != "mod" && stem != "lib" && stem != "main" {
        parts.push(stem.to_string());
    }
    parts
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

/// Text without comments and string literals (so doc examples and messages do not count).
fn code_only(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let b = text.as_bytes();
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'/' && b.get(i + 1) == Some(&b'/') {
            while i < b.len() && b[i] != b'\n' {
                i += 1;
            }
        } else if b[i] == b'/' && b.get(i + 1) == Some(&b'*') {
            i += 2;
            while i + 1 < b.len() && !(b[i] == b'*' && b[i + 1] == b'/') {
                i += 1;
            }
            i += 2;
        } else if b[i] == b'"' {
            i += 1;
            while i < b.len() && b[i] != b'"' {
                if b[i] == b'\\' {
                    i += 1;
                }
                i += 1;
            }
            i += 1;
        } else if b[i] == b'\'' && b.get(i + 2) == Some(&b'\'') {
            // A char literal like '"'.
            i += 3;
        } else {
            out.push(b[i] as char);
            i += 1;
        }
    }
    out
}

/// Every `crate::…` / `super::…` path in the code, as segments, with its line for messages;
/// brace groups (`crate::a::{b, c::d}`) expanded.
fn paths(code: &str) -> Vec<(usize, Vec<String>)> {
    let mut out = Vec::new();
    for (n, line) in code.lines().enumerate() {
        let mut rest = line;
        while let Some(k) = rest.find(['c', 's']) {
            let tail = &rest[k..];
            let word_start = k == 0
                || !rest[..k]
                    .chars()
                    .last()
                    .is_some_and(|c| c.is_alphanumeric() || c == '_');
            let root = ["crate::", "super::"]
                .into_iter()
                .find(|r| word_start && tail.starts_with(r));
            let Some(root) = root else {
                rest = &rest[k + 1..];
                continue;
            };
            let segs: Vec<String> = tail
                .split(|c: char| !(c.is_alphanumeric() || c == '_' || c == ':'))
                .next()
                .unwrap_or("")
                .split("::")
                .filter(|s| !s.is_empty())
                .map(str::to_string)
                .collect();
            let mut groups = vec![segs.clone()];
            // `crate::a::{b, c}`: the names inside the braces, one level.
            let after = &tail[segs.join("::").len().min(tail.len())..];
            if let Some(inner) = after
                .strip_prefix("::{")
                .or_else(|| after.strip_prefix('{'))
            {
                let inner = inner.split('}').next().unwrap_or("");
                for item in inner.split(',') {
                    let item: Vec<String> = item
                        .trim()
                        .split("::")
                        .map(|s| s.split_whitespace().next().unwrap_or("").to_string())
                        .filter(|s| !s.is_empty() && s != "self")
                        .collect();
                    let mut g = segs.clone();
                    g.extend(item);
                    groups.push(g);
                }
            }
            for g in groups {
                if !g.is_empty() {
                    out.push((n + 1, g));
                }
            }
            rest = &rest[k + root.len()..];
        }
    }
    out
}

struct Graph {
    /// Module path → file.
    modules: BTreeMap<Vec<String>, PathBuf>,
    /// File module → (imported module, line).
    edges: BTreeMap<Vec<String>, BTreeSet<(Vec<String>, usize)>>,
}

fn build() -> Graph {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let src = root.join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    files.sort();
    let modules: BTreeMap<Vec<String>, PathBuf> = files
        .iter()
        .map(|f| (module_of(&src, f), f.clone()))
        .collect();
    let mut edges: BTreeMap<Vec<String>, BTreeSet<(Vec<String>, usize)>> = BTreeMap::new();
    for (module, file) in &modules {
        let code = code_only(&std::fs::read_to_string(file).unwrap());
        let is_dir_module = file.ends_with("mod.rs") || file.ends_with("lib.rs");
        for (line, segs) in paths(&code) {
            let (base, rest) = match segs[0].as_str() {
                "crate" => (Vec::new(), &segs[1..]),
                "super" => {
                    // Each `super` is one step up the module path (a file `a/b/c.rs` is
                    // `a::b::c`, a folder module `a/b/mod.rs` is `a::b`).
                    let mut base = module.clone();
                    let mut rest = &segs[..];
                    while rest.first().is_some_and(|s| s == "super") {
                        base.pop();
                        rest = &rest[1..];
                    }
                    (base, rest)
                }
                _ => continue,
            };
            // The deepest module the path names.
            let mut target = base.clone();
            let mut best = None;
            for s in rest {
                target.push(s.clone());
                if modules.contains_key(&target) {
                    best = Some(target.clone());
                }
            }
            let Some(target) = best.or_else(|| (!base.is_empty()).then_some(base)) else {
                continue;
            };
            if target == *module || (is_dir_module && target.starts_with(module)) {
                continue;
            }
            edges
                .entry(module.clone())
                .or_default()
                .insert((target, line));
        }
    }
    Graph { modules, edges }
}

fn name(m: &[String]) -> String {
    if m.is_empty() {
        "crate".into()
    } else {
        m.join("::")
    }
}

fn layer(m: &[String]) -> Option<usize> {
    m.first()
        .and_then(|top| LAYERS.iter().position(|l| l == top))
}

#[test]
fn every_module_imports_only_modules_below_it() {
    let g = build();
    let mut broken = Vec::new();
    for (from, targets) in &g.edges {
        let Some(lf) = layer(from) else { continue };
        for (to, line) in targets {
            let Some(lt) = layer(to) else { continue };
            if lt > lf {
                broken.push(format!(
                    "{}:{line}: {} (layer {}) imports {} (layer {}, above it)",
                    g.modules[from].display(),
                    name(from),
                    LAYERS[lf],
                    name(to),
                    LAYERS[lt]
                ));
            }
        }
    }
    // Every top-level module has a layer.
    for m in g.modules.keys() {
        if m.len() == 1 && layer(m).is_none() {
            broken.push(format!(
                "{}: module {} has no place in LAYERS (tests/layering.rs)",
                g.modules[m].display(),
                name(m)
            ));
        }
    }
    assert!(broken.is_empty(), "\n{}", broken.join("\n"));
}

#[test]
fn no_file_imports_one_that_imports_it_back() {
    let g = build();
    // Tarjan-free: a DFS from every module, reporting the first cycle found through it.
    let adj: BTreeMap<&Vec<String>, Vec<&Vec<String>>> = g
        .edges
        .iter()
        .map(|(k, v)| (k, v.iter().map(|(t, _)| t).collect()))
        .collect();
    let mut cycles = BTreeSet::new();
    for start in g.modules.keys() {
        let mut stack = vec![(start, vec![start])];
        let mut seen = BTreeSet::new();
        while let Some((at, path)) = stack.pop() {
            for &next in adj.get(at).map(Vec::as_slice).unwrap_or(&[]) {
                if next == start {
                    let mut c: Vec<String> = path.iter().map(|m| name(m)).collect();
                    // One spelling per cycle: rotate to its smallest member.
                    let k = (0..c.len()).min_by_key(|&i| c[i].clone()).unwrap();
                    c.rotate_left(k);
                    cycles.insert(c.join(" -> "));
                } else if seen.insert(next) {
                    let mut p = path.clone();
                    p.push(next);
                    stack.push((next, p));
                }
            }
        }
    }
    assert!(
        cycles.is_empty(),
        "import cycles (each file imports the next, the last the first):\n{}",
        cycles.into_iter().collect::<Vec<_>>().join("\n")
    );
}

#[test]
fn print_the_module_graph() {
    let g = build();
    let mut by_layer: BTreeMap<usize, Vec<&Vec<String>>> = BTreeMap::new();
    for m in g.modules.keys() {
        by_layer
            .entry(layer(m).unwrap_or(usize::MAX))
            .or_default()
            .push(m);
    }
    for (l, mods) in by_layer.iter().rev() {
        println!("{}", LAYERS.get(*l).copied().unwrap_or("(crate root)"));
        for m in mods {
            let targets: BTreeSet<String> = g
                .edges
                .get(*m)
                .map(|t| t.iter().map(|(t, _)| name(t)).collect())
                .unwrap_or_default();
            let lines = std::fs::read_to_string(&g.modules[*m])
                .map(|s| s.lines().count())
                .unwrap_or(0);
            println!(
                "  {} ({lines} lines) -> {}",
                name(m),
                targets.into_iter().collect::<Vec<_>>().join(", ")
            );
        }
    }
    // The check itself is in the two tests above; this one only shows the graph.
    assert!(!g.modules.is_empty());
}
