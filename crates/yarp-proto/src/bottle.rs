//! `Bottle`: YARP's universal message, and its binary wire form (`docs/yarp-protocol.md` §3.1–3.4).
//!
//! Every element carries a type tag; a list whose elements all share one primitive tag is written
//! "uniform": the list tag carries the element tag and the elements go untagged. Decoding accepts
//! both forms at any depth; encoding picks uniform exactly when YARP does, so our bytes match real
//! YARP byte for byte.

use std::fmt;

/// Wire tag of an int8 element.
pub const TAG_INT8: i32 = 32;
/// Wire tag of an int16 element.
pub const TAG_INT16: i32 = 64;
/// Wire tag of an int32 element.
pub const TAG_INT32: i32 = 1;
/// Wire tag of an int64 element.
pub const TAG_INT64: i32 = 17;
/// Wire tag of a vocab32 element.
pub const TAG_VOCAB: i32 = 9;
/// Wire tag of a float32 element.
pub const TAG_FLOAT32: i32 = 128;
/// Wire tag of a float64 element.
pub const TAG_FLOAT64: i32 = 10;
/// Wire tag of a string element.
pub const TAG_STRING: i32 = 4;
/// Wire tag of a blob element.
pub const TAG_BLOB: i32 = 12;
/// Group bit: a list.
pub const TAG_LIST: i32 = 256;
/// Group bit: a dictionary (always together with [`TAG_LIST`]).
pub const TAG_DICT: i32 = 512;

/// Deepest nesting of lists accepted when decoding; deeper input is refused, not recursed into.
pub const MAX_DEPTH: usize = 64;

/// Default most values one decoded Bottle may hold, nested ones included (2^20: a 32 MiB tree).
pub const DEFAULT_MAX_VALUES: usize = 1 << 20;

/// Default most memory one decoded Bottle may take, in bytes: values at
/// [`VALUE_COST`] each plus their strings and blobs (twice the largest message).
pub const DEFAULT_MAX_BYTES: usize = 64 << 20;

/// What one value costs in memory before its string or blob bytes.
pub const VALUE_COST: usize = std::mem::size_of::<Value>();

/// Bounds on what decoding one Bottle may cost, binary or text, checked while it is built: a
/// message that would pass them is refused having cost no more than the limit.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BottleLimits {
    /// Deepest nesting of lists (the top level is depth 0).
    pub max_depth: usize,
    /// Most values in the whole tree.
    pub max_values: usize,
    /// Most memory in bytes: [`VALUE_COST`] per value plus string and blob bytes.
    pub max_bytes: usize,
}

impl BottleLimits {
    /// No bound on values or memory (text this program wrote); nesting still bounded.
    pub const UNBOUNDED: BottleLimits = BottleLimits {
        max_depth: MAX_DEPTH,
        max_values: usize::MAX,
        max_bytes: usize::MAX,
    };
}

impl Default for BottleLimits {
    fn default() -> Self {
        BottleLimits {
            max_depth: MAX_DEPTH,
            max_values: DEFAULT_MAX_VALUES,
            max_bytes: DEFAULT_MAX_BYTES,
        }
    }
}

/// What a decoder has spent of its [`BottleLimits`].
#[derive(Clone, Debug)]
pub(crate) struct Budget {
    limits: BottleLimits,
    values: usize,
    bytes: usize,
}

impl Budget {
    pub(crate) fn new(limits: BottleLimits) -> Budget {
        Budget {
            limits,
            values: 0,
            bytes: 0,
        }
    }

    pub(crate) fn limits(&self) -> &BottleLimits {
        &self.limits
    }

    /// Values still allowed (for sizing a list before its elements are read).
    fn values_left(&self) -> usize {
        self.limits.max_values.saturating_sub(self.values)
    }

    /// Accounts for one value holding `heap` bytes of string or blob.
    pub(crate) fn charge(&mut self, heap: usize) -> Result<(), DecodeError> {
        self.values += 1;
        if self.values > self.limits.max_values {
            return Err(DecodeError::TooManyValues {
                limit: self.limits.max_values,
            });
        }
        self.bytes = self.bytes.saturating_add(VALUE_COST).saturating_add(heap);
        if self.bytes > self.limits.max_bytes {
            return Err(DecodeError::TooMuchMemory {
                limit: self.limits.max_bytes,
            });
        }
        Ok(())
    }
}

/// A vocab32: up to four ASCII characters packed into an int32 (`[ok]`, `[add]`, `[rgb]`).
#[derive(Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Vocab(pub i32);

impl Vocab {
    /// Packs the first four bytes as YARP's `Vocab32::encode` does (extra ones are dropped):
    /// `a + (b << 8) + (c << 16) + (d << 24)` of C `char`s, which are signed where YARP runs, so
    /// a byte over 127 counts negative (`[é]` is -22333, as real YARP reads it:
    /// `proto/vectors/text-parse.json`). ASCII words pack the same either way.
    pub fn new(s: &str) -> Vocab {
        let code = s.bytes().take(4).enumerate().fold(0i32, |code, (i, c)| {
            code.wrapping_add(i32::from(c as i8) << (8 * i))
        });
        Vocab(code)
    }

    /// The characters of the vocab, skipping zero bytes as YARP's `Vocab32::decode` does.
    pub fn as_string(&self) -> String {
        self.0
            .to_le_bytes()
            .iter()
            .filter(|&&c| c != 0)
            .map(|&c| c as char)
            .collect()
    }

    /// Whether this vocab is the given word.
    pub fn is(&self, s: &str) -> bool {
        *self == Vocab::new(s)
    }
}

impl fmt::Debug for Vocab {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "[{}]", self.as_string())
    }
}

/// One element of a Bottle.
#[derive(Clone, Debug, PartialEq)]
pub enum Value {
    /// 8-bit signed integer (tag 32).
    Int8(i8),
    /// 16-bit signed integer (tag 64).
    Int16(i16),
    /// 32-bit signed integer (tag 1); what text integers become when they fit.
    Int32(i32),
    /// 64-bit signed integer (tag 17).
    Int64(i64),
    /// Packed four-character word (tag 9).
    Vocab(Vocab),
    /// IEEE single precision (tag 128).
    Float32(f32),
    /// IEEE double precision (tag 10); what text decimals become.
    Float64(f64),
    /// Length-prefixed string, no NUL (tag 4).
    String(String),
    /// Length-prefixed raw bytes (tag 12).
    Blob(Vec<u8>),
    /// Nested list (tag 256, plus the element tag when uniform).
    List(Bottle),
    /// Dictionary (tag 768): a Bottle of `(key value…)` groups.
    Dict(Bottle),
}

impl Value {
    /// The element's primitive wire tag, or `None` for lists and dicts.
    pub fn primitive_tag(&self) -> Option<i32> {
        Some(match self {
            Value::Int8(_) => TAG_INT8,
            Value::Int16(_) => TAG_INT16,
            Value::Int32(_) => TAG_INT32,
            Value::Int64(_) => TAG_INT64,
            Value::Vocab(_) => TAG_VOCAB,
            Value::Float32(_) => TAG_FLOAT32,
            Value::Float64(_) => TAG_FLOAT64,
            Value::String(_) => TAG_STRING,
            Value::Blob(_) => TAG_BLOB,
            Value::List(_) | Value::Dict(_) => return None,
        })
    }

    /// The value as an integer, if it is one of the integer kinds (vocabs excluded).
    pub fn as_i64(&self) -> Option<i64> {
        match *self {
            Value::Int8(v) => Some(v.into()),
            Value::Int16(v) => Some(v.into()),
            Value::Int32(v) => Some(v.into()),
            Value::Int64(v) => Some(v),
            _ => None,
        }
    }

    /// The value as YARP's `asInt32()` reads any element: integers wrap, floats truncate,
    /// vocabs give their code, everything else is 0.
    pub fn as_i32_like_yarp(&self) -> i32 {
        match *self {
            Value::Float64(f) => f as i32,
            Value::Float32(f) => f as i32,
            Value::Vocab(x) => x.0,
            _ => self.as_i64().map(|x| x as i32).unwrap_or(0),
        }
    }

    /// The value as a float, converting any numeric kind (as YARP's `asFloat64`).
    pub fn as_f64(&self) -> Option<f64> {
        match *self {
            Value::Float32(v) => Some(v.into()),
            Value::Float64(v) => Some(v),
            _ => self.as_i64().map(|v| v as f64),
        }
    }

    /// The string, if this is a string element.
    pub fn as_str(&self) -> Option<&str> {
        match self {
            Value::String(s) => Some(s),
            _ => None,
        }
    }

    /// The vocab, if this is a vocab element.
    pub fn as_vocab(&self) -> Option<Vocab> {
        match self {
            Value::Vocab(v) => Some(*v),
            _ => None,
        }
    }

    /// The nested list, if this is a list (or dict) element.
    pub fn as_list(&self) -> Option<&Bottle> {
        match self {
            Value::List(b) | Value::Dict(b) => Some(b),
            _ => None,
        }
    }
}

impl From<i32> for Value {
    fn from(v: i32) -> Self {
        Value::Int32(v)
    }
}
impl From<i64> for Value {
    fn from(v: i64) -> Self {
        Value::Int64(v)
    }
}
impl From<f64> for Value {
    fn from(v: f64) -> Self {
        Value::Float64(v)
    }
}
impl From<&str> for Value {
    fn from(v: &str) -> Self {
        Value::String(v.to_string())
    }
}
impl From<String> for Value {
    fn from(v: String) -> Self {
        Value::String(v)
    }
}
impl From<Vocab> for Value {
    fn from(v: Vocab) -> Self {
        Value::Vocab(v)
    }
}
impl From<Bottle> for Value {
    fn from(v: Bottle) -> Self {
        Value::List(v)
    }
}

/// A YARP Bottle: an ordered list of typed values.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct Bottle(pub Vec<Value>);

/// Why bytes could not be decoded as a Bottle.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// The input ended before the value did; more bytes may complete it.
    #[error("truncated: needed {need} more bytes at offset {at}")]
    Truncated {
        /// Offset where the missing bytes start.
        at: usize,
        /// How many bytes were missing.
        need: usize,
    },
    /// A type tag that YARP does not define.
    #[error("unknown type tag {tag:#x} at offset {at}")]
    BadTag {
        /// Offset of the tag.
        at: usize,
        /// The tag value read.
        tag: i32,
    },
    /// A negative element count or byte length.
    #[error("negative length {len} at offset {at}")]
    NegativeLength {
        /// Offset of the length field.
        at: usize,
        /// The value read.
        len: i32,
    },
    /// Lists nested deeper than the limit ([`MAX_DEPTH`] by default).
    #[error("lists nested deeper than the limit ({MAX_DEPTH} by default)")]
    TooDeep,
    /// More values than [`BottleLimits::max_values`].
    #[error("more than {limit} values in one Bottle")]
    TooManyValues {
        /// The limit.
        limit: usize,
    },
    /// More memory than [`BottleLimits::max_bytes`].
    #[error("decoding would take more than {limit} bytes of memory")]
    TooMuchMemory {
        /// The limit in bytes.
        limit: usize,
    },
    /// A string element that is not UTF-8.
    #[error("string at offset {at} is not valid UTF-8")]
    NotUtf8 {
        /// Offset of the string bytes.
        at: usize,
    },
    /// Bytes left over after a complete Bottle where none were expected.
    #[error("{extra} unexpected bytes after the Bottle ended at offset {at}")]
    TrailingBytes {
        /// Where the Bottle ended.
        at: usize,
        /// How many bytes followed.
        extra: usize,
    },
}

impl DecodeError {
    /// Whether more input could complete the value (as opposed to the input being wrong).
    pub fn is_truncated(&self) -> bool {
        matches!(self, DecodeError::Truncated { .. })
    }
}

/// A bounds-checked little-endian reader over a byte slice.
pub(crate) struct Cursor<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl<'a> Cursor<'a> {
    pub(crate) fn new(buf: &'a [u8]) -> Self {
        Cursor { buf, pos: 0 }
    }
    pub(crate) fn pos(&self) -> usize {
        self.pos
    }
    pub(crate) fn remaining(&self) -> usize {
        self.buf.len() - self.pos
    }
    pub(crate) fn take(&mut self, n: usize) -> Result<&'a [u8], DecodeError> {
        if self.remaining() < n {
            return Err(DecodeError::Truncated {
                at: self.pos,
                need: n - self.remaining(),
            });
        }
        let s = &self.buf[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }
    fn array<const N: usize>(&mut self) -> Result<[u8; N], DecodeError> {
        let mut a = [0u8; N];
        a.copy_from_slice(self.take(N)?);
        Ok(a)
    }
    pub(crate) fn i32(&mut self) -> Result<i32, DecodeError> {
        Ok(i32::from_le_bytes(self.array()?))
    }
    fn len(&mut self) -> Result<usize, DecodeError> {
        let at = self.pos;
        let len = self.i32()?;
        usize::try_from(len).map_err(|_| DecodeError::NegativeLength { at, len })
    }
}

impl Bottle {
    /// An empty Bottle.
    pub fn new() -> Self {
        Bottle(Vec::new())
    }

    /// Appends a value and returns the Bottle, for building messages in one expression.
    pub fn with(mut self, v: impl Into<Value>) -> Self {
        self.0.push(v.into());
        self
    }

    /// Appends a value.
    pub fn push(&mut self, v: impl Into<Value>) {
        self.0.push(v.into());
    }

    /// Number of elements.
    pub fn len(&self) -> usize {
        self.0.len()
    }

    /// Whether the Bottle has no elements.
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// The element at `i`, if any.
    pub fn get(&self, i: usize) -> Option<&Value> {
        self.0.get(i)
    }

    /// The elements.
    pub fn iter(&self) -> std::slice::Iter<'_, Value> {
        self.0.iter()
    }

    /// The tag YARP gives this Bottle as a list: 256, plus the shared primitive tag when every
    /// element has the same one.
    pub fn list_tag(&self) -> i32 {
        TAG_LIST + self.uniform_tag().unwrap_or(0)
    }

    fn uniform_tag(&self) -> Option<i32> {
        let first = self.0.first()?.primitive_tag()?;
        self.0
            .iter()
            .all(|v| v.primitive_tag() == Some(first))
            .then_some(first)
    }

    /// The binary wire form (tag, count, elements).
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(self.encoded_len());
        self.encode(&mut out);
        out
    }

    /// Appends the binary wire form to `out`.
    pub fn encode(&self, out: &mut Vec<u8>) {
        let uniform = self.uniform_tag();
        out.extend_from_slice(&(TAG_LIST + uniform.unwrap_or(0)).to_le_bytes());
        out.extend_from_slice(&(self.0.len() as i32).to_le_bytes());
        for v in &self.0 {
            encode_value(v, uniform.is_none(), out);
        }
    }

    /// Length in bytes of the binary wire form.
    pub fn encoded_len(&self) -> usize {
        let tagged = self.uniform_tag().is_none();
        8 + self.0.iter().map(|v| value_len(v, tagged)).sum::<usize>()
    }

    /// Decodes exactly one Bottle filling all of `bytes`, within the default [`BottleLimits`].
    pub fn decode(bytes: &[u8]) -> Result<Bottle, DecodeError> {
        Bottle::decode_with(bytes, &BottleLimits::default())
    }

    /// Decodes exactly one Bottle filling all of `bytes`, within `limits`.
    pub fn decode_with(bytes: &[u8], limits: &BottleLimits) -> Result<Bottle, DecodeError> {
        let (b, used) = Bottle::decode_prefix_with(bytes, limits)?;
        if used != bytes.len() {
            return Err(DecodeError::TrailingBytes {
                at: used,
                extra: bytes.len() - used,
            });
        }
        Ok(b)
    }

    /// Decodes one Bottle from the start of `bytes`, returning it and the bytes it used.
    ///
    /// A [`DecodeError::Truncated`] means the bytes so far are a valid beginning; this is how a
    /// streaming reader (an RPC reply) knows to read more.
    pub fn decode_prefix(bytes: &[u8]) -> Result<(Bottle, usize), DecodeError> {
        Bottle::decode_prefix_with(bytes, &BottleLimits::default())
    }

    /// [`Bottle::decode_prefix`] within `limits`.
    pub fn decode_prefix_with(
        bytes: &[u8],
        limits: &BottleLimits,
    ) -> Result<(Bottle, usize), DecodeError> {
        let mut c = Cursor::new(bytes);
        let mut budget = Budget::new(*limits);
        let b = decode_bottle(&mut c, 0, &mut budget)?;
        Ok((b, c.pos()))
    }
}

impl FromIterator<Value> for Bottle {
    fn from_iter<I: IntoIterator<Item = Value>>(iter: I) -> Self {
        Bottle(iter.into_iter().collect())
    }
}

/// Finds where a binary Bottle ends as its bytes arrive, without building it. A reply says its
/// own length only as it goes, so a reader that re-decoded from the start after every read
/// would do quadratic work on a large reply; this scanner keeps its place (open lists and how
/// many elements each still has), looks at each byte once, and the Bottle is decoded once,
/// when its extent is known. It checks what it passes (tags, lengths, nesting) like
/// [`Bottle::decode`], but not UTF-8 or the value limits, which the decode then applies.
#[derive(Clone, Debug, Default)]
pub struct BottleExtent {
    /// Bytes of the stream accounted for so far.
    pos: usize,
    /// Open lists, innermost last: elements left and their shared tag (0: each is tagged).
    open: Vec<(u64, i32)>,
    started: bool,
    /// After a `None`: how many more bytes the element it stopped at needs at least.
    need: usize,
}

impl BottleExtent {
    /// How many more bytes the last [`BottleExtent::scan`] that gave `None` needs at least: the
    /// rest of the element it stopped in (a string's whole body once its length is there), so
    /// a reader can ask the socket for that much at once rather than a byte at a time.
    pub fn need(&self) -> usize {
        self.need.max(1)
    }

    /// Scans `buf`, the stream from the Bottle's first byte (bytes already accounted for are
    /// not looked at again): its length once complete, `None` while more bytes are needed
    /// (at least [`BottleExtent::need`]).
    pub fn scan(&mut self, buf: &[u8]) -> Result<Option<usize>, DecodeError> {
        match self.scan_to(buf)? {
            Ok(len) => Ok(Some(len)),
            Err(end) => {
                self.need = end.saturating_sub(buf.len());
                Ok(None)
            }
        }
    }

    /// As [`BottleExtent::scan`]; `Err(end)`: the stream must reach `end` bytes to go on.
    fn scan_to(&mut self, buf: &[u8]) -> Result<Result<usize, usize>, DecodeError> {
        let i32_at = |at: usize| -> Option<i32> {
            buf.get(at..at + 4)
                .map(|b| i32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        };
        if !self.started {
            let (Some(tag), Some(count)) = (i32_at(0), i32_at(4)) else {
                return Ok(Err(8));
            };
            if tag & (TAG_LIST | TAG_DICT) == 0 {
                return Err(DecodeError::BadTag { at: 0, tag });
            }
            let count = u64::try_from(count)
                .map_err(|_| DecodeError::NegativeLength { at: 4, len: count })?;
            self.open.push((count, tag & 0xFF));
            self.pos = 8;
            self.started = true;
        }
        loop {
            let Some(&(left, sub)) = self.open.last() else {
                return Ok(Ok(self.pos));
            };
            if left == 0 {
                self.open.pop();
                continue;
            }
            let at = self.pos;
            let (tag, head) = if sub != 0 {
                (sub, 0)
            } else {
                match i32_at(at) {
                    Some(t) => (t, 4),
                    None => return Ok(Err(at + 4)),
                }
            };
            let body = at + head;
            let len_at = |at: usize| -> Result<Option<u64>, DecodeError> {
                match i32_at(at) {
                    None => Ok(None),
                    Some(n) => u64::try_from(n)
                        .map(Some)
                        .map_err(|_| DecodeError::NegativeLength { at, len: n }),
                }
            };
            // What this element needs: its total length, or a list to open.
            let (size, opens): (u64, Option<(u64, i32)>) = if tag & TAG_DICT != 0 {
                let (Some(inner), Some(count)) = (i32_at(body), i32_at(body + 4)) else {
                    return Ok(Err(body + 8));
                };
                if inner & (TAG_LIST | TAG_DICT) == 0 {
                    return Err(DecodeError::BadTag {
                        at: body,
                        tag: inner,
                    });
                }
                let count = u64::try_from(count).map_err(|_| DecodeError::NegativeLength {
                    at: body + 4,
                    len: count,
                })?;
                (head as u64 + 8, Some((count, inner & 0xFF)))
            } else if tag & TAG_LIST != 0 {
                if tag & !(TAG_LIST | 0xFF) != 0 {
                    return Err(DecodeError::BadTag { at, tag });
                }
                let Some(count) = len_at(body)? else {
                    return Ok(Err(body + 4));
                };
                (head as u64 + 4, Some((count, tag & 0xFF)))
            } else {
                let n = match tag {
                    TAG_INT8 => 1,
                    TAG_INT16 => 2,
                    TAG_INT32 | TAG_VOCAB | TAG_FLOAT32 => 4,
                    TAG_INT64 | TAG_FLOAT64 => 8,
                    TAG_STRING | TAG_BLOB => match len_at(body)? {
                        Some(n) => 4 + n,
                        None => return Ok(Err(body + 4)),
                    },
                    _ => return Err(DecodeError::BadTag { at, tag }),
                };
                (head as u64 + n, None)
            };
            if (buf.len() as u64) < at as u64 + size {
                // A length field may claim more than memory holds: the need saturates.
                return Ok(Err(usize::try_from(at as u64 + size).unwrap_or(usize::MAX)));
            }
            self.pos = at + size as usize;
            if let Some(top) = self.open.last_mut() {
                top.0 -= 1;
            }
            if let Some(list) = opens {
                if self.open.len() >= MAX_DEPTH {
                    return Err(DecodeError::TooDeep);
                }
                self.open.push(list);
            }
        }
    }
}

fn encode_value(v: &Value, tagged: bool, out: &mut Vec<u8>) {
    if tagged {
        let tag = match v {
            Value::List(b) => b.list_tag(),
            Value::Dict(_) => TAG_LIST | TAG_DICT,
            other => other.primitive_tag().unwrap_or(0),
        };
        out.extend_from_slice(&tag.to_le_bytes());
    }
    match v {
        Value::Int8(x) => out.extend_from_slice(&x.to_le_bytes()),
        Value::Int16(x) => out.extend_from_slice(&x.to_le_bytes()),
        Value::Int32(x) => out.extend_from_slice(&x.to_le_bytes()),
        Value::Int64(x) => out.extend_from_slice(&x.to_le_bytes()),
        Value::Vocab(x) => out.extend_from_slice(&x.0.to_le_bytes()),
        Value::Float32(x) => out.extend_from_slice(&x.to_le_bytes()),
        Value::Float64(x) => out.extend_from_slice(&x.to_le_bytes()),
        Value::String(s) => {
            out.extend_from_slice(&(s.len() as i32).to_le_bytes());
            out.extend_from_slice(s.as_bytes());
        }
        Value::Blob(b) => {
            out.extend_from_slice(&(b.len() as i32).to_le_bytes());
            out.extend_from_slice(b);
        }
        Value::List(b) => {
            // The element tag already said "list of <tag>"; what follows is count and elements.
            let uniform = b.uniform_tag();
            out.extend_from_slice(&(b.0.len() as i32).to_le_bytes());
            for e in &b.0 {
                encode_value(e, uniform.is_none(), out);
            }
        }
        Value::Dict(b) => b.encode(out),
    }
}

fn value_len(v: &Value, tagged: bool) -> usize {
    let tag = if tagged { 4 } else { 0 };
    tag + match v {
        Value::Int8(_) => 1,
        Value::Int16(_) => 2,
        Value::Int32(_) | Value::Vocab(_) | Value::Float32(_) => 4,
        Value::Int64(_) | Value::Float64(_) => 8,
        Value::String(s) => 4 + s.len(),
        Value::Blob(b) => 4 + b.len(),
        Value::List(b) => b.encoded_len() - 4,
        Value::Dict(b) => b.encoded_len(),
    }
}

fn decode_bottle(
    c: &mut Cursor<'_>,
    depth: usize,
    budget: &mut Budget,
) -> Result<Bottle, DecodeError> {
    let at = c.pos();
    let tag = c.i32()?;
    // YARP reads the specialisation of a top-level Bottle as `tag & 0xFF` without checking the
    // list bit; we do the same, but refuse tags that are not a list at all (garbage, not data).
    if tag & (TAG_LIST | TAG_DICT) == 0 {
        return Err(DecodeError::BadTag { at, tag });
    }
    decode_list_body(c, tag & 0xFF, depth, budget)
}

/// The fewest wire bytes one element of a list with element tag `sub` takes (0: tagged).
fn min_element_len(sub: i32) -> usize {
    match sub {
        TAG_INT8 => 1,
        TAG_INT16 => 2,
        TAG_INT64 | TAG_FLOAT64 => 8,
        0 => 8, // a tag and at least a 4-byte body (or an empty list's count)
        _ => 4,
    }
}

fn decode_list_body(
    c: &mut Cursor<'_>,
    sub: i32,
    depth: usize,
    budget: &mut Budget,
) -> Result<Bottle, DecodeError> {
    if depth >= budget.limits().max_depth {
        return Err(DecodeError::TooDeep);
    }
    let count = c.len()?;
    // Never trust the count for allocation: it is bounded by the bytes left (at the least
    // element size) and by the values the budget still allows.
    let fit = c.remaining() / min_element_len(sub & !TAG_LIST);
    let mut items = Vec::with_capacity(count.min(fit).min(budget.values_left()).min(1 << 16));
    for _ in 0..count {
        let v = if sub != 0 {
            decode_untagged(c, sub, depth, budget)?
        } else {
            let at = c.pos();
            let tag = c.i32()?;
            decode_tagged(c, tag, at, depth, budget)?
        };
        items.push(v);
    }
    Ok(Bottle(items))
}

fn decode_tagged(
    c: &mut Cursor<'_>,
    tag: i32,
    at: usize,
    depth: usize,
    budget: &mut Budget,
) -> Result<Value, DecodeError> {
    if tag & TAG_DICT != 0 {
        budget.charge(0)?;
        return Ok(Value::Dict(decode_bottle(c, depth + 1, budget)?));
    }
    if tag & TAG_LIST != 0 {
        if tag & !(TAG_LIST | 0xFF) != 0 {
            return Err(DecodeError::BadTag { at, tag });
        }
        budget.charge(0)?;
        return Ok(Value::List(decode_list_body(
            c,
            tag & 0xFF,
            depth + 1,
            budget,
        )?));
    }
    let v = decode_primitive(c, tag, at)?;
    let heap = match &v {
        Value::String(s) => s.len(),
        Value::Blob(b) => b.len(),
        _ => 0,
    };
    budget.charge(heap)?;
    Ok(v)
}

fn decode_untagged(
    c: &mut Cursor<'_>,
    tag: i32,
    depth: usize,
    budget: &mut Budget,
) -> Result<Value, DecodeError> {
    let at = c.pos();
    decode_tagged(c, tag, at, depth, budget)
}

fn decode_primitive(c: &mut Cursor<'_>, tag: i32, at: usize) -> Result<Value, DecodeError> {
    Ok(match tag {
        TAG_INT8 => Value::Int8(i8::from_le_bytes(c.array()?)),
        TAG_INT16 => Value::Int16(i16::from_le_bytes(c.array()?)),
        TAG_INT32 => Value::Int32(i32::from_le_bytes(c.array()?)),
        TAG_INT64 => Value::Int64(i64::from_le_bytes(c.array()?)),
        TAG_VOCAB => Value::Vocab(Vocab(i32::from_le_bytes(c.array()?))),
        TAG_FLOAT32 => Value::Float32(f32::from_le_bytes(c.array()?)),
        TAG_FLOAT64 => Value::Float64(f64::from_le_bytes(c.array()?)),
        TAG_STRING => {
            let n = c.len()?;
            let start = c.pos();
            let bytes = c.take(n)?;
            let s = std::str::from_utf8(bytes).map_err(|_| DecodeError::NotUtf8 { at: start })?;
            Value::String(s.to_string())
        }
        TAG_BLOB => {
            let n = c.len()?;
            Value::Blob(c.take(n)?.to_vec())
        }
        _ => return Err(DecodeError::BadTag { at, tag }),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hex(s: &str) -> Vec<u8> {
        s.split_whitespace()
            .map(|h| u8::from_str_radix(h, 16).unwrap())
            .collect()
    }

    #[test]
    fn protocol_note_examples() {
        let b = Bottle::new().with(1).with(2).with(3);
        assert_eq!(
            b.to_bytes(),
            hex("01 01 00 00 03 00 00 00 01 00 00 00 02 00 00 00 03 00 00 00")
        );
        let b = Bottle::new().with(1).with("hello").with(2.5);
        assert_eq!(
            b.to_bytes(),
            hex("00 01 00 00 03 00 00 00 01 00 00 00 01 00 00 00 04 00 00 00 05 00 00 00 68 65 6C 6C 6F 0A 00 00 00 00 00 00 00 00 00 04 40")
        );
        let b = Bottle::new().with(Bottle::new().with(1).with(2)).with("x");
        assert_eq!(
            b.to_bytes(),
            hex("00 01 00 00 02 00 00 00 01 01 00 00 02 00 00 00 01 00 00 00 02 00 00 00 04 00 00 00 01 00 00 00 78")
        );
        let b = Bottle::new().with(Vocab::new("ok"));
        assert_eq!(b.to_bytes(), hex("09 01 00 00 01 00 00 00 6F 6B 00 00"));
        assert_eq!(Bottle::new().to_bytes(), hex("00 01 00 00 00 00 00 00"));
    }

    #[test]
    fn vocabs_pack_bytes_as_signed_chars() {
        // What real YARP 3.5 made of `[é]`, `[ok]` and `[abcde]` (proto/vectors/text-parse.json).
        assert_eq!(Vocab::new("é").0, -22333);
        assert_eq!(Vocab::new("ok").0, 27503);
        assert_eq!(Vocab::new("abcde").0, 1684234849);
    }

    #[test]
    fn upstream_word_counts() {
        // tests/libYARP_os/BottleTest.cpp "testing standard compliance"
        let b = Bottle::new()
            .with(Vocab::new("go"))
            .with(Bottle::new().with(10).with(20).with(30).with(40));
        assert_eq!(b.to_bytes().len(), 10 * 4);
        let b = Bottle::new().with(10).with(20).with(30).with(40);
        assert_eq!(b.to_bytes().len(), 6 * 4);
    }

    #[test]
    fn small_ints_pack_tightly_in_uniform_lists() {
        let b = Bottle(vec![Value::Int8(-1), Value::Int8(2)]);
        assert_eq!(b.to_bytes(), hex("20 01 00 00 02 00 00 00 FF 02"));
        let b = Bottle(vec![Value::Int16(-2), Value::Int16(300)]);
        assert_eq!(b.to_bytes(), hex("40 01 00 00 02 00 00 00 FE FF 2C 01"));
        assert_eq!(Bottle::decode(&b.to_bytes()).unwrap(), b);
    }

    #[test]
    fn dict_round_trip() {
        let d = Bottle::new()
            .with(Bottle::new().with("a").with(1))
            .with(Bottle::new().with("b").with(2.5));
        let b = Bottle::new().with(Value::Dict(d)).with(7);
        let bytes = b.to_bytes();
        assert_eq!(&bytes[8..12], &768i32.to_le_bytes());
        assert_eq!(Bottle::decode(&bytes).unwrap(), b);
        assert_eq!(b.encoded_len(), bytes.len());
    }

    #[test]
    fn count_larger_than_input_is_truncation_not_allocation() {
        let bytes = hex("01 01 00 00 FF FF FF 7F 01 00 00 00");
        let e = Bottle::decode(&bytes).unwrap_err();
        assert!(e.is_truncated(), "{e}");
    }

    #[test]
    fn bad_input_is_refused() {
        assert!(matches!(
            Bottle::decode(&hex("00 01 00 00 01 00 00 00 07 00 00 00")),
            Err(DecodeError::BadTag { at: 8, tag: 7 })
        ));
        assert!(matches!(
            Bottle::decode(&hex("00 01 00 00 FF FF FF FF")),
            Err(DecodeError::NegativeLength { .. })
        ));
        assert!(matches!(
            Bottle::decode(&hex("00 01 00 00 00 00 00 00 00")),
            Err(DecodeError::TrailingBytes { at: 8, extra: 1 })
        ));
        let mut deep = Vec::new();
        deep.extend_from_slice(&256i32.to_le_bytes());
        for _ in 0..100 {
            deep.extend_from_slice(&1i32.to_le_bytes());
            deep.extend_from_slice(&256i32.to_le_bytes());
        }
        assert_eq!(Bottle::decode(&deep), Err(DecodeError::TooDeep));
    }

    #[test]
    fn extent_says_how_much_it_lacks_and_never_overshoots() {
        let b = Bottle::new()
            .with(1)
            .with("x".repeat(1000))
            .with(Bottle::new().with(2.5).with(Value::Blob(vec![9; 300])))
            .with(Bottle::new());
        let bytes = b.to_bytes();
        // Reading exactly what it asks for each time: few steps, each within the Bottle.
        let (mut extent, mut have, mut steps) = (BottleExtent::default(), 0, 0);
        let end = loop {
            match extent.scan(&bytes[..have]).unwrap() {
                Some(end) => break end,
                None => {
                    have += extent.need();
                    steps += 1;
                    assert!(have <= bytes.len(), "asked past the end: {have}");
                }
            }
        };
        assert_eq!(end, bytes.len());
        // Two asks an element at most (its tag and length, then the rest), not one a byte.
        assert!(steps <= 2 * 8, "{steps} steps for {} bytes", bytes.len());
        // Once a string's length is in, the need is the rest of the string.
        let at_string = 8 + 4 + 4 + 4 + 4; // header, tagged int, the string's tag and length
        let mut extent = BottleExtent::default();
        assert_eq!(extent.scan(&bytes[..at_string + 10]), Ok(None));
        assert_eq!(extent.need(), 990);
        // A length beyond memory is a need that saturates, never a panic.
        let huge = hex("00 01 00 00 01 00 00 00 04 00 00 00 FF FF FF 7F");
        let mut extent = BottleExtent::default();
        assert_eq!(extent.scan(&huge), Ok(None));
        assert!(extent.need() >= 0x7FFF_FFFF);
    }

    #[test]
    fn extent_is_found_once_every_byte_is_there() {
        let d = Bottle::new().with(Bottle::new().with("a").with(1));
        let b = Bottle::new()
            .with(1)
            .with("hello")
            .with(Bottle::new().with(2.5).with(3.5))
            .with(Value::Dict(d))
            .with(Value::Blob(vec![1, 2, 3]))
            .with(Bottle::new());
        let bytes = b.to_bytes();
        let mut extent = BottleExtent::default();
        for cut in 0..bytes.len() {
            assert_eq!(extent.scan(&bytes[..cut]), Ok(None), "cut {cut}");
        }
        let mut more = bytes.clone();
        more.extend_from_slice(b"next");
        assert_eq!(extent.scan(&more), Ok(Some(bytes.len())));
        // A count far beyond the bytes is just "not yet", never an allocation.
        let huge = hex("01 01 00 00 FF FF FF 7F 01 00 00 00");
        assert_eq!(BottleExtent::default().scan(&huge), Ok(None));
        let mut deep = 256i32.to_le_bytes().to_vec();
        for _ in 0..100 {
            deep.extend_from_slice(&1i32.to_le_bytes());
            deep.extend_from_slice(&256i32.to_le_bytes());
        }
        assert_eq!(
            BottleExtent::default().scan(&deep),
            Err(DecodeError::TooDeep)
        );
    }

    #[test]
    fn vocab_chars() {
        assert_eq!(Vocab::new("add").0.to_le_bytes(), [0x61, 0x64, 0x64, 0]);
        assert_eq!(Vocab::new("mono").as_string(), "mono");
        assert!(Vocab::new("rgb").is("rgb"));
    }
}
