//! MAVLink 2 signing keys as users give them: 64 hex digits, a passphrase (MAVProxy's
//! `signing setup`: the key is SHA-256 of it), or a file holding the hex digits.

use std::path::Path;

/// Parses a 32-byte key written as 64 hex digits (surrounding whitespace ignored).
pub fn parse_key_hex(text: &str) -> Result<[u8; 32], String> {
    let hex = text.trim();
    // Checked on bytes first: slicing a string with a multi-byte character at an odd
    // offset would panic.
    if let Some(c) = hex.chars().find(|c| !c.is_ascii_hexdigit()) {
        return Err(format!("expected 64 hex digits, found `{c}`"));
    }
    if hex.len() != 64 {
        return Err(format!(
            "expected 64 hex digits (32 bytes), got {}",
            hex.len()
        ));
    }
    let mut key = [0u8; 32];
    for (i, k) in key.iter_mut().enumerate() {
        *k =
            u8::from_str_radix(&hex[2 * i..2 * i + 2], 16).map_err(|e| format!("byte {i}: {e}"))?;
    }
    Ok(key)
}

/// The key MAVProxy's `signing setup PASSPHRASE` derives: SHA-256 of the passphrase.
pub fn passphrase_key(passphrase: &str) -> [u8; 32] {
    use sha2::Digest;
    sha2::Sha256::digest(passphrase.as_bytes()).into()
}

/// Reads a key file: 64 hex digits, optionally followed by a newline.
pub fn read_key_file(path: &Path) -> Result<[u8; 32], String> {
    let text = swarmpilot_sitl::text_file::read(path, 4096)
        .map_err(|e| format!("{}: {e}", path.display()))?;
    parse_key_hex(&text).map_err(|e| format!("{}: {e}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hex_keys_parse_and_bad_ones_say_why_without_panicking() {
        let k = parse_key_hex(&format!("{}\n", "0a".repeat(32))).unwrap();
        assert_eq!(k, [10u8; 32]);
        for (bad, says) in [
            ("0a".repeat(31), "got 62"),
            (format!("aé{}", "0".repeat(61)), "found `é`"),
            (format!("zz{}", "0".repeat(62)), "found `z`"),
        ] {
            let e = parse_key_hex(&bad).unwrap_err();
            assert!(e.contains(says), "{bad}: {e}");
        }
    }

    #[test]
    fn a_passphrase_gives_mavproxys_key() {
        // sha256(b"swarm"), from Python's hashlib.
        let want =
            parse_key_hex("44eb92b46360c22af3395633b6e3014a30afa97b02305b385c51d3feebceda9c");
        assert_eq!(Ok(passphrase_key("swarm")), want);
    }
}
