//! Reading a person's text file (a scene, a config, a card, a key) with a size bound: a
//! device such as /dev/zero, a pipe or a runaway file is refused, not read forever.

use std::io::{Error, ErrorKind, Read};
use std::path::Path;

/// The text of the regular file `path`, refused if it holds more than `max` bytes.
pub fn read(path: &Path, max: u64) -> std::io::Result<String> {
    // Before opening: opening a FIFO for reading blocks until a writer comes.
    check_regular(path)?;
    let f = std::fs::File::open(path)?;
    // Again on what was opened, should the path have been swapped for a device meanwhile.
    if !f.metadata()?.is_file() {
        return Err(not_regular());
    }
    let mut text = String::new();
    f.take(max + 1).read_to_string(&mut text)?;
    if text.len() as u64 > max {
        return Err(Error::new(
            ErrorKind::InvalidData,
            format!("larger than the {max} bytes a file of this kind may hold"),
        ));
    }
    Ok(text)
}

/// Refuses a `path` that is not a regular file (a FIFO, a device, a folder), following
/// symlinks, without opening it: for a reader that would block or mislead on one.
pub fn check_regular(path: &Path) -> std::io::Result<()> {
    if std::fs::metadata(path)?.is_file() {
        Ok(())
    } else {
        Err(not_regular())
    }
}

/// The error for a path that is not a regular file.
fn not_regular() -> Error {
    Error::new(ErrorKind::InvalidInput, "not a regular file")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn devices_and_oversized_files_are_refused_others_read() {
        let e = read(Path::new("/dev/zero"), 1024).unwrap_err();
        assert_eq!(e.to_string(), "not a regular file");
        let path = std::env::temp_dir().join(format!("text-file-{}", std::process::id()));
        std::fs::write(&path, "x".repeat(100)).unwrap();
        assert_eq!(read(&path, 100).unwrap().len(), 100);
        assert!(
            read(&path, 99)
                .unwrap_err()
                .to_string()
                .contains("99 bytes")
        );
        std::fs::remove_file(&path).unwrap();
    }

    #[cfg(unix)]
    #[test]
    fn a_fifo_is_refused_not_waited_on_and_a_symlink_is_followed() {
        let dir = std::env::temp_dir().join(format!("text-file-fifo-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let fifo = dir.join("fifo.toml");
        let made = std::process::Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .unwrap();
        assert!(made.success());
        // On another thread: a read that blocks on the FIFO fails the test, not hangs it.
        let (tx, rx) = std::sync::mpsc::channel();
        let path = fifo.clone();
        std::thread::spawn(move || tx.send(read(&path, 1024).map_err(|e| e.to_string())));
        let got = rx.recv_timeout(std::time::Duration::from_secs(10));
        assert_eq!(
            got,
            Ok(Err("not a regular file".into())),
            "read blocked on a FIFO"
        );
        assert!(check_regular(&dir).is_err());
        let file = dir.join("file.toml");
        std::fs::write(&file, "x = 1\n").unwrap();
        let link = dir.join("link.toml");
        std::os::unix::fs::symlink(&file, &link).unwrap();
        assert_eq!(read(&link, 1024).unwrap(), "x = 1\n");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
