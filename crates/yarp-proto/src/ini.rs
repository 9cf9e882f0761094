//! The key-value configuration files YARP modules read with `--from file.ini` (what
//! `yarp::os::Property::fromConfig` and `ResourceFinder` accept), as a pure parser.
//!
//! ```text
//! # a comment; // one too
//! name /careful            // key, then its value(s), separated by blanks
//! models "models dir"      // quotes keep blanks; \" and \\ inside them
//! sources (mocap camera)   // a parenthesised list is one value
//! [align]                  // keys from here on belong to the group `align`
//! lateness_ms 50
//! ```
//!
//! A key given twice keeps its last value, as in YARP. A line ending in `\` continues on the
//! next. `[include …]` and `[import …]` sections are refused with their line (not needed by
//! `careful` and a source of surprise). Errors name the line and what was wrong there; the
//! caller adds the file.

use std::collections::HashMap;
use std::fmt;

/// Most bytes a configuration file may have (a real one is a few hundred).
pub const MAX_INI_BYTES: usize = 1 << 20;
/// Deepest parenthesis nesting accepted inside one value.
pub const MAX_LIST_DEPTH: usize = 32;

/// One `key value…` line.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct IniEntry {
    /// The `[group]` it sits in (`None`: before any group).
    pub group: Option<String>,
    /// The key.
    pub key: String,
    /// Its values, unquoted (a parenthesised list stays one value, with its parentheses).
    pub values: Vec<String>,
    /// The 1-based line it starts on.
    pub line: usize,
}

/// A parsed configuration file: its entries in file order.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Ini {
    /// Every entry, in file order (later ones override earlier ones with the same group and key).
    pub entries: Vec<IniEntry>,
}

/// What was wrong on a line.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum IniErrorKind {
    /// The file is larger than [`MAX_INI_BYTES`].
    TooLarge(usize),
    /// A `"` without its closing quote.
    UnclosedQuote,
    /// A `(` without its `)`, or a `)` without its `(`.
    Unbalanced,
    /// Lists nested deeper than [`MAX_LIST_DEPTH`].
    TooDeep,
    /// A `[group]` header that is not `[name]`.
    BadGroup(String),
    /// `[include …]` or `[import …]`.
    Unsupported(String),
    /// A key with no value.
    MissingValue(String),
}

/// A configuration file that does not parse.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("line {line}: {kind}")]
pub struct IniError {
    /// The 1-based line.
    pub line: usize,
    /// What was wrong.
    pub kind: IniErrorKind,
}

impl fmt::Display for IniErrorKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            IniErrorKind::TooLarge(n) => write!(
                f,
                "the file has {n} bytes, more than the {MAX_INI_BYTES} a configuration may have"
            ),
            IniErrorKind::UnclosedQuote => f.write_str("a quoted value is not closed (missing \")"),
            IniErrorKind::Unbalanced => f.write_str("unbalanced parentheses in a list value"),
            IniErrorKind::TooDeep => write!(f, "lists nested deeper than {MAX_LIST_DEPTH}"),
            IniErrorKind::BadGroup(s) => {
                write!(f, "{s:?} is not a group header (write [name])")
            }
            IniErrorKind::Unsupported(s) => {
                write!(
                    f,
                    "[{s} …] sections are not supported; put the keys in this file"
                )
            }
            IniErrorKind::MissingValue(k) => write!(f, "key {k:?} has no value"),
        }
    }
}

impl Ini {
    /// Parses a configuration file's text.
    pub fn parse(text: &str) -> Result<Ini, IniError> {
        if text.len() > MAX_INI_BYTES {
            return Err(IniError {
                line: 1,
                kind: IniErrorKind::TooLarge(text.len()),
            });
        }
        let mut ini = Ini::default();
        let mut group: Option<String> = None;
        let mut lines = text.lines().enumerate();
        while let Some((i, first)) = lines.next() {
            let line_no = i + 1;
            // Join continuation lines (a trailing backslash).
            let mut logical = String::from(first);
            while logical.ends_with('\\') {
                logical.pop();
                match lines.next() {
                    Some((_, next)) => {
                        logical.push(' ');
                        logical.push_str(next);
                    }
                    None => break,
                }
            }
            let err = |kind| IniError {
                line: line_no,
                kind,
            };
            let tokens = tokenize(&logical).map_err(err)?;
            let Some(head) = tokens.first() else { continue };
            if head.starts_with('[') && !head.quoted {
                let header = tokens
                    .iter()
                    .map(|t| t.text.as_str())
                    .collect::<Vec<_>>()
                    .join(" ");
                let inner = header
                    .strip_prefix('[')
                    .and_then(|h| h.strip_suffix(']'))
                    .map(str::trim)
                    .ok_or_else(|| err(IniErrorKind::BadGroup(header.clone())))?;
                let mut words = inner.split_whitespace();
                match (words.next(), words.next()) {
                    (Some(w @ ("include" | "import")), Some(_)) => {
                        return Err(err(IniErrorKind::Unsupported(w.to_string())))
                    }
                    (Some(name), None) if !name.contains(['[', ']']) => {
                        group = Some(name.to_string())
                    }
                    _ => return Err(err(IniErrorKind::BadGroup(header))),
                }
                continue;
            }
            if tokens.len() < 2 {
                return Err(err(IniErrorKind::MissingValue(head.text.clone())));
            }
            ini.entries.push(IniEntry {
                group: group.clone(),
                key: head.text.clone(),
                values: tokens[1..].iter().map(|t| t.text.clone()).collect(),
                line: line_no,
            });
        }
        Ok(ini)
    }

    /// The last entry for `key` in `group` (`None`: outside any group).
    pub fn get(&self, group: Option<&str>, key: &str) -> Option<&IniEntry> {
        self.entries
            .iter()
            .rev()
            .find(|e| e.group.as_deref() == group && e.key == key)
    }

    /// The file text for these entries (groups in order of appearance; parses back to the same
    /// effective entries).
    pub fn to_text(&self) -> String {
        // Entries of one group are written under one header, groups in order of appearance
        // (entries before any group come first, as they must).
        let mut by_group: Vec<(Option<&str>, Vec<&IniEntry>)> = Vec::new();
        let mut index: HashMap<Option<&str>, usize> = HashMap::new();
        for e in &self.entries {
            let g = e.group.as_deref();
            let k = *index.entry(g).or_insert_with(|| {
                by_group.push((g, Vec::new()));
                by_group.len() - 1
            });
            by_group[k].1.push(e);
        }
        by_group.sort_by_key(|(g, _)| g.is_some());
        let mut out = String::new();
        for (g, entries) in by_group {
            if let Some(g) = g {
                out.push_str(&format!("[{g}]\n"));
            }
            for e in entries {
                write_entry(&mut out, e);
            }
        }
        out
    }

    /// The effective entries: one per (group, key), the last one given, in order of first
    /// appearance.
    pub fn effective(&self) -> Vec<&IniEntry> {
        let mut out: Vec<&IniEntry> = Vec::new();
        let mut slot: HashMap<(Option<&str>, &str), usize> = HashMap::new();
        for e in &self.entries {
            match slot.entry((e.group.as_deref(), e.key.as_str())) {
                std::collections::hash_map::Entry::Occupied(o) => out[*o.get()] = e,
                std::collections::hash_map::Entry::Vacant(v) => {
                    v.insert(out.len());
                    out.push(e);
                }
            }
        }
        out
    }
}

/// A key or value as written: bare when it reads back as itself, else quoted with escapes.
fn write_word(out: &mut String, word: &str, head: bool) {
    // A trailing backslash would continue the line; a `[` would open a group header.
    let special = word.ends_with('\\') || (head && word.starts_with('['));
    let bare =
        !special && matches!(tokenize(word).as_deref(), Ok([t]) if !t.quoted && t.text == word);
    if bare {
        out.push_str(word);
        return;
    }
    out.push('"');
    for c in word.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            '\n' => out.push_str("\\n"),
            '\t' => out.push_str("\\t"),
            '\r' => out.push_str("\\r"),
            c => out.push(c),
        }
    }
    out.push('"');
}

fn write_entry(out: &mut String, e: &IniEntry) {
    write_word(out, &e.key, true);
    for v in &e.values {
        out.push(' ');
        write_word(out, v, false);
    }
    out.push('\n');
}

struct Token {
    text: String,
    quoted: bool,
}

impl Token {
    fn starts_with(&self, c: char) -> bool {
        self.text.starts_with(c)
    }
}

fn tokenize(line: &str) -> Result<Vec<Token>, IniErrorKind> {
    let mut tokens = Vec::new();
    let mut chars = line.char_indices().peekable();
    while let Some(&(at, c)) = chars.peek() {
        if c.is_whitespace() {
            chars.next();
            continue;
        }
        // A comment starts only where a token would: `http://x` stays a value.
        if c == '#' || line[at..].starts_with("//") {
            break;
        }
        if c == '"' {
            chars.next();
            let mut text = String::new();
            let mut closed = false;
            while let Some((_, c)) = chars.next() {
                match c {
                    '"' => {
                        closed = true;
                        break;
                    }
                    '\\' => match chars.next() {
                        Some((_, 'n')) => text.push('\n'),
                        Some((_, 't')) => text.push('\t'),
                        Some((_, 'r')) => text.push('\r'),
                        Some((_, e)) => text.push(e),
                        None => break,
                    },
                    c => text.push(c),
                }
            }
            if !closed {
                return Err(IniErrorKind::UnclosedQuote);
            }
            tokens.push(Token { text, quoted: true });
            continue;
        }
        if c == ')' {
            return Err(IniErrorKind::Unbalanced);
        }
        // A bare word, or a parenthesised list kept whole (quotes inside it respected).
        let mut depth = 0usize;
        let mut in_quote = false;
        let mut end = line.len();
        while let Some(&(i, c)) = chars.peek() {
            if in_quote {
                chars.next();
                match c {
                    '\\' => {
                        chars.next();
                    }
                    '"' => in_quote = false,
                    _ => {}
                }
                continue;
            }
            if depth == 0 && c.is_whitespace() {
                end = i;
                break;
            }
            match c {
                '(' => {
                    depth += 1;
                    if depth > MAX_LIST_DEPTH {
                        return Err(IniErrorKind::TooDeep);
                    }
                }
                ')' => {
                    if depth == 0 {
                        return Err(IniErrorKind::Unbalanced);
                    }
                    depth -= 1;
                }
                '"' if depth > 0 => in_quote = true,
                _ => {}
            }
            chars.next();
        }
        if in_quote {
            return Err(IniErrorKind::UnclosedQuote);
        }
        if depth != 0 {
            return Err(IniErrorKind::Unbalanced);
        }
        tokens.push(Token {
            text: line[at..end].to_string(),
            quoted: false,
        });
    }
    Ok(tokens)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entry(ini: &Ini, group: Option<&str>, key: &str) -> Vec<String> {
        ini.get(group, key).expect(key).values.clone()
    }

    #[test]
    fn keys_groups_comments_quotes_and_lists() {
        let text = "# header comment\n\
                    name /careful   // trailing comment\n\
                    models \"my models\" # another\n\
                    url http://host/x\n\
                    sources (mocap (camera left)) extra\n\
                    \n\
                    [align]\n\
                    lateness_ms 50\n\
                    [ camera ]\n\
                    port /icub/cam/left\n";
        let ini = Ini::parse(text).unwrap();
        assert_eq!(entry(&ini, None, "name"), ["/careful"]);
        assert_eq!(entry(&ini, None, "models"), ["my models"]);
        assert_eq!(entry(&ini, None, "url"), ["http://host/x"]);
        assert_eq!(
            entry(&ini, None, "sources"),
            ["(mocap (camera left))", "extra"]
        );
        assert_eq!(entry(&ini, Some("align"), "lateness_ms"), ["50"]);
        assert_eq!(entry(&ini, Some("camera"), "port"), ["/icub/cam/left"]);
        assert!(ini.get(None, "lateness_ms").is_none());
        assert_eq!(ini.get(Some("align"), "lateness_ms").unwrap().line, 8);
    }

    #[test]
    fn the_last_value_of_a_key_wins_and_continuations_join() {
        let ini = Ini::parse("a 1\nb 2 \\\n 3\na 4\n").unwrap();
        assert_eq!(entry(&ini, None, "a"), ["4"]);
        assert_eq!(entry(&ini, None, "b"), ["2", "3"]);
        let eff: Vec<_> = ini
            .effective()
            .iter()
            .map(|e| (e.key.as_str(), e.line))
            .collect();
        assert_eq!(eff, [("a", 4), ("b", 2)]);
    }

    #[test]
    fn bad_lines_are_named() {
        let cases: [(&str, usize, IniErrorKind); 7] = [
            ("a 1\nb \"open\n", 2, IniErrorKind::UnclosedQuote),
            ("a (1 2\n", 1, IniErrorKind::Unbalanced),
            ("a 1)\n", 1, IniErrorKind::Unbalanced),
            ("x 1\n\n[oops\n", 3, IniErrorKind::BadGroup("[oops".into())),
            (
                "[include other.ini]\n",
                1,
                IniErrorKind::Unsupported("include".into()),
            ),
            ("lonely\n", 1, IniErrorKind::MissingValue("lonely".into())),
            (
                &format!("a {}{}\n", "(".repeat(40), ")".repeat(40)),
                1,
                IniErrorKind::TooDeep,
            ),
        ];
        for (text, line, kind) in cases {
            assert_eq!(Ini::parse(text), Err(IniError { line, kind }), "{text:?}");
        }
    }

    #[test]
    fn text_written_reads_back_the_same() {
        let text =
            "k \"a b\" \"#x\" (1 (2 3)) \"end\\\\\" \"\"\n\"[k\" v\n[g]\nk \"line\\nbreak\"\n";
        let ini = Ini::parse(text).unwrap();
        assert_eq!(
            entry(&ini, None, "k"),
            ["a b", "#x", "(1 (2 3))", "end\\", ""]
        );
        assert_eq!(entry(&ini, Some("g"), "k"), ["line\nbreak"]);
        let again = Ini::parse(&ini.to_text()).unwrap();
        let strip = |i: &Ini| -> Vec<(Option<String>, String, Vec<String>)> {
            i.effective()
                .iter()
                .map(|e| (e.group.clone(), e.key.clone(), e.values.clone()))
                .collect()
        };
        assert_eq!(strip(&again), strip(&ini), "{}", ini.to_text());
    }

    #[test]
    fn deep_nesting_at_the_limit_parses() {
        let v = format!(
            "{}{}",
            "(".repeat(MAX_LIST_DEPTH),
            ")".repeat(MAX_LIST_DEPTH)
        );
        let ini = Ini::parse(&format!("a {v}\n")).unwrap();
        assert_eq!(entry(&ini, None, "a"), [v]);
    }

    #[test]
    fn an_oversized_file_is_refused_before_parsing() {
        let big = "a 1\n".repeat(MAX_INI_BYTES / 4 + 1);
        assert!(matches!(
            Ini::parse(&big),
            Err(IniError {
                kind: IniErrorKind::TooLarge(_),
                ..
            })
        ));
    }
}
