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
pub mod fsi;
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

    /// Parse scene text; `origin` names it in errors, `base_dir` resolves relative paths.
    pub fn parse(text: &str, origin: &str, base_dir: &Path) -> Result<Scene> {
        let err = |message: String| Error::Scene { file: origin.to_string(), message };
        let mut table: toml::Table = text.parse().map_err(|e: toml::de::Error| err(e.to_string()))?;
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
