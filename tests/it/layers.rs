//! The crate's modules stand on each other in one order (docs/architecture.md): every
//! `crate::X` a module's code names must be a module below it, so the import graph has no
//! back-edges and no circles between modules. Read from the source text: comments and
//! `#[cfg(test)]` modules (which may reach further, e.g. a demo test of every world) are left
//! out.

use std::collections::BTreeMap;
use std::path::Path;

/// Lowest first; a module may name only modules of a lower rank.
const LAYERS: &[(&str, u32)] = &[
    ("env", 0),
    ("telemetry", 0),
    ("robot", 1),
    ("valves", 1),
    ("policy", 1),
    ("world", 2),
    ("demo", 3),
    ("api", 4),
    ("learn", 4),
    ("reproduce", 5),
    ("records", 5),
    ("store", 6),
    ("client", 6),
    ("service", 7),
    ("render", 7),
    ("server", 8),
    ("teach", 8),
    ("admin", 9),
    ("bench", 9),
    ("cli", 10),
];

fn rank(module: &str) -> u32 {
    LAYERS
        .iter()
        .find(|(m, _)| *m == module)
        .map(|(_, r)| *r)
        .unwrap_or_else(|| panic!("module {module} has no layer in tests/it/layers.rs"))
}

/// The code lines of a file: comments and the `#[cfg(test)]` module at its end left out.
fn code_lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.lines()
        .enumerate()
        .take_while(|(_, l)| l.trim() != "#[cfg(test)]")
        .filter(|(_, l)| !l.trim_start().starts_with("//"))
}

fn sources(dir: &Path, out: &mut Vec<std::path::PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            sources(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

#[test]
fn modules_name_only_modules_below_them() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    sources(&src, &mut files);
    files.sort();
    let mut edges: BTreeMap<(String, String), String> = BTreeMap::new();
    for file in &files {
        let rel = file.strip_prefix(&src).unwrap();
        let first = rel
            .components()
            .next()
            .unwrap()
            .as_os_str()
            .to_string_lossy();
        let module = first.trim_end_matches(".rs").to_string();
        if module == "lib" || module == "main" {
            continue;
        }
        let text = std::fs::read_to_string(file).unwrap();
        for (n, line) in code_lines(&text) {
            for (at, _) in line.match_indices("crate::") {
                let to: String = line[at + 7..]
                    .chars()
                    .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
                    .collect();
                if to != module && !to.is_empty() {
                    edges
                        .entry((module.clone(), to))
                        .or_insert_with(|| format!("{}:{}", rel.display(), n + 1));
                }
            }
        }
    }
    assert!(edges.len() > 40, "only {} edges read", edges.len());
    let wrong: Vec<String> = edges
        .iter()
        .filter(|((from, to), _)| rank(from) <= rank(to))
        .map(|((from, to), at)| format!("{from} -> {to} ({at})"))
        .collect();
    assert!(
        wrong.is_empty(),
        "imports that do not go down the layers:\n{}",
        wrong.join("\n")
    );
    // Every layer named is a module of the crate, so the table cannot rot.
    for (m, _) in LAYERS {
        assert!(
            src.join(m).is_dir() || src.join(format!("{m}.rs")).is_file(),
            "layer {m} is no module"
        );
    }
}
