//! The name-server text dialogue (`docs/yarp-protocol.md` §1), sans-IO: request words, the
//! `registration` line, reply rendering, the `NAME_SER` input framing on the server's side, and
//! on the client's the request bytes of each transport and the reading of replies. The server's
//! decisions are [`crate::name_db::NameDb`].
//!
//! Replies are built the way `yarpserver` builds them, as a Bottle whose first element is the
//! string `old` for a "classic" reply; [`Reply::render`] then turns that into the exact bytes the
//! real server writes (one CR LF line per element, then `*** end of message`).

use super::bottle::{Bottle, Value, Vocab};
use std::fmt;

/// The line that ends every classic name-server reply.
pub const END_OF_MESSAGE: &str = "*** end of message";
/// The 8 bytes that select the `name_ser` carrier (also the start of every raw `NAME_SERVER` line).
pub const NAME_SER_MAGIC: &[u8; 8] = b"NAME_SER";
/// The word a raw request starts with; the server ignores it.
pub const NAME_SERVER_WORD: &str = "NAME_SERVER";
/// The default name-server TCP port (and the base of the port-number range).
pub const DEFAULT_PORT: u16 = 10000;
/// The namespace (the name server's own port name) when nothing says otherwise.
pub const DEFAULT_NAMESPACE: &str = "/root";
/// Offset from the server port of the first number handed out to ports.
pub const MIN_PORT_OFFSET: i32 = 2;
/// Offset from the server port of the last number handed out to ports.
pub const MAX_PORT_OFFSET: i32 = 9999;
/// The multicast group of the `fallback` pseudo entry.
pub const FALLBACK_GROUP: &str = "224.2.1.1";

// ---------------------------------------------------------------------------------------------
// Registration line
// ---------------------------------------------------------------------------------------------

/// Where a port can be reached, as the name server reports it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Registration {
    /// The port name, e.g. `/careful/rpc`.
    pub name: String,
    /// The host (an IP address in practice).
    pub host: String,
    /// The TCP port number.
    pub port: u16,
    /// The registered carrier (`tcp` for ordinary ports, `mcast` for the fallback entry).
    pub carrier: String,
}

/// Why a reply line could not be read as a registration.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum RegistrationError {
    /// The line does not have the 9 tokens `registration name N ip H port P type C`.
    #[error("expected 9 tokens `registration name NAME ip HOST port N type CARRIER`, got {count} in {line:?}")]
    Shape {
        /// How many tokens the line had.
        count: usize,
        /// The line.
        line: String,
    },
    /// A keyword is not where it should be.
    #[error("token {index} should be `{expected}` in {line:?}")]
    Keyword {
        /// Token index (0-based).
        index: usize,
        /// The expected word.
        expected: &'static str,
        /// The line.
        line: String,
    },
    /// The port token is not a number in 0…65535.
    #[error("port {port:?} is not a TCP port number in {line:?}")]
    Port {
        /// The port token.
        port: String,
        /// The line.
        line: String,
    },
}

impl Registration {
    /// Parses the 9-token `registration name NAME ip HOST port N type CARRIER` line.
    pub fn parse_line(line: &str) -> Result<Registration, RegistrationError> {
        let toks: Vec<&str> = line.split_whitespace().collect();
        if toks.len() != 9 {
            return Err(RegistrationError::Shape {
                count: toks.len(),
                line: line.to_string(),
            });
        }
        for (index, expected) in [
            (0, "registration"),
            (1, "name"),
            (3, "ip"),
            (5, "port"),
            (7, "type"),
        ] {
            if toks[index] != expected {
                return Err(RegistrationError::Keyword {
                    index,
                    expected,
                    line: line.to_string(),
                });
            }
        }
        let port = toks[6]
            .parse::<u16>()
            .map_err(|_| RegistrationError::Port {
                port: toks[6].to_string(),
                line: line.to_string(),
            })?;
        Ok(Registration {
            name: toks[2].to_string(),
            host: toks[4].to_string(),
            port,
            carrier: toks[8].to_string(),
        })
    }

    /// The `registration …` line (without line end), as the server prints it.
    pub fn to_line(&self) -> String {
        format!(
            "registration name {} ip {} port {} type {}",
            self.name, self.host, self.port, self.carrier
        )
    }
}

impl fmt::Display for Registration {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.to_line())
    }
}

// ---------------------------------------------------------------------------------------------
// Requests
// ---------------------------------------------------------------------------------------------

/// One name-server request, after the optional `NAME_SERVER` and `bot` words.
#[derive(Clone, Debug, PartialEq)]
pub enum Request {
    /// `register NAME [CARRIER [HOST [PORT [TYPE]]]]`; `None` means `...` (server chooses).
    Register {
        /// Port name; `...` or a name starting `=` asks the server to invent one.
        name: String,
        /// Carrier (`tcp` when `None`).
        carrier: Option<String>,
        /// Host (the requester's IP when `None`).
        host: Option<String>,
        /// Port number (allocated when `None`; 0 and -1 also mean allocate).
        port: Option<i32>,
        /// Wire type (e.g. `yarp/image`), stored as the `type` property.
        wire_type: Option<String>,
    },
    /// `unregister NAME`.
    Unregister {
        /// Port name.
        name: String,
    },
    /// `query NAME`.
    Query {
        /// Port name (may carry a `carrier:/` or `/net=PREFIX` qualifier).
        name: String,
    },
    /// `list [PREFIX]`.
    List {
        /// Only names equal to PREFIX or under `PREFIX/`.
        prefix: Option<String>,
    },
    /// `set NAME KEY V…`.
    Set {
        /// Port name.
        name: String,
        /// Property key.
        key: String,
        /// New values (replacing the old ones).
        values: Vec<String>,
    },
    /// `get NAME KEY`.
    Get {
        /// Port name.
        name: String,
        /// Property key.
        key: String,
    },
    /// `check NAME KEY VALUE`.
    Check {
        /// Port name.
        name: String,
        /// Property key.
        key: String,
        /// Value looked for.
        value: String,
    },
    /// `route P1 P2`.
    Route {
        /// Source port.
        from: String,
        /// Destination port.
        to: String,
    },
    /// `gc` (nothing to collect; answered for compatibility).
    Gc,
    /// `help`.
    Help,
    /// `runners`: ports with property `yarprun true`.
    Runners,
    /// `announce NAME [0|1]`.
    Announce {
        /// Port name.
        name: String,
        /// Explicit activity flag, if given.
        active: Option<bool>,
    },
    /// Anything else (answered with an empty classic reply).
    Other(Bottle),
}

/// A request plus the reply style asked for.
#[derive(Clone, Debug, PartialEq)]
pub struct Command {
    /// `bot …`: reply with one Bottle instead of classic lines.
    pub bottle_mode: bool,
    /// What is asked.
    pub request: Request,
}

/// A Bottle element as a string the way YARP's `asString()` reads it: strings only, else empty.
fn as_string(v: Option<&Value>) -> String {
    match v {
        Some(Value::String(s)) => s.clone(),
        _ => String::new(),
    }
}

/// A Bottle element in its text form the way YARP's `Value::toString()` prints it: a string
/// verbatim, anything else in Bottle text.
fn value_text(v: &Value) -> String {
    match v {
        Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

/// Drops a leading `NAME_SERVER` word and then a leading `bot` word.
fn strip_prefix_words(cmd: &Bottle) -> (bool, &[Value]) {
    let mut words: &[Value] = &cmd.0;
    if words.first().and_then(Value::as_str) == Some(NAME_SERVER_WORD) {
        words = &words[1..];
    }
    let mut bottle_mode = false;
    if words.first().and_then(Value::as_str) == Some("bot") {
        bottle_mode = true;
        words = &words[1..];
    }
    (bottle_mode, words)
}

impl Command {
    /// Reads a request from its Bottle (as parsed from the request line).
    pub fn parse(cmd: &Bottle) -> Command {
        let (bottle_mode, w) = strip_prefix_words(cmd);
        let key = w.first().map(value_text).unwrap_or_default();
        let s = |i: usize| as_string(w.get(i));
        let t = |i: usize| w.get(i).map(value_text).unwrap_or_default();
        let request = match key.as_str() {
            "register" => {
                let auto = |i: usize| w.get(i).map(|v| as_string(Some(v))).filter(|x| x != "...");
                Request::Register {
                    name: s(1),
                    carrier: auto(2),
                    host: auto(3),
                    port: w
                        .get(4)
                        .map(Value::as_i32_like_yarp)
                        .filter(|&p| p != 0 && p != -1),
                    wire_type: w.get(5).map(|v| as_string(Some(v))),
                }
            }
            "unregister" => Request::Unregister { name: s(1) },
            "query" => Request::Query { name: s(1) },
            "list" => Request::List {
                prefix: w
                    .get(1)
                    .map(|v| as_string(Some(v)))
                    .filter(|p| !p.is_empty()),
            },
            "set" => Request::Set {
                name: s(1),
                key: t(2),
                values: w.iter().skip(3).map(value_text).collect(),
            },
            "get" => Request::Get {
                name: s(1),
                key: t(2),
            },
            "check" => Request::Check {
                name: s(1),
                key: t(2),
                value: t(3),
            },
            "route" => Request::Route {
                from: s(1),
                to: s(2),
            },
            "gc" => Request::Gc,
            "help" => Request::Help,
            "runners" => Request::Runners,
            "announce" => Request::Announce {
                name: s(1),
                active: match w.get(2) {
                    Some(Value::Int32(x)) => Some(*x != 0),
                    _ => None,
                },
            },
            _ => Request::Other(Bottle(w.to_vec())),
        };
        Command {
            bottle_mode,
            request,
        }
    }

    /// Parses one request line (text form), with or without the `NAME_SERVER` word.
    pub fn parse_line(line: &str) -> Command {
        Command::parse(&Bottle::parse_text(line))
    }

    /// The request words (without `NAME_SERVER`), as a client sends them.
    pub fn to_words(&self) -> Vec<String> {
        let mut w: Vec<String> = Vec::new();
        if self.bottle_mode {
            w.push("bot".into());
        }
        let dots = |x: &Option<String>| x.clone().unwrap_or_else(|| "...".into());
        match &self.request {
            Request::Register {
                name,
                carrier,
                host,
                port,
                wire_type,
            } => {
                w.push("register".into());
                w.push(name.clone());
                let full = host.is_some() || port.is_some() || wire_type.is_some();
                if carrier.is_some() || full {
                    w.push(dots(carrier));
                }
                if full {
                    w.push(dots(host));
                    w.push(port.map(|p| p.to_string()).unwrap_or_else(|| "...".into()));
                }
                if let Some(t) = wire_type {
                    w.push(t.clone());
                }
            }
            Request::Unregister { name } => w.extend(["unregister".into(), name.clone()]),
            Request::Query { name } => w.extend(["query".into(), name.clone()]),
            Request::List { prefix } => {
                w.push("list".into());
                w.extend(prefix.clone());
            }
            Request::Set { name, key, values } => {
                w.extend(["set".into(), name.clone(), key.clone()]);
                w.extend(values.iter().cloned());
            }
            Request::Get { name, key } => w.extend(["get".into(), name.clone(), key.clone()]),
            Request::Check { name, key, value } => {
                w.extend(["check".into(), name.clone(), key.clone(), value.clone()])
            }
            Request::Route { from, to } => w.extend(["route".into(), from.clone(), to.clone()]),
            Request::Gc => w.push("gc".into()),
            Request::Help => w.push("help".into()),
            Request::Runners => w.push("runners".into()),
            Request::Announce { name, active } => {
                w.extend(["announce".into(), name.clone()]);
                if let Some(a) = active {
                    w.push(if *a { "1".into() } else { "0".into() });
                }
            }
            Request::Other(b) => w.extend(b.iter().map(value_text)),
        }
        w
    }

    /// The raw transport-(A) request: `NAME_SERVER words…` and LF.
    pub fn to_raw_line(&self) -> String {
        format!("{NAME_SERVER_WORD} {}\n", self.to_words().join(" "))
    }
}

// ---------------------------------------------------------------------------------------------
// Replies
// ---------------------------------------------------------------------------------------------

/// A name-server reply, as the Bottle the server builds (first element `old` = classic).
#[derive(Clone, Debug, PartialEq, Default)]
pub struct Reply(pub Bottle);

impl Reply {
    /// An `[ok]` reply (what `announce` gets).
    pub fn ok() -> Reply {
        Reply(Bottle::new().with(Vocab::new("ok")))
    }

    /// Whether this is a classic (`old`) reply, rendered as lines.
    pub fn is_classic(&self) -> bool {
        self.0.get(0).is_some_and(|v| value_text(v) == "old")
    }

    /// The lines of a classic reply, without `*** end of message` and without line ends
    /// (sub-lists in text form with every `"` removed; empty lines are skipped).
    pub fn classic_lines(&self) -> Vec<String> {
        self.0
            .iter()
            .skip(1)
            .filter_map(|v| match v {
                Value::List(b) | Value::Dict(b) => {
                    Some(b.to_text().replace('"', "")).filter(|s| !s.is_empty())
                }
                Value::String(s) => Some(s.clone()),
                other => Some(Bottle::new().with(other.clone()).to_text()),
            })
            .collect()
    }

    /// The bytes the server writes: classic lines (each CR LF, even on binary connections) then
    /// `*** end of message`; otherwise the Bottle as one text line (text carriers) or in binary.
    pub fn render(&self, text_mode: bool) -> Vec<u8> {
        let mut out = Vec::new();
        if self.is_classic() {
            for v in self.0.iter().skip(1) {
                match v {
                    Value::List(b) | Value::Dict(b) => {
                        let s = b.to_text().replace('"', "");
                        if !s.is_empty() {
                            out.extend_from_slice(s.as_bytes());
                            out.extend_from_slice(b"\r\n");
                        }
                    }
                    Value::String(s) => {
                        out.extend_from_slice(s.as_bytes());
                        out.extend_from_slice(b"\r\n");
                    }
                    other => render_bottle(&Bottle::new().with(other.clone()), text_mode, &mut out),
                }
            }
            out.extend_from_slice(END_OF_MESSAGE.as_bytes());
            out.extend_from_slice(b"\r\n");
        } else {
            render_bottle(&self.0, text_mode, &mut out);
        }
        out
    }
}

fn render_bottle(b: &Bottle, text_mode: bool, out: &mut Vec<u8>) {
    if text_mode {
        out.extend_from_slice(b.to_text().as_bytes());
        out.extend_from_slice(b"\r\n");
    } else {
        b.encode(out);
    }
}

/// Whether a reply line ends a transport-(A) reply: longer than one character and starting
/// with `*` or `[` (the rule YARP's raw client uses).
pub fn is_final_reply_line(line: &str) -> bool {
    line.len() > 1 && (line.starts_with('*') || line.starts_with('['))
}

/// The start of the line our name server answers a refused `register` with (a live port on
/// another host holds the name, yarp#2520). It starts with `*`, so it ends a raw client's reply,
/// and it is no `registration` line, so YARP's clients fail to register, as they should.
pub const REGISTER_REFUSED: &str = "*** register refused:";

/// The reason given in the reply lines of a refused `register`, if it was refused.
pub fn register_refusal(lines: &[String]) -> Option<String> {
    lines
        .iter()
        .find_map(|l| l.strip_prefix(REGISTER_REFUSED))
        .map(|r| r.trim().to_string())
}

// ---------------------------------------------------------------------------------------------
// Input framing
// ---------------------------------------------------------------------------------------------

/// Server-side filter of the `name_ser` stream (after its 8-byte magic): drops the next 4 bytes
/// (`VER `), then after every LF drops the next 12 bytes (`NAME_SERVER `) without looking at them.
#[derive(Clone, Debug)]
pub struct NameSerFilter {
    swallow: usize,
}

impl Default for NameSerFilter {
    fn default() -> Self {
        NameSerFilter::new()
    }
}

impl NameSerFilter {
    /// A filter positioned right after the `NAME_SER` magic.
    pub fn new() -> NameSerFilter {
        NameSerFilter { swallow: 4 }
    }

    /// Appends to `out` the bytes of `input` that the server keeps.
    pub fn filter(&mut self, input: &[u8], out: &mut Vec<u8>) {
        for &b in input {
            if self.swallow > 0 {
                self.swallow -= 1;
                continue;
            }
            out.push(b);
            if b == b'\n' {
                self.swallow = NAME_SERVER_WORD.len() + 1;
            }
        }
    }
}

/// Why a text stream was rejected.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum FramingError {
    /// A line longer than the configured limit.
    #[error("line longer than {limit} bytes")]
    LineTooLong {
        /// The limit in bytes.
        limit: usize,
    },
    /// A multi-line text Bottle longer than the configured limit.
    #[error("text message longer than {limit} bytes")]
    MessageTooLong {
        /// The limit in bytes.
        limit: usize,
    },
}

/// Splits a byte stream into text lines the way YARP reads them: split on LF, drop every CR and
/// NUL, a backslash right before the LF continues the line; lines are bounded in length.
#[derive(Clone, Debug)]
pub struct LineReader {
    current: Vec<u8>,
    rules: crate::carrier::LineRules,
    ready: std::collections::VecDeque<String>,
    /// The quote and bracket balance of `partial_message`, kept so no line is scanned twice.
    balance: super::text::TextBalance,
    partial_message: Option<String>,
    max_line: usize,
    max_message: usize,
}

impl LineReader {
    /// A reader refusing lines over `max_line` bytes and multi-line Bottles over `max_message`.
    pub fn new(max_line: usize, max_message: usize) -> LineReader {
        LineReader {
            current: Vec::new(),
            rules: Default::default(),
            ready: Default::default(),
            balance: Default::default(),
            partial_message: None,
            max_line: max_line.max(1),
            max_message: max_message.max(1),
        }
    }

    /// Feeds bytes; complete lines become available to [`LineReader::pop_line`].
    pub fn push(&mut self, data: &[u8]) -> Result<(), FramingError> {
        for &b in data {
            if b != b'\n' && b != b'\r' && b != 0 && self.current.len() >= self.max_line {
                return Err(FramingError::LineTooLong {
                    limit: self.max_line,
                });
            }
            if self.rules.feed(b, &mut self.current) {
                let line = String::from_utf8_lossy(&self.current).into_owned();
                self.current.clear();
                self.ready.push_back(line);
            }
        }
        Ok(())
    }

    /// The next complete line, if any.
    pub fn pop_line(&mut self) -> Option<String> {
        self.ready.pop_front()
    }

    /// Bytes of a line not yet ended by LF.
    pub fn pending(&self) -> usize {
        self.current.len() + self.partial_message.as_ref().map_or(0, |s| s.len())
    }

    /// The next complete text Bottle: one line, or several joined by LF while quotes or
    /// brackets are open (as YARP's text reader does).
    pub fn pop_text_bottle(&mut self) -> Result<Option<String>, FramingError> {
        while let Some(line) = self.ready.pop_front() {
            let line_len = line.len();
            let text = match self.partial_message.take() {
                Some(mut p) => {
                    p.push('\n');
                    self.balance.feed(b"\n");
                    p.push_str(&line);
                    p
                }
                None => {
                    self.balance = Default::default();
                    line
                }
            };
            if text.len() > self.max_message {
                return Err(FramingError::MessageTooLong {
                    limit: self.max_message,
                });
            }
            self.balance.feed(&text.as_bytes()[text.len() - line_len..]);
            if self.balance.is_balanced() {
                return Ok(Some(text));
            }
            self.partial_message = Some(text);
        }
        Ok(None)
    }
}

// ---------------------------------------------------------------------------------------------
// The client's side: requests as bytes, replies as lines
// ---------------------------------------------------------------------------------------------

/// A request on the `NAME_SER` carrier (transport (B)): the magic, `VER `, the words without
/// double quotes (the carrier strips them before sending), CR LF.
pub fn name_ser_request(words: &str) -> Vec<u8> {
    let mut out = NAME_SER_MAGIC.to_vec();
    out.extend(b"VER ");
    out.extend(words.replace('"', "").as_bytes());
    out.extend(b"\r\n");
    out
}

/// A request on the `tcp` carrier (transport (C)): the connection header of a sender called
/// `admin`, then one index-framed `d` message whose body is the words as a binary Bottle. The
/// reply comes back as [`tcp_reply_lines`] reads it, followed by the 8-byte tcp ack.
pub fn tcp_request(words: &str) -> Vec<u8> {
    let sender = b"admin\0";
    let mut out = vec![b'Y', b'A', 0xE4, 0x1E, 0, 0, b'R', b'P'];
    out.extend((sender.len() as i32).to_le_bytes());
    out.extend(sender);
    let body = Bottle::parse_text(words).to_bytes();
    let command = [2, 0, 0, 0, b'~', 0, 0, 1, b'd', 0];
    out.extend([b'Y', b'A', 10, 0, 0, 0, b'R', b'P', 2, 1]);
    out.extend([0xFF; 8]);
    out.extend((command.len() as i32).to_le_bytes());
    out.extend((body.len() as i32).to_le_bytes());
    out.extend(0i32.to_le_bytes());
    out.extend(command);
    out.extend(&body);
    out
}

/// The values of property `key` of `name` in a `set`/`get` reply (`port NAME property KEY =
/// V…`), or `None` when the reply has no such line (the port is not registered).
pub fn property_values(lines: &[String], name: &str, key: &str) -> Option<Vec<String>> {
    let head = format!("port {name} property {key} =");
    let line = lines.iter().find(|l| l.starts_with(&head))?;
    Some(
        line[head.len()..]
            .split_whitespace()
            .map(str::to_string)
            .collect(),
    )
}

/// What a reply over tcp holds, given its bytes before the ack: classic lines (ending with
/// `*** end of message`) or one binary Bottle in its text form; `None` while incomplete.
pub fn tcp_reply_lines(reply: &[u8]) -> Option<Vec<String>> {
    let end = format!("{END_OF_MESSAGE}\r\n");
    if reply.ends_with(end.as_bytes()) {
        let text = String::from_utf8_lossy(reply);
        return Some(
            text.lines()
                .filter(|l| *l != END_OF_MESSAGE)
                .map(str::to_string)
                .collect(),
        );
    }
    match Bottle::decode_prefix(reply) {
        Ok((b, used)) if used == reply.len() => Some(vec![b.to_text()]),
        _ => None,
    }
}

/// Splits reply bytes into lines as the name-server client reads them: up to LF, with CR, LF
/// and NUL removed, invalid UTF-8 replaced. Linear: each byte is scanned once.
#[derive(Debug, Default)]
pub struct ReplyLines {
    buf: Vec<u8>,
    /// Bytes of `buf` already known to hold no LF.
    scanned: usize,
}

impl ReplyLines {
    /// Appends received bytes.
    pub fn push(&mut self, data: &[u8]) {
        self.buf.extend_from_slice(data);
    }

    /// The next complete line, if one is there.
    pub fn next_line(&mut self) -> Option<String> {
        let at = self.buf[self.scanned..].iter().position(|&b| b == b'\n');
        let Some(at) = at else {
            self.scanned = self.buf.len();
            return None;
        };
        let raw: Vec<u8> = self.buf.drain(..=self.scanned + at).collect();
        self.scanned = 0;
        Some(clean_line(&raw))
    }

    /// What is left when the stream ends (a last line without LF), if anything.
    pub fn finish(&mut self) -> Option<String> {
        self.scanned = 0;
        (!self.buf.is_empty()).then(|| clean_line(&std::mem::take(&mut self.buf)))
    }
}

fn clean_line(raw: &[u8]) -> String {
    String::from_utf8_lossy(raw)
        .chars()
        .filter(|c| !matches!(c, '\r' | '\n' | '\0'))
        .collect()
}

/// The lines of a classic reply up to (not including) its final `*…`/`[…` line; a final line
/// other than `*** end of message` (`[ok]`, `[fail]`) is kept. `None` until the final line.
pub fn classic_reply(lines: &mut impl Iterator<Item = String>) -> Option<Vec<String>> {
    let mut out = Vec::new();
    for l in lines {
        if is_final_reply_line(&l) {
            if l != END_OF_MESSAGE {
                out.push(l);
            }
            return Some(out);
        }
        out.push(l);
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn request_words_round_trip() {
        for line in [
            "register /a",
            "register /a tcp",
            "register /a ... 10.0.0.1 12000",
            "register /img ... ... ... yarp/image",
            "unregister /a",
            "query /a",
            "list",
            "list /a",
            "set /a offers tcp text",
            "get /a offers",
            "announce /a 1",
            "bot list",
        ] {
            let c = Command::parse_line(line);
            assert_eq!(c.to_words().join(" "), line);
            assert_eq!(Command::parse_line(&c.to_raw_line()), c);
        }
        assert!(
            matches!(Command::parse_line("NAME_SERVER query /x").request, Request::Query { ref name } if name == "/x")
        );
    }

    #[test]
    fn registration_line() {
        let r = Registration::parse_line("registration name /w ip 127.0.0.1 port 10002 type tcp")
            .unwrap();
        assert_eq!(
            r,
            Registration {
                name: "/w".into(),
                host: "127.0.0.1".into(),
                port: 10002,
                carrier: "tcp".into()
            }
        );
        assert_eq!(
            r.to_line(),
            "registration name /w ip 127.0.0.1 port 10002 type tcp"
        );
        assert!(matches!(
            Registration::parse_line("registration name /w"),
            Err(RegistrationError::Shape { count: 3, .. })
        ));
        assert!(matches!(
            Registration::parse_line("registration name /w ip h port 70000 type tcp"),
            Err(RegistrationError::Port { .. })
        ));
    }

    #[test]
    fn name_ser_filter_drops_prefixes() {
        let mut f = NameSerFilter::new();
        let mut out = Vec::new();
        f.filter(b"VER query /a\nNAME_SERVER query /b\n", &mut out);
        assert_eq!(out, b"query /a\nquery /b\n");
        // Byte by byte gives the same.
        let mut f = NameSerFilter::new();
        let mut out2 = Vec::new();
        for b in b"VER query /a\nNAME_SERVER query /b\n" {
            f.filter(&[*b], &mut out2);
        }
        assert_eq!(out2, out);
    }

    #[test]
    fn line_reader_rules() {
        let mut r = LineReader::new(16, 64);
        r.push(b"a\r\nb\\\nc\n(1\n2)\n").unwrap();
        assert_eq!(r.pop_line().as_deref(), Some("a"));
        assert_eq!(r.pop_line().as_deref(), Some("bc"));
        assert_eq!(r.pop_text_bottle().unwrap().as_deref(), Some("(1\n2)"));
        // YARP's readLine: an even backslash run before LF ends the line and is kept; an odd
        // one continues it, keeping the pairs and dropping the last backslash.
        r.push(b"d\\\\\ne\\\\\\\nf\n").unwrap();
        assert_eq!(r.pop_line().as_deref(), Some("d\\\\"));
        assert_eq!(r.pop_line().as_deref(), Some("e\\\\f"));
        assert_eq!(
            r.push(&[b'x'; 17]),
            Err(FramingError::LineTooLong { limit: 16 })
        );
    }
}
