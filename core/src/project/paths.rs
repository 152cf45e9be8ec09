//! Paths inside and between folders: a scene's path relative to its
//! project, stored with `/` separators and resolved again on load.

use std::path::{Component, Path, PathBuf};

/// Path of a scene folder relative to a project folder ('/' separators).
///
/// Symbolic links are resolved as far as the paths exist, so either folder
/// may not exist yet. When no relative path exists (another drive) the
/// scene's absolute path is returned; names that are not UTF-8 are stored
/// lossily.
#[must_use]
pub fn relative_scene_path(project_dir: &Path, scene_dir: &Path) -> String {
    let p = normalize(project_dir);
    let s = normalize(scene_dir);
    let pc: Vec<Component> = p.components().collect();
    let sc: Vec<Component> = s.components().collect();
    let common = pc.iter().zip(&sc).take_while(|(a, b)| a == b).count();
    if common == 0 {
        return s.to_string_lossy().replace('\\', "/");
    }
    let mut parts: Vec<String> = vec!["..".into(); pc.len() - common];
    parts.extend(
        sc[common..]
            .iter()
            .map(|c| c.as_os_str().to_string_lossy().into_owned()),
    );
    if parts.is_empty() {
        ".".into()
    } else {
        parts.join("/")
    }
}

/// The scene folder named by a stored relative (or absolute) path.
#[must_use]
pub fn resolve_scene_path(project_dir: &Path, rel: &str) -> PathBuf {
    if Path::new(rel).is_absolute() {
        return PathBuf::from(rel);
    }
    // `..` stays a path component rather than being folded away lexically:
    // the relative path was computed on resolved links, so the file
    // system's `..` is the right one.
    let mut out = project_dir.to_path_buf();
    for part in rel.split('/').filter(|p| !p.is_empty() && *p != ".") {
        out.push(part);
    }
    out
}

/// An absolute path with links resolved as far as it exists and `.`/`..`
/// folded in the part that does not.
fn normalize(path: &Path) -> PathBuf {
    let abs = std::path::absolute(path).unwrap_or_else(|_| path.to_path_buf());
    // A `..` after a missing folder cannot be resolved on disk; only then
    // is the whole path folded lexically before resolving what exists.
    resolve_existing(&abs)
        .or_else(|| resolve_existing(&fold(&abs)))
        .unwrap_or_else(|| fold(&abs))
}

/// The longest existing ancestor of `path` with links resolved, followed by
/// the rest; None when a `..` follows a missing folder.
fn resolve_existing(path: &Path) -> Option<PathBuf> {
    let mut existing = path;
    let mut rest = Vec::new();
    loop {
        if let Ok(mut c) = existing.canonicalize() {
            c.extend(rest.iter().rev());
            return Some(c);
        }
        rest.push(existing.file_name()?.to_owned());
        existing = existing.parent()?;
    }
}

/// Folds `.` and `..` lexically.
fn fold(path: &Path) -> PathBuf {
    let mut out = PathBuf::new();
    for c in path.components() {
        match c {
            Component::CurDir => {}
            Component::ParentDir => {
                out.pop();
            }
            other => out.push(other),
        }
    }
    out
}
