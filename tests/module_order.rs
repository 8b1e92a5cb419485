//! Guards the dependency order of the solver crate's modules: `src/lib.rs` states it as a
//! chain of levels, and no module may name a module of its own level or above it
//! (`crate::<module>` in code, test code aside). A new upward import fails here with the file
//! and line that made it.

use std::path::{Path, PathBuf};

/// The levels of the chain in `src/lib.rs`: the doc line that starts with "Order:",
/// `` `a` · `b` → `c` → … ``, lowest first.
fn stated_order(lib: &str) -> Vec<Vec<String>> {
    let line = lib.lines().find_map(|l| l.strip_prefix("//! Order:")).expect("src/lib.rs states the module order on a line starting with `//! Order:`");
    line.split('→')
        .map(|level| level.split('·').map(|m| m.trim().trim_matches('`').to_string()).filter(|m| !m.is_empty()).collect())
        .collect()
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

/// The crate modules named in the code of `text` (not in comments, not after `#[cfg(test)]`),
/// with their line numbers: `crate::m` and the members of `use crate::{m, …}`.
fn named_modules(text: &str) -> Vec<(String, usize)> {
    let mut found = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let code = line.split("//").next().unwrap_or("");
        if line.trim_start().starts_with("#[cfg(test)]") {
            break;
        }
        let mut rest = code;
        while let Some(k) = rest.find("crate::") {
            rest = &rest[k + "crate::".len()..];
            if let Some(group) = rest.strip_prefix('{') {
                let inner = group.split('}').next().unwrap_or("");
                for item in inner.split(',') {
                    let name: String = item.trim().chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect();
                    if !name.is_empty() {
                        found.push((name, i + 1));
                    }
                }
            } else {
                let name: String = rest.chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect();
                found.push((name, i + 1));
            }
        }
    }
    found
}

#[test]
fn no_module_imports_its_own_level_or_above() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let lib = std::fs::read_to_string(root.join("src/lib.rs")).unwrap();
    let levels = stated_order(&lib);
    let level_of = |m: &str| levels.iter().position(|l| l.iter().any(|x| x == m));
    // Every module the crate declares is placed in the chain.
    for decl in lib.lines().filter_map(|l| l.strip_prefix("pub mod ")) {
        let m = decl.trim_end_matches(';');
        assert!(level_of(m).is_some(), "src/lib.rs declares `{m}` but its `Order:` line does not place it");
    }
    let mut upward = Vec::new();
    for (k, level) in levels.iter().enumerate() {
        for m in level {
            let (dir, file) = (root.join("src").join(m), root.join("src").join(format!("{m}.rs")));
            let mut files = Vec::new();
            if dir.is_dir() {
                rust_files(&dir, &mut files);
            }
            if file.is_file() {
                files.push(file);
            }
            assert!(!files.is_empty(), "the `Order:` line names `{m}`, which has no src/{m}.rs or src/{m}/");
            for f in files.iter().filter(|f| f.file_name().is_some_and(|n| n != "tests.rs")) {
                let text = std::fs::read_to_string(f).unwrap();
                for (name, line) in named_modules(&text) {
                    if name == *m {
                        continue;
                    }
                    if let Some(j) = level_of(&name) {
                        if j >= k {
                            upward.push(format!("{}:{line}: `{m}` names `{name}`", f.strip_prefix(root).unwrap().display()));
                        }
                    }
                }
            }
        }
    }
    assert!(upward.is_empty(), "{} imports against the order of src/lib.rs:\n{}", upward.len(), upward.join("\n"));
}

#[test]
fn the_scanner_sees_paths_groups_and_not_comments() {
    let text = "use crate::grid::Grid;\nuse crate::{fluid::Real, ib};\n// crate::scene in a comment\nlet x = crate::metrics::f(); // crate::cli\n#[cfg(test)]\nuse crate::study;\n";
    let names: Vec<String> = named_modules(text).into_iter().map(|(n, _)| n).collect();
    assert_eq!(names, ["grid", "fluid", "ib", "metrics"]);
    let levels = stated_order("//! Order: `a` · `b` → `c` → `d`\n");
    assert_eq!(levels, vec![vec!["a".to_string(), "b".into()], vec!["c".into()], vec!["d".into()]]);
}
