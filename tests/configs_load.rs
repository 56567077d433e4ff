//! Every example configuration under `config/` loads and validates.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};

use formationd::config::Config;

fn toml_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            toml_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "toml") {
            out.push(path);
        }
    }
}

#[test]
fn every_file_in_config_loads() {
    let mut files = Vec::new();
    toml_files(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("config"),
        &mut files,
    );
    assert!(
        files.len() >= 9,
        "expected the thesis rows at least: {files:?}"
    );
    let mut failures = Vec::new();
    for f in &files {
        if let Err(e) = Config::load(f) {
            failures.push(e.to_string());
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
