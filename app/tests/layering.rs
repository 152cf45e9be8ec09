//! The workspace's dependency rules, checked on the source: inside
//! `fvv-app` modules point one way (`cli` → `report`, `studio` →
//! `console`; nothing imports `cli`, the studio and the reports never
//! import each other), `fvv-core` names no UI or GPU crate, and no
//! non-test source file grows past what one can hold in one's head.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let p = e.path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// The top-level module of `app/src` a file belongs to.
fn module_of(src: &Path, file: &Path) -> String {
    let rel = file.strip_prefix(src).unwrap_or(file);
    let first = rel
        .components()
        .next()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .unwrap_or_default();
    first.trim_end_matches(".rs").to_string()
}

/// The text without comment lines (docs may name any module).
fn code_only(text: &str) -> String {
    text.lines()
        .filter(|l| !l.trim_start().starts_with("//"))
        .collect::<Vec<_>>()
        .join("\n")
}

/// The lines before a file's first `#[cfg(test)]`.
fn code_lines(text: &str) -> usize {
    text.lines()
        .take_while(|l| !l.starts_with("#[cfg(test)]"))
        .count()
}

#[test]
fn app_modules_point_one_way() {
    let src = root().join("app/src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    assert!(files.len() > 20, "found only {} files", files.len());
    let modules = ["cli", "console", "report", "studio"];
    let mut uses: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for f in &files {
        let m = module_of(&src, f);
        let text = code_only(&std::fs::read_to_string(f).expect("readable"));
        for other in modules {
            if other != m && text.contains(&format!("crate::{other}")) {
                uses.entry(m.clone()).or_default().insert(other.to_string());
            }
        }
    }
    let allowed: BTreeMap<&str, &[&str]> = BTreeMap::from([
        ("cli", &["console", "report", "studio"][..]),
        ("report", &["console"][..]),
        ("studio", &[][..]),
        ("console", &[][..]),
    ]);
    for (m, used) in &uses {
        let ok = allowed.get(m.as_str()).copied().unwrap_or(&[]);
        for u in used {
            assert!(ok.contains(&u.as_str()), "app::{m} imports app::{u}");
        }
    }
    // The command line does use the reports: the check sees imports.
    assert!(uses.get("cli").is_some_and(|u| u.contains("report")));
}

#[test]
fn core_names_no_ui_or_gpu_crate() {
    let mut files = Vec::new();
    rust_files(&root().join("core/src"), &mut files);
    assert!(!files.is_empty());
    for f in &files {
        let text = code_only(&std::fs::read_to_string(f).expect("readable"));
        for c in ["egui", "eframe", "wgpu"] {
            assert!(
                !text.contains(&format!("use {c}")) && !text.contains(&format!("{c}::")),
                "{} names {c}",
                f.display()
            );
        }
    }
    let manifest = std::fs::read_to_string(root().join("core/Cargo.toml")).expect("manifest");
    for c in ["egui", "eframe", "wgpu"] {
        assert!(!manifest.contains(c), "core/Cargo.toml depends on {c}");
    }
}

#[test]
fn no_source_file_is_too_long_to_read() {
    let mut files = Vec::new();
    for dir in [
        "core/src",
        "app/src",
        "samples/src",
        "player/src",
        "tests/src",
    ] {
        rust_files(&root().join(dir), &mut files);
    }
    let long: Vec<String> = files
        .iter()
        .filter_map(|f| {
            let n = code_lines(&std::fs::read_to_string(f).ok()?);
            (n > 1000).then(|| format!("{} ({n} lines)", f.display()))
        })
        .collect();
    assert!(long.is_empty(), "split these along their stages: {long:?}");
}
