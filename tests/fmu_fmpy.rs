//! FMU export: every shipped lpn model exported by `cusp fmu --all`, FMI 2 and 3,
//! checked by importers nobody here wrote — fmpy (validate_fmu, simulate_fmu co-simulation
//! and model exchange, FMU state) and fmuloader (ctypes) — in tests/python/fmu_fmpy.py.
//!
//! Invariants: validate_fmu finds no problem; co-simulation at the native step equals the
//! native model bitwise; model exchange with CVode matches the native model to CVode's
//! tolerance; FMU state round trips continue bitwise; misuse gives an error status with a
//! logged message (no crash).
//!
//! Needs Python with fmpy and fmuloader (scripts/test installs them into target/venv):
//! `$CUSP_PYTHON`, else target/venv/bin/python. Without it the test prints why and passes,
//! except under CI (env `CI` set), where it fails.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

/// The cdylib next to the test binaries (target/<profile>/libcusp_fmu.so).
fn fmu_binary() -> Option<PathBuf> {
    let exe = PathBuf::from(env!("CARGO_BIN_EXE_cusp"));
    let dir = exe.parent()?;
    [dir.join("libcusp_fmu.so"), dir.join("deps/libcusp_fmu.so")].into_iter().find(|p| p.is_file())
}

fn cusp(args: &[&str], binary: &Path) {
    let out = Command::new(env!("CARGO_BIN_EXE_cusp")).arg("fmu").args(args).arg("--binary").arg(binary).output().expect("run cusp");
    assert!(out.status.success(), "cusp fmu {args:?} failed:\n{}\n{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
}

#[test]
fn shipped_fmus_pass_fmpy_and_fmuloader() {
    let Some(py) = common::python_with("fmu_fmpy", "fmpy, fmuloader") else { return };
    let binary = fmu_binary().expect("libcusp_fmu.so not built next to the cusp binary; run `cargo build -p fmu` (cargo test --workspace builds it)");
    let root = lpn::scratch::ScratchDir::new("fmu-test");
    let (coarse, fine) = (root.join("coarse"), root.join("fine"));
    cusp(&["--all", "-o", coarse.to_str().unwrap()], &binary);
    cusp(&["--all", "-o", fine.to_str().unwrap(), "--substeps", "100", "--me-reference", "--constant-flow", "90"], &binary);
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/fmu_fmpy.py");
    let out = Command::new(&py).arg(&script).arg(&coarse).arg(&fine).output().expect("run python");
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    println!("{text}");
    assert!(out.status.success(), "FMU checks failed:\n{text}");
    assert!(text.contains("all passed"));
}
