//! The name-server text dialogue (`docs/yarp-protocol.md` §1), sans-IO: request words, the
//! `registration` line, reply rendering, the `NAME_SER` input framing, and [`NameDb`], the state
//! machine of a name server (registrations, port-number allocation, properties) with no I/O at all.
//!
//! Replies are built the way `yarpserver` builds them, as a Bottle whose first element is the
//! string `old` for a "classic" reply; [`Reply::render`] then turns that into the exact bytes the
//! real server writes (one CR LF line per element, then `*** end of message`).

use super::bottle::{Bottle, Value, Vocab};
use std::collections::{BTreeMap, BTreeSet};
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
// The name database
// ---------------------------------------------------------------------------------------------

/// Why the database could not serve a request.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum NameDbError {
    /// Every number in the server's range is in use (YARP's server exits here).
    #[error("ran out of port numbers ({min}…{max} all in use); close ports properly or run `yarp clean`")]
    OutOfPortNumbers {
        /// First number of the range.
        min: i32,
        /// Last number of the range.
        max: i32,
    },
    /// Every multicast group 224.1.x.y is in use.
    #[error("ran out of multicast groups")]
    OutOfGroups,
}

/// A name server's state: one record per port (its properties, including the registration
/// fields `carrier`, `host`, `socket`, `type`), and the allocator for numbers, temporary names
/// and multicast groups. Keys and values are kept in byte order, as yarpserver's SQLite index
/// returns them.
#[derive(Clone, Debug)]
pub struct NameDb {
    namespace: String,
    server_host: String,
    server_port: i32,
    min_port: i32,
    max_port: i32,
    ports: BTreeMap<String, BTreeMap<String, Vec<String>>>,
    last_number: i32,
    numbers: NumberPool,
    preferred: BTreeMap<String, String>,
    last_tmp: u32,
    tmp_names: NumberPool,
    last_group: i32,
    groups: NumberPool,
}

/// Identifiers handed out and given back, keyed by their text (as the triple store keys them).
#[derive(Clone, Debug, Default)]
struct NumberPool {
    in_use: BTreeSet<String>,
    free: BTreeSet<String>,
}

impl NumberPool {
    fn take(&mut self, id: &str) {
        self.free.remove(id);
        self.in_use.insert(id.to_string());
    }
    fn first_free(&self) -> Option<String> {
        self.free.iter().next().cloned()
    }
    fn release(&mut self, id: &str) {
        if self.in_use.remove(id) {
            self.free.insert(id.to_string());
        }
    }
}

/// A resolved port address inside the database (the number may be out of TCP range or
/// negative if a client registered it so).
#[derive(Clone, Debug)]
struct Contact {
    name: String,
    host: String,
    port: i32,
    carrier: String,
}

/// C's `atoi`: optional whitespace and sign, then digits; 0 when none.
fn atoi(s: &str) -> i32 {
    let t = s.trim_start();
    let (neg, digits) = match t.as_bytes().first() {
        Some(b'-') => (true, &t[1..]),
        Some(b'+') => (false, &t[1..]),
        _ => (false, t),
    };
    let mut v: i64 = 0;
    for c in digits.bytes().take_while(u8::is_ascii_digit) {
        v = (v * 10 + (c - b'0') as i64).min(i32::MAX as i64 + 1);
    }
    let v = if neg { -v } else { v };
    v.clamp(i32::MIN as i64, i32::MAX as i64) as i32
}

/// A query name split as yarpserver does: optional `carrier:/` prefix, optional
/// `/net=PREFIX` network choice, then the port name.
fn split_query_name(s: &str) -> (String, String) {
    let mut name = s;
    if let Some(mid) = name.find(":/") {
        if mid > 0 {
            name = &name[mid + 2..];
        }
    }
    if name.starts_with("/net=") || name.starts_with("/NET=") {
        if let Some(end) = name[5..].find('/') {
            let choice = name[5..5 + end].to_string();
            return (name[5 + end..].to_string(), choice);
        }
    }
    (name.to_string(), String::new())
}

impl NameDb {
    /// A fresh database for a server named `namespace` reachable at `host:port`, with `/root`
    /// (the namespace) and `fallback` registered and property `nameserver true` on the former.
    pub fn new(namespace: &str, host: &str, port: u16) -> NameDb {
        NameDb::with_base(namespace, host, port, port)
    }

    /// Like [`NameDb::new`], but numbers are handed out from `base`+2…`base`+9999 while the
    /// server registers itself at `port`.
    pub fn with_base(namespace: &str, host: &str, port: u16, base: u16) -> NameDb {
        let p = i32::from(base);
        let mut db = NameDb {
            namespace: namespace.to_string(),
            server_host: host.to_string(),
            server_port: i32::from(port),
            min_port: p + MIN_PORT_OFFSET,
            // Numbers above 65535 cannot be TCP ports; yarpserver does not clamp, we do.
            max_port: (p + MAX_PORT_OFFSET).min(65535),
            ports: BTreeMap::new(),
            last_number: p + MIN_PORT_OFFSET - 1,
            numbers: NumberPool::default(),
            preferred: BTreeMap::new(),
            last_tmp: 0,
            tmp_names: NumberPool::default(),
            last_group: 1,
            groups: NumberPool::default(),
        };
        let _ = db.apply(
            &Bottle::parse_text(&format!("register {namespace} tcp {host} {port}")),
            None,
        );
        // The fallback entry names the multicast discovery port: the default port range
        // (10000), whatever the server's own socket is.
        let fallback = format!("register fallback mcast {FALLBACK_GROUP} {DEFAULT_PORT}");
        let _ = db.apply(&Bottle::parse_text(&fallback), None);
        let _ = db.apply(
            &Bottle::parse_text(&format!("set {namespace} nameserver true")),
            None,
        );
        db
    }

    /// The server's own port name.
    pub fn namespace(&self) -> &str {
        &self.namespace
    }

    /// The range of numbers handed out to ports.
    pub fn port_range(&self) -> (i32, i32) {
        (self.min_port, self.max_port)
    }

    /// The registration of `name`, if it has one with a valid TCP port number.
    pub fn lookup(&self, name: &str) -> Option<Registration> {
        let c = self.contact(name, "")?;
        Some(Registration {
            name: c.name,
            host: c.host,
            port: u16::try_from(c.port).ok()?,
            carrier: c.carrier,
        })
    }

    /// All registered port names in list order.
    pub fn names(&self) -> Vec<String> {
        self.ports.keys().cloned().collect()
    }

    /// The values of property `key` of port `name` (byte order), if the port exists.
    pub fn property(&self, name: &str, key: &str) -> Option<Vec<String>> {
        self.ports
            .get(name)
            .map(|p| p.get(key).cloned().unwrap_or_default())
    }

    /// Runs one request (its Bottle as received) and returns the reply Bottle. `remote_host`
    /// is the IP the request came from, used when a port registers without a host.
    pub fn apply(&mut self, cmd: &Bottle, remote_host: Option<&str>) -> Result<Reply, NameDbError> {
        let command = Command::parse(cmd);
        self.execute(&command, remote_host)
    }

    /// Runs one parsed request; see [`NameDb::apply`].
    pub fn execute(
        &mut self,
        command: &Command,
        remote_host: Option<&str>,
    ) -> Result<Reply, NameDbError> {
        let bot = command.bottle_mode;
        let mut reply = Bottle::new();
        match &command.request {
            Request::Register {
                name,
                carrier,
                host,
                port,
                wire_type,
            } => {
                self.register(
                    &mut reply,
                    bot,
                    name,
                    carrier,
                    host,
                    *port,
                    wire_type,
                    remote_host,
                )?;
            }
            Request::Unregister { name } => self.unregister(&mut reply, bot, name),
            Request::Query { name } => {
                if !bot {
                    reply.push("old");
                }
                self.query_into(&mut reply, bot, false, name);
            }
            Request::List { prefix } => {
                reply.push(if bot { "ports" } else { "old" });
                let names: Vec<String> = self
                    .ports
                    .keys()
                    .filter(|n| match prefix {
                        None => true,
                        Some(p) => {
                            n.starts_with(p.as_str())
                                && (n.len() == p.len()
                                    || n.as_bytes()[p.len()] == b'/'
                                    || p.ends_with('/'))
                        }
                    })
                    .cloned()
                    .collect();
                for n in names {
                    self.query_into(&mut reply, bot, true, &n);
                }
            }
            Request::Runners => {
                reply.push(if bot { "ports" } else { "old" });
                let names: Vec<String> = self
                    .ports
                    .iter()
                    .filter(|(_, props)| {
                        props
                            .get("yarprun")
                            .is_some_and(|v| v.iter().any(|x| x == "true"))
                    })
                    .map(|(n, _)| n.clone())
                    .collect();
                for n in names {
                    self.query_into(&mut reply, bot, true, &n);
                }
            }
            Request::Set { name, key, values } => {
                if !bot {
                    reply.push("old");
                }
                if let Some(props) = self.ports.get_mut(name) {
                    let mut v = values.clone();
                    v.sort();
                    if v.is_empty() {
                        props.remove(key);
                    } else {
                        props.insert(key.clone(), v);
                    }
                    self.get_into(&mut reply, bot, name, key);
                }
            }
            Request::Get { name, key } => {
                if !bot {
                    reply.push("old");
                }
                self.get_into(&mut reply, bot, name, key);
            }
            Request::Check { name, key, value } => {
                reply.push("old");
                if let Some(props) = self.ports.get(name) {
                    let present = props.get(key).is_some_and(|v| v.iter().any(|x| x == value));
                    let mut q = Bottle::new();
                    for w in ["port", name, "property", key, "value", value, "present"] {
                        q.push(w);
                    }
                    q.push(if present { "true" } else { "false" });
                    reply.push(q);
                }
            }
            Request::Route { from, to } => {
                reply.push("old");
                let mut q = Bottle::new();
                for w in ["port", from.as_str(), "route", to.as_str(), "="] {
                    q.push(w);
                }
                q.push(format!("tcp:/{to}"));
                reply.push(q);
            }
            Request::Gc => {
                reply.push("old");
                reply.push(Bottle::new().with("garbage collection done."));
            }
            Request::Help => {
                if !bot {
                    reply.push("old");
                    reply.push("Here are some ways to use the name server:");
                }
                for line in HELP_LINES {
                    reply.push(*line);
                }
            }
            // yarpserver's subscriber part answers `announce`; with `bot` in front it never sees
            // the word and the name service does not know it.
            Request::Announce { .. } if bot => reply.push("old"),
            Request::Announce { .. } => return Ok(Reply::ok()),
            Request::Other(_) => reply.push("old"),
        }
        Ok(Reply(reply))
    }

    fn contact(&self, name: &str, net_choice: &str) -> Option<Contact> {
        let props = self.ports.get(name)?;
        let first = |k: &str| props.get(k).and_then(|v| v.first()).cloned();
        let mut host = String::new();
        if !net_choice.is_empty() {
            if let Some(ip) = props
                .get("ips")
                .and_then(|v| v.iter().find(|ip| ip.starts_with(net_choice)))
            {
                host = ip.clone();
            }
        }
        if host.is_empty() {
            host = first("host").unwrap_or_default();
        }
        if host.is_empty() {
            host = "localhost".into();
        }
        let port = first("socket").map(|s| atoi(&s)).unwrap_or(10000);
        let carrier = first("carrier").unwrap_or_else(|| "tcp".into());
        Some(Contact {
            name: name.to_string(),
            host,
            port,
            carrier,
        })
    }

    /// yarpserver's `cmdQuery`: appends the registration (classic line, or `port (name …) …`).
    fn query_into(&self, reply: &mut Bottle, bot: bool, nested: bool, raw_name: &str) {
        let (name, choice) = split_query_name(raw_name);
        let c = self.contact(&name, &choice).filter(|c| c.port >= 0);
        let mut q = Bottle::new();
        match (c, bot) {
            (Some(c), false) => {
                for w in ["registration", "name", &name, "ip", &c.host, "port"] {
                    q.push(w);
                }
                q.push(c.port);
                q.push("type");
                q.push(c.carrier);
            }
            (Some(c), true) => {
                q.push("port");
                q.push(Bottle::new().with("name").with(name.as_str()));
                q.push(Bottle::new().with("ip").with(c.host));
                q.push(Bottle::new().with("port_number").with(c.port));
                q.push(Bottle::new().with("carrier").with(c.carrier));
            }
            (None, true) => {
                q.push("port");
                q.push(Bottle::new().with("error").with(-2).with("port not known"));
            }
            (None, false) => {}
        }
        if bot && !nested {
            reply.0.extend(q.0);
        } else {
            reply.push(q);
        }
    }

    /// yarpserver's `cmdGet`: appends `port NAME property KEY = V…` (or the values alone).
    fn get_into(&self, reply: &mut Bottle, bot: bool, name: &str, key: &str) {
        let Some(props) = self.ports.get(name) else {
            return;
        };
        let values = props.get(key).cloned().unwrap_or_default();
        if bot {
            for v in values {
                reply.0.extend(Bottle::parse_text(&v).0.into_iter().take(1));
            }
        } else {
            let mut q = Bottle::new();
            for w in ["port", name, "property", key, "="] {
                q.push(w);
            }
            for v in values {
                q.push(v);
            }
            reply.push(q);
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn register(
        &mut self,
        reply: &mut Bottle,
        bot: bool,
        name: &str,
        carrier: &Option<String>,
        host: &Option<String>,
        port: Option<i32>,
        wire_type: &Option<String>,
        remote_host: Option<&str>,
    ) -> Result<(), NameDbError> {
        if self.ports.contains_key(name) {
            // A crashed port may register again: the old record simply goes.
            self.unregister(&mut Bottle::new(), bot, name);
        }
        reply.push("old");
        let carrier = carrier.clone().unwrap_or_else(|| "tcp".into());
        let mut machine = host.clone().unwrap_or_else(|| "...".into());
        if machine == "..." {
            if carrier == "topic" {
                machine = self.server_host.clone();
            } else if carrier != "mcast" {
                machine = match remote_host {
                    Some(r) if !r.is_empty() && r != "..." => r.to_string(),
                    _ => "localhost".into(),
                };
            }
        }
        let mut sock = port.unwrap_or(-1);
        if port.is_none() && carrier == "topic" {
            sock = self.server_port;
        }
        let mut name = name.to_string();
        if name == "..." || name.starts_with('=') {
            let invented = self.invent_name();
            name = if name == "..." {
                invented
            } else {
                invented + &name
            };
        }
        // Allocate before touching the record so that running out leaves no half entry.
        if machine == "..." && carrier == "mcast" {
            machine = self.allocate_group()?;
        }
        if sock == -1 || sock == 0 {
            sock = self.allocate_number(&name)?;
        }
        let mut props = BTreeMap::new();
        props.insert("carrier".to_string(), vec![carrier]);
        props.insert("host".to_string(), vec![machine]);
        props.insert("socket".to_string(), vec![sock.to_string()]);
        if let Some(t) = wire_type.as_ref().filter(|t| t.as_str() != "*") {
            props.insert("type".to_string(), vec![t.clone()]);
        }
        self.ports.insert(name.clone(), props);
        self.query_into(reply, bot, false, &name);
        Ok(())
    }

    fn unregister(&mut self, reply: &mut Bottle, bot: bool, name: &str) {
        if let Some(c) = self.contact(name, "") {
            self.tmp_names.release(&c.name);
            self.numbers.release(&c.port.to_string());
            self.groups.release(&c.host);
        }
        reply.push("old");
        if let Some(props) = self.ports.remove(name) {
            // Ports a port "owns" go with it.
            for owned in props.get("owns").cloned().unwrap_or_default() {
                self.unregister(&mut Bottle::new(), bot, &owned);
            }
        }
        self.query_into(reply, bot, false, name);
    }

    fn invent_name(&mut self) -> String {
        if let Some(n) = self.tmp_names.first_free() {
            self.tmp_names.take(&n);
            return n;
        }
        self.last_tmp += 1;
        let n = format!("/tmp/port/{}", self.last_tmp);
        self.tmp_names.take(&n);
        n
    }

    fn allocate_group(&mut self) -> Result<String, NameDbError> {
        if let Some(g) = self.groups.first_free() {
            self.groups.take(&g);
            return Ok(g);
        }
        let next = self.last_group + 1;
        let (v1, v2) = (next % 255, next / 255);
        if v2 >= 255 {
            return Err(NameDbError::OutOfGroups);
        }
        self.last_group = next;
        let g = format!("224.1.{}.{}", v2 + 1, v1 + 1);
        self.groups.take(&g);
        Ok(g)
    }

    /// yarpserver's number allocation: the name's previous number if free, else the next
    /// number of the counter, else (once the counter reached the end) the first freed number.
    fn allocate_number(&mut self, name: &str) -> Result<i32, NameDbError> {
        let mut chosen: Option<String> = None;
        if let Some((n, _)) = self.preferred.iter().find(|(_, who)| who.as_str() == name) {
            if !self.numbers.in_use.contains(n) {
                chosen = Some(n.clone());
            }
        }
        if chosen.is_none() {
            if self.last_number >= self.max_port {
                chosen = self.numbers.first_free();
                if chosen.is_none() {
                    return Err(NameDbError::OutOfPortNumbers {
                        min: self.min_port,
                        max: self.max_port,
                    });
                }
            } else {
                self.last_number += 1;
                chosen = Some(self.last_number.to_string());
            }
        }
        let n = chosen.unwrap_or_default();
        self.numbers.take(&n);
        self.preferred.insert(n.clone(), name.to_string());
        Ok(atoi(&n))
    }
}

/// The help text of `help` (yarpserver's wording).
const HELP_LINES: &[&str] = &[
    "+ help",
    "+ list [$prefix]",
    "+ register $portname",
    "+ register $portname $carrier $ipAddress $portNumber",
    "  (if you want a field set automatically, write '...')",
    "+ unregister $portname",
    "+ query $portname",
    "+ set $portname $property $value",
    "+ get $portname $property",
    "+ check $portname $property",
    "+ route $port1 $port2",
    "+ runners",
    "  (to get a list of the yarprun ports)",
];

#[cfg(test)]
mod tests {
    use super::*;

    fn run(db: &mut NameDb, line: &str) -> String {
        let r = db
            .apply(&Bottle::parse_text(line), Some("127.0.0.1"))
            .expect("request served");
        String::from_utf8(r.render(true)).expect("utf8")
    }

    fn port_of(db: &mut NameDb, line: &str) -> u16 {
        let text = run(db, line);
        Registration::parse_line(text.lines().next().unwrap())
            .unwrap()
            .port
    }

    #[test]
    fn fresh_server_lists_itself_and_fallback() {
        let mut db = NameDb::new("/root", "127.0.0.1", 10000);
        assert_eq!(
            run(&mut db, "list"),
            "registration name /root ip 127.0.0.1 port 10000 type tcp\r\n\
             registration name fallback ip 224.2.1.1 port 10000 type mcast\r\n\
             *** end of message\r\n"
        );
        assert_eq!(
            run(&mut db, "get /root nameserver"),
            "port /root property nameserver = true\r\n*** end of message\r\n"
        );
    }

    #[test]
    fn counter_starts_at_p_plus_2_and_does_not_reuse_early() {
        let mut db = NameDb::new("/root", "127.0.0.1", 10000);
        assert_eq!(port_of(&mut db, "register /a"), 10002);
        assert_eq!(port_of(&mut db, "register /b"), 10003);
        run(&mut db, "unregister /a");
        // A freed number is not handed to another name while the counter has room.
        assert_eq!(port_of(&mut db, "register /c"), 10004);
        // But the name that had it gets it back.
        assert_eq!(port_of(&mut db, "register /a"), 10002);
    }

    #[test]
    fn reregister_keeps_the_number_and_replaces_the_record() {
        let mut db = NameDb::new("/root", "127.0.0.1", 10000);
        assert_eq!(port_of(&mut db, "register /a"), 10002);
        run(&mut db, "set /a offers tcp");
        assert_eq!(port_of(&mut db, "register /a"), 10002);
        assert_eq!(db.property("/a", "offers"), Some(vec![]));
        assert_eq!(port_of(&mut db, "register /b"), 10003);
    }

    #[test]
    fn explicit_port_is_kept_and_not_reserved() {
        let mut db = NameDb::new("/root", "127.0.0.1", 10000);
        assert_eq!(
            run(&mut db, "register /x tcp 10.0.0.5 10002"),
            "registration name /x ip 10.0.0.5 port 10002 type tcp\r\n*** end of message\r\n"
        );
        assert_eq!(port_of(&mut db, "register /y"), 10002);
        assert_eq!(port_of(&mut db, "register /z ... ... -1 yarp/image"), 10003);
        assert_eq!(
            db.property("/z", "type"),
            Some(vec!["yarp/image".to_string()])
        );
    }

    #[test]
    fn after_the_range_is_used_freed_numbers_come_back() {
        let mut db = NameDb::new("/root", "127.0.0.1", 60000);
        let (min, max) = db.port_range();
        assert_eq!((min, max), (60002, 65535));
        for i in min..=max {
            assert_eq!(i32::from(port_of(&mut db, &format!("register /p{i}"))), i);
        }
        let r = db.apply(&Bottle::parse_text("register /more"), None);
        assert_eq!(r, Err(NameDbError::OutOfPortNumbers { min, max }));
        assert!(db.lookup("/more").is_none());
        run(&mut db, "unregister /p60100");
        run(&mut db, "unregister /p60050");
        assert_eq!(port_of(&mut db, "register /more"), 60050);
    }

    #[test]
    fn invented_names_and_groups() {
        let mut db = NameDb::new("/root", "127.0.0.1", 10000);
        let first = run(&mut db, "register ...");
        assert!(
            first.starts_with("registration name /tmp/port/1 ip 127.0.0.1 port 10002"),
            "{first}"
        );
        assert!(run(&mut db, "register =x").starts_with("registration name /tmp/port/2=x "));
        run(&mut db, "unregister /tmp/port/1");
        assert!(run(&mut db, "register ...").starts_with("registration name /tmp/port/1 "));
        let m = run(&mut db, "register /m mcast");
        assert!(
            m.starts_with("registration name /m ip 224.1.1.3 port "),
            "{m}"
        );
    }

    #[test]
    fn unknown_ports_and_other_words() {
        let mut db = NameDb::new("/root", "127.0.0.1", 10000);
        assert_eq!(run(&mut db, "query /nope"), "*** end of message\r\n");
        assert_eq!(run(&mut db, "unregister /nope"), "*** end of message\r\n");
        assert_eq!(run(&mut db, "set /nope k v"), "*** end of message\r\n");
        assert_eq!(run(&mut db, "frobnicate"), "*** end of message\r\n");
        assert_eq!(run(&mut db, ""), "*** end of message\r\n");
        assert_eq!(run(&mut db, "announce /x"), "[ok]\r\n");
        assert_eq!(
            run(&mut db, "gc"),
            "garbage collection done.\r\n*** end of message\r\n"
        );
        assert_eq!(
            run(&mut db, "route /a /b"),
            "port /a route /b = tcp://b\r\n*** end of message\r\n"
        );
    }

    #[test]
    fn classic_lines_drop_quotes_and_empty_entries() {
        let mut db = NameDb::new("/root", "127.0.0.1", 10000);
        let r = db
            .apply(&Bottle::parse_text("list /nothing-here"), None)
            .unwrap();
        assert!(r.is_classic());
        assert!(r.classic_lines().is_empty());
        let r = db.apply(&Bottle::parse_text("route /a /b"), None).unwrap();
        assert_eq!(
            r.classic_lines(),
            vec!["port /a route /b = tcp://b".to_string()]
        );
        assert!(!Reply::ok().is_classic());
        assert_eq!(
            Reply::ok().render(false),
            Bottle::new().with(Vocab::new("ok")).to_bytes()
        );
    }

    #[test]
    fn bottle_mode_replies() {
        let mut db = NameDb::new("/root", "127.0.0.1", 10000);
        run(&mut db, "register /w");
        assert_eq!(
            run(&mut db, "bot query /w"),
            "port (name \"/w\") (ip \"127.0.0.1\") (port_number 10002) (carrier tcp)\r\n"
        );
        assert_eq!(
            run(&mut db, "bot query /x"),
            "port (error -2 \"port not known\")\r\n"
        );
        let list = run(&mut db, "NAME_SERVER bot list");
        assert!(list.starts_with("ports (port (name \"/root\") (ip \"127.0.0.1\") (port_number 10000) (carrier tcp)) (port (name \"/w\")"), "{list}");
        run(&mut db, "set /w process 42");
        assert_eq!(run(&mut db, "bot get /w process"), "42\r\n");
    }

    #[test]
    fn list_prefix_and_property_order() {
        let mut db = NameDb::new("/root", "127.0.0.1", 10000);
        for n in ["/a", "/a/b", "/ab", "/b"] {
            run(&mut db, &format!("register {n}"));
        }
        let l = run(&mut db, "list /a");
        let names: Vec<&str> = l
            .lines()
            .filter(|x| x.starts_with("registration"))
            .filter_map(|x| x.split(' ').nth(2))
            .collect();
        assert_eq!(names, vec!["/a", "/a/b"]);
        assert_eq!(
            run(&mut db, "set /a offers tcp text fast_tcp"),
            "port /a property offers = fast_tcp tcp text\r\n*** end of message\r\n"
        );
        assert_eq!(
            run(&mut db, "check /a offers tcp"),
            "port /a property offers value tcp present true\r\n*** end of message\r\n"
        );
    }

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
