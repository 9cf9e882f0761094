//! Port administration (`docs/yarp-protocol.md` §4): the admin Bottles YARP tools send to a port
//! (`[list] [out] "/r"`, `[add] "tcp://r"`, `[del] "/r"`, `[ver]`, `[help]`, …) and the replies a
//! YARP port gives, byte for byte as the captures in `proto/vectors/` show.
//!
//! Pure: parsing requests and building replies. The ports (the `yarp` crate) decide what to do.

use crate::bottle::{Bottle, Value, Vocab};
use crate::carrier::Carrier;

/// Which side of a port a listing or route is about.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Direction {
    /// Connections into the port.
    In,
    /// Connections out of the port.
    Out,
}

/// A parsed admin request.
#[derive(Clone, Debug, PartialEq)]
pub enum AdminRequest {
    /// `[help]`: list the commands.
    Help,
    /// `[ver]`: protocol version (`yarp exists` checks the reply's first word).
    Ver,
    /// `[add] DEST [CARRIER]`: connect an output to DEST (which may carry `carrier://`).
    Add {
        /// Destination port name, rooted.
        dest: String,
        /// Carrier asked for, if any.
        carrier: Option<String>,
    },
    /// `[del] NAME`: drop the output to NAME and the input from NAME.
    Del(String),
    /// `[list] [in|out] [NAME]`: names of connections, or one connection's route.
    List {
        /// Inputs or outputs.
        direction: Direction,
        /// A port whose route to describe.
        target: Option<String>,
    },
    /// `[prop] [get] [KEY]`: user properties (we keep none).
    PropGet(Option<String>),
    /// Anything else, kept whole.
    Unknown(Bottle),
}

/// A connection between two ports as admin describes it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Route {
    /// Source port name.
    pub from: String,
    /// Destination port name.
    pub to: String,
    /// Carrier of the connection.
    pub carrier: Carrier,
}

impl Route {
    /// The `(from A) (to B) (carrier C)` description of `[list] [in|out] NAME`.
    pub fn describe(&self) -> Bottle {
        let pair = |k: &str, v: &str| Value::List(Bottle::new().with(k).with(v));
        Bottle(vec![
            pair("from", &self.from),
            pair("to", &self.to),
            pair("carrier", self.carrier.name()),
        ])
    }
}

/// A word of a request: vocabs and strings both count (a human may type `list` or `[list]`).
fn word(v: Option<&Value>) -> Option<String> {
    match v? {
        Value::Vocab(w) => Some(w.as_string()),
        Value::String(s) => Some(s.clone()),
        _ => None,
    }
}

/// Splits `carrier://name` (or `carrier:/name`) into carrier and rooted name, as YARP's
/// `Contact::fromString` does for admin destinations.
pub fn split_destination(dest: &str) -> (Option<String>, String) {
    match dest.find(":/") {
        Some(at) if !dest.starts_with('/') => {
            let carrier = dest[..at].to_string();
            let rest = &dest[at + 2..];
            let name = if rest.starts_with('/') {
                rest.to_string()
            } else {
                format!("/{rest}")
            };
            (Some(carrier), name)
        }
        _ => (None, dest.to_string()),
    }
}

impl AdminRequest {
    /// Interprets an admin Bottle.
    pub fn parse(b: &Bottle) -> AdminRequest {
        let verb = word(b.get(0)).unwrap_or_default();
        match verb.as_str() {
            "help" => AdminRequest::Help,
            "ver" => AdminRequest::Ver,
            "add" => match word(b.get(1)) {
                Some(d) => AdminRequest::Add {
                    dest: d,
                    carrier: word(b.get(2)),
                },
                None => AdminRequest::Unknown(b.clone()),
            },
            "del" => match word(b.get(1)) {
                Some(d) => AdminRequest::Del(d),
                None => AdminRequest::Unknown(b.clone()),
            },
            "list" => {
                let direction = match word(b.get(1)).as_deref() {
                    Some("in") => Direction::In,
                    Some("out") => Direction::Out,
                    _ => return AdminRequest::Unknown(b.clone()),
                };
                AdminRequest::List {
                    direction,
                    target: word(b.get(2)),
                }
            }
            "prop" if word(b.get(1)).as_deref() == Some("get") => {
                AdminRequest::PropGet(word(b.get(2)))
            }
            _ => AdminRequest::Unknown(b.clone()),
        }
    }

    /// The request as YARP tools send it (verbs as vocabs, names as strings).
    pub fn to_bottle(&self) -> Bottle {
        let v = |s: &str| Value::Vocab(Vocab::new(s));
        match self {
            AdminRequest::Help => Bottle(vec![v("help")]),
            AdminRequest::Ver => Bottle(vec![v("ver")]),
            AdminRequest::Add { dest, carrier } => {
                let mut b = Bottle(vec![v("add"), Value::String(dest.clone())]);
                if let Some(c) = carrier {
                    b.push(c.as_str());
                }
                b
            }
            AdminRequest::Del(n) => Bottle(vec![v("del"), Value::String(n.clone())]),
            AdminRequest::List { direction, target } => {
                let d = match direction {
                    Direction::In => "in",
                    Direction::Out => "out",
                };
                let mut b = Bottle(vec![v("list"), v(d)]);
                if let Some(t) = target {
                    b.push(t.as_str());
                }
                b
            }
            AdminRequest::PropGet(k) => {
                let mut b = Bottle(vec![v("prop"), v("get")]);
                if let Some(k) = k {
                    b.push(k.as_str());
                }
                b
            }
            AdminRequest::Unknown(b) => b.clone(),
        }
    }
}

/// Reply to `[ver]`: `[ver] 1 2 3`.
pub fn ver_reply() -> Bottle {
    Bottle(vec![
        Value::Vocab(Vocab::new("ver")),
        Value::Int32(1),
        Value::Int32(2),
        Value::Int32(3),
    ])
}

/// Reply to `[help]`: `[many]` and one line per command.
pub fn help_reply() -> Bottle {
    let mut b = Bottle(vec![Value::Vocab(Vocab::new("many"))]);
    for line in [
        "[help]                  # give this help",
        "[ver]                   # report protocol version information",
        "[add] $portname         # add an output connection",
        "[add] $portname $car    # add an output with a given protocol",
        "[del] $portname         # remove an input or output connection",
        "[list] [in]             # list input connections",
        "[list] [out]            # list output connections",
        "[list] [in]  $portname  # give details for input",
        "[list] [out] $portname  # give details for output",
        "[prop] [get]            # get all user-defined port properties",
    ] {
        b.push(line);
    }
    b
}

/// An `INT STRING` status reply; YARP ends the message with CR LF inside the string.
pub fn status_reply(ok: bool, message: &str) -> Bottle {
    Bottle(vec![
        Value::Int32(if ok { 0 } else { -1 }),
        Value::String(format!("{message}\r\n")),
    ])
}

/// The text of a successful `[add]`: `Added connection from ME to DEST`.
pub fn added_text(me: &str, dest: &str) -> String {
    format!("Added connection from {me} to {dest}")
}

/// The text of a successful output removal: `Removed connection from ME to DEST`.
pub fn removed_output_text(me: &str, dest: &str) -> String {
    format!("Removed connection from {me} to {dest}")
}

/// The text of a successful input removal: `Removing connection from SRC to ME`.
pub fn removed_input_text(src: &str, me: &str) -> String {
    format!("Removing connection from {src} to {me}")
}

/// Reply to `[del]`, combining the output and input outcomes as YARP does: success if either
/// removed something; the message of the one that did (or both texts).
pub fn del_reply<E: std::fmt::Display, F: std::fmt::Display>(
    output: Result<String, E>,
    input: Result<String, F>,
) -> Bottle {
    let line = |s: &dyn std::fmt::Display| format!("{s}\r\n");
    let ok = output.is_ok() || input.is_ok();
    let text = match (&output, &input) {
        (Ok(o), Err(_)) => line(o),
        (Err(_), Ok(i)) => line(i),
        (Ok(a), Ok(b)) => line(a) + &line(b),
        (Err(a), Err(b)) => line(a) + &line(b),
    };
    Bottle(vec![
        Value::Int32(if ok { 0 } else { -1 }),
        Value::String(text),
    ])
}

/// Reply to an admin command we do not know.
pub fn unknown_reply() -> Bottle {
    Bottle(vec![
        Value::Vocab(Vocab::new("fail")),
        Value::String("send [help] for list of valid commands".into()),
    ])
}

/// Whether an `INT STRING` (or legacy string) admin reply reports success, as `yarp connect`
/// decides: INT == 0, or a lone string starting with `A` or `R`.
pub fn reply_is_ok(reply: &Bottle) -> bool {
    match reply.get(0) {
        Some(Value::String(s)) => s.starts_with('A') || s.starts_with('R'),
        Some(v) => v.as_i64() == Some(0),
        None => false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn destinations() {
        assert_eq!(
            split_destination("tcp://cap/tcp/r"),
            (Some("tcp".into()), "/cap/tcp/r".into())
        );
        assert_eq!(split_destination("/r"), (None, "/r".into()));
        assert_eq!(
            split_destination("fast_tcp:/r"),
            (Some("fast_tcp".into()), "/r".into())
        );
    }

    #[test]
    fn parse_requests() {
        let b = Bottle::parse_text("[list] [out] \"/r\"");
        assert_eq!(
            AdminRequest::parse(&b),
            AdminRequest::List {
                direction: Direction::Out,
                target: Some("/r".into())
            }
        );
        assert_eq!(
            AdminRequest::parse(&Bottle::parse_text("ver")),
            AdminRequest::Ver
        );
        let add = AdminRequest::parse(&Bottle::parse_text("[add] \"/x\" text"));
        assert_eq!(add.to_bottle().to_text(), "[add] \"/x\" text");
    }

    #[test]
    fn del_combines() {
        let b = del_reply::<&str, &str>(Err("a"), Err("b"));
        assert_eq!(b.to_text(), "-1 \"a\\r\\nb\\r\\n\"");
        assert!(reply_is_ok(&del_reply::<&str, &str>(
            Ok("x".into()),
            Err("y")
        )));
    }
}
