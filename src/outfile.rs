//! Files a command writes after its work (summaries, reports, tables): checked before the
//! work, since an unwritable path found after it would lose it, and written whole, so a
//! failed write never leaves a half file or a mix of two runs' files looking complete.

use std::path::{Path, PathBuf};

/// Why an output file cannot be written.
#[derive(Debug, thiserror::Error)]
#[error("cannot write {}: {problem}", path.display())]
pub struct OutputError {
    /// The file.
    pub path: PathBuf,
    /// What is wrong.
    pub problem: String,
}

impl OutputError {
    fn new(path: &Path, problem: impl std::fmt::Display) -> Self {
        Self {
            path: path.to_path_buf(),
            problem: problem.to_string(),
        }
    }
}

/// Makes `path`'s folder and checks that `path` can be written as [`write`] writes it: a
/// folder there is refused; a regular file (or a link to one) needs its folder writable, for
/// the file beside it that replaces it; a device or pipe (`/dev/null`, `/dev/stdout`) is
/// written as it is.
pub fn check(path: &Path) -> Result<(), OutputError> {
    let dir = folder(path);
    std::fs::create_dir_all(dir).map_err(|e| {
        OutputError::new(
            path,
            format!("cannot make its folder {}: {e}", dir.display()),
        )
    })?;
    let target = match std::fs::metadata(path) {
        Ok(m) if m.is_dir() => return Err(OutputError::new(path, "it is a folder")),
        Ok(m) if !m.is_file() => return Ok(()),
        Ok(_) => resolved(path),
        Err(_) => path.to_path_buf(),
    };
    let probe = temporary(&target, "check");
    std::fs::write(&probe, b"").map_err(|e| OutputError::new(path, e))?;
    let _ = std::fs::remove_file(&probe);
    Ok(())
}

/// [`check`] for every file `names` in folder `dir`.
pub fn check_all(dir: &Path, names: &[&str]) -> Result<(), OutputError> {
    names.iter().try_for_each(|n| check(&dir.join(n)))
}

/// Writes `bytes` to `path` whole: into a temporary file beside it (beside the file a link
/// leads to), then renamed over it; a device or pipe is written directly.
pub fn write(path: &Path, bytes: impl AsRef<[u8]>) -> Result<(), OutputError> {
    write_all(&[(path.to_path_buf(), bytes)])
}

/// [`write`] for several files at once: every one written beside its place before any is
/// renamed into it, so a failed write leaves all of them as they were.
pub fn write_all<B: AsRef<[u8]>>(files: &[(PathBuf, B)]) -> Result<(), OutputError> {
    let mut staged: Vec<(PathBuf, PathBuf)> = Vec::new();
    let undo = |staged: &[(PathBuf, PathBuf)]| {
        for (tmp, _) in staged {
            let _ = std::fs::remove_file(tmp);
        }
    };
    for (path, bytes) in files {
        match std::fs::metadata(path) {
            Ok(m) if m.is_dir() => {
                undo(&staged);
                return Err(OutputError::new(path, "it is a folder"));
            }
            Ok(m) if !m.is_file() => {
                std::fs::write(path, bytes).map_err(|e| OutputError::new(path, e))?;
                continue;
            }
            _ => {}
        }
        let target = resolved(path);
        let tmp = temporary(&target, "partial");
        let made =
            std::fs::create_dir_all(folder(&target)).and_then(|()| std::fs::write(&tmp, bytes));
        if let Err(e) = made {
            undo(&staged);
            let _ = std::fs::remove_file(&tmp);
            return Err(OutputError::new(path, e));
        }
        staged.push((tmp, target));
    }
    for (i, (tmp, target)) in staged.iter().enumerate() {
        if let Err(e) = std::fs::rename(tmp, target) {
            undo(&staged[i..]);
            return Err(OutputError::new(target, e));
        }
    }
    Ok(())
}

/// The file a link at `path` leads to (`path` itself where it is none, or is dangling).
fn resolved(path: &Path) -> PathBuf {
    std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf())
}

/// The folder `path` is in (the working directory for a bare name).
fn folder(path: &Path) -> &Path {
    path.parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."))
}

/// A hidden file beside `path`, named for this process and `why`.
fn temporary(path: &Path, why: &str) -> PathBuf {
    let name = path
        .file_name()
        .map_or_else(|| "output".into(), |n| n.to_string_lossy().into_owned());
    folder(path).join(format!(".{name}.{why}-{}", std::process::id()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let d =
            std::env::temp_dir().join(format!("swarmpilot-outfile-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn a_folder_in_the_way_is_refused_and_a_missing_folder_made() {
        let d = scratch("check");
        check(&d.join("deep/er/a.json")).unwrap();
        assert!(d.join("deep/er").is_dir(), "its folder is made");
        assert!(!d.join("deep/er/a.json").exists(), "the file is not");
        std::fs::create_dir_all(d.join("b.json")).unwrap();
        let e = check(&d.join("b.json")).unwrap_err();
        assert!(e.to_string().contains("it is a folder"), "{e}");
        std::fs::write(d.join("c.json"), "old").unwrap();
        check(&d.join("c.json")).unwrap();
        assert_eq!(std::fs::read_to_string(d.join("c.json")).unwrap(), "old");
        assert!(check_all(&d, &["c.json", "b.json"]).is_err());
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn a_write_replaces_the_file_whole_and_leaves_nothing_beside_it() {
        let d = scratch("write");
        write(&d.join("a.json"), "one").unwrap();
        write(&d.join("a.json"), "two").unwrap();
        assert_eq!(std::fs::read_to_string(d.join("a.json")).unwrap(), "two");
        std::fs::create_dir_all(d.join("b.json/x")).unwrap();
        assert!(write(&d.join("b.json"), "x").is_err());
        let left: Vec<_> = std::fs::read_dir(&d)
            .unwrap()
            .flatten()
            .map(|e| e.file_name())
            .collect();
        assert_eq!(left.len(), 2, "only a.json and b.json: {left:?}");
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn a_link_keeps_leading_to_the_file_and_a_device_is_written_as_it_is() {
        let d = scratch("link");
        std::fs::create_dir_all(d.join("real")).unwrap();
        std::fs::write(d.join("real/a.json"), "old").unwrap();
        std::os::unix::fs::symlink(d.join("real/a.json"), d.join("a.json")).unwrap();
        check(&d.join("a.json")).unwrap();
        write(&d.join("a.json"), "new").unwrap();
        assert!(
            std::fs::symlink_metadata(d.join("a.json"))
                .unwrap()
                .is_symlink()
        );
        assert_eq!(
            std::fs::read_to_string(d.join("real/a.json")).unwrap(),
            "new"
        );
        check(Path::new("/dev/null")).unwrap();
        write(Path::new("/dev/null"), "x").unwrap();
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn several_files_change_together_or_not_at_all() {
        let d = scratch("all");
        write(&d.join("a.json"), "old").unwrap();
        std::fs::create_dir_all(d.join("b.json")).unwrap();
        let files = [(d.join("a.json"), "new"), (d.join("b.json"), "new")];
        assert!(write_all(&files).is_err());
        assert_eq!(std::fs::read_to_string(d.join("a.json")).unwrap(), "old");
        let left = std::fs::read_dir(&d).unwrap().count();
        assert_eq!(left, 2, "no temporary file left beside them");
        let _ = std::fs::remove_dir_all(&d);
    }
}
