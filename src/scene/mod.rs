//! Scene files: strict, read top-down, build only what they name.
