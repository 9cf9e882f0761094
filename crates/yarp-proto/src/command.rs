//! Port commands (`docs/yarp-protocol.md` §2.6, §2.10, §5): the header that starts every message
//! payload on an escaping carrier and says what the rest is (data, admin, close, …).
//!
//! Two wire forms exist. Binary (tcp, fast_tcp): 8 bytes `LEN 7E KEY 00 01`, where `KEY != 0` is
//! the command itself and `KEY == 0` means a NUL-terminated string follows (`D 7 1600000000.5`,
//! `q`, `/dest`). Text (text, text_ack): one line. Sans-IO: pure functions over byte slices.

use std::fmt;

/// Length of the fixed binary part of a port command.
pub const BINARY_HEADER_LEN: usize = 8;

/// Longest command string we accept (an envelope or a port name); YARP has no limit, but a
/// command string longer than this is not a real command.
pub const MAX_COMMAND_STRING: usize = 64 * 1024;

/// What a message is for, as its port command says.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum PortCommand {
    /// User data follows (`D`/`d`): `reply` when the sender wants a reply (`d`), with the
    /// envelope text when the command carried one (`D <env>`).
    Data {
        /// Whether the sender waits for a reply (`d`).
        reply: bool,
        /// The raw envelope text (everything after the first two characters).
        envelope: Option<String>,
    },
    /// An administrative Bottle follows (`a`).
    Admin,
    /// Close this connection (`q`).
    Quit,
    /// Turn this connection around: the acceptor sends its output on it (`r`).
    Reverse,
    /// Legacy `/NAME`: add an output to NAME.
    AddOutput(String),
    /// Legacy `!/NAME`: remove the output to NAME.
    RemoveOutput(String),
    /// Legacy `~/NAME`: remove the input from NAME.
    RemoveInput(String),
    /// `*`: describe the port (text answer).
    Describe,
    /// `?` or `h`: help (text answer).
    Help,
    /// Anything else; the full command string.
    Unknown(String),
}

/// Why bytes are not a port command.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CommandError {
    /// The input ended before the command did; `need` more bytes at least.
    #[error("port command truncated: need {need} more bytes")]
    Truncated {
        /// Bytes still missing (a lower bound for a string command).
        need: usize,
    },
    /// Byte 4 of the binary form is not `~`.
    #[error("port command byte 4 is {0:#04x}, not '~'")]
    BadMarker(u8),
    /// The command string has no NUL within [`MAX_COMMAND_STRING`] bytes.
    #[error("port command string longer than {MAX_COMMAND_STRING} bytes")]
    TooLong,
    /// The command string is not UTF-8.
    #[error("port command string is not UTF-8")]
    NotUtf8,
    /// An empty command (no key).
    #[error("empty port command")]
    Empty,
}

impl PortCommand {
    /// Plain data without envelope and without reply (`D`), what a normal write sends.
    pub fn data() -> PortCommand {
        PortCommand::Data {
            reply: false,
            envelope: None,
        }
    }

    /// Data with an optional envelope text and a reply flag.
    pub fn data_with(reply: bool, envelope: Option<String>) -> PortCommand {
        PortCommand::Data { reply, envelope }
    }

    /// The key character: the first character of the command string.
    pub fn key(&self) -> char {
        match self {
            PortCommand::Data { reply: true, .. } => 'd',
            PortCommand::Data { reply: false, .. } => 'D',
            PortCommand::Admin => 'a',
            PortCommand::Quit => 'q',
            PortCommand::Reverse => 'r',
            PortCommand::AddOutput(_) => '/',
            PortCommand::RemoveOutput(_) => '!',
            PortCommand::RemoveInput(_) => '~',
            PortCommand::Describe => '*',
            PortCommand::Help => '?',
            PortCommand::Unknown(s) => s.chars().next().unwrap_or('\0'),
        }
    }

    /// The envelope text, for data commands that carry one.
    pub fn envelope(&self) -> Option<&str> {
        match self {
            PortCommand::Data { envelope, .. } => envelope.as_deref(),
            _ => None,
        }
    }

    /// Whether a Bottle (or other object) follows the command in the payload.
    pub fn has_body(&self) -> bool {
        matches!(self, PortCommand::Data { .. } | PortCommand::Admin)
    }

    /// The command as a string (the string form, and the text-carrier line without CR LF).
    pub fn as_string(&self) -> String {
        match self {
            PortCommand::Data {
                envelope: Some(e), ..
            } => format!("{} {}", self.key(), e),
            PortCommand::AddOutput(n) => n.clone(),
            PortCommand::RemoveOutput(n) => format!("!{n}"),
            PortCommand::RemoveInput(n) => format!("~{n}"),
            PortCommand::Unknown(s) => s.clone(),
            _ => self.key().to_string(),
        }
    }

    /// Interprets a command string (binary string form or a text line), as YARP does: the key is
    /// the first character; for data, everything after the first two characters is the envelope.
    pub fn from_command_string(s: &str) -> Result<PortCommand, CommandError> {
        let key = s.chars().next().ok_or(CommandError::Empty)?;
        let cmd = match key {
            'd' | 'D' => PortCommand::Data {
                reply: key == 'd',
                // YARP: "if the command string is longer than 2 chars, everything after the first
                // two characters is the envelope".
                envelope: s.char_indices().nth(2).map(|(at, _)| s[at..].to_string()),
            },
            'a' => PortCommand::Admin,
            'q' => PortCommand::Quit,
            'r' => PortCommand::Reverse,
            '/' => PortCommand::AddOutput(s.to_string()),
            '!' => PortCommand::RemoveOutput(s[1..].to_string()),
            '~' => PortCommand::RemoveInput(s[1..].to_string()),
            '*' => PortCommand::Describe,
            '?' | 'h' => PortCommand::Help,
            _ => PortCommand::Unknown(s.to_string()),
        };
        Ok(cmd)
    }

    /// Whether this command travels in the key-byte binary form (8 bytes) rather than the
    /// string form. YARP's ports send plain `D`/`d`/`a`/`r` as key bytes and `q`, envelopes and
    /// names as strings (checked in `proto/vectors/`: `~D\0\1` for data, `"q"` for close).
    fn uses_key_byte(&self) -> bool {
        match self {
            PortCommand::Data { envelope, .. } => envelope.is_none(),
            PortCommand::Admin | PortCommand::Reverse => true,
            _ => false,
        }
    }

    /// Length of the binary form.
    pub fn binary_len(&self) -> usize {
        if self.uses_key_byte() {
            BINARY_HEADER_LEN
        } else {
            BINARY_HEADER_LEN + self.as_string().len() + 1
        }
    }

    /// Appends the binary form (tcp, fast_tcp) to `out`.
    pub fn encode_binary(&self, out: &mut Vec<u8>) {
        if self.uses_key_byte() {
            out.extend_from_slice(&0i32.to_le_bytes());
            out.extend_from_slice(&[0x7E, self.key() as u8, 0x00, 0x01]);
        } else {
            let s = self.as_string();
            out.extend_from_slice(&((s.len() + 1) as i32).to_le_bytes());
            out.extend_from_slice(&[0x7E, 0x00, 0x00, 0x01]);
            out.extend_from_slice(s.as_bytes());
            out.push(0);
        }
    }

    /// The binary form as a new buffer.
    pub fn to_binary(&self) -> Vec<u8> {
        let mut v = Vec::with_capacity(self.binary_len());
        self.encode_binary(&mut v);
        v
    }

    /// Decodes the binary form from the start of `bytes`; returns the command and the bytes used.
    ///
    /// As YARP, the LEN field is ignored: a string command ends at its NUL.
    pub fn decode_binary(bytes: &[u8]) -> Result<(PortCommand, usize), CommandError> {
        if bytes.len() < BINARY_HEADER_LEN {
            return Err(CommandError::Truncated {
                need: BINARY_HEADER_LEN - bytes.len(),
            });
        }
        if bytes[4] != 0x7E {
            return Err(CommandError::BadMarker(bytes[4]));
        }
        let key = bytes[5];
        if key != 0 {
            let s = (key as char).to_string();
            return Ok((PortCommand::from_command_string(&s)?, BINARY_HEADER_LEN));
        }
        let rest = &bytes[BINARY_HEADER_LEN..];
        let window = &rest[..rest.len().min(MAX_COMMAND_STRING + 1)];
        match window.iter().position(|&b| b == 0) {
            Some(n) => {
                let s = std::str::from_utf8(&rest[..n]).map_err(|_| CommandError::NotUtf8)?;
                Ok((
                    PortCommand::from_command_string(s)?,
                    BINARY_HEADER_LEN + n + 1,
                ))
            }
            None if window.len() > MAX_COMMAND_STRING => Err(CommandError::TooLong),
            None => Err(CommandError::Truncated { need: 1 }),
        }
    }

    /// The text-carrier line, CR LF included.
    pub fn to_text_line(&self) -> String {
        format!("{}\r\n", self.as_string())
    }

    /// Interprets one text line (already stripped of CR/LF by the line reader).
    pub fn from_text_line(line: &str) -> Result<PortCommand, CommandError> {
        PortCommand::from_command_string(line)
    }
}

impl fmt::Display for PortCommand {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.as_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn key_byte_and_string_forms() {
        assert_eq!(
            PortCommand::data().to_binary(),
            [0, 0, 0, 0, 0x7E, b'D', 0, 1]
        );
        // The one-shot helper form `02 00 00 00 7E 00 00 01 64 00` reads as `d`.
        let (c, used) =
            PortCommand::decode_binary(&[2, 0, 0, 0, 0x7E, 0, 0, 1, b'd', 0, 9]).unwrap();
        assert_eq!((c, used), (PortCommand::data_with(true, None), 10));
        assert_eq!(
            PortCommand::Quit.to_binary(),
            [2, 0, 0, 0, 0x7E, 0, 0, 1, b'q', 0]
        );
    }

    #[test]
    fn envelope_is_after_two_chars() {
        let c = PortCommand::from_command_string("D 7 1600000000.12346").unwrap();
        assert_eq!(c.envelope(), Some("7 1600000000.12346"));
        assert_eq!(c.key(), 'D');
        assert_eq!(
            PortCommand::from_command_string("d").unwrap().envelope(),
            None
        );
        // "do" is just d, per YARP's first-char rule, but the text after two chars would be the
        // envelope only when longer than 2.
        assert_eq!(
            PortCommand::from_command_string("do").unwrap(),
            PortCommand::data_with(true, None)
        );
    }

    #[test]
    fn legacy_names() {
        assert_eq!(
            PortCommand::from_text_line("/bozo").unwrap(),
            PortCommand::AddOutput("/bozo".into())
        );
        assert_eq!(
            PortCommand::AddOutput("/bozo".into()).to_text_line(),
            "/bozo\r\n"
        );
        assert_eq!(
            PortCommand::from_text_line("!/x").unwrap(),
            PortCommand::RemoveOutput("/x".into())
        );
        assert_eq!(
            PortCommand::from_text_line("~/x").unwrap().as_string(),
            "~/x"
        );
        assert_eq!(PortCommand::from_text_line("h").unwrap(), PortCommand::Help);
        assert_eq!(PortCommand::from_text_line(""), Err(CommandError::Empty));
    }

    #[test]
    fn bad_binary() {
        assert_eq!(
            PortCommand::decode_binary(&[0, 0, 0, 0, 0x7F, b'D', 0, 1]),
            Err(CommandError::BadMarker(0x7F))
        );
        assert!(matches!(
            PortCommand::decode_binary(&[0, 0, 0]),
            Err(CommandError::Truncated { need: 5 })
        ));
        assert!(matches!(
            PortCommand::decode_binary(&[5, 0, 0, 0, 0x7E, 0, 0, 1, b'D']),
            Err(CommandError::Truncated { .. })
        ));
    }

    #[test]
    fn body_follows_either_form() {
        // Key-byte form: the body starts right after the 8 bytes.
        let key = [0, 0, 0, 0, b'~', b'd', 0, 1, 9];
        let (c, used) = PortCommand::decode_binary(&key).unwrap();
        assert_eq!((c.key(), &key[used..]), ('d', &[9u8][..]));
        // String form: the body starts after the NUL.
        let s = [2, 0, 0, 0, b'~', 0, 0, 1, b'd', 0, 7];
        let (c, used) = PortCommand::decode_binary(&s).unwrap();
        assert_eq!((c.key(), &s[used..]), ('d', &[7u8][..]));
        assert!(PortCommand::decode_binary(&[0, 0, 0, 0, b'x', b'd', 0, 1]).is_err());
        assert!(PortCommand::decode_binary(&[2, 0, 0, 0, b'~', 0, 0, 1, b'd']).is_err());
        assert!(PortCommand::decode_binary(&[1, 2, 3]).is_err());
    }

    proptest::proptest! {
        #[test]
        fn decode_binary_never_panics(payload in proptest::collection::vec(proptest::prelude::any::<u8>(), 0..64)) {
            if let Ok((_, used)) = PortCommand::decode_binary(&payload) {
                proptest::prop_assert!(used >= BINARY_HEADER_LEN && used <= payload.len());
            }
        }
    }
}
