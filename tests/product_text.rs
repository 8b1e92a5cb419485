//! Guards that the product speaks of itself: the documentation, comments, tests, scenes and
//! scripts describe what cusp is and measures, not the history of how it was written. A line
//! that names a development iteration or ticket by number, a path of the machine it was
//! written on, a virtual machine, or the people and programs that worked on it fails this test
//! with its file and line. BENCHMARKS.md stays a reference of current figures: at most 400
//! lines.
//!
//! The words looked for are built from pieces below, so that this file does not find itself.

use std::path::{Path, PathBuf};

/// Files and folders walked, relative to the repository root.
const ROOTS: &[&str] =
    &["README.md", "BENCHMARKS.md", "docs", "src", "lpn", "fmu", "tests", "scenes", "scripts", "recordings"];

/// Text files: these extensions, and files without one (the scripts).
const EXTENSIONS: &[&str] = &["md", "rs", "toml", "py"];

const BENCHMARKS_MAX_LINES: usize = 400;

/// One pattern: `word` at word boundaries, optionally followed by a space and a number
/// (`number`), optionally with a plural `s` (`plural`), matched ignoring ASCII case or not.
struct Needle {
    word: &'static str,
    number: bool,
    plural: bool,
    ignore_case: bool,
    /// A plain substring (no word boundaries).
    substring: bool,
}

const NEEDLES: &[Needle] = &[
    Needle { word: concat!("rou", "nd"), number: true, plural: false, ignore_case: true, substring: false },
    Needle { word: concat!("iss", "ue"), number: true, plural: false, ignore_case: true, substring: false },
    Needle { word: concat!("/wo", "rk/"), number: false, plural: false, ignore_case: false, substring: true },
    Needle { word: concat!("V", "M"), number: false, plural: true, ignore_case: false, substring: false },
    Needle { word: concat!("the l", "ead"), number: false, plural: false, ignore_case: true, substring: false },
    Needle { word: concat!("age", "nt"), number: false, plural: true, ignore_case: true, substring: false },
];

fn is_word_byte(b: u8) -> bool {
    // The needles are ASCII; a non-ASCII byte (part of a symbol such as ≈ or a letter such as é)
    // counts as a boundary.
    b.is_ascii_alphanumeric() || b == b'_'
}

/// Does `line` contain `n` (with its boundaries, number and plural rules)?
fn matches(line: &str, n: &Needle) -> bool {
    let hay: Vec<u8> = if n.ignore_case { line.bytes().map(|b| b.to_ascii_lowercase()).collect() } else { line.bytes().collect() };
    let word: Vec<u8> = if n.ignore_case { n.word.bytes().map(|b| b.to_ascii_lowercase()).collect() } else { n.word.bytes().collect() };
    let mut from = 0;
    while let Some(pos) = find(&hay[from..], &word) {
        let start = from + pos;
        from = start + 1;
        if n.substring {
            return true;
        }
        if start > 0 && is_word_byte(hay[start - 1]) {
            continue;
        }
        let mut end = start + word.len();
        if n.number {
            if hay.get(end) != Some(&b' ') {
                continue;
            }
            let digits = hay[end + 1..].iter().take_while(|b| b.is_ascii_digit()).count();
            if digits == 0 {
                continue;
            }
            end += 1 + digits;
        } else if n.plural && hay.get(end) == Some(&b's') && !hay.get(end + 1).is_some_and(|&b| is_word_byte(b)) {
            end += 1;
        }
        if hay.get(end).is_some_and(|&b| is_word_byte(b)) {
            continue;
        }
        return true;
    }
    false
}

fn find(hay: &[u8], needle: &[u8]) -> Option<usize> {
    hay.windows(needle.len()).position(|w| w == needle)
}

fn walk(path: &Path, out: &mut Vec<PathBuf>) {
    if path.is_dir() {
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
        if name.starts_with('.') || name == "target" || name == "__pycache__" {
            return;
        }
        let mut entries: Vec<PathBuf> = std::fs::read_dir(path).expect("readable folder").map(|e| e.expect("entry").path()).collect();
        entries.sort();
        for e in entries {
            walk(&e, out);
        }
    } else if path.is_file() {
        let text = match path.extension().and_then(|e| e.to_str()) {
            Some(ext) => EXTENSIONS.contains(&ext),
            None => true,
        };
        if text {
            out.push(path.to_path_buf());
        }
    }
}

fn text_files(root: &Path) -> Vec<PathBuf> {
    let mut files = Vec::new();
    for r in ROOTS {
        walk(&root.join(r), &mut files);
    }
    files
}

#[test]
fn the_product_speaks_of_itself() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let files = text_files(root);
    assert!(files.len() > 50, "found only {} text files under {}", files.len(), root.display());
    let mut hits = Vec::new();
    for f in &files {
        // A file without an extension that is not UTF-8 text is not a script: skip it.
        let Ok(text) = std::fs::read_to_string(f) else { continue };
        for (i, line) in text.lines().enumerate() {
            for n in NEEDLES {
                if matches(line, n) {
                    let shown: String = line.trim().chars().take(120).collect();
                    hits.push(format!("{}:{}: {shown}", f.strip_prefix(root).unwrap_or(f).display(), i + 1));
                    break;
                }
            }
        }
    }
    assert!(hits.is_empty(), "{} line(s) speak of the development, not the product:\n{}", hits.len(), hits.join("\n"));
}

#[test]
fn benchmarks_is_a_reference_not_a_log() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("BENCHMARKS.md");
    let lines = std::fs::read_to_string(&path).expect("BENCHMARKS.md").lines().count();
    assert!(lines <= BENCHMARKS_MAX_LINES, "BENCHMARKS.md has {lines} lines; keep it a reference of current figures (at most {BENCHMARKS_MAX_LINES})");
}

#[test]
fn the_matcher_finds_what_it_should_and_nothing_else() {
    let [rnd, iss, path, machine, lead, worker] = [0, 1, 2, 3, 4, 5].map(|i| &NEEDLES[i]);
    let r = concat!("Rou", "nd");
    assert!(matches(&format!("as measured in {r} 12, then"), rnd));
    assert!(matches(&format!("({r} 3)"), rnd));
    assert!(!matches(&format!("{r}ed 3"), rnd));
    assert!(!matches(&format!("{r} trip"), rnd));
    assert!(!matches(&format!("{r} 3x"), rnd));
    assert!(!matches("round-off of 1e-12", rnd));
    let i = concat!("iss", "ue");
    assert!(matches(&format!("{i} 7: the valve"), iss));
    assert!(!matches(&format!("a known {i}, not numbered"), iss));
    assert!(matches(concat!("see /wo", "rk/runs"), path));
    assert!(!matches("see work/runs", path));
    let v = concat!("V", "M");
    assert!(matches(&format!("a new {v}"), machine));
    assert!(matches(&format!("two {v}s"), machine));
    assert!(!matches(&format!("{v}M and {}", v.to_lowercase()), machine));
    assert!(!matches(&format!("the {v}ware tools"), machine));
    assert!(matches(concat!("for The L", "ead to run"), lead));
    assert!(!matches(concat!("the l", "eading term"), lead));
    let a = concat!("Age", "nt");
    assert!(matches(&format!("{a}s compiling"), worker));
    assert!(matches(&format!("one {a}"), worker));
    assert!(!matches(&format!("re{a}s"), worker));
    assert!(!matches(&format!("{a}ic"), worker));
}
