//! Where a field lies in TOML text: the line a validation error names, for values that
//! parse but are refused (the parser's own errors carry their line already).

use toml::de::{DeTable, DeValue};

/// The 1-based line of the field `path` (`obstacles[3].radius`, `arena.size_x`,
/// `vehicle[0]`) in `text`: its key's line, or its element's for an index. Where the path
/// goes deeper than the text (a key that is missing), the line of the deepest part found;
/// `None` when not even the first part is there, or the text does not parse. Each call
/// parses `text`: for many fields of one text, [`Lines`] parses it once.
pub fn line_of(text: &str, path: &str) -> Option<usize> {
    Lines::new(text).of(path)
}

/// A TOML text parsed once, to look up the lines of many fields (a file's every problem).
pub struct Lines<'a> {
    /// The document; `None` when the text does not parse.
    root: Option<toml::Spanned<DeTable<'a>>>,
    /// The byte offset of every newline, in order.
    newlines: Vec<usize>,
}

impl<'a> Lines<'a> {
    /// Parses `text`, which then answers [`Lines::of`] without being parsed again.
    pub fn new(text: &'a str) -> Self {
        Self {
            root: DeTable::parse(text).ok(),
            newlines: text
                .bytes()
                .enumerate()
                .filter_map(|(i, b)| (b == b'\n').then_some(i))
                .collect(),
        }
    }

    /// The line of the field `path`, as [`line_of`] finds it.
    pub fn of(&self, path: &str) -> Option<usize> {
        let mut table = Some(self.root.as_ref()?.get_ref());
        let mut array: Option<&[toml::Spanned<DeValue>]> = None;
        let mut found = None;
        for part in parts(path) {
            let next = match part {
                Part::Key(k) => table
                    .and_then(|t| t.get_key_value(k))
                    .map(|(key, v)| (key.span().start, v)),
                Part::Index(i) => array.and_then(|a| a.get(i)).map(|v| (v.span().start, v)),
            };
            let Some((at, value)) = next else { break };
            found = Some(at);
            (table, array) = match value.get_ref() {
                DeValue::Table(t) => (Some(t), None),
                DeValue::Array(a) => (None, Some(&a[..])),
                _ => (None, None),
            };
        }
        // The newlines before byte `at`, plus one.
        found.map(|at| self.newlines.partition_point(|&n| n < at) + 1)
    }
}

/// The 1-based line of byte `at` in `text`.
pub fn line_at(text: &str, at: usize) -> usize {
    text.as_bytes()[..at.min(text.len())]
        .iter()
        .filter(|&&b| b == b'\n')
        .count()
        + 1
}

enum Part<'a> {
    Key(&'a str),
    Index(usize),
}

/// `a.b[2].c` as `a`, `b`, `2`, `c`.
fn parts(path: &str) -> impl Iterator<Item = Part<'_>> {
    path.split('.').flat_map(|seg| {
        let mut pieces = seg.split('[');
        let key = pieces.next().filter(|k| !k.is_empty()).map(Part::Key);
        let idx = pieces.filter_map(|p| p.trim_end_matches(']').parse().ok().map(Part::Index));
        key.into_iter().chain(idx)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const TEXT: &str = "format = 1\n[arena]\nsize_x = 50.0\n\n[[obstacles]]\nx = 1.0\n\n[[obstacles]]\nx = 2.0\nradius = -1.0\n";

    #[test]
    fn keys_and_indexes_find_their_lines() {
        assert_eq!(line_of(TEXT, "format"), Some(1));
        assert_eq!(line_of(TEXT, "arena.size_x"), Some(3));
        assert_eq!(line_of(TEXT, "arena"), Some(2));
        assert_eq!(line_of(TEXT, "obstacles[1].radius"), Some(10));
        assert_eq!(line_of(TEXT, "obstacles[0].x"), Some(6));
    }

    #[test]
    fn a_text_parsed_once_answers_every_field() {
        let lines = Lines::new(TEXT);
        for (path, line) in [
            ("obstacles[1].radius", Some(10)),
            ("format", Some(1)),
            ("arena.size_y", Some(2)),
            ("obstacles[0].x", Some(6)),
            ("obstacles[1]", Some(8)),
            ("nothing", None),
            ("arena.size_x", Some(3)),
        ] {
            assert_eq!(lines.of(path), line, "{path}");
        }
        assert_eq!(Lines::new("not = [toml").of("not"), None);
    }

    #[test]
    fn a_path_deeper_than_the_text_names_the_deepest_part_found() {
        assert_eq!(line_of(TEXT, "arena.size_y"), Some(2));
        assert_eq!(line_of(TEXT, "obstacles[1].height"), Some(8));
        assert_eq!(line_of(TEXT, "nothing"), None);
        assert_eq!(line_of("not = [toml", "not"), None);
    }
}
