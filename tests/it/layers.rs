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

/// A module's file: `src/a/b.rs` (or `src/a/b/mod.rs`) is `["a", "b"]`; `src/a.rs` and
/// `src/a/mod.rs` are `["a"]`.
fn module_path(rel: &Path) -> Vec<String> {
    let mut parts: Vec<String> = rel
        .components()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .collect();
    let last = parts.pop().unwrap();
    if last != "mod.rs" {
        parts.push(last.trim_end_matches(".rs").to_string());
    }
    parts
}

/// The first identifiers of a path's next segment: `x` in `x::…`, or each of `{x, y::z}`.
fn next_names(rest: &str) -> Vec<String> {
    let ident = |s: &str| -> String {
        s.trim_start()
            .chars()
            .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
            .collect()
    };
    let Some(inner) = rest.strip_prefix('{') else {
        return vec![ident(rest)];
    };
    let (mut depth, mut names, mut start) = (0, Vec::new(), 0);
    for (i, c) in inner.char_indices() {
        match c {
            '{' => depth += 1,
            '}' if depth == 0 => {
                names.push(ident(&inner[start..i]));
                break;
            }
            '}' => depth -= 1,
            ',' if depth == 0 => {
                names.push(ident(&inner[start..i]));
                start = i + 1;
            }
            _ => {}
        }
    }
    names
}

/// No two files import each other, directly or through others (`super::`, `self::` and
/// `crate::` paths that reach another file). A module's root file handing its children's
/// names on (`mod x;`, `pub use x::…`) is its face, not an import.
#[test]
fn no_files_import_each_other_in_a_circle() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    sources(&src, &mut files);
    files.sort();
    let modules: BTreeMap<Vec<String>, String> = files
        .iter()
        .map(|f| {
            let rel = f.strip_prefix(&src).unwrap();
            (module_path(rel), rel.display().to_string())
        })
        .filter(|(m, _)| !m.is_empty() && m[0] != "lib" && m[0] != "main")
        .collect();
    // A module's root file: `a/mod.rs`, or `a.rs` at the top of src/.
    let is_root = |rel: &str| rel.ends_with("mod.rs") || !rel.contains('/');
    // What a module's root file re-exports from its children (`pub use child::{A, B as C};`):
    // a path through the root to such a name reaches the child's file.
    let mut reexports: BTreeMap<(Vec<String>, String), String> = BTreeMap::new();
    for (module, rel) in &modules {
        if !is_root(rel) {
            continue;
        }
        let text = std::fs::read_to_string(src.join(rel)).unwrap();
        let code: String = code_lines(&text).map(|(_, l)| format!("{l}\n")).collect();
        for statement in code.split("pub use ").skip(1) {
            let statement = &statement[..statement.find(';').unwrap_or(statement.len())];
            let Some((child, rest)) = statement.split_once("::") else {
                continue;
            };
            let Some(file) = modules.get(&[module.clone(), vec![child.to_string()]].concat())
            else {
                continue;
            };
            let names = rest
                .trim_start_matches('{')
                .trim_end()
                .trim_end_matches('}');
            for item in names.split(',') {
                let item = item.trim();
                let shown = item.rsplit([' ', ':']).next().unwrap_or(item);
                if !shown.is_empty() {
                    reexports.insert((module.clone(), shown.to_string()), file.clone());
                }
            }
        }
    }
    // The file that holds a path: the longest prefix of it that is a module's file, or the
    // child a root file re-exports the name from.
    let file_of = |path: &[String]| -> Option<&String> {
        let n = (1..=path.len())
            .rev()
            .find(|&n| modules.contains_key(&path[..n]))?;
        if n < path.len()
            && let Some(child) = reexports.get(&(path[..n].to_vec(), path[n].clone()))
        {
            return Some(child);
        }
        modules.get(&path[..n])
    };
    let mut edges: BTreeMap<String, BTreeMap<String, String>> = BTreeMap::new();
    for (module, rel) in &modules {
        let is_root = is_root(rel);
        let text = std::fs::read_to_string(src.join(rel)).unwrap();
        for (n, line) in code_lines(&text) {
            let trimmed = line.trim_start();
            let face = is_root
                && (trimmed.starts_with("pub use ")
                    || trimmed.starts_with("pub(crate) use ")
                    || trimmed.starts_with("mod ")
                    || trimmed.starts_with("pub mod "));
            for (prefix, base) in [
                ("crate::", Vec::new()),
                ("super::", {
                    let mut parent = module.clone();
                    parent.pop();
                    parent
                }),
                ("self::", module.clone()),
            ] {
                for (at, _) in line.match_indices(prefix) {
                    if prefix != "crate::" && at > 0 && line[..at].ends_with("::") {
                        continue; // `crate::x::super::` is not written; `a::self::` neither
                    }
                    let rest = &line[at + prefix.len()..];
                    let mut heads = vec![base.clone()];
                    if prefix == "crate::" {
                        // crate::a::b…: the top module and the segment after it.
                        let top = next_names(rest).remove(0);
                        let after = rest[top.len()..].strip_prefix("::").unwrap_or("");
                        heads = next_names(after)
                            .into_iter()
                            .map(|name| vec![top.clone(), name])
                            .collect();
                        if heads.is_empty() {
                            heads = vec![vec![top]];
                        }
                    } else {
                        heads = next_names(rest)
                            .into_iter()
                            .map(|name| [base.clone(), vec![name]].concat())
                            .collect();
                    }
                    for head in heads {
                        let Some(to) = file_of(&head) else { continue };
                        let child_of_root =
                            head.len() == module.len() + 1 && head.starts_with(module);
                        if to != rel && !(face && child_of_root) {
                            edges
                                .entry(rel.clone())
                                .or_default()
                                .entry(to.clone())
                                .or_insert_with(|| format!("{rel}:{}", n + 1));
                        }
                    }
                }
            }
        }
    }
    assert!(
        edges.values().map(BTreeMap::len).sum::<usize>() > 300,
        "too few imports read"
    );
    // A file reaches itself through its imports: a circle.
    let reaches = |from: &String, goal: &String| -> bool {
        let (mut seen, mut stack) = (std::collections::BTreeSet::new(), vec![from]);
        while let Some(f) = stack.pop() {
            for next in edges.get(f).into_iter().flat_map(BTreeMap::keys) {
                if next == goal {
                    return true;
                }
                if seen.insert(next) {
                    stack.push(next);
                }
            }
        }
        false
    };
    let circles: Vec<String> = edges
        .iter()
        .flat_map(|(from, tos)| tos.iter().map(move |(to, at)| (from, to, at)))
        .filter(|(from, to, _)| reaches(to, from))
        .map(|(from, to, at)| format!("{from} -> {to} ({at})"))
        .collect();
    assert!(
        circles.is_empty(),
        "imports that close a circle of files:\n{}",
        circles.join("\n")
    );
}
