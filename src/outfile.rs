//! Files a command writes after its work (summaries, reports, tables): checked before the
//! work, since an unwritable path found after it would lose it, and written whole, so a
//! failed write never leaves a half file or a mix of two runs' files looking complete.

use std::io;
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

/// Makes `path`'s folder and checks that `path` can be written: a regular file there stays
/// as it was (an earlier run's output stays until this one's replaces it), anything else
/// there (a folder, a FIFO) is refused.
pub fn check(path: &Path) -> Result<(), OutputError> {
    let dir = folder(path);
    std::fs::create_dir_all(dir).map_err(|e| {
        OutputError::new(
            path,
            format!("cannot make its folder {}: {e}", dir.display()),
        )
    })?;
    match std::fs::metadata(path) {
        Ok(m) if !m.is_file() => return Err(OutputError::new(path, "it is not a regular file")),
        // Opened to append: it stays as it is.
        Ok(_) => {
            std::fs::OpenOptions::new()
                .append(true)
                .open(path)
                .map_err(|e| OutputError::new(path, e))?;
        }
        Err(_) => {
            let probe = temporary(path, "check");
            std::fs::write(&probe, b"").map_err(|e| OutputError::new(path, e))?;
            let _ = std::fs::remove_file(&probe);
        }
    }
    Ok(())
}

/// [`check`] for every file `names` in folder `dir`.
pub fn check_all(dir: &Path, names: &[&str]) -> Result<(), OutputError> {
    names.iter().try_for_each(|n| check(&dir.join(n)))
}

/// Writes `bytes` to `path` whole: into a temporary file beside it, then renamed over it.
pub fn write(path: &Path, bytes: impl AsRef<[u8]>) -> Result<(), OutputError> {
    std::fs::create_dir_all(folder(path)).map_err(|e| OutputError::new(path, e))?;
    let tmp = temporary(path, "partial");
    let done = std::fs::write(&tmp, bytes).and_then(|()| std::fs::rename(&tmp, path));
    done.map_err(|e: io::Error| {
        let _ = std::fs::remove_file(&tmp);
        OutputError::new(path, e)
    })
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
        assert!(e.to_string().contains("not a regular file"), "{e}");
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
}
