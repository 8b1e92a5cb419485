//! Scratch folders for the workspace's tests and benchmarks (not part of the modelling API).
//!
//! A [`ScratchDir`] is a fresh, empty folder under the system's temporary folder, unique to the
//! process and the call. Dropping it removes it, so a passing test leaves nothing behind; if
//! the thread is panicking (a failing test) the folder is kept and its path printed, so the
//! files the test wrote can be looked at.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

/// A temporary folder removed on drop unless the test fails; see the module documentation.
#[derive(Debug)]
pub struct ScratchDir {
    path: PathBuf,
}

impl ScratchDir {
    /// A new empty folder `cusp-<tag>-<pid>-<n>` in [`std::env::temp_dir`].
    ///
    /// # Panics
    /// If the folder cannot be made: this is test support, where a panic is the failure report.
    pub fn new(tag: &str) -> Self {
        static N: AtomicUsize = AtomicUsize::new(0);
        let n = N.fetch_add(1, Ordering::Relaxed);
        let path = std::env::temp_dir().join(format!("cusp-{tag}-{}-{n}", std::process::id()));
        let _ = std::fs::remove_dir_all(&path);
        if let Err(e) = std::fs::create_dir_all(&path) {
            panic!("cannot make the scratch folder {}: {e}", path.display());
        }
        ScratchDir { path }
    }

    /// The folder.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// A path for one file `name` in this folder, which lives as long as the returned value.
    pub fn file(self, name: &str) -> ScratchFile {
        ScratchFile { path: self.path.join(name), _dir: self }
    }
}

/// A file path in its own [`ScratchDir`], removed with it.
#[derive(Debug)]
pub struct ScratchFile {
    path: PathBuf,
    _dir: ScratchDir,
}

/// Both types stand for their `path` wherever a path is expected (`&Path` by deref,
/// `AsRef<Path>` for `std::fs`, `AsRef<OsStr>` for `Command::arg`).
macro_rules! path_like {
    ($($t:ty),*) => {$(
        impl std::ops::Deref for $t {
            type Target = Path;
            fn deref(&self) -> &Path {
                &self.path
            }
        }

        impl AsRef<Path> for $t {
            fn as_ref(&self) -> &Path {
                &self.path
            }
        }

        impl AsRef<std::ffi::OsStr> for $t {
            fn as_ref(&self) -> &std::ffi::OsStr {
                self.path.as_os_str()
            }
        }
    )*};
}

path_like!(ScratchDir, ScratchFile);

impl Drop for ScratchDir {
    fn drop(&mut self) {
        if std::thread::panicking() {
            eprintln!("kept the failing test's files in {}", self.path.display());
        } else {
            let _ = std::fs::remove_dir_all(&self.path);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_scratch_dir_is_fresh_unique_and_removed_on_drop() {
        let (a, b) = (ScratchDir::new("t"), ScratchDir::new("t"));
        assert_ne!(a.path(), b.path());
        std::fs::write(a.join("f"), "x").unwrap();
        assert!(a.join("f").is_file() && b.is_dir());
        let kept = a.path().to_path_buf();
        drop(a);
        assert!(!kept.exists(), "dropped without a panic: removed");
        let p = b.path().to_path_buf();
        let r = std::thread::spawn(move || {
            let _b = b;
            panic!("a failing test");
        })
        .join();
        assert!(r.is_err());
        assert!(p.is_dir(), "dropped while panicking: kept for inspection");
        std::fs::remove_dir_all(&p).unwrap();
        let f = ScratchDir::new("t").file("x.csv");
        std::fs::write(&f, "y").unwrap();
        let dir = f.parent().unwrap().to_path_buf();
        drop(f);
        assert!(!dir.exists(), "a scratch file goes with its folder");
    }
}
