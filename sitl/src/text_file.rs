//! Reading a person's text file (a scene, a config, a card, a key) with a size bound: a
//! device such as /dev/zero, a pipe or a runaway file is refused, not read forever.

use std::io::{Error, ErrorKind, Read};
use std::path::Path;

/// The text of the regular file `path`, refused if it holds more than `max` bytes.
pub fn read(path: &Path, max: u64) -> std::io::Result<String> {
    let f = std::fs::File::open(path)?;
    if !f.metadata()?.is_file() {
        return Err(Error::new(ErrorKind::InvalidInput, "not a regular file"));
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
}
