//! The text form of a Bottle (protocol notes §3.5–3.6): what `yarp write` parses and what
//! `yarp read` and `yarpdatadumper` print.
//!
//! The parser follows YARP's tokenizer rule for rule, including its oddities (a lone `-` is the
//! integer 0, a leading `0` means octal), so a line typed at `yarp write` becomes the same values
//! here. Parsing never fails: as in YARP, anything that is not a number, list, vocab or blob is a
//! string.

use super::bottle::{Bottle, Value, Vocab};
use std::fmt::{self, Write};

impl Bottle {
    /// Parses the text form, as `yarp write` does with each line it reads.
    pub fn parse_text(line: &str) -> Bottle {
        let mut out = Bottle::new();
        for tok in tokenize(line) {
            if tok == "null" {
                out.push(Value::Vocab(Vocab::new("null")));
            } else {
                out.push(smart_value(&tok));
            }
        }
        out
    }

    /// The text form, as YARP's `Bottle::toString()` prints it.
    pub fn to_text(&self) -> String {
        let mut s = String::new();
        write_bottle(&mut s, self).expect("writing to a String cannot fail");
        s
    }
}

impl fmt::Display for Bottle {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write_bottle(f, self)
    }
}

impl fmt::Display for Value {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write_value(f, self)
    }
}

/// What YARP's text scanner makes of one character (see [`Scanner::step`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Step {
    /// Part of the current token (escaped characters and backslashes included).
    Keep,
    /// Ends the current token (a separator at top level).
    Split,
    /// Whitespace before a token begins.
    Skip,
}

/// YARP's text scanner (`BottleImpl::fromString`): tracks quotes, `(…)`/`{…}` nesting and
/// backslash escapes. Tokenizing and the completeness check of the text carriers run it alike.
#[derive(Default)]
struct Scanner {
    quoted: bool,
    back: bool,
    begun: bool,
    nested: i64,
    nested_alt: i64,
}

impl Scanner {
    /// Feeds one character: separators are space, tab, CR, LF and comma outside quotes and
    /// outside `(…)`/`{…}`; a backslash keeps the next character (and itself) in the token.
    fn step(&mut self, ch: char) -> Step {
        if self.back {
            self.back = false;
            return Step::Keep;
        }
        if !self.begun && !matches!(ch, ' ' | '\t' | '\n' | '\r') {
            self.begun = true;
        }
        if !self.begun {
            return Step::Skip;
        }
        if ch == '"' {
            self.quoted = !self.quoted;
        }
        if !self.quoted {
            match ch {
                '(' => self.nested += 1,
                ')' => self.nested -= 1,
                '{' => self.nested_alt += 1,
                '}' => self.nested_alt -= 1,
                _ => {}
            }
        }
        if ch == '\\' {
            self.back = true;
            Step::Keep
        } else if !self.quoted
            && matches!(ch, ',' | ' ' | '\t' | '\n' | '\r')
            && self.nested_alt == 0
            && self.nested == 0
        {
            self.begun = false;
            Step::Split
        } else {
            Step::Keep
        }
    }

    /// Whether quotes, parentheses and braces are all closed.
    fn is_balanced(&self) -> bool {
        self.nested == 0 && self.nested_alt == 0 && !self.quoted
    }
}

/// Whether `text` is a complete Bottle: quotes, parentheses and braces all closed.
///
/// A text carrier keeps reading lines (joined with LF) until this holds.
pub fn is_complete(text: &str) -> bool {
    let mut scanner = Scanner::default();
    for ch in text.chars().chain(std::iter::once(' ')) {
        scanner.step(ch);
    }
    scanner.is_balanced()
}

/// Splits a line into top-level tokens (YARP `BottleImpl::fromString`), as [`Scanner`] says.
fn tokenize(line: &str) -> Vec<String> {
    let mut toks = Vec::new();
    let mut arg = String::new();
    let mut scanner = Scanner::default();
    for ch in line.chars().chain(std::iter::once(' ')) {
        match scanner.step(ch) {
            Step::Keep => arg.push(ch),
            Step::Split if !arg.is_empty() => toks.push(std::mem::take(&mut arg)),
            Step::Split | Step::Skip => {}
        }
    }
    toks
}

/// Classifies one token as YARP's `smartAdd` does.
fn smart_value(tok: &str) -> Value {
    let b = tok.as_bytes();
    let first = b[0];
    let mut number_like = true;
    let mut preamble = true;
    let mut hex_active = false;
    let mut hex_start = 0usize;
    let mut periods = 0;
    let mut signs = 0;
    let mut period_or_e = false;
    if tok == "inf" || tok == "-inf" || tok == "nan" {
        period_or_e = true;
    } else {
        for (i, &c) in b.iter().enumerate() {
            if c == b'.' {
                period_or_e = true;
                periods += 1;
                if periods > 1 {
                    number_like = false;
                }
            }
            if !hex_active && (c == b'e' || c == b'E') {
                period_or_e = true;
            }
            if preamble && (c == b'x' || c == b'X') {
                hex_active = true;
                hex_start = i;
                continue;
            }
            if preamble && matches!(c, b'0' | b'+' | b'-') {
                if c != b'0' {
                    signs += 1;
                    if signs > 1 {
                        number_like = false;
                    }
                }
                continue;
            }
            preamble = false;
            let ok = c.is_ascii_digit()
                || matches!(c, b'.' | b'e' | b'E' | b'+' | b'-')
                || (hex_active && c.is_ascii_hexdigit());
            if !ok {
                number_like = false;
                break;
            }
        }
    }
    if hex_active && b.len() as i64 - (hex_start as i64 + 1) > 8 {
        number_like = false;
    }
    let numeric_start = first.is_ascii_digit() || matches!(first, b'+' | b'-' | b'.' | b'i' | b'n');
    if number_like && numeric_start && (first != b'.' || b.len() > 1) {
        if !period_or_e {
            let v = strtoll_base0(tok);
            return match i32::try_from(v) {
                Ok(v32) => Value::Int32(v32),
                Err(_) => Value::Int64(v),
            };
        }
        return Value::Float64(parse_float(tok));
    }
    match first {
        b'(' => Value::List(Bottle::parse_text(strip_ends(tok))),
        b'[' => Value::Vocab(Vocab::new(strip_ends(tok))),
        b'{' => {
            let inner = Bottle::parse_text(strip_ends(tok));
            // YARP keeps the low byte of each element's int32 value.
            Value::Blob(inner.iter().map(|v| v.as_i32_like_yarp() as u8).collect())
        }
        _ => {
            let s = unquote(tok);
            if first != b'"' {
                if s == "true" {
                    return Value::Vocab(Vocab(b'1' as i32));
                }
                if s == "false" {
                    return Value::Vocab(Vocab(0));
                }
            }
            Value::String(s)
        }
    }
}

/// Drops the first and the last character (YARP's `substr(1, len - 2)` on `(…)`, `[…]`, `{…}`).
fn strip_ends(tok: &str) -> &str {
    let mut it = tok.char_indices();
    it.next();
    let start = it.next().map(|(i, _)| i).unwrap_or(tok.len());
    let end = tok.char_indices().last().map(|(i, _)| i).unwrap_or(0);
    if start <= end {
        &tok[start..end]
    } else {
        ""
    }
}

/// YARP's `StoreString::fromStringNested`: drops the enclosing quotes and resolves escapes.
fn unquote(tok: &str) -> String {
    let chars: Vec<char> = tok.chars().collect();
    let skip = chars.first() == Some(&'"');
    let n = chars.len();
    let mut out = String::with_capacity(tok.len());
    let mut back = false;
    for (i, &ch) in chars.iter().enumerate() {
        if skip && (i == 0 || i == n - 1) {
            continue;
        }
        if ch == '\\' {
            if back {
                out.push('\\');
                back = false;
            } else {
                back = true;
            }
            continue;
        }
        if back {
            out.push(match ch {
                'n' => '\n',
                'r' => '\r',
                '0' => '\0',
                c => c,
            });
        } else {
            out.push(ch);
        }
        back = false;
    }
    out
}

/// C's `strtoll(s, NULL, 0)`: optional sign, `0x` hex or leading-`0` octal or decimal, longest
/// valid prefix, saturating on overflow, 0 when no digits.
fn strtoll_base0(s: &str) -> i64 {
    let b = s.trim_start().as_bytes();
    let mut i = 0;
    let neg = match b.first() {
        Some(b'-') => {
            i += 1;
            true
        }
        Some(b'+') => {
            i += 1;
            false
        }
        _ => false,
    };
    let mut radix = 10u32;
    if b.get(i) == Some(&b'0') {
        if matches!(b.get(i + 1), Some(b'x' | b'X'))
            && b.get(i + 2).is_some_and(|c| c.is_ascii_hexdigit())
        {
            radix = 16;
            i += 2;
        } else {
            radix = 8;
        }
    }
    let mut acc: i128 = 0;
    while let Some(d) = b.get(i).and_then(|&c| (c as char).to_digit(radix)) {
        acc = (acc * radix as i128 + d as i128).min(i64::MAX as i128 + 1);
        i += 1;
    }
    let v = if neg { -acc } else { acc };
    v.clamp(i64::MIN as i128, i64::MAX as i128) as i64
}

/// YARP's float `from_string`: `inf`/`-inf`/`nan`, else the whole token as a C decimal or hex
/// float; anything only partly numeric is 0.0.
fn parse_float(s: &str) -> f64 {
    match s {
        "inf" => return f64::INFINITY,
        "-inf" => return f64::NEG_INFINITY,
        "nan" => return f64::NAN,
        _ => {}
    }
    if let Ok(v) = s.parse::<f64>() {
        // Rust also accepts "infinity" and "NaN" spellings; strtod does too, so keep them.
        return v;
    }
    parse_hex_float(s).unwrap_or(0.0)
}

/// C99 hexadecimal float without exponent (`0x1.8`), the only hex form YARP's tokenizer passes on.
fn parse_hex_float(s: &str) -> Option<f64> {
    let (neg, rest) = match s.as_bytes().first() {
        Some(b'-') => (true, &s[1..]),
        Some(b'+') => (false, &s[1..]),
        _ => (false, s),
    };
    let rest = rest
        .strip_prefix("0x")
        .or_else(|| rest.strip_prefix("0X"))?;
    let (int, frac) = rest.split_once('.').unwrap_or((rest, ""));
    if int.is_empty() && frac.is_empty() {
        return None;
    }
    let mut v = 0f64;
    for c in int.chars() {
        v = v * 16.0 + c.to_digit(16)? as f64;
    }
    let mut scale = 1.0 / 16.0;
    for c in frac.chars() {
        v += c.to_digit(16)? as f64 * scale;
        scale /= 16.0;
    }
    Some(if neg { -v } else { v })
}

/// Formats a float as YARP does: C `%.21g`, then `.0` appended when the result would otherwise
/// read back as an integer.
pub fn format_float(x: f64) -> String {
    let mut s = String::with_capacity(24);
    super::floattext::push_float(&mut s, x);
    s
}

/// [`format_float`] by way of Rust's exact decimal conversion: the reference the fast path in
/// `floattext` is checked against, and its fallback outside the range it handles.
pub fn format_float_exact(x: f64) -> String {
    let mut s = format_g(x, 21);
    if !s.contains('.') && !s.contains('e') && s != "inf" && s != "-inf" && s != "nan" {
        // Faithful to YARP: glibc prints "-nan" for a negative NaN, which then gets ".0".
        s.push_str(".0");
    }
    s
}

/// C's `%.{prec}g` (glibc output, including `-nan`).
pub fn format_g(x: f64, prec: usize) -> String {
    if x.is_nan() {
        return if x.is_sign_negative() {
            "-nan".into()
        } else {
            "nan".into()
        };
    }
    if x.is_infinite() {
        return if x < 0.0 { "-inf".into() } else { "inf".into() };
    }
    let p = prec.max(1);
    if x == 0.0 {
        return if x.is_sign_negative() {
            "-0".into()
        } else {
            "0".into()
        };
    }
    // Exact, correctly rounded digits in scientific form decide the exponent, as %g specifies.
    let sci = format!("{:.*e}", p - 1, x);
    let (mant, exp) = sci
        .split_once('e')
        .expect("Rust {:e} always has an exponent");
    let exp: i32 = exp.parse().expect("Rust {:e} exponent is an integer");
    if exp < -4 || exp >= p as i32 {
        let mant = trim_fraction_zeros(mant);
        let sign = if exp < 0 { '-' } else { '+' };
        format!("{mant}e{sign}{:02}", exp.abs())
    } else {
        let decimals = (p as i32 - 1 - exp).max(0) as usize;
        trim_fraction_zeros(&format!("{:.*}", decimals, x)).to_string()
    }
}

fn trim_fraction_zeros(s: &str) -> &str {
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.')
    } else {
        s
    }
}

/// Whether YARP prints this string without quotes.
fn is_bare(s: &str) -> bool {
    if s.is_empty() || s == "true" || s == "false" {
        return false;
    }
    s.bytes().enumerate().all(|(i, c)| {
        c.is_ascii_alphabetic()
            || c == b'_'
            || (i > 0 && (c.is_ascii_digit() || c == b'.' || c == b'-'))
    })
}

fn write_quoted(w: &mut impl Write, s: &str) -> fmt::Result {
    if is_bare(s) {
        return w.write_str(s);
    }
    w.write_char('"')?;
    for ch in s.chars() {
        match ch {
            '\n' => w.write_str("\\n")?,
            '\r' => w.write_str("\\r")?,
            '\0' => w.write_str("\\0")?,
            '\\' | '"' => {
                w.write_char('\\')?;
                w.write_char(ch)?;
            }
            c => w.write_char(c)?,
        }
    }
    w.write_char('"')
}

fn write_bottle(w: &mut impl Write, b: &Bottle) -> fmt::Result {
    for (i, v) in b.iter().enumerate() {
        if i > 0 {
            w.write_char(' ')?;
        }
        write_value(w, v)?;
    }
    Ok(())
}

fn write_value(w: &mut impl Write, v: &Value) -> fmt::Result {
    match v {
        Value::Int8(x) => write!(w, "{x}"),
        Value::Int16(x) => write!(w, "{x}"),
        Value::Int32(x) => write!(w, "{x}"),
        Value::Int64(x) => write!(w, "{x}"),
        Value::Float32(x) => w.write_str(&format_float(*x as f64)),
        Value::Float64(x) => w.write_str(&format_float(*x)),
        Value::Vocab(x) => match x.0 {
            0 => w.write_str("false"),
            0x31 => w.write_str("true"),
            _ => write!(w, "[{}]", x.as_string()),
        },
        Value::String(s) => write_quoted(w, s),
        Value::Blob(bytes) => {
            w.write_char('{')?;
            for (i, b) in bytes.iter().enumerate() {
                if i > 0 {
                    w.write_char(' ')?;
                }
                write!(w, "{b}")?;
            }
            w.write_char('}')
        }
        Value::List(b) | Value::Dict(b) => {
            w.write_char('(')?;
            write_bottle(w, b)?;
            w.write_char(')')
        }
    }
}

#[cfg(test)]
#[allow(clippy::approx_constant)] // 3.14159 is the value in the real YARP capture
mod tests {
    use super::*;

    #[test]
    // 3.14159 is a value from a real capture, not an approximation of PI.
    #[allow(clippy::approx_constant)]
    fn yarp_float_text() {
        // Values seen in real `yarp read` output (yarp-captures/*.log).
        assert_eq!(format_float(3.14159), "3.14158999999999988262");
        assert_eq!(format_float(0.001), "0.00100000000000000002082");
        assert_eq!(format_float(0.5), "0.5");
        assert_eq!(format_float(-1.25), "-1.25");
        assert_eq!(format_float(1.0), "1.0");
        assert_eq!(format_float(0.1), "0.100000000000000005551");
        assert_eq!(format_float(1e22), "1e+22");
        assert_eq!(format_float(1e-5), "1.0000000000000000818e-05");
        assert_eq!(format_float(f64::INFINITY), "inf");
        assert_eq!(format_g(1600000000.123456, 15), "1600000000.12346");
    }

    #[test]
    fn tokenizer_classifies_like_yarp() {
        let b = Bottle::parse_text("1 2.5 hello (3 4) [ok] {1 2 255}");
        assert_eq!(
            b.0,
            vec![
                Value::Int32(1),
                Value::Float64(2.5),
                Value::String("hello".into()),
                Value::List(Bottle::new().with(3).with(4)),
                Value::Vocab(Vocab::new("ok")),
                Value::Blob(vec![1, 2, 255]),
            ]
        );
        let b = Bottle::parse_text("0x1F 010 - 10.0.0.10 5000000000 true false null nan");
        assert_eq!(b.0[0], Value::Int32(31));
        assert_eq!(b.0[1], Value::Int32(8));
        assert_eq!(b.0[2], Value::Int32(0));
        assert_eq!(b.0[3], Value::String("10.0.0.10".into()));
        assert_eq!(b.0[4], Value::Int64(5_000_000_000));
        assert_eq!(b.0[5], Value::Vocab(Vocab(0x31)));
        assert_eq!(b.0[6], Value::Vocab(Vocab(0)));
        assert_eq!(b.0[7], Value::Vocab(Vocab::new("null")));
        assert!(matches!(b.0[8], Value::Float64(x) if x.is_nan()));
        let b = Bottle::parse_text("a,b \"x y\" \"true\"");
        assert_eq!(b.len(), 4);
        assert_eq!(b.0[2], Value::String("x y".into()));
        assert_eq!(b.0[3], Value::String("true".into()));
    }

    #[test]
    fn upstream_escape_example() {
        let b = Bottle::new().with(5).with("hello \"my\" \\friend");
        assert_eq!(b.to_text(), "5 \"hello \\\"my\\\" \\\\friend\"");
        assert_eq!(Bottle::parse_text(&b.to_text()), b);
    }

    #[test]
    fn printing_quotes_what_needs_it() {
        let b = Bottle::parse_text("42 3.14159 \"hello\" [set] (1 2 3) \"/r\" \"\" \"a-b\" \"1a\"");
        assert_eq!(
            b.to_text(),
            "42 3.14158999999999988262 hello [set] (1 2 3) \"/r\" \"\" a-b \"1a\""
        );
    }

    #[test]
    fn completeness() {
        assert!(is_complete("1 2 (3 4)"));
        assert!(!is_complete("1 (2"));
        assert!(!is_complete("\"open"));
        assert!(!is_complete("{1 2"));
        assert!(is_complete("\"a\\\"b\""));
    }
}
