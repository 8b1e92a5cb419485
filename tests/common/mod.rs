//! Shared by the integration tests that run a Python checker.

use std::path::{Path, PathBuf};
use std::process::Command;

/// The test suite's Python (`$CUSP_PYTHON`, else target/venv/bin/python, which scripts/test
/// sets up) if it can run `import <modules>`. Otherwise prints why `test` is skipped and
/// returns None, except under CI (env `CI` set), where a missing checker fails the test.
pub fn python_with(test: &str, modules: &str) -> Option<PathBuf> {
    let p = std::env::var_os("CUSP_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("target/venv/bin/python"));
    let ok = Command::new(&p).args(["-c", &format!("import {modules}")]).output().is_ok_and(|o| o.status.success());
    if ok {
        return Some(p);
    }
    let msg = format!("SKIP {test}: {} cannot import {modules} (set CUSP_PYTHON or run scripts/test)", p.display());
    assert!(std::env::var_os("CI").is_none(), "{msg}");
    eprintln!("{msg}");
    None
}
