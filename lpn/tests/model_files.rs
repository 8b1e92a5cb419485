//! Model files are strict. Bad files (unknown key, missing or negative parameter, a
//! table not increasing in time or not periodic) give an error naming file, key and value.

use lpn::{LpnError, Model};
use std::path::Path;

fn scratch(name: &str) -> lpn::scratch::ScratchDir {
    lpn::scratch::ScratchDir::new(&format!("lpn-model-files-{name}"))
}

const GOOD: &str = r#"
name = "rcr"
[[port]]
name = "aorta"
kind = "outlet"
[[block]]
name = "windkessel"
kind = "rcr"
inlet = "aorta"
r_p = 83.6698
c = 1.67055e-3
r_d = 1287.646
p0_mmHg = 94.0
"#;

/// Write `text` as `bad.toml` and load it; return (file path, error text, error).
fn load_bad(dir: &Path, text: &str) -> (String, String, LpnError) {
    let path = dir.join("bad.toml");
    std::fs::write(&path, text).unwrap();
    let e = Model::from_file(&path).expect_err("the file is bad");
    (path.display().to_string(), e.to_string(), e)
}

fn assert_names(msg: &str, parts: &[&str]) {
    for p in parts {
        assert!(msg.contains(p), "error `{msg}` should contain `{p}`");
    }
}

#[test]
fn the_good_file_loads() {
    let dir = scratch("good");
    std::fs::write(dir.join("ok.toml"), GOOD).unwrap();
    Model::from_file(&dir.join("ok.toml")).unwrap();
}

#[test]
fn unknown_key_lists_the_valid_keys() {
    let dir = scratch("unknown");
    let (file, msg, e) = load_bad(&dir, &GOOD.replace("r_d = 1287.646", "r_d = 1287.646\nrd = 5.0"));
    assert!(matches!(e, LpnError::ModelKey { .. }), "{e:?}");
    assert_names(&msg, &[&file, "windkessel.rd", "5", "valid keys", "r_p", "c", "r_d", "p0_mmHg"]);
    let (file, msg, _) = load_bad(&dir, &format!("colour = \"red\"\n{GOOD}"));
    assert_names(&msg, &[&file, "colour", "red", "name", "port", "block", "startup_ramp"]);
    let (_, msg, _) = load_bad(&dir, &GOOD.replace("kind = \"outlet\"", "kind = \"outlet\"\nside = 1"));
    assert_names(&msg, &["port[0].side", "valid keys: name, kind, node"]);
    let (_, msg, _) = load_bad(&dir, &GOOD.replace("kind = \"rcr\"", "kind = \"rcrr\""));
    assert_names(&msg, &["windkessel.kind", "rcrr", "resistor", "windkessel4", "elastance_chamber"]);
}

#[test]
fn missing_and_negative_parameters() {
    let dir = scratch("params");
    let (file, msg, _) = load_bad(&dir, &GOOD.replace("r_d = 1287.646\n", ""));
    assert_names(&msg, &[&file, "windkessel.r_d", "missing", "dyn.s/cm5"]);
    let (file, msg, _) = load_bad(&dir, &GOOD.replace("c = 1.67055e-3", "c = -1.67055e-3"));
    assert_names(&msg, &[&file, "windkessel.c", "-0.00167055", "positive", "cm5/dyn"]);
    let (_, msg, _) = load_bad(&dir, &GOOD.replace("p0_mmHg = 94.0", "p0_mmHg = 94.0\np0 = 1.0"));
    assert_names(&msg, &["windkessel.p0", "not both"]);
    let (_, msg, _) = load_bad(&dir, &GOOD.replace("r_p = 83.6698", "r_p = \"big\""));
    assert_names(&msg, &["windkessel.r_p", "big", "number"]);
    let (_, msg, _) = load_bad(&dir, &GOOD.replace("inlet = \"aorta\"", "inlet = \"aorte\""));
    assert_names(&msg, &["port[0].node", "aorta", "aorte"]);
    let (file, msg, e) = load_bad(&dir, "name = \"x\"\n[[block\n");
    assert!(matches!(e, LpnError::ModelFile { .. }));
    assert_names(&msg, &[&file]);
}

fn table_model(interp: &str) -> String {
    format!(
        r#"
name = "lv"
[[port]]
name = "lv"
kind = "inlet"
[[block]]
name = "lv_pressure"
kind = "pressure"
node = "lv"
table = "p.csv"
interpolation = "{interp}"
"#
    )
}

#[test]
fn bad_tables_name_file_key_and_row() {
    let dir = scratch("tables");
    std::fs::write(dir.join("p.csv"), "t_s,p_mmHg\n0.0,10\n0.4,20\n0.3,30\n0.8,10\n").unwrap();
    let (file, msg, _) = load_bad(&dir, &table_model("linear"));
    assert_names(&msg, &[&file, "lv_pressure.table", "p.csv", "row 3", "0.3", "increase"]);
    std::fs::write(dir.join("p.csv"), "t_s,p_mmHg\n0.0,10\n0.4,20\n0.8,12\n").unwrap();
    let (file, msg, _) = load_bad(&dir, &table_model("smooth"));
    assert_names(&msg, &[&file, "lv_pressure.table", "p.csv", "not periodic", "12", "10"]);
    std::fs::write(dir.join("p.csv"), "t_s,p_mmHg\n0.0,10\n0.4,abc\n0.8,10\n").unwrap();
    let (_, msg, _) = load_bad(&dir, &table_model("smooth"));
    assert_names(&msg, &["lv_pressure.table", "line 3", "abc"]);
    std::fs::write(dir.join("p.csv"), "t_s,p_mmHg\n0.0,10\n0.4,20\n0.8,10\n").unwrap();
    let (_, msg, _) = load_bad(&dir, &table_model("cubic"));
    assert_names(&msg, &["lv_pressure.interpolation", "cubic", "linear", "smooth"]);
    // Missing table file: an I/O error naming the path.
    std::fs::remove_file(dir.join("p.csv")).unwrap();
    let (_, msg, _) = load_bad(&dir, &table_model("linear"));
    assert_names(&msg, &["p.csv"]);
}

#[test]
fn ramp_and_network_errors() {
    let dir = scratch("ramp");
    let ramp = format!("{GOOD}\n[startup_ramp]\nport = \"lv\"\nduration = 0.1\nfrom_mmHg = 20\nto_mmHg = 94\n");
    let (_, msg, _) = load_bad(&dir, &ramp);
    assert_names(&msg, &["startup_ramp.port", "lv", "aorta"]);
    let ramp = format!("{GOOD}\n[startup_ramp]\nport = \"aorta\"\nduration = -0.1\nfrom_mmHg = 20\nto_mmHg = 94\n");
    let (_, msg, _) = load_bad(&dir, &ramp);
    assert_names(&msg, &["startup_ramp.duration", "-0.1", "positive"]);
    // Two prescribed pressures on one node: singular, reported at load time.
    let two = r#"
name = "two"
[[block]]
name = "a"
kind = "pressure"
node = "n"
p = 1.0
[[block]]
name = "b"
kind = "pressure"
node = "n"
p = 2.0
"#;
    let (_, msg, e) = load_bad(&dir, two);
    assert!(matches!(e, LpnError::SingularNetwork { .. }), "{e:?}");
    assert_names(&msg, &["singular"]);
}
