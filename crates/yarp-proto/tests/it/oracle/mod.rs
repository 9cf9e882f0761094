//! An oracle for the text form of a Bottle that shares no code with `yarp_proto::text`.
//!
//! [`tokenize`] is YARP's tokenizer (`BottleImpl::fromString`) transcribed literally: one
//! `String` per token, each list re-scanned when it is parsed. What a token is worth
//! ([`token_value`]) is written as a specification of which characters in which places make a
//! number, not as YARP's loop (which `yarp_proto::text` follows); integers, floats and vocabs are
//! read by `str::parse`, `i128` arithmetic and YARP's vocab formula, not by the crate's
//! `floattext` or `Vocab::new`. `tests/it/text_vectors.rs` holds this oracle, and the crate, to what
//! real YARP 3.5 made of 1,516 lines (`proto/vectors/text-parse.json`).
//!
//! Recursive and without limits: for small, trusted text only (the property tests, the fuzz
//! target's short inputs, the baseline of `benches/text_parse.rs`, which include this file).
#![allow(dead_code)]

use yarp_proto::bottle::{Bottle, Value, Vocab};

/// A vocab's code as YARP's `Vocab32::encode` makes it: the first four bytes as C `char`s
/// (signed on x86-64, so a byte over 127 counts negative), `a + (b << 8) + (c << 16) + (d << 24)`.
pub fn vocab_code(word: &str) -> i32 {
    word.bytes().take(4).enumerate().fold(0i32, |code, (i, b)| {
        code.wrapping_add(i32::from(b as i8).wrapping_shl(8 * i as u32))
    })
}

/// Parses a line of text as YARP 3.5's `Bottle::fromString` does.
pub fn parse_text(line: &str) -> Bottle {
    Bottle(tokenize(line).iter().map(|t| token_value(t)).collect())
}

/// Splits a line into top-level tokens: separators are space, tab, CR, LF and comma, outside
/// quotes and outside `(…)`/`{…}`; a backslash keeps the next character (and itself).
pub fn tokenize(line: &str) -> Vec<String> {
    let mut toks = Vec::new();
    let mut arg = String::new();
    let (mut quoted, mut back, mut begun) = (false, false, false);
    let (mut nested, mut nested_alt) = (0i64, 0i64);
    for ch in line.chars().chain(std::iter::once(' ')) {
        if back {
            arg.push(ch);
            back = false;
            continue;
        }
        if !begun && !matches!(ch, ' ' | '\t' | '\n' | '\r') {
            begun = true;
        }
        if !begun {
            continue;
        }
        if ch == '"' {
            quoted = !quoted;
        }
        if !quoted {
            match ch {
                '(' => nested += 1,
                ')' => nested -= 1,
                '{' => nested_alt += 1,
                '}' => nested_alt -= 1,
                _ => {}
            }
        }
        if ch == '\\' {
            back = true;
            arg.push(ch);
        } else if !quoted
            && matches!(ch, ',' | ' ' | '\t' | '\n' | '\r')
            && nested == 0
            && nested_alt == 0
        {
            begun = false;
            if !arg.is_empty() {
                toks.push(std::mem::take(&mut arg));
            }
        } else {
            arg.push(ch);
        }
    }
    toks
}

/// How a token reads as a number, if it does.
#[derive(Debug, PartialEq, Eq)]
enum Numeral {
    Integer,
    Float,
}

/// The number rule of YARP's `smartAdd`, as a specification. `inf`, `-inf` and `nan` are floats.
/// Otherwise a token's *preamble* is its longest prefix of `0`, `+`, `-`, `x` and `X`, and its
/// *body* the rest. It is a number when
/// - it starts with a digit, `+`, `-` or `.`, and is not a lone `.`;
/// - its preamble holds at most one sign (`+` or `-`), and the token at most one `.`;
/// - every body character is a digit, `.`, `e`, `E`, `+` or `-`, or, when the preamble holds an
///   `x` (a hex token), a hex digit;
/// - a hex token has at most 8 characters after the preamble's last `x`.
///
/// A number is a float when it has a `.`, or an `e`/`E` and is not hex; else an integer.
fn numeral(tok: &str) -> Option<Numeral> {
    if matches!(tok, "inf" | "-inf" | "nan") {
        return Some(Numeral::Float);
    }
    let preamble_len = tok
        .find(|c: char| !matches!(c, '0' | '+' | '-' | 'x' | 'X'))
        .unwrap_or(tok.len());
    let (preamble, body) = tok.split_at(preamble_len);
    let hex = preamble.contains(['x', 'X']);
    let starts_right = tok.starts_with(|c: char| c.is_ascii_digit() || "+-.".contains(c));
    let body_ok = body
        .chars()
        .all(|c| c.is_ascii_digit() || ".eE+-".contains(c) || (hex && c.is_ascii_hexdigit()));
    let short_hex = !hex || tok.len() - 1 - preamble.rfind(['x', 'X']).unwrap_or(0) <= 8;
    let number = starts_right
        && tok != "."
        && preamble.matches(['+', '-']).count() <= 1
        && tok.matches('.').count() <= 1
        && body_ok
        && short_hex;
    if !number {
        return None;
    }
    Some(if tok.contains('.') || (!hex && tok.contains(['e', 'E'])) {
        Numeral::Float
    } else {
        Numeral::Integer
    })
}

/// What one token is worth.
pub fn token_value(tok: &str) -> Value {
    if tok == "null" {
        return Value::Vocab(Vocab(vocab_code("null")));
    }
    match numeral(tok) {
        Some(Numeral::Integer) => {
            let v = c_strtoll(tok);
            i32::try_from(v).map_or(Value::Int64(v), Value::Int32)
        }
        Some(Numeral::Float) => Value::Float64(c_float(tok)),
        None => match tok.chars().next() {
            Some('(') => Value::List(parse_text(inner(tok))),
            Some('[') => Value::Vocab(Vocab(vocab_code(inner(tok)))),
            Some('{') => Value::Blob(parse_text(inner(tok)).iter().map(low_byte).collect()),
            _ => {
                let s = unescape(tok);
                match (tok.starts_with('"'), s.as_str()) {
                    (false, "true") => Value::Vocab(Vocab(i32::from(b'1'))),
                    (false, "false") => Value::Vocab(Vocab(0)),
                    _ => Value::String(s),
                }
            }
        },
    }
}

/// The byte a blob keeps of a value: the low byte of YARP's `asInt32()` (a list, a blob or a
/// string reads as 0).
fn low_byte(v: &Value) -> u8 {
    let i: i64 = match v {
        Value::Int32(x) => i64::from(*x),
        Value::Int64(x) => *x,
        Value::Float64(x) => *x as i32 as i64,
        Value::Vocab(w) => i64::from(w.0),
        _ => 0,
    };
    i as u8
}

/// The text between a token's first and last character.
fn inner(tok: &str) -> &str {
    let chars: Vec<(usize, char)> = tok.char_indices().collect();
    if chars.len() < 3 {
        return "";
    }
    &tok[chars[1].0..chars[chars.len() - 1].0]
}

/// A word's string: without its enclosing quotes, `\n`, `\r`, `\0` and `\\` resolved, any
/// other escaped character kept without its backslash.
fn unescape(tok: &str) -> String {
    let chars: Vec<char> = tok.chars().collect();
    let body: &[char] = if chars.first() == Some(&'"') {
        if chars.len() < 2 {
            &[]
        } else {
            &chars[1..chars.len() - 1]
        }
    } else {
        &chars
    };
    let mut out = String::new();
    let mut it = body.iter();
    while let Some(&c) = it.next() {
        if c != '\\' {
            out.push(c);
            continue;
        }
        match it.next() {
            Some('n') => out.push('\n'),
            Some('r') => out.push('\r'),
            Some('0') => out.push('\0'),
            Some(&other) => out.push(other),
            None => {}
        }
    }
    out
}

/// C's `strtoll(tok, NULL, 0)`: a sign, then `0x` and hex digits, `0` and octal digits, or
/// decimal digits, as many as are valid; clamped to `i64`; 0 when there are none.
fn c_strtoll(tok: &str) -> i64 {
    let (negative, rest) = match tok.as_bytes().first() {
        Some(b'-') => (true, &tok[1..]),
        Some(b'+') => (false, &tok[1..]),
        _ => (false, tok),
    };
    let hex_digits = rest
        .strip_prefix("0x")
        .or_else(|| rest.strip_prefix("0X"))
        .filter(|d| d.starts_with(|c: char| c.is_ascii_hexdigit()));
    let (radix, digits) = match hex_digits {
        Some(d) => (16, d),
        None if rest.starts_with('0') => (8, rest),
        None => (10, rest),
    };
    let mut v: i128 = 0;
    for d in digits.chars().map_while(|c| c.to_digit(radix)) {
        v = (v * i128::from(radix) + i128::from(d)).min(1 << 64);
    }
    let v = if negative { -v } else { v };
    v.clamp(i128::from(i64::MIN), i128::from(i64::MAX)) as i64
}

/// A float token's value: `inf`, `-inf`, `nan`; a decimal float the whole token; a C hex float
/// without exponent (`0x1.8`); anything else 0.0.
fn c_float(tok: &str) -> f64 {
    match tok {
        "inf" => return f64::INFINITY,
        "-inf" => return f64::NEG_INFINITY,
        "nan" => return f64::NAN,
        _ => {}
    }
    if let Ok(x) = tok.parse::<f64>() {
        return x;
    }
    let (sign, rest) = match tok.as_bytes().first() {
        Some(b'-') => (-1.0, &tok[1..]),
        Some(b'+') => (1.0, &tok[1..]),
        _ => (1.0, tok),
    };
    let Some(hex) = rest.strip_prefix("0x").or_else(|| rest.strip_prefix("0X")) else {
        return 0.0;
    };
    let (whole, frac) = hex.split_once('.').unwrap_or((hex, ""));
    let digits: String = format!("{whole}{frac}");
    if digits.is_empty() || !digits.chars().all(|c| c.is_ascii_hexdigit()) {
        return 0.0;
    }
    // Exact for the short fractions a hex token may have (at most 8 characters after `x`).
    let mantissa = u64::from_str_radix(&digits, 16).unwrap_or(0) as f64;
    sign * mantissa / 16f64.powi(frac.len() as i32)
}
