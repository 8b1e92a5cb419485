//! Scene files: strict, read top-down, build only what they name.
//!
//! A scene file is TOML whose first key, `kind`, says what is simulated; the rest of the file
//! belongs to that kind and is read strictly (an unknown key is an error that lists the valid
//! keys). Kinds:
//!
//! - `kind = "0d"` ([`zero_d`]): no 3D at all — the circulation closed by a 0D aortic valve.
//!
//! The 3D scenes (a valve in a tube, the valve in the aorta) are further kinds: a variant of
//! [`Scene`], a module beside `zero_d`, and an arm in [`Scene::parse`]. Paths inside a scene
//! (a circulation model, a mesh) are relative to the scene file.

pub mod aorta;
pub mod budget;
pub mod checkpoint;
pub mod consistency;
pub mod dt_policy;
pub mod fsi;
pub mod request;
pub mod stability;
pub mod tube;
pub mod zero_d;

use crate::error::{Error, Result};
use std::path::{Path, PathBuf};

/// A parsed scene, one variant per kind.
#[derive(Debug, Clone)]
pub enum Scene {
    ZeroD(zero_d::ZeroDScene),
    Aorta(Box<aorta::AortaScene>),
    Tube(Box<tube::TubeScene>),
}

/// The `kind` values a scene file may have.
pub const KINDS: &[&str] = &["0d", "aorta", "tube"];

impl Scene {
    /// Read and check a scene file.
    pub fn from_file(path: &Path) -> Result<Scene> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let base = path.parent().map(Path::to_path_buf).unwrap_or_else(|| PathBuf::from("."));
        Scene::parse(&text, &path.display().to_string(), &base)
    }

    /// Read a scene file with `--set KEY=VALUE` overrides applied before it is checked (see
    /// [`apply_overrides`]).
    pub fn from_file_with(path: &Path, sets: &[String]) -> Result<Scene> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let base = path.parent().map(Path::to_path_buf).unwrap_or_else(|| PathBuf::from("."));
        Scene::parse_with(&text, &path.display().to_string(), &base, sets)
    }

    /// Parse scene text; `origin` names it in errors, `base_dir` resolves relative paths.
    pub fn parse(text: &str, origin: &str, base_dir: &Path) -> Result<Scene> {
        Scene::parse_with(text, origin, base_dir, &[])
    }

    /// [`Scene::parse`] with overrides.
    pub fn parse_with(text: &str, origin: &str, base_dir: &Path, sets: &[String]) -> Result<Scene> {
        let err = |message: String| Error::Scene { file: origin.to_string(), message };
        let mut table: toml::Table = text.parse().map_err(|e: toml::de::Error| err(e.to_string()))?;
        apply_overrides(&mut table, sets).map_err(err)?;
        let kind = match table.remove("kind") {
            Some(toml::Value::String(k)) => k,
            Some(v) => return Err(err(format!("`kind` = {v} must be a string; valid kinds: {}", KINDS.join(", ")))),
            None => return Err(err(format!("missing `kind`; valid kinds: {}", KINDS.join(", ")))),
        };
        match kind.as_str() {
            "0d" => {
                let s: zero_d::ZeroDScene = toml::Value::Table(table)
                    .try_into()
                    .map_err(|e: toml::de::Error| err(format!("(kind \"0d\") {}", e.message())))?;
                Ok(Scene::ZeroD(s.resolved(origin, base_dir)?))
            }
            "aorta" => {
                let s: aorta::AortaScene = toml::Value::Table(table)
                    .try_into()
                    .map_err(|e: toml::de::Error| err(format!("(kind \"aorta\") {}", e.message())))?;
                Ok(Scene::Aorta(Box::new(s.resolved(origin, base_dir)?)))
            }
            "tube" => {
                let s: tube::TubeScene = toml::Value::Table(table)
                    .try_into()
                    .map_err(|e: toml::de::Error| err(format!("(kind \"tube\") {}", e.message())))?;
                Ok(Scene::Tube(Box::new(s.resolved(origin, base_dir)?)))
            }
            other => Err(err(format!("`kind` = \"{other}\" is not a scene kind; valid kinds: {}", KINDS.join(", ")))),
        }
    }

    /// The scene's name (default output directory `out/<name>/`).
    pub fn name(&self) -> &str {
        match self {
            Scene::ZeroD(s) => &s.name,
            Scene::Aorta(s) => &s.name,
            Scene::Tube(s) => &s.name,
        }
    }
}

/// Applies `KEY=VALUE` overrides to a parsed scene table. KEY is dotted (`aorta.wall`,
/// `time.dt_safety`, `grid.rung`); VALUE is read as a TOML value (`0.7`, `true`, `[0.2, 0.4]`,
/// `"text"`) and, if it is not one, as a bare string (`penalty`). Sections are created when
/// missing; whether a key exists is then decided by the scene's strict reader, so a misspelt
/// key is the same clear error as in the file. `kind` cannot be overridden.
pub fn apply_overrides(table: &mut toml::Table, sets: &[String]) -> std::result::Result<(), String> {
    for set in sets {
        let Some((key, value)) = set.split_once('=') else {
            return Err(format!("override `{set}` is not KEY=VALUE (e.g. aorta.wall=penalty or time.dt_safety=0.7)"));
        };
        let key = key.trim();
        let path: Vec<&str> = key.split('.').map(str::trim).collect();
        if path.iter().any(|p| p.is_empty()) {
            return Err(format!("override `{set}`: key `{key}` has an empty part; give section.key, e.g. time.beats"));
        }
        if path[0] == "kind" {
            return Err(format!("override `{set}`: `kind` cannot be overridden; use another scene file"));
        }
        let v = value.trim();
        let parsed = format!("v = {v}").parse::<toml::Table>().ok().and_then(|mut t| t.remove("v")).unwrap_or_else(|| toml::Value::String(v.to_string()));
        let mut t = &mut *table;
        for (i, part) in path[..path.len() - 1].iter().enumerate() {
            let entry = t.entry(part.to_string()).or_insert_with(|| toml::Value::Table(toml::Table::new()));
            t = match entry {
                toml::Value::Table(sub) => sub,
                other => return Err(format!("override `{set}`: `{}` is a value ({other}), not a section", path[..=i].join("."))),
            };
        }
        t.insert(path[path.len() - 1].to_string(), parsed);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn overrides_replace_add_and_are_checked_strictly() {
        let text = "kind = \"0d\"\n[time]\ndt = 0.001\n";
        let mut t: toml::Table = text.parse().unwrap();
        apply_overrides(&mut t, &["time.dt=0.002".into(), "aorta.wall=penalty".into(), "output.vtk_times=[0.2, 0.4]".into()]).unwrap();
        assert_eq!(t["time"]["dt"].as_float(), Some(0.002));
        assert_eq!(t["aorta"]["wall"].as_str(), Some("penalty"));
        assert_eq!(t["output"]["vtk_times"].as_array().map(Vec::len), Some(2));
        for (bad, says) in [("time.dt", "KEY=VALUE"), ("time..dt=1", "empty part"), ("kind=aorta", "cannot be overridden"), ("time.dt.x=1", "not a section")] {
            let e = apply_overrides(&mut t, &[bad.into()]).unwrap_err();
            assert!(e.contains(says), "{bad}: {e}");
        }
        // A key the scene does not have is the strict reader's error, naming the key.
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes");
        let scene = std::fs::read_to_string(dir.join("aorta-tricuspid.toml")).unwrap();
        let e = Scene::parse_with(&scene, "aorta-tricuspid.toml", &dir, &["aorta.wal=penalty".into()]).unwrap_err().to_string();
        assert!(e.contains("wal"), "{e}");
        let s = Scene::parse_with(&scene, "aorta-tricuspid.toml", &dir, &["aorta.wall=penalty".into(), "time.beats=0.5".into()]).unwrap();
        match s {
            Scene::Aorta(a) => {
                assert_eq!(a.time.beats, 0.5);
                assert_eq!(format!("{:?}", a.aorta.wall), "Penalty");
            }
            _ => panic!("not an aorta scene"),
        }
    }
}
