//! Connection framing (`docs/yarp-protocol.md` §0, §2.2–2.5, §2.8–2.10): carrier magics, YARP
//! numbers, the sender name, the header reply, the tcp index, acks and the text-line rules.
//!
//! Sans-IO: every decoder takes the bytes received so far and answers [`Progress::Done`] with
//! the value and how many bytes it used, [`Progress::Need`] with how many more bytes it needs at
//! least, or a [`FrameError`] when the bytes can never become valid. Length fields are checked
//! against a [`Limits::max_message`] before anything is allocated from them.

use super::bottle::{BottleLimits, DecodeError};
use super::command::{CommandError, PortCommand};
use super::text::TextBalance;
use std::fmt;

/// Default largest message payload accepted: 32 MiB (a 1920×1080 rgba image is 8 MiB).
pub const DEFAULT_MAX_MESSAGE: usize = 32 * 1024 * 1024;

/// Length of a YARP number, a carrier magic, the index prefix and a tcp ack.
pub const YARP_NUMBER_LEN: usize = 8;

/// The tcp ack: YARP number 0.
pub const TCP_ACK: [u8; 8] = *b"YA\0\0\0\0RP";

/// The text_ack ack line.
pub const TEXT_ACK: &[u8] = b"<ACK>\r\n";

/// The text of the ack line once the line reader has removed CR LF.
pub const TEXT_ACK_LINE: &str = "<ACK>";

/// What an acceptor sends when the first 8 bytes name no carrier; the first line is YARP's.
pub const PROTOCOL_NOT_FOUND: &str = "* Error. Protocol not found.\r\n\
* This is a YARP port; its first 8 bytes choose the protocol.\r\n\
* Type \"CONNECT foo\" and RETURN to talk to it as text.\r\n\
* Goodbye.\r\n";

/// The value in the index prefix (`YA 0A 00 00 00 RP`): the length of the secondary header.
pub const INDEX_HEADER_LEN: usize = 10;

/// The base of the YARP-number carrier magics (`7777 + code`).
const MAGIC_BASE: i32 = 7777;

/// Longest sender-name block we read (YARP clamps its length field to 1…1000).
pub const MAX_SENDER_NAME: usize = 1000;

/// Longest text line read by default (a text Bottle of a large image is long).
pub const DEFAULT_MAX_LINE: usize = DEFAULT_MAX_MESSAGE;

/// Size limits applied by the decoders.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Limits {
    /// Largest message payload (sum of the index lengths, or one text Bottle) in bytes.
    pub max_message: usize,
    /// What one decoded Bottle may cost (nesting, values, memory), whatever its bytes.
    pub bottle: BottleLimits,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_message: DEFAULT_MAX_MESSAGE,
            bottle: BottleLimits::default(),
        }
    }
}

/// The result of a decoder that may need more input.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Progress<T> {
    /// A complete value and the number of input bytes it used.
    Done(T, usize),
    /// The input is a valid beginning; at least this many more bytes are needed, all of them
    /// within the value (a reader may ask the socket for exactly that much). `Need(1)` is also
    /// what a scanner says when it cannot tell (a line looking for its end): readers take it as
    /// "any amount" and read what is there.
    Need(usize),
}

impl<T> Progress<T> {
    /// The value, when complete.
    pub fn done(self) -> Option<(T, usize)> {
        match self {
            Progress::Done(v, n) => Some((v, n)),
            Progress::Need(_) => None,
        }
    }
}

/// Why connection bytes can never become valid.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    /// 8 bytes where a YARP number (`YA…RP`) was required.
    #[error("expected a YARP number (YA..RP) for the {what}, got {got:02x?}")]
    NotYarpNumber {
        /// Which frame was being read.
        what: &'static str,
        /// The bytes received.
        got: [u8; 8],
    },
    /// The index prefix holds another number than 10.
    #[error("index prefix holds {0}, expected 10")]
    BadIndexPrefix(i32),
    /// A negative block length in the index.
    #[error("index block {block} has negative length {len}")]
    NegativeBlock {
        /// Which block.
        block: usize,
        /// The length read.
        len: i32,
    },
    /// A length field larger than the configured maximum.
    #[error("{what} of {len} bytes exceeds the limit of {max} bytes")]
    TooLarge {
        /// Which length.
        what: &'static str,
        /// The length announced.
        len: u64,
        /// The configured maximum.
        max: usize,
    },
    /// A udp acceptor answered with a number that is not a UDP port.
    #[error("udp header reply holds {0}, not a UDP port")]
    BadUdpPort(i32),
    /// A message with zero payload bytes (YARP never sends one; it has no port command).
    #[error("empty message (index announces 0 payload bytes)")]
    EmptyMessage,
    /// A text line that is not UTF-8.
    #[error("text line is not UTF-8")]
    NotUtf8,
    /// A text_ack peer answered something else than `<ACK>`.
    #[error("expected <ACK>, got {0:?}")]
    BadAck(String),
    /// A reply or body that is not a Bottle.
    #[error("bad Bottle: {0}")]
    Bottle(#[from] DecodeError),
    /// The port command at the start of a message is malformed.
    #[error("bad port command: {0}")]
    Command(#[from] CommandError),
}

/// A YARP carrier: how a connection frames its messages.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Carrier {
    /// Binary with an index per message and an ack after each (the default).
    Tcp,
    /// As tcp, without acks.
    FastTcp,
    /// Text lines, no acks, no replies.
    Text,
    /// Text lines with `<ACK>` after each message and replies; what admin tools use.
    TextAck,
    /// The name server's legacy line protocol.
    NameSer,
    /// A web browser (`GET /`, `POST /fo`; and `GET /?ac`, which YARP's mjpeg plugin takes):
    /// answered by the port's HTTP server, not a YARP connection (see [`crate::http`]).
    Http,
    /// Datagrams after a tcp header: the receiver answers with its UDP port, the sender then
    /// sends each message as datagrams (see [`crate::datagram`]); no acks, no replies.
    Udp,
    /// Multicast datagrams (recognised, not supported).
    Mcast,
    /// Shared memory (recognised, not supported).
    Shmem,
    /// In-process (recognised, not supported).
    Local,
}

impl Carrier {
    /// The carriers this crate speaks on its ports.
    pub const SUPPORTED: [Carrier; 5] = [
        Carrier::Tcp,
        Carrier::FastTcp,
        Carrier::Text,
        Carrier::TextAck,
        Carrier::Udp,
    ];

    /// YARP's name for the carrier (`tcp`, `fast_tcp`, `text`, …).
    pub fn name(&self) -> &'static str {
        match self {
            Carrier::Tcp => "tcp",
            Carrier::FastTcp => "fast_tcp",
            Carrier::Text => "text",
            Carrier::TextAck => "text_ack",
            Carrier::NameSer => "name_ser",
            Carrier::Http => "http",
            Carrier::Udp => "udp",
            Carrier::Mcast => "mcast",
            Carrier::Shmem => "shmem",
            Carrier::Local => "local",
        }
    }

    /// The carrier with this YARP name.
    pub fn from_name(name: &str) -> Option<Carrier> {
        Some(match name {
            "tcp" => Carrier::Tcp,
            "fast_tcp" => Carrier::FastTcp,
            "text" => Carrier::Text,
            "text_ack" => Carrier::TextAck,
            "name_ser" => Carrier::NameSer,
            "http" => Carrier::Http,
            "udp" => Carrier::Udp,
            "mcast" => Carrier::Mcast,
            "shmem" => Carrier::Shmem,
            "local" => Carrier::Local,
            _ => return None,
        })
    }

    /// Whether our ports speak this carrier, both ways.
    pub fn is_supported(&self) -> bool {
        Carrier::SUPPORTED.contains(self)
    }

    /// Whether our input ports accept connections of this carrier: those we speak, and mcast,
    /// which we receive but do not send.
    pub fn is_received(&self) -> bool {
        self.is_supported() || *self == Carrier::Mcast
    }

    /// Whether messages are text lines (text, text_ack).
    pub fn is_text(&self) -> bool {
        matches!(self, Carrier::Text | Carrier::TextAck)
    }

    /// Whether the receiver acks every message (tcp, text_ack).
    pub fn requires_ack(&self) -> bool {
        matches!(self, Carrier::Tcp | Carrier::TextAck)
    }

    /// Whether messages go as datagrams after the header (udp, mcast): YARP's connectionless
    /// carriers, which `[list]` marks `(connectionless 1)` and which are closed out of band.
    pub fn is_connectionless(&self) -> bool {
        matches!(self, Carrier::Udp | Carrier::Mcast)
    }

    /// Whether the receiver may send a reply to a `d` message (tcp, fast_tcp, text_ack).
    pub fn supports_reply(&self) -> bool {
        matches!(self, Carrier::Tcp | Carrier::FastTcp | Carrier::TextAck)
    }

    /// The 8 bytes an initiator sends first, for the carriers we can initiate.
    pub fn magic(&self) -> Option<[u8; 8]> {
        Some(match self {
            Carrier::Tcp => yarp_number(MAGIC_BASE + 128 + 3),
            Carrier::FastTcp => yarp_number(MAGIC_BASE + 3),
            Carrier::Udp => yarp_number(MAGIC_BASE),
            Carrier::Mcast => yarp_number(MAGIC_BASE + 1),
            Carrier::Text => *b"CONNECT ",
            Carrier::TextAck => *b"CONNACK ",
            Carrier::NameSer => *b"NAME_SER",
            Carrier::Local => *b"LOCALITY",
            Carrier::Http | Carrier::Shmem => return None,
        })
    }

    /// Which carrier the first 8 bytes of a connection ask for, as YARP's acceptor classifies
    /// them; `None` for bytes no carrier claims.
    pub fn identify(magic: &[u8; 8]) -> Option<Carrier> {
        if let Some(v) = parse_yarp_number(magic) {
            let spec = v.checked_sub(MAGIC_BASE)?;
            if spec < 0 {
                return None;
            }
            return match spec % 16 {
                3 if spec & 128 != 0 => Some(Carrier::Tcp),
                3 => Some(Carrier::FastTcp),
                0 => Some(Carrier::Udp),
                1 => Some(Carrier::Mcast),
                14 => Some(Carrier::Shmem),
                _ => None,
            };
        }
        match magic {
            b"CONNECT " => Some(Carrier::Text),
            b"CONNACK " => Some(Carrier::TextAck),
            b"NAME_SER" => Some(Carrier::NameSer),
            b"LOCALITY" => Some(Carrier::Local),
            // YARP gives `GET /?ac` (`?action=stream`) to its mjpeg plugin and `GET /?ws` to
            // its websocket plugin; our http serves the MJPEG stream too (crate::http).
            m if m.starts_with(b"GET /") => (!m.starts_with(b"GET /?ws")).then_some(Carrier::Http),
            b"POST /fo" => Some(Carrier::Http),
            _ => None,
        }
    }
}

impl fmt::Display for Carrier {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Encodes a YARP number: `Y A <int32 LE> R P`.
pub fn yarp_number(v: i32) -> [u8; 8] {
    let b = v.to_le_bytes();
    [b'Y', b'A', b[0], b[1], b[2], b[3], b'R', b'P']
}

/// Decodes a YARP number; `None` unless bytes 0, 1, 6, 7 are `Y A R P`.
pub fn parse_yarp_number(bytes: &[u8; 8]) -> Option<i32> {
    (bytes[0] == b'Y' && bytes[1] == b'A' && bytes[6] == b'R' && bytes[7] == b'P')
        .then(|| i32::from_le_bytes([bytes[2], bytes[3], bytes[4], bytes[5]]))
}

/// The first 8 bytes of `buf`, or how many are missing.
fn first8(buf: &[u8]) -> Result<[u8; 8], usize> {
    buf.get(..8)
        .map(|s| s.try_into().expect("slice of 8"))
        .ok_or_else(|| 8 - buf.len())
}

/// Decodes one YARP number from the start of `buf`.
pub fn decode_yarp_number(buf: &[u8], what: &'static str) -> Result<Progress<i32>, FrameError> {
    let b = match first8(buf) {
        Ok(b) => b,
        Err(need) => return Ok(Progress::Need(need)),
    };
    parse_yarp_number(&b)
        .map(|v| Progress::Done(v, 8))
        .ok_or(FrameError::NotYarpNumber { what, got: b })
}

// ---------------------------------------------------------------------------------------------
// Sender name and header reply

/// The sender-name block of the binary carriers: int32 `len+1`, the name, a NUL.
pub fn encode_sender_name(name: &str) -> Vec<u8> {
    let mut v = Vec::with_capacity(name.len() + 5);
    v.extend_from_slice(&((name.len() + 1) as i32).to_le_bytes());
    v.extend_from_slice(name.as_bytes());
    v.push(0);
    v
}

/// Decodes the binary sender-name block: the length is clamped to 1…1000 as YARP does, and the
/// name is the text up to the first NUL (invalid UTF-8 is replaced, names are only labels).
pub fn decode_sender_name(buf: &[u8]) -> Progress<String> {
    if buf.len() < 4 {
        return Progress::Need(4 - buf.len());
    }
    let len = i32::from_le_bytes([buf[0], buf[1], buf[2], buf[3]]).clamp(1, 1000) as usize;
    let Some(block) = buf.get(4..4 + len) else {
        return Progress::Need(4 + len - buf.len());
    };
    let end = block.iter().position(|&b| b == 0).unwrap_or(block.len());
    Progress::Done(String::from_utf8_lossy(&block[..end]).into_owned(), 4 + len)
}

/// The port name in a sender name: its first whitespace-delimited token (YARP appends
/// connection qualifiers such as ` (recv portmonitor)`).
pub fn sender_port_name(sender: &str) -> &str {
    sender.split_whitespace().next().unwrap_or("")
}

/// The text-carrier sender line: the name and CR LF.
pub fn encode_text_sender(name: &str) -> Vec<u8> {
    format!("{name}\r\n").into_bytes()
}

/// The acceptor's reply to a connection header: tcp-family carriers send the acceptor's TCP
/// port as a YARP number, udp the port of the UDP socket it opened for this connection (pass
/// that as `listen_port`), text carriers `Welcome <sender>` CR LF.
pub fn encode_header_reply(carrier: Carrier, listen_port: u16, sender: &str) -> Vec<u8> {
    if carrier.is_text() {
        format!("Welcome {sender}\r\n").into_bytes()
    } else {
        yarp_number(i32::from(listen_port)).to_vec()
    }
}

/// Reads the header reply an initiator expects: 8 bytes for tcp-family carriers (the port
/// number), one line for text_ack, nothing for text (YARP's text initiator never reads it).
pub fn decode_header_reply(carrier: Carrier, buf: &[u8]) -> Result<Progress<()>, FrameError> {
    match carrier {
        Carrier::Text => Ok(Progress::Done((), 0)),
        Carrier::TextAck => Ok(match decode_line(buf, MAX_SENDER_NAME + 16)? {
            Progress::Done(_, n) => Progress::Done((), n),
            Progress::Need(n) => Progress::Need(n),
        }),
        _ => Ok(match decode_yarp_number(buf, "header reply")? {
            Progress::Done(_, n) => Progress::Done((), n),
            Progress::Need(n) => Progress::Need(n),
        }),
    }
}

/// Reads the udp acceptor's header reply: a YARP number holding the UDP port the datagrams go
/// to (1…65535; anything else is refused, as YARP refuses −1).
pub fn decode_udp_port(buf: &[u8]) -> Result<Progress<u16>, FrameError> {
    Ok(match decode_yarp_number(buf, "udp port")? {
        Progress::Done(v, n) => match u16::try_from(v) {
            Ok(p) if p > 0 => Progress::Done(p, n),
            _ => return Err(FrameError::BadUdpPort(v)),
        },
        Progress::Need(n) => Progress::Need(n),
    })
}

/// Everything an initiator sends before the first message: the magic and the sender name
/// (binary block for tcp-family carriers, a CR LF line for text carriers).
///
/// `None` for carriers without a magic we can send (http, shmem).
pub fn encode_connection_header(carrier: Carrier, sender: &str) -> Option<Vec<u8>> {
    let mut v = carrier.magic()?.to_vec();
    if carrier.is_text() {
        v.extend_from_slice(&encode_text_sender(sender));
    } else if carrier != Carrier::NameSer {
        v.extend_from_slice(&encode_sender_name(sender));
    }
    Some(v)
}

/// What an acceptor learns from a connection header.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum ConnectionHeader {
    /// A carrier and the sender name that followed its magic.
    Known {
        /// The carrier asked for.
        carrier: Carrier,
        /// The sender name (qualifiers included; see [`sender_port_name`]).
        sender: String,
    },
    /// 8 bytes that no carrier claims.
    Unknown([u8; 8]),
}

/// Decodes a connection header on the acceptor side: the magic, then for the carriers we speak
/// (and mcast, whose 6-byte group follows: [`crate::mcast::McastGroup::decode`]) the sender
/// name. Other recognised carriers (name_ser, http, …) are returned with an empty sender after
/// the magic, so the caller can refuse them.
pub fn decode_connection_header(buf: &[u8]) -> Result<Progress<ConnectionHeader>, FrameError> {
    let magic = match first8(buf) {
        Ok(m) => m,
        Err(need) => return Ok(Progress::Need(need)),
    };
    let Some(carrier) = Carrier::identify(&magic) else {
        return Ok(Progress::Done(ConnectionHeader::Unknown(magic), 8));
    };
    let rest = &buf[8..];
    let (sender, used) = if carrier.is_text() {
        match decode_line(rest, MAX_SENDER_NAME)? {
            Progress::Done(s, n) => (s, n),
            Progress::Need(n) => return Ok(Progress::Need(n)),
        }
    } else if matches!(
        carrier,
        Carrier::Tcp | Carrier::FastTcp | Carrier::Udp | Carrier::Mcast
    ) {
        match decode_sender_name(rest) {
            Progress::Done(s, n) => (s, n),
            Progress::Need(n) => return Ok(Progress::Need(n)),
        }
    } else {
        (String::new(), 0)
    };
    Ok(Progress::Done(
        ConnectionHeader::Known { carrier, sender },
        8 + used,
    ))
}

// ---------------------------------------------------------------------------------------------
// The tcp index

/// The index of a tcp/fast_tcp message with these payload block lengths (`docs/yarp-protocol.md`
/// §2.5): `YA 0A 00 00 00 RP`, block count, 1 reply slot, 8 × FF, the lengths, a 0 reply length.
///
/// More than 255 blocks cannot be described; callers coalesce (panics otherwise, a caller bug).
pub fn encode_index(block_lens: &[usize], out: &mut Vec<u8>) {
    assert!(
        block_lens.len() <= 255,
        "a YARP message has at most 255 blocks"
    );
    out.extend_from_slice(&yarp_number(INDEX_HEADER_LEN as i32));
    out.push(block_lens.len() as u8);
    out.push(1);
    out.extend_from_slice(&[0xFF; 8]);
    for &l in block_lens {
        out.extend_from_slice(&(l as i32).to_le_bytes());
    }
    out.extend_from_slice(&0i32.to_le_bytes());
}

/// A whole tcp message: index and blocks, concatenated.
pub fn encode_message(blocks: &[&[u8]]) -> Vec<u8> {
    let total: usize = blocks.iter().map(|b| b.len()).sum();
    let mut out = Vec::with_capacity(18 + 4 * (blocks.len() + 1) + total);
    let lens: Vec<usize> = blocks.iter().map(|b| b.len()).collect();
    encode_index(&lens, &mut out);
    for b in blocks {
        out.extend_from_slice(b);
    }
    out
}

/// A decoded index: how many payload bytes follow it, and how the sender split them.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Index {
    /// Lengths of the payload blocks.
    pub blocks: Vec<usize>,
    /// Lengths of the reply slots (YARP: always one slot of 0).
    pub reply_slots: Vec<usize>,
}

impl Index {
    /// Total payload bytes: YARP sums every length, reply slots included.
    pub fn total(&self) -> usize {
        self.blocks.iter().chain(&self.reply_slots).sum()
    }
}

/// Decodes a tcp index from the start of `buf`, refusing a total above `limits.max_message` (and
/// an empty message) before the payload is read.
pub fn decode_index(buf: &[u8], limits: Limits) -> Result<Progress<Index>, FrameError> {
    let prefix = match decode_yarp_number(buf, "message index")? {
        Progress::Done(v, _) => v,
        Progress::Need(n) => return Ok(Progress::Need(n + 10)),
    };
    if prefix != INDEX_HEADER_LEN as i32 {
        return Err(FrameError::BadIndexPrefix(prefix));
    }
    let Some(head) = buf.get(8..18) else {
        return Ok(Progress::Need(18 - buf.len()));
    };
    let (nin, nout) = (head[0] as usize, head[1] as usize);
    let end = 18 + 4 * (nin + nout);
    if buf.len() < end {
        return Ok(Progress::Need(end - buf.len()));
    }
    let mut lens = Vec::with_capacity(nin + nout);
    let mut total: u64 = 0;
    for i in 0..nin + nout {
        let at = 18 + 4 * i;
        let len = i32::from_le_bytes([buf[at], buf[at + 1], buf[at + 2], buf[at + 3]]);
        if len < 0 {
            return Err(FrameError::NegativeBlock { block: i, len });
        }
        total += len as u64;
        lens.push(len as usize);
    }
    if total > limits.max_message as u64 {
        return Err(FrameError::TooLarge {
            what: "message",
            len: total,
            max: limits.max_message,
        });
    }
    if total == 0 {
        return Err(FrameError::EmptyMessage);
    }
    let reply_slots = lens.split_off(nin);
    Ok(Progress::Done(
        Index {
            blocks: lens,
            reply_slots,
        },
        end,
    ))
}

/// Decodes a whole tcp message (index and payload) from the start of `buf`: the payload range
/// within `buf` and the bytes used.
pub fn decode_message(
    buf: &[u8],
    limits: Limits,
) -> Result<Progress<std::ops::Range<usize>>, FrameError> {
    let (index, head) = match decode_index(buf, limits)? {
        Progress::Done(i, n) => (i, n),
        Progress::Need(n) => return Ok(Progress::Need(n)),
    };
    let end = head + index.total();
    if buf.len() < end {
        return Ok(Progress::Need(end - buf.len()));
    }
    Ok(Progress::Done(head..end, end))
}

/// Decodes a tcp ack: a YARP number `n`, then `n` further bytes that are discarded (always 0
/// from YARP; at most `limits.max_message`).
pub fn decode_tcp_ack(buf: &[u8], limits: Limits) -> Result<Progress<()>, FrameError> {
    let n = match decode_yarp_number(buf, "ack")? {
        Progress::Done(v, _) => v.max(0) as usize,
        Progress::Need(n) => return Ok(Progress::Need(n)),
    };
    if n > limits.max_message {
        return Err(FrameError::TooLarge {
            what: "ack padding",
            len: n as u64,
            max: limits.max_message,
        });
    }
    if buf.len() < 8 + n {
        return Ok(Progress::Need(8 + n - buf.len()));
    }
    Ok(Progress::Done((), 8 + n))
}

// ---------------------------------------------------------------------------------------------
// Text lines

/// Reads one text line as YARP does: up to LF, dropping every CR and NUL, with a backslash just
/// before the LF continuing the line (both removed) and a doubled backslash kept literally.
///
/// `max_len` bounds the bytes scanned for one line; past it the line is [`FrameError::TooLarge`].
pub fn decode_line(buf: &[u8], max_len: usize) -> Result<Progress<String>, FrameError> {
    let mut out = Vec::new();
    let mut line = LineRules::default();
    for (i, &b) in buf.iter().enumerate() {
        if i >= max_len {
            return Err(FrameError::TooLarge {
                what: "text line",
                len: i as u64 + 1,
                max: max_len,
            });
        }
        if line.feed(b, &mut out) {
            let s = String::from_utf8(out).map_err(|_| FrameError::NotUtf8)?;
            return Ok(Progress::Done(s, i + 1));
        }
    }
    if buf.len() >= max_len {
        return Err(FrameError::TooLarge {
            what: "text line",
            len: buf.len() as u64,
            max: max_len,
        });
    }
    Ok(Progress::Need(1))
}

/// YARP's `InputStream::readLine`, one byte at a time: CR and NUL dropped, a backslash run
/// before LF continues the line when it is odd (its last backslash is dropped), pairs of
/// backslashes are kept.
#[derive(Debug, Default, Clone)]
pub struct LineRules {
    esc: usize,
}

impl LineRules {
    /// Takes one byte, appending what it contributes to `out`; true when it ended the line.
    pub fn feed(&mut self, b: u8, out: &mut Vec<u8>) -> bool {
        if b == b'\\' {
            self.esc += 1;
        }
        if b != 0 && b != b'\r' && b != b'\n' {
            if b != b'\\' || self.esc >= 2 {
                out.extend(std::iter::repeat_n(b'\\', self.esc));
                self.esc = 0;
            }
            if b != b'\\' {
                out.push(b);
            }
        }
        if b == b'\n' {
            if self.esc == 0 {
                return true;
            }
            self.esc = 0;
        }
        false
    }
}

/// Reads one text Bottle: lines joined with LF until quotes, parentheses and braces balance
/// ([`super::text::is_complete`]); at most `limits.max_message` bytes.
///
/// Stateless: for a stream, keep a [`TextReader`], which never looks at a byte twice.
pub fn decode_text_bottle(buf: &[u8], limits: Limits) -> Result<Progress<String>, FrameError> {
    let mut reader = TextReader::bottle(limits);
    Ok(match reader.feed(buf)? {
        (used, Some(m)) => Progress::Done(m.body.unwrap_or_default(), used),
        (_, None) => Progress::Need(1),
    })
}

/// One message on a text carrier: the command line and, for data and admin, the Bottle text.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TextMessage {
    /// The port command of the first line.
    pub command: PortCommand,
    /// The Bottle text that followed (data and admin commands only).
    pub body: Option<String>,
}

/// Decodes one text-carrier message from the start of `buf`. Empty lines before the command
/// are skipped (a human at a telnet prompt presses RETURN).
///
/// Stateless: for a stream, keep a [`TextReader`], which never looks at a byte twice.
pub fn decode_text_message(
    buf: &[u8],
    limits: Limits,
) -> Result<Progress<TextMessage>, FrameError> {
    let mut reader = TextReader::messages(limits);
    Ok(match reader.feed(buf)? {
        (used, Some(m)) => Progress::Done(m, used),
        (_, None) => Progress::Need(1),
    })
}

/// Where a [`TextReader`] is within a message.
#[derive(Clone, Debug)]
enum TextStage {
    /// Reading the command line (messages mode).
    Command,
    /// Reading the Bottle text of a message with this command (`None`: a bare reply).
    Body(Option<PortCommand>),
}

/// Incremental reader of a text carrier's stream: feed it the bytes as they arrive and it hands
/// back each complete message. Each byte is looked at once (line rules, then the quote and
/// bracket balance), so a message that arrives one line at a time costs linear time; memory is
/// the message's own text, bounded by [`Limits::max_message`].
#[derive(Clone, Debug)]
pub struct TextReader {
    limits: Limits,
    /// Whether the stream is commands with bodies (a port's input) or bare Bottles (replies).
    messages: bool,
    stage: TextStage,
    rules: LineRules,
    /// Bytes of the line being read so far (raw, for the line limit).
    line_raw: usize,
    /// The command line being read.
    command_line: Vec<u8>,
    /// The body text so far: complete lines joined by LF, then the current line.
    body: Vec<u8>,
    /// Where the current body line starts in `body`.
    line_start: usize,
    /// Raw bytes of the body's complete lines (for the message limit).
    body_raw: usize,
    balance: TextBalance,
}

impl TextReader {
    /// A reader of port messages: a command line, then for data and admin a Bottle.
    pub fn messages(limits: Limits) -> TextReader {
        TextReader::new(limits, true)
    }

    /// A reader of bare text Bottles (the replies on a text_ack connection).
    pub fn bottle(limits: Limits) -> TextReader {
        TextReader::new(limits, false)
    }

    fn new(limits: Limits, messages: bool) -> TextReader {
        TextReader {
            limits,
            messages,
            stage: if messages {
                TextStage::Command
            } else {
                TextStage::Body(None)
            },
            rules: LineRules::default(),
            line_raw: 0,
            command_line: Vec::new(),
            body: Vec::new(),
            line_start: 0,
            body_raw: 0,
            balance: TextBalance::default(),
        }
    }

    /// Whether part of a message has been read (so an end of stream now truncates it).
    pub fn is_mid_message(&self) -> bool {
        self.line_raw > 0 || !self.body.is_empty() || matches!(self.stage, TextStage::Body(Some(_)))
    }

    /// Takes bytes from the start of `input`: how many were used, and the message they
    /// completed, if any (the reader stops right after it; feed the rest again).
    pub fn feed(&mut self, input: &[u8]) -> Result<(usize, Option<TextMessage>), FrameError> {
        for (i, &b) in input.iter().enumerate() {
            let max_line = match self.stage {
                TextStage::Command => self.limits.max_message,
                TextStage::Body(_) => self.limits.max_message.saturating_sub(self.body_raw).max(1),
            };
            if self.line_raw >= max_line {
                return Err(FrameError::TooLarge {
                    what: "text line",
                    len: self.line_raw as u64 + 1,
                    max: max_line,
                });
            }
            self.line_raw += 1;
            let ended = match self.stage {
                TextStage::Command => self.rules.feed(b, &mut self.command_line),
                TextStage::Body(_) => self.rules.feed(b, &mut self.body),
            };
            if ended {
                if let Some(m) = self.end_line()? {
                    return Ok((i + 1, Some(m)));
                }
            }
        }
        let max_line = match self.stage {
            TextStage::Command => self.limits.max_message,
            TextStage::Body(_) => self.limits.max_message.saturating_sub(self.body_raw).max(1),
        };
        if self.line_raw >= max_line {
            return Err(FrameError::TooLarge {
                what: "text line",
                len: self.line_raw as u64,
                max: max_line,
            });
        }
        Ok((input.len(), None))
    }

    /// A line just ended: the command is interpreted, or the body line joins the text.
    fn end_line(&mut self) -> Result<Option<TextMessage>, FrameError> {
        let raw = std::mem::take(&mut self.line_raw);
        match &self.stage {
            TextStage::Command => {
                let line = std::mem::take(&mut self.command_line);
                if line.is_empty() {
                    return Ok(None);
                }
                let line = String::from_utf8(line).map_err(|_| FrameError::NotUtf8)?;
                let command = PortCommand::from_text_line(&line)?;
                if !command.has_body() {
                    return Ok(Some(TextMessage {
                        command,
                        body: None,
                    }));
                }
                self.stage = TextStage::Body(Some(command));
                Ok(None)
            }
            TextStage::Body(_) => {
                let line = &self.body[self.line_start..];
                std::str::from_utf8(line).map_err(|_| FrameError::NotUtf8)?;
                self.balance.feed(line);
                self.body_raw += raw;
                if !self.balance.is_balanced() {
                    self.body.push(b'\n');
                    self.balance.feed(b"\n");
                    self.line_start = self.body.len();
                    return Ok(None);
                }
                let body = String::from_utf8(std::mem::take(&mut self.body))
                    .expect("every line was checked to be UTF-8");
                let stage = std::mem::replace(
                    &mut self.stage,
                    if self.messages {
                        TextStage::Command
                    } else {
                        TextStage::Body(None)
                    },
                );
                self.line_start = 0;
                self.body_raw = 0;
                self.balance = TextBalance::default();
                let command = match stage {
                    TextStage::Body(Some(c)) => c,
                    _ => PortCommand::data(),
                };
                Ok(Some(TextMessage {
                    command,
                    body: Some(body),
                }))
            }
        }
    }
}

/// Reads the text_ack ack line; anything else than `<ACK>` is an error.
pub fn decode_text_ack(buf: &[u8]) -> Result<Progress<()>, FrameError> {
    match decode_line(buf, 1024)? {
        Progress::Done(l, n) if l == TEXT_ACK_LINE => Ok(Progress::Done((), n)),
        Progress::Done(l, _) => Err(FrameError::BadAck(l)),
        Progress::Need(n) => Ok(Progress::Need(n)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn magics() {
        assert_eq!(
            Carrier::Tcp.magic().unwrap(),
            [0x59, 0x41, 0xE4, 0x1E, 0, 0, 0x52, 0x50]
        );
        assert_eq!(
            Carrier::FastTcp.magic().unwrap(),
            [0x59, 0x41, 0x64, 0x1E, 0, 0, 0x52, 0x50]
        );
        for c in [
            Carrier::Tcp,
            Carrier::FastTcp,
            Carrier::Text,
            Carrier::TextAck,
            Carrier::NameSer,
            Carrier::Udp,
            Carrier::Mcast,
        ] {
            assert_eq!(Carrier::identify(&c.magic().unwrap()), Some(c));
        }
        assert_eq!(Carrier::identify(b"YA\xE1\x1E\0\0RP"), Some(Carrier::Udp));
        assert_eq!(Carrier::identify(b"GET / HT"), Some(Carrier::Http));
        assert_eq!(Carrier::identify(b"GET /?ac"), Some(Carrier::Http));
        assert_eq!(Carrier::identify(b"GET /?ws"), None);
        assert_eq!(Carrier::identify(b"hello wo"), None);
        assert_eq!(Carrier::identify(b"YA\x05\0\0\0RP"), None);
    }

    #[test]
    fn line_rules() {
        assert_eq!(
            decode_line(b"ab\r\ncd", 100).unwrap(),
            Progress::Done("ab".into(), 4)
        );
        assert_eq!(
            decode_line(b"a\\\nb\n", 100).unwrap(),
            Progress::Done("ab".into(), 5)
        );
        assert_eq!(
            decode_line(b"a\\\\\n", 100).unwrap(),
            Progress::Done("a\\\\".into(), 4)
        );
        assert_eq!(
            decode_line(b"a\0b\n", 100).unwrap(),
            Progress::Done("ab".into(), 4)
        );
        assert_eq!(decode_line(b"abc", 100).unwrap(), Progress::Need(1));
        assert!(decode_line(b"abcdef", 4).is_err());
    }

    #[test]
    fn multi_line_bottle() {
        let r = decode_text_bottle(b"1 (2\r\n3) \"a\r\nb", Limits::default()).unwrap();
        assert_eq!(r, Progress::Need(1));
        let r = decode_text_bottle(b"1 (2\r\n3)\r\nnext", Limits::default()).unwrap();
        assert_eq!(r, Progress::Done("1 (2\n3)".into(), 10));
    }

    #[test]
    fn index_limits() {
        let mut v = Vec::new();
        encode_index(&[8, 100], &mut v);
        let small = Limits {
            max_message: 50,
            ..Limits::default()
        };
        assert!(matches!(
            decode_index(&v, small),
            Err(FrameError::TooLarge { len: 108, .. })
        ));
        let idx = decode_index(&v, Limits::default()).unwrap().done().unwrap();
        assert_eq!(idx.0.total(), 108);
        assert_eq!(idx.1, v.len());
        assert_eq!(
            decode_index(&v[..20], Limits::default()).unwrap(),
            Progress::Need(10)
        );
        let mut e = Vec::new();
        encode_index(&[0], &mut e);
        assert_eq!(
            decode_index(&e, Limits::default()),
            Err(FrameError::EmptyMessage)
        );
    }

    #[test]
    fn sender_name_clamped() {
        let b = encode_sender_name("/w");
        assert_eq!(b, [3, 0, 0, 0, b'/', b'w', 0]);
        assert_eq!(decode_sender_name(&b), Progress::Done("/w".into(), 7));
        // A huge length is clamped to 1000 bytes, never allocated.
        let mut huge = i32::MAX.to_le_bytes().to_vec();
        huge.extend_from_slice(b"/x\0");
        assert_eq!(decode_sender_name(&huge), Progress::Need(1004 - 7));
        assert_eq!(sender_port_name("/w (recv pm)"), "/w");
    }

    #[test]
    fn yarp_numbers() {
        assert_eq!(
            yarp_number(10002),
            [b'Y', b'A', 0x12, 0x27, 0, 0, b'R', b'P']
        );
        assert_eq!(parse_yarp_number(&yarp_number(-5)), Some(-5));
        assert_eq!(parse_yarp_number(b"NAME_SER"), None);
    }
}
