//! The one-way rule of the architecture, checked on the source: every module of `src/` imports
//! only modules below it in [`LAYERS`], and no file imports another that imports it back
//! (directly or through others).
//!
//! Imports are read from the text: every `crate::a::b` and `super::a` path (in `use` lines and
//! inline). A path resolves to the deepest module file it names. A module's own `mod.rs` (or
//! `lib.rs`) declaring and re-exporting its children is not counted as importing them.
//!
//! To see the graph: `cargo test --test it layering:: -- --nocapture` prints every module's imports,
//! layer by layer.
//!
//! The crates below `careful` are checked too: `yarp-proto` is sans-IO (no tokio, files,
//! environment or clock, in its code and in what Cargo links into it), `yarp` links neither
//! OpenCV nor ONNX Runtime; and so are careful's pure modules ([`PURE`]), which take time as a
//! parameter and do no I/O.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// The top-level modules from the bottom layer up. A module may import those before it.
const LAYERS: &[&str] = &[
    "install",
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
                "{}: module {} has no place in LAYERS (tests/it/layering.rs)",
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

/// The service's tokio shell, which every other service file stays below: they hold what it
/// wires together (the engine, the wire forms, the RPC hook and its commands) and never import it.
const SHELL: &[&str] = &["service", "serve"];

#[test]
fn no_service_file_imports_the_shell() {
    let g = build();
    let shell: Vec<String> = SHELL.iter().map(|s| s.to_string()).collect();
    assert!(
        g.modules.contains_key(&shell),
        "{} (tests/it/layering.rs SHELL) is no module",
        name(&shell)
    );
    let mut broken = Vec::new();
    for (from, targets) in &g.edges {
        if from.first().map(String::as_str) != Some(SHELL[0]) || *from == shell {
            continue;
        }
        for (to, line) in targets {
            if to.starts_with(&shell) {
                broken.push(format!(
                    "{}:{line}: {} imports the shell {} (move what it needs out of it)",
                    g.modules[from].display(),
                    name(from),
                    name(to)
                ));
            }
        }
    }
    assert!(broken.is_empty(), "\n{}", broken.join("\n"));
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

// ---------------------------------------------------------------------------------------------
// What a crate or a module may use

/// What sans-IO code never names: the async runtime, files, the environment, the clocks.
const IO_AND_CLOCKS: &[&str] = &[
    "tokio",
    "std::fs",
    "std::env",
    "SystemTime::now",
    "Instant::now",
];

/// careful's modules that are pure state machines (time comes in as a parameter).
const PURE: &[&str] = &[
    "src/align",
    "src/pipeline",
    "src/segment",
    "src/features",
    "src/service/answers.rs",
    "src/service/scope.rs",
    "src/service/debug_view.rs",
    "src/service/live.rs",
];

fn is_ident(c: char) -> bool {
    c.is_alphanumeric() || c == '_'
}

/// Every path spelled in `code` (`a::b::c`, brace groups `a::{b, c::d}` expanded), as segments,
/// with its line.
fn spelled_paths(code: &str) -> Vec<(usize, Vec<String>)> {
    let chars: Vec<char> = code.chars().collect();
    let mut out = Vec::new();
    spelled_paths_in(&chars, 0, &[], &mut out);
    out
}

fn spelled_paths_in(
    b: &[char],
    first_line: usize,
    prefix: &[String],
    out: &mut Vec<(usize, Vec<String>)>,
) {
    let mut line = first_line;
    let mut i = 0;
    while i < b.len() {
        if b[i] == '\n' {
            line += 1;
        }
        if !is_ident(b[i]) || (i > 0 && is_ident(b[i - 1])) {
            i += 1;
            continue;
        }
        let mut segs = prefix.to_vec();
        let mut j = i;
        let mut grouped = false;
        loop {
            let start = j;
            while j < b.len() && is_ident(b[j]) {
                j += 1;
            }
            segs.push(b[start..j].iter().collect());
            if !(j + 1 < b.len() && b[j] == ':' && b[j + 1] == ':') {
                break;
            }
            j += 2;
            if b.get(j) == Some(&'{') {
                let mut depth = 0;
                let mut close = j;
                for (k, &c) in b.iter().enumerate().skip(j) {
                    depth += i32::from(c == '{') - i32::from(c == '}');
                    if depth == 0 {
                        close = k;
                        break;
                    }
                }
                for item in split_top_level(&b[j + 1..close]) {
                    spelled_paths_in(item, line, &segs, out);
                }
                line += b[j..close].iter().filter(|&&c| c == '\n').count();
                j = close + 1;
                grouped = true;
                break;
            }
            if !b.get(j).is_some_and(|&c| is_ident(c)) {
                break;
            }
        }
        if !grouped {
            out.push((line + 1, segs));
        }
        i = j;
    }
}

/// The comma-separated items of a brace group, nested groups kept whole.
fn split_top_level(b: &[char]) -> Vec<&[char]> {
    let mut items = Vec::new();
    let (mut depth, mut start) = (0, 0);
    for (k, &c) in b.iter().enumerate() {
        match c {
            '{' => depth += 1,
            '}' => depth -= 1,
            ',' if depth == 0 => {
                items.push(&b[start..k]);
                start = k + 1;
            }
            _ => {}
        }
    }
    items.push(&b[start..]);
    items
}

/// Where the Rust files under `dir` (a folder or one file) name one of `forbidden` (a path whose
/// segments appear, in order and together, in a spelled path: `std::fs` in `std::fs::read`,
/// `Instant::now` in `std::time::Instant::now`, `tokio` in `tokio::spawn`).
fn forbidden_uses(dir: &Path, forbidden: &[&str]) -> Vec<String> {
    let mut files = Vec::new();
    if dir.is_dir() {
        rust_files(dir, &mut files);
    } else {
        files.push(dir.to_path_buf());
    }
    files.sort();
    let mut found = Vec::new();
    for file in files {
        let code = code_only(&std::fs::read_to_string(&file).unwrap());
        for (line, path) in spelled_paths(&code) {
            for f in forbidden {
                let want: Vec<&str> = f.split("::").collect();
                if path
                    .windows(want.len())
                    .any(|w| w.iter().zip(&want).all(|(a, b)| a == b))
                {
                    found.push(format!(
                        "{}:{line}: {} names {f}",
                        file.display(),
                        path.join("::")
                    ));
                }
            }
        }
    }
    found
}

/// The packages Cargo.lock says `root` depends on, directly or not (dev-dependencies included),
/// by name.
fn lock_closure(root: &str) -> BTreeSet<String> {
    let lock_path = Path::new(env!("CARGO_MANIFEST_DIR")).join("Cargo.lock");
    let lock: toml::Value = toml::from_str(&std::fs::read_to_string(lock_path).unwrap()).unwrap();
    let mut deps: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for p in lock["package"].as_array().unwrap() {
        let name = p["name"].as_str().unwrap().to_string();
        let entry = deps.entry(name).or_default();
        for d in p
            .get("dependencies")
            .and_then(|d| d.as_array())
            .into_iter()
            .flatten()
        {
            let d = d.as_str().unwrap();
            entry.insert(d.split(' ').next().unwrap().to_string());
        }
    }
    let mut seen = BTreeSet::new();
    let mut todo = vec![root.to_string()];
    while let Some(p) = todo.pop() {
        for d in deps.get(&p).into_iter().flatten() {
            if seen.insert(d.clone()) {
                todo.push(d.clone());
            }
        }
    }
    assert!(deps.contains_key(root), "no package {root} in Cargo.lock");
    seen
}

#[test]
fn yarp_proto_does_no_io_and_reads_no_clock() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let found = forbidden_uses(&root.join("crates/yarp-proto/src"), IO_AND_CLOCKS);
    assert!(found.is_empty(), "\n{}", found.join("\n"));
    let linked = lock_closure("yarp-proto");
    for c in ["tokio", "mio", "opencv", "ort"] {
        assert!(
            !linked.contains(c),
            "yarp-proto depends on {c} (Cargo.lock)"
        );
    }
}

#[test]
fn yarp_links_neither_opencv_nor_onnx_runtime() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let found = forbidden_uses(&root.join("crates/yarp/src"), &["opencv", "ort"]);
    assert!(found.is_empty(), "\n{}", found.join("\n"));
    let linked = lock_closure("yarp");
    assert!(linked.contains("yarp-proto") && linked.contains("tokio"));
    for c in ["opencv", "ort", "careful"] {
        assert!(!linked.contains(c), "yarp depends on {c} (Cargo.lock)");
    }
}

#[test]
fn carefuls_pure_modules_do_no_io_and_read_no_clock() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut found = Vec::new();
    for m in PURE {
        let path = root.join(m);
        assert!(
            path.exists(),
            "{m} (tests/it/layering.rs PURE) does not exist"
        );
        found.extend(forbidden_uses(&path, IO_AND_CLOCKS));
    }
    assert!(found.is_empty(), "\n{}", found.join("\n"));
}

#[test]
fn every_crate_forbids_unsafe_code() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    for lib in [
        "src/lib.rs",
        "crates/yarp-proto/src/lib.rs",
        "crates/yarp/src/lib.rs",
    ] {
        let text = std::fs::read_to_string(root.join(lib)).unwrap();
        assert!(
            text.contains("#![forbid(unsafe_code)]"),
            "{lib} lacks #![forbid(unsafe_code)]"
        );
    }
}

#[test]
fn the_path_reader_sees_groups_and_full_paths() {
    let code = "use std::{env, fs::File};\nlet t = std::time::Instant::now();\nuse tokio::{\n    net::TcpStream,\n};";
    let found = |f: &str| -> Vec<usize> {
        spelled_paths(code)
            .into_iter()
            .filter(|(_, p)| p.join("::").contains(f))
            .map(|(l, _)| l)
            .collect()
    };
    assert_eq!(found("std::env"), [1]);
    assert_eq!(found("std::fs::File"), [1]);
    assert_eq!(found("Instant::now"), [2]);
    assert_eq!(found("tokio::net::TcpStream"), [4]);
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("x.rs");
    std::fs::write(
        &f,
        format!("// std::fs in a comment\nlet s = \"std::env\";\n{code}"),
    )
    .unwrap();
    let hits = forbidden_uses(&f, IO_AND_CLOCKS);
    assert_eq!(hits.len(), 4, "{hits:?}");
    assert!(
        forbidden_uses(&f, &["ort"]).is_empty(),
        "`sort`-like words are not `ort`"
    );
}
