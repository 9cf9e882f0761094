//! The text form of a Bottle (`docs/yarp-protocol.md` §3.5–3.6): what `yarp write` parses and what
//! `yarp read` and `yarpdatadumper` print.
//!
//! The parser follows YARP's tokenizer rule for rule, including its oddities (a lone `-` is the
//! integer 0, a leading `0` means octal), so a line typed at `yarp write` becomes the same values
//! here: `tests/it/text_vectors.rs` holds it to what real YARP 3.5 made of 1,516 lines, and
//! `tests/it/text_oracle.rs` to an independent oracle on random text. As in YARP, anything that is
//! not a number, list, vocab or blob is a string.
//!
//! Unlike YARP's, this parser is safe on hostile text: it works on byte slices of the input (no
//! `String` per token, numbers parsed in place), recursion is bounded by
//! [`BottleLimits::max_depth`], and what the result may cost in memory is counted as it is built
//! ([`Bottle::from_text`]). Each list's text is scanned once per level of nesting above it, so
//! the work is linear in the bytes for a bounded depth.

use super::bottle::{Bottle, BottleLimits, Budget, DecodeError, Value, Vocab};
use super::floattext::{format_float, parse_float};
use std::fmt::{self, Write};

impl Bottle {
    /// Parses the text form, as `yarp write` does with each line it reads, for text this program
    /// made or a person typed: no limit on size, and lists nested deeper than
    /// [`super::bottle::MAX_DEPTH`] are kept as the string of their text rather than recursed
    /// into. Text from the network or a file goes through [`Bottle::from_text`] instead.
    pub fn parse_text(line: &str) -> Bottle {
        let mut parser = TextParser {
            budget: Budget::new(BottleLimits::UNBOUNDED),
            too_deep_as_text: true,
        };
        parser
            .list(line, 0)
            .expect("an unbounded budget with too-deep lists kept as text cannot fail")
    }

    /// The Bottle of `text` when it is a flat list of plain numbers (`seq`-less MoCap frames as
    /// a dumper stores them: `162.10321344974724 129.89686693372045 786.7832557065248 0.0 …`),
    /// parsed without the generic tokenizer; `None` for anything else (a word, a list, a
    /// quote, a hex or `inf` token, a number YARP reads as a string), where
    /// [`Bottle::parse_text`] is the answer. When it is `Some` it is what `parse_text` gives
    /// (property tests hold the two equal on random and on recorded lines).
    pub fn parse_flat_numbers(text: &str) -> Option<Bottle> {
        let b = text.as_bytes();
        // The floats of a line that holds only floats (a MoCap frame) gather as plain `f64`s
        // and become Values in one pass at the end: pushing each Value as it was made went
        // through a copy on the stack that cost a store-forwarding stall per value. Anything
        // else (an integer, a spelling only `plain_number` takes) switches to Values.
        let expected = count_spaces(b) + 1;
        let mut floats: Vec<f64> = Vec::with_capacity(expected);
        let mut values: Option<Vec<Value>> = None;
        let mut pos = 0;
        loop {
            pos = skip_blanks(b, pos);
            if pos >= b.len() {
                break;
            }
            // What writers of numbers make (`-12`, `162.10321344974724`, `0.0`) in one pass
            // that also gathers the digits; exponents, `+`, a leading `.` and the oddities as
            // `TextParser::list` takes them first (without the budget: a flat list of numbers
            // costs what its length says), and anything else is not for this path.
            let (v, end) = match simple_decimal(b, pos) {
                Some((true, exact, end)) => {
                    let x = match exact {
                        Some(x) => x,
                        None => text[pos..end].parse::<f64>().unwrap_or(0.0),
                    };
                    match values.as_mut() {
                        None => floats.push(x),
                        Some(vs) => vs.push(Value::Float64(x)),
                    }
                    pos = end + 1;
                    continue;
                }
                Some((false, _, end)) => (integer_value(&text[pos..end]), end),
                None => match plain_number(text, pos)? {
                    (Value::String(_), _) => return None,
                    found => found,
                },
            };
            if let (Value::Float64(x), None) = (&v, values.as_ref()) {
                // `-3.697314e28`, the Optotrak's missing marker, and other exponent forms.
                floats.push(*x);
                pos = end + 1;
                continue;
            }
            let vs = values.get_or_insert_with(|| {
                let mut vs = Vec::with_capacity(expected.max(floats.len() + 1));
                vs.extend(floats.drain(..).map(Value::Float64));
                vs
            });
            vs.push(v);
            pos = end + 1;
        }
        Some(Bottle(match values {
            Some(vs) => vs,
            None => floats.iter().map(|&x| Value::Float64(x)).collect(),
        }))
    }

    /// Parses untrusted text within `limits`: nesting deeper than `max_depth`, more than
    /// `max_values` values or more than `max_bytes` of memory is an error, checked as the
    /// Bottle is built (so refusing costs no more than the limit).
    pub fn from_text(text: &str, limits: &BottleLimits) -> Result<Bottle, DecodeError> {
        let mut parser = TextParser {
            budget: Budget::new(*limits),
            too_deep_as_text: false,
        };
        parser.list(text, 0)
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

/// Whether a byte is a token separator at top level (outside quotes and brackets).
fn is_separator(b: u8) -> bool {
    matches!(b, b' ' | b'\t' | b'\n' | b'\r' | b',')
}

/// The first position at or after `pos` that is not blank (or the end).
fn skip_blanks(b: &[u8], mut pos: usize) -> usize {
    while pos < b.len() && is_blank(b[pos]) {
        pos += 1;
    }
    pos
}

/// Whether a byte is whitespace that is skipped before a token begins.
fn is_blank(b: u8) -> bool {
    matches!(b, b' ' | b'\t' | b'\n' | b'\r')
}

/// Bytes that end the fast scan of a plain token: separators and everything that changes the
/// scanner's state (quotes, brackets, braces, backslash).
const SPECIAL: [bool; 256] = {
    let mut t = [false; 256];
    let specials = b" \t\n\r,\"(){}\\";
    let mut i = 0;
    while i < specials.len() {
        t[specials[i] as usize] = true;
        i += 1;
    }
    t
};

/// YARP's text scanner (`BottleImpl::fromString`), fed incrementally: quotes, `(…)`/`{…}`
/// nesting and backslash escapes across any number of chunks. A text carrier keeps reading
/// lines until [`TextBalance::is_balanced`]; feeding each line once keeps that linear.
#[derive(Clone, Debug, Default)]
pub struct TextBalance {
    quoted: bool,
    back: bool,
    begun: bool,
    nested: i64,
    nested_alt: i64,
}

impl TextBalance {
    /// Feeds bytes of the text (any split; all the scanner's special characters are ASCII).
    pub fn feed(&mut self, bytes: &[u8]) {
        for &ch in bytes {
            self.step(ch);
        }
    }

    fn step(&mut self, ch: u8) {
        if self.back {
            self.back = false;
            return;
        }
        if !self.begun && !is_blank(ch) {
            self.begun = true;
        }
        if !self.begun {
            return;
        }
        if ch == b'"' {
            self.quoted = !self.quoted;
        }
        if !self.quoted {
            match ch {
                b'(' => self.nested += 1,
                b')' => self.nested -= 1,
                b'{' => self.nested_alt += 1,
                b'}' => self.nested_alt -= 1,
                _ => {}
            }
        }
        if ch == b'\\' {
            self.back = true;
        } else if !self.quoted && is_separator(ch) && self.nested_alt == 0 && self.nested == 0 {
            self.begun = false;
        }
    }

    /// Whether quotes, parentheses and braces are all closed.
    pub fn is_balanced(&self) -> bool {
        self.nested == 0 && self.nested_alt == 0 && !self.quoted
    }
}

/// Whether `text` is a complete Bottle: quotes, parentheses and braces all closed.
///
/// A text carrier keeps reading lines (joined with LF) until this holds.
pub fn is_complete(text: &str) -> bool {
    let mut scanner = TextBalance::default();
    scanner.feed(text.as_bytes());
    scanner.is_balanced()
}

/// The next top-level token of `b` from `*pos`, as `(start, end)`, scanning as YARP's
/// `fromString` does from a fresh state (every token starts with quotes and brackets closed).
/// A token still open at the end of the text is dropped, as YARP drops it.
fn next_token(b: &[u8], pos: &mut usize) -> Option<(usize, usize)> {
    let n = b.len();
    let mut i = *pos;
    loop {
        while i < n && is_blank(b[i]) {
            i += 1;
        }
        if i >= n {
            *pos = n;
            return None;
        }
        let start = i;
        // Fast path: a plain token (a number, a word) ends at the first separator.
        while i < n && !SPECIAL[b[i] as usize] {
            i += 1;
        }
        if i >= n {
            *pos = n;
            return Some((start, n));
        }
        if is_separator(b[i]) {
            *pos = i + 1;
            if i > start {
                return Some((start, i));
            }
            i += 1; // a lone ',' separates nothing
            continue;
        }
        // Quotes, brackets or escapes: YARP's state machine from here.
        let (mut quoted, mut back, mut nested, mut nested_alt) = (false, false, 0i64, 0i64);
        while i < n {
            let ch = b[i];
            i += 1;
            if back {
                back = false;
                continue;
            }
            if ch == b'"' {
                quoted = !quoted;
            }
            if !quoted {
                match ch {
                    b'(' => nested += 1,
                    b')' => nested -= 1,
                    b'{' => nested_alt += 1,
                    b'}' => nested_alt -= 1,
                    _ => {}
                }
            }
            if ch == b'\\' {
                back = true;
            } else if !quoted && is_separator(ch) && nested == 0 && nested_alt == 0 {
                *pos = i;
                return Some((start, i - 1));
            }
        }
        *pos = n;
        // The space YARP appends ends the token only if nothing is open.
        return (!back && !quoted && nested == 0 && nested_alt == 0).then_some((start, n));
    }
}

/// What `smartAdd` makes of a token, before any value is built.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Class {
    /// An integer (`strtoll` base 0).
    Integer,
    /// A float (`strtod`, `inf`, `nan`, C hex floats).
    Float,
    /// `(…)`: a nested list.
    List,
    /// `[…]`: a vocab.
    Vocab,
    /// `{…}`: a blob.
    Blob,
    /// Anything else: a string (or `true`/`false`).
    Word,
}

/// Classifies one token as YARP's `smartAdd` does.
fn classify(tok: &str) -> Class {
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
        return if period_or_e {
            Class::Float
        } else {
            Class::Integer
        };
    }
    match first {
        b'(' => Class::List,
        b'[' => Class::Vocab,
        b'{' => Class::Blob,
        _ => Class::Word,
    }
}

/// Bytes a plain number is made of: digits, `.`, `e`, `E`, `+`, `-`.
const NUMERIC: [bool; 256] = {
    let mut t = [false; 256];
    let chars = b"0123456789.eE+-";
    let mut i = 0;
    while i < chars.len() {
        t[chars[i] as usize] = true;
        i += 1;
    }
    t
};

/// The value of a token at `start` made only of [`NUMERIC`] bytes and ended by a separator or
/// the end, with where it ends; `None` for any other token. It is [`classify`] specialised to
/// that alphabet (no hex, no words), in the same pass that finds the token's end: a number iff
/// at most one `.` and at most one sign in the leading run of `0`, `+`, `-`.
fn plain_number(text: &str, start: usize) -> Option<(Value, usize)> {
    let b = text.as_bytes();
    let first = b[start];
    if !NUMERIC[first as usize] || first == b'e' || first == b'E' {
        return None;
    }
    let mut i = start;
    let mut periods = 0u32;
    let mut signs = 0u32;
    let mut preamble = true;
    let mut float = false;
    while i < b.len() && NUMERIC[b[i] as usize] {
        let c = b[i];
        match c {
            b'.' => {
                periods += 1;
                float = true;
            }
            b'e' | b'E' => float = true,
            _ => {}
        }
        if preamble && matches!(c, b'0' | b'+' | b'-') {
            signs += u32::from(c != b'0');
        } else {
            preamble = false;
        }
        i += 1;
    }
    if i < b.len() && !is_separator(b[i]) {
        return None;
    }
    let tok = &text[start..i];
    let number = periods <= 1 && signs <= 1 && (first != b'.' || tok.len() > 1);
    let v = if !number {
        Value::String(tok.to_string())
    } else if float {
        Value::Float64(tok.parse::<f64>().unwrap_or(0.0))
    } else {
        integer_value(tok)
    };
    Some((v, i))
}

/// The spaces in `b`, eight bytes at a time (a plain count compiles to a slow SSE2 loop).
fn count_spaces(b: &[u8]) -> usize {
    const LOW7: u64 = 0x7f7f_7f7f_7f7f_7f7f;
    let mut chunks = b.chunks_exact(8);
    let mut n = 0;
    for c in &mut chunks {
        let x = u64::from_le_bytes(c.try_into().expect("8 bytes")) ^ 0x2020_2020_2020_2020;
        // The high bit of each byte of `x` that is zero (a space), exactly.
        n += (!(((x & LOW7) + LOW7) | x | LOW7)).count_ones() as usize;
    }
    n + chunks.remainder().iter().filter(|&&c| c == b' ').count()
}

/// A token at `start` of the shape `[-]digits[.digits]` ended by a separator or the end: always
/// a number for YARP (one `.`, one sign, a digit first), a float iff it has the `.`. Returns
/// (float?, the float's value when [`decimal_to_f64`] can give it, end); `None` for any other
/// shape. The digits are gathered in the scan that finds the end, so the token is read once.
#[inline]
fn simple_decimal(b: &[u8], start: usize) -> Option<(bool, Option<f64>, usize)> {
    let n = b.len();
    let mut i = start;
    let negative = b[i] == b'-';
    i += usize::from(negative);
    let int_start = i;
    // Leading zeros are not significant; at most 19 significant digits always fit a u64 (more
    // wrap, and are then not used).
    while i < n && b[i] == b'0' {
        i += 1;
    }
    let mut mantissa = 0u64;
    let mut digits = 0u32;
    while i < n && b[i].is_ascii_digit() {
        mantissa = mantissa
            .wrapping_mul(10)
            .wrapping_add(u64::from(b[i] - b'0'));
        digits += 1;
        i += 1;
    }
    if i == int_start {
        return None;
    }
    let mut float = false;
    let mut fraction = 0usize;
    if i < n && b[i] == b'.' {
        float = true;
        i += 1;
        let frac_start = i;
        if digits == 0 {
            while i < n && b[i] == b'0' {
                i += 1;
            }
        }
        while i < n && b[i].is_ascii_digit() {
            mantissa = mantissa
                .wrapping_mul(10)
                .wrapping_add(u64::from(b[i] - b'0'));
            digits += 1;
            i += 1;
        }
        fraction = i - frac_start;
    }
    if i < n && !is_separator(b[i]) {
        return None;
    }
    let exact = (float && digits <= 19)
        .then(|| decimal_to_f64(mantissa, fraction))
        .flatten()
        .map(|m| if negative { -m } else { m });
    Some((float, exact, i))
}

/// `m / 10^k` correctly rounded to the nearest double (ties to even), bit for bit what
/// `str::parse::<f64>` gives for the digits; `None` when `k > 27` (then the caller parses).
///
/// When `m` and `10^k` are both exact doubles (`m ≤ 2^53`, `k ≤ 22`) one division is correctly
/// rounded (Clinger's fast path). Otherwise `m / 10^k = (m / 5^k) · 2^-k` with `5^k < 2^63`:
/// the integer division of `m` shifted to the top of a `u128` by `5^k` leaves a quotient of at
/// least 64 bits, whose top 53 are the mantissa, the bits below them and the remainder tell the
/// rounding exactly, and the power of two is exact (the result is a normal double: `m < 2^64`,
/// `k ≤ 27`).
fn decimal_to_f64(m: u64, k: usize) -> Option<f64> {
    /// Powers of ten that are exact doubles.
    const POW10: [f64; 23] = [
        1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11, 1e12, 1e13, 1e14, 1e15, 1e16,
        1e17, 1e18, 1e19, 1e20, 1e21, 1e22,
    ];
    /// 5^0 … 5^27, all below 2^63.
    const POW5: [u64; 28] = {
        let mut t = [1u64; 28];
        let mut i = 1;
        while i < 28 {
            t[i] = t[i - 1] * 5;
            i += 1;
        }
        t
    };
    if m == 0 {
        return Some(0.0);
    }
    if m <= 1 << 53 && k < POW10.len() {
        return Some(m as f64 / POW10[k]);
    }
    let d = u128::from(*POW5.get(k)?);
    let lz = u128::from(m).leading_zeros();
    let n = u128::from(m) << lz; // top bit set: m · 2^lz
    let (q, r) = (n / d, n % d); // q ≥ 2^127 / 2^63
    let shift = 128 - q.leading_zeros() - 53;
    let mut mantissa = (q >> shift) as u64;
    let rest = q & ((1u128 << shift) - 1);
    let half = 1u128 << (shift - 1);
    if rest > half || (rest == half && (r != 0 || mantissa & 1 == 1)) {
        mantissa += 1; // 2^53 at most, still exact
    }
    // value = mantissa · 2^shift · 2^-lz · 2^-k, a normal double
    let e = shift as i32 - lz as i32 - k as i32;
    let scale = f64::from_bits(((1023 + e) as u64) << 52);
    Some(mantissa as f64 * scale)
}

/// The integer value YARP gives an integer token: int32 when it fits, else int64.
fn integer_value(tok: &str) -> Value {
    let v = strtoll_base0(tok);
    match i32::try_from(v) {
        Ok(v32) => Value::Int32(v32),
        Err(_) => Value::Int64(v),
    }
}

/// The text parser: one pass per list, values charged to a [`Budget`] as they are made.
struct TextParser {
    budget: Budget,
    /// `parse_text`'s leniency: a list past the depth limit becomes the string of its text.
    too_deep_as_text: bool,
}

impl TextParser {
    /// Parses the elements of one list (the top level is depth 0).
    fn list(&mut self, text: &str, depth: usize) -> Result<Bottle, DecodeError> {
        if depth >= self.budget.limits().max_depth {
            return Err(DecodeError::TooDeep);
        }
        let b = text.as_bytes();
        let mut out = Vec::new();
        let mut pos = 0;
        loop {
            pos = skip_blanks(b, pos);
            if pos >= b.len() {
                break;
            }
            // Numbers, the bulk of recorded streams, in one pass; anything else the long way.
            if let Some((v, end)) = plain_number(text, pos) {
                self.budget.charge(v.as_str().map_or(0, str::len))?;
                out.push(v);
                pos = end + 1;
                continue;
            }
            let Some((start, end)) = next_token(b, &mut pos) else {
                break;
            };
            let v = self.value(&text[start..end], depth)?;
            out.push(v);
        }
        Ok(Bottle(out))
    }

    /// Makes the value of one token inside a list at `depth`.
    fn value(&mut self, tok: &str, depth: usize) -> Result<Value, DecodeError> {
        if tok == "null" {
            self.budget.charge(0)?;
            return Ok(Value::Vocab(Vocab::new("null")));
        }
        Ok(match classify(tok) {
            Class::Integer => {
                self.budget.charge(0)?;
                integer_value(tok)
            }
            Class::Float => {
                self.budget.charge(0)?;
                Value::Float64(parse_float(tok))
            }
            Class::List => {
                self.budget.charge(0)?;
                if depth + 1 >= self.budget.limits().max_depth && self.too_deep_as_text {
                    self.budget.charge(tok.len())?;
                    return Ok(Value::String(tok.to_string()));
                }
                Value::List(self.list(strip_ends(tok), depth + 1)?)
            }
            Class::Vocab => {
                self.budget.charge(0)?;
                Value::Vocab(Vocab::new(strip_ends(tok)))
            }
            Class::Blob => {
                let bytes = blob_bytes(strip_ends(tok));
                self.budget.charge(bytes.len())?;
                Value::Blob(bytes)
            }
            Class::Word => {
                let s = unquote(tok);
                if !tok.starts_with('"') {
                    if s == "true" {
                        self.budget.charge(0)?;
                        return Ok(Value::Vocab(Vocab(b'1' as i32)));
                    }
                    if s == "false" {
                        self.budget.charge(0)?;
                        return Ok(Value::Vocab(Vocab(0)));
                    }
                }
                self.budget.charge(s.len())?;
                Value::String(s)
            }
        })
    }
}

/// The bytes of a blob's inner text: YARP parses it as a Bottle and keeps the low byte of each
/// element's `asInt32()`. Lists and blobs inside read as 0, so they are skipped, not parsed.
fn blob_bytes(text: &str) -> Vec<u8> {
    let b = text.as_bytes();
    let mut out = Vec::new();
    let mut pos = 0;
    while let Some((start, end)) = next_token(b, &mut pos) {
        let tok = &text[start..end];
        let code: i32 = if tok == "null" {
            Vocab::new("null").0
        } else {
            match classify(tok) {
                Class::Integer => strtoll_base0(tok) as i32,
                Class::Float => parse_float(tok) as i32,
                Class::List | Class::Blob => 0,
                Class::Vocab => Vocab::new(strip_ends(tok)).0,
                Class::Word => {
                    if !tok.starts_with('"') && unquote(tok) == "true" {
                        b'1' as i32
                    } else {
                        0
                    }
                }
            }
        };
        out.push(code as u8);
    }
    out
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
    let inner = if tok.starts_with('"') {
        // The first and the last character go (one character: both are the same one).
        let last = tok.char_indices().last().map(|(i, _)| i).unwrap_or(0);
        if last == 0 {
            ""
        } else {
            &tok[1..last]
        }
    } else {
        tok
    };
    if !inner.contains('\\') {
        return inner.to_string();
    }
    let mut out = Vec::with_capacity(inner.len());
    let mut back = false;
    for &ch in inner.as_bytes() {
        if ch == b'\\' {
            if back {
                out.push(b'\\');
                back = false;
            } else {
                back = true;
            }
            continue;
        }
        if back {
            out.push(match ch {
                b'n' => b'\n',
                b'r' => b'\r',
                b'0' => b'\0',
                c => c,
            });
        } else {
            out.push(ch);
        }
        back = false;
    }
    // Only ASCII backslashes were removed and ASCII letters replaced: still UTF-8.
    String::from_utf8(out).expect("escapes are ASCII")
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
        // Values seen in real `yarp read` output (proto/vectors/*.log).
        assert_eq!(format_float(3.14159), "3.14158999999999988262");
        assert_eq!(format_float(0.001), "0.00100000000000000002082");
        assert_eq!(format_float(0.5), "0.5");
        assert_eq!(format_float(-1.25), "-1.25");
        assert_eq!(format_float(1.0), "1.0");
        assert_eq!(format_float(0.1), "0.100000000000000005551");
        assert_eq!(format_float(1e22), "1e+22");
        assert_eq!(format_float(1e-5), "1.0000000000000000818e-05");
        assert_eq!(format_float(f64::INFINITY), "inf");
        assert_eq!(
            crate::floattext::format_g(1600000000.123456, 15),
            "1600000000.12346"
        );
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

    fn nested(k: usize) -> String {
        format!("{}{}", "(".repeat(k), ")".repeat(k))
    }

    fn depth_of(b: &Bottle) -> usize {
        b.iter()
            .filter_map(Value::as_list)
            .map(|l| 1 + depth_of(l))
            .max()
            .unwrap_or(0)
    }

    #[test]
    fn nesting_at_the_limit_parses_and_past_it_is_refused() {
        let limits = BottleLimits::default();
        let deepest = crate::bottle::MAX_DEPTH - 1;
        let b = Bottle::from_text(&nested(deepest), &limits).unwrap();
        assert_eq!(depth_of(&b), deepest);
        assert_eq!(
            Bottle::from_text(&nested(deepest + 1), &limits),
            Err(DecodeError::TooDeep)
        );
        // The attack of the issue: 6000 deep is refused, not recursed into.
        let attack = format!("query {}", nested(6000));
        assert_eq!(
            Bottle::from_text(&attack, &limits),
            Err(DecodeError::TooDeep)
        );
        // The lenient parser keeps what is too deep as text instead.
        let b = Bottle::parse_text(&attack);
        assert_eq!(depth_of(&b), deepest);
        let mut inner = &b;
        while let Some(l) = inner.get(inner.len() - 1).and_then(Value::as_list) {
            inner = l;
        }
        assert_eq!(
            inner.get(0).and_then(Value::as_str).map(str::len),
            Some(2 * (6000 - deepest))
        );
        // Braces nest too (a blob inside a list at the limit is fine: blobs are not recursed).
        let braces = format!("{}{{1 2}}{}", "(".repeat(deepest), ")".repeat(deepest));
        assert!(Bottle::from_text(&braces, &limits).is_ok());
    }

    #[test]
    fn values_and_memory_are_bounded_while_parsing() {
        let few = BottleLimits {
            max_values: 50,
            ..BottleLimits::default()
        };
        assert_eq!(
            Bottle::from_text(&"1 ".repeat(51), &few),
            Err(DecodeError::TooManyValues { limit: 50 })
        );
        assert_eq!(Bottle::from_text(&"1 ".repeat(50), &few).unwrap().len(), 50);
        // Empty lists are values too: `() () ()…` cannot slip through.
        assert!(Bottle::from_text(&"() ".repeat(51), &few).is_err());
        let small = BottleLimits {
            max_bytes: 500,
            ..BottleLimits::default()
        };
        let long = format!("\"{}\"", "x".repeat(500));
        assert_eq!(
            Bottle::from_text(&long, &small),
            Err(DecodeError::TooMuchMemory { limit: 500 })
        );
        // The default limits refuse the 10 MB amplification of the issue.
        let flood = "1 ".repeat(5 << 20);
        assert!(matches!(
            Bottle::from_text(&flood, &BottleLimits::default()),
            Err(DecodeError::TooManyValues { .. })
        ));
    }

    use proptest::prelude::{any, prop_oneof, Just, Strategy};

    /// A flat line's value, in the spellings writers use: YARP's `%.21g`, the shortest form,
    /// integers, and forms only a person types.
    fn number_token() -> impl Strategy<Value = String> {
        prop_oneof![
            any::<u64>().prop_map(|b| format_float(f64::from_bits(b))),
            any::<u64>().prop_map(|b| {
                let mut s = String::new();
                super::super::floattext::push_shortest(&mut s, f64::from_bits(b));
                s
            }),
            (-3000.0f64..3000.0).prop_map(|x| format!("{x:?}")),
            (-3000.0f64..3000.0).prop_map(format_float),
            any::<i64>().prop_map(|i| i.to_string()),
            "[-+]?[0-9]{0,21}(\\.[0-9]{0,21})?([eE][-+]?[0-9]{1,3})?",
            "[-+.0-9eE]{1,6}",
            Just("9007199254740993.0".to_string()),
            Just("-.".to_string()),
            Just("0x1f".to_string()),
            Just("inf".to_string()),
        ]
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(4000))]
        /// The fast path for flat lines of numbers gives what the generic parser gives, bit for
        /// bit, whenever it answers; and it answers for every line a writer of floats makes.
        #[test]
        fn flat_numbers_are_what_parse_text_gives(
            toks in proptest::collection::vec(number_token(), 0..70),
            seps in proptest::collection::vec(proptest::sample::select(vec![" ", " ", " ", "  ", "\t", ","]), 70),
        ) {
            let mut line = String::new();
            for (i, t) in toks.iter().enumerate() {
                if i > 0 {
                    line.push_str(seps[i]);
                }
                line.push_str(t);
            }
            let generic = Bottle::parse_text(&line);
            if let Some(fast) = Bottle::parse_flat_numbers(&line) {
                proptest::prop_assert_eq!(fast.to_bytes(), generic.to_bytes(), "{:?}", line);
            } else {
                // Refused only when the generic parser makes something other than numbers, or
                // for spellings no writer of numbers uses (hex, `inf`, a lone `,`).
                proptest::prop_assert!(
                    generic.iter().any(|v| !matches!(v, Value::Float64(_) | Value::Int32(_) | Value::Int64(_)))
                        || toks.iter().any(|t| t == "inf" || t.starts_with("0x") || t.contains("nan"))
                        || line.contains(','),
                    "{:?}", line
                );
            }
        }

        /// Lines as `DumpWriter::write_values` makes them, in both spellings, always take the
        /// fast path.
        #[test]
        fn written_float_lines_take_the_fast_path(xs in proptest::collection::vec(-1e6f64..1e6, 1..61), shortest in any::<bool>()) {
            let spell = if shortest { super::super::floattext::FloatText::Shortest } else { super::super::floattext::FloatText::Yarp };
            let mut line = String::new();
            for (i, &x) in xs.iter().enumerate() {
                if i > 0 {
                    line.push(' ');
                }
                spell.push(&mut line, x);
            }
            let fast = Bottle::parse_flat_numbers(&line).expect("a flat line of floats");
            proptest::prop_assert_eq!(fast.to_bytes(), Bottle::parse_text(&line).to_bytes());
            let back: Vec<u64> = fast.iter().map(|v| v.as_f64().unwrap().to_bits()).collect();
            let want: Vec<u64> = xs.iter().map(|x| x.to_bits()).collect();
            proptest::prop_assert_eq!(back, want, "{:?}", line);
        }

        /// The conversion of gathered digits is what `str::parse` gives, bit for bit (mantissas
        /// below and past 2^53 up to 19 digits, fraction digits past where it gives up).
        #[test]
        fn exact_decimals_match_the_standard_parser(
            m in prop_oneof![0u64..(1 << 54), any::<u64>().prop_map(|m| m % 10_000_000_000_000_000_000), (1u64 << 53)..(1 << 60)],
            frac in 0usize..30,
            neg in any::<bool>(),
        ) {
            let digits = m.to_string();
            let tok = if frac == 0 {
                format!("{digits}.")
            } else if frac >= digits.len() {
                format!("0.{}{digits}", "0".repeat(frac - digits.len()))
            } else {
                format!("{}.{}", &digits[..digits.len() - frac], &digits[digits.len() - frac..])
            };
            let tok = if neg { format!("-{tok}") } else { tok };
            let b = Bottle::parse_flat_numbers(&tok).expect("a number");
            proptest::prop_assert_eq!(
                b.get(0).and_then(Value::as_f64).map(f64::to_bits),
                Some(tok.parse::<f64>().unwrap().to_bits()),
                "{}", tok
            );
        }
    }

    proptest::proptest! {
        #[test]
        fn spaces_are_counted(b in proptest::collection::vec(proptest::sample::select(vec![b' ', b'a', 0xa0, b'\t', 0x20 | 0x80, 0]), 0..40)) {
            proptest::prop_assert_eq!(count_spaces(&b), b.iter().filter(|&&c| c == b' ').count());
        }
    }

    #[test]
    fn decimal_conversion_rounds_like_the_standard_parser_at_the_edges() {
        for tok in [
            "9007199254740992.0",
            "9007199254740993.0", // halfway: ties to even
            "9007199254740995.0",
            "9007199254740993.0000000001",
            "18014398509481985.0",
            "9999999999999999999.0",
            "0.0000000000000000000000000001",
            "1.7976931348623157",
            "162.10321344974724",
            "-786.78325570652476",
            "0.30000000000000004",
            "123456789012345678.9",
            "0.000000000000000000000000003",
        ] {
            let fast = Bottle::parse_flat_numbers(tok).unwrap();
            assert_eq!(
                fast.get(0).and_then(Value::as_f64).map(f64::to_bits),
                Some(tok.parse::<f64>().unwrap().to_bits()),
                "{tok}"
            );
        }
    }

    #[test]
    fn shortest_spellings() {
        let spell = |x: f64| {
            let mut s = String::new();
            super::super::floattext::push_shortest(&mut s, x);
            s
        };
        assert_eq!(spell(1.0), "1.0");
        assert_eq!(spell(-0.0), "-0.0");
        assert_eq!(spell(0.1), "0.1");
        assert_eq!(spell(162.10321344974724), "162.10321344974724");
        assert_eq!(spell(-3.697314e28), "-3.697314e28");
        assert_eq!(spell(1e-7), "1e-7");
        assert_eq!(spell(f64::INFINITY), "inf");
        assert_eq!(spell(f64::NEG_INFINITY), "-inf");
        assert_eq!(spell(f64::NAN), "nan");
        // Each reads back as a float, not an integer or a string.
        for x in [1.0, -0.0, 1e300, 1e-7, 123456789.0] {
            assert!(
                matches!(Bottle::parse_text(&spell(x)).get(0), Some(Value::Float64(y)) if y.to_bits() == x.to_bits())
            );
        }
    }

    #[test]
    fn flat_numbers_refuse_everything_else() {
        for line in [
            "1 a", "1 (2)", "\"1\"", "[ok]", "1.2.3", "--1", "inf", "0x10", "1 {2}", "true", "1;2",
        ] {
            assert_eq!(Bottle::parse_flat_numbers(line), None, "{line:?}");
        }
        assert_eq!(Bottle::parse_flat_numbers(""), Some(Bottle(vec![])));
        assert_eq!(
            Bottle::parse_flat_numbers(" 1 -2.5 3e2 0.0 ").unwrap(),
            Bottle::parse_text(" 1 -2.5 3e2 0.0 ")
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
