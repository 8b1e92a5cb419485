//! Writes lpn/models/lv_pressure.csv, the project's ventricular pressure table, from the
//! published control points and smoothing (docs/method.md, "The circulation"; lpn::waveform).
//!
//! Run: `cargo run -p lpn --example make_lv_table` (optionally give an output path).

fn main() {
    let out = std::env::args()
        .nth(1)
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models/lv_pressure.csv"));
    let csv = lpn::waveform::lv_table_csv();
    if let Err(e) = std::fs::write(&out, csv) {
        eprintln!("error: cannot write {}: {e}", out.display());
        std::process::exit(1);
    }
    println!("wrote {}", out.display());
}
