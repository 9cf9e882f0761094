//! [`NameDb`]: the state machine of a name server (registrations, port-number allocation,
//! temporary names, multicast groups, properties), with no I/O at all. Requests come in as
//! Bottles ([`crate::names::Command`]), replies go out as [`Reply`] values that
//! [`Reply::render`] turns into the bytes `yarpserver` writes (`docs/yarp-protocol.md` §1.2–1.4).

use crate::bottle::Bottle;
use crate::names::{
    Command, Registration, Reply, Request, DEFAULT_PORT, FALLBACK_GROUP, MAX_PORT_OFFSET,
    MIN_PORT_OFFSET, REGISTER_REFUSED,
};
use std::collections::{BTreeMap, BTreeSet};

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

/// What a probe of a name's holder found: whether its registered address still accepted a
/// TCP connection (the server's one bounded connect attempt).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct HolderProbe {
    /// The registration probed.
    pub holder: Registration,
    /// Whether something accepted a connection at its host and port.
    pub alive: bool,
}

/// Whether a `register` that would put a name at `new_host` may replace `holder`'s
/// registration: yes when the holder is on that same host (a crashed port coming back, as YARP
/// re-registers it) or no longer accepts connections; no when a live port on another host holds
/// it (yarp#2520: YARP lets the newcomer take the name, and every later connection silently goes
/// to it while the first port runs on, unreachable by name).
pub fn may_replace(holder: &Registration, new_host: &str, holder_alive: bool) -> bool {
    holder.host == new_host || !holder_alive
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

    /// The registration that a `register` request would replace with one on another host: the
    /// server probes it ([`HolderProbe`]) before it runs the request with
    /// [`NameDb::execute_probed`]. `None` for every other request, for a name nobody holds, for a
    /// holder on the host the new registration would get, and for invented names and `mcast`
    /// or `topic` registrations (their host is not the requester's).
    pub fn holder_to_probe(
        &self,
        command: &Command,
        remote_host: Option<&str>,
    ) -> Option<Registration> {
        let Request::Register {
            name,
            carrier,
            host,
            ..
        } = &command.request
        else {
            return None;
        };
        if name == "..." || name.starts_with('=') {
            return None;
        }
        if matches!(carrier.as_deref(), Some("mcast" | "topic")) {
            return None;
        }
        let new_host = Self::requester_host(host, remote_host);
        self.lookup(name).filter(|h| h.host != new_host)
    }

    /// The host a `register` without `mcast`/`topic` records: the one given, else the
    /// requester's address (`localhost` if unknown).
    fn requester_host(host: &Option<String>, remote_host: Option<&str>) -> String {
        match (host, remote_host) {
            (Some(h), _) => h.clone(),
            (None, Some(r)) if !r.is_empty() && r != "..." => r.to_string(),
            _ => "localhost".into(),
        }
    }

    /// Runs one parsed request as [`NameDb::execute`] does, except a `register` that `probe`
    /// found would replace a live port on another host ([`may_replace`]): that one is refused,
    /// the record left as it was, with a reply line starting [`REGISTER_REFUSED`] that names the
    /// holder's address (in Bottle mode `port (error -3 "…")`). A probe of a holder that has
    /// since changed is ignored.
    pub fn execute_probed(
        &mut self,
        command: &Command,
        remote_host: Option<&str>,
        probe: Option<&HolderProbe>,
    ) -> Result<Reply, NameDbError> {
        if let (Some(p), Request::Register { name, host, .. }) = (probe, &command.request) {
            let new_host = Self::requester_host(host, remote_host);
            let current = self.lookup(name);
            if current.as_ref() == Some(&p.holder) && !may_replace(&p.holder, &new_host, p.alive) {
                return Ok(refusal(command.bottle_mode, &p.holder, &new_host));
            }
        }
        self.execute(command, remote_host)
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
                self.list_into(&mut reply, bot, self.names_under(prefix.as_deref()))
            }
            Request::Runners => self.list_into(&mut reply, bot, self.runner_names()),
            Request::Set { name, key, values } => {
                if !bot {
                    reply.push("old");
                }
                if self.set_property(name, key, values) {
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
                if let Some(line) = self.check_line(name, key, value) {
                    reply.push(line);
                }
            }
            Request::Route { from, to } => {
                reply.push("old");
                reply.push(route_line(from, to));
            }
            Request::Gc => {
                reply.push("old");
                reply.push(Bottle::new().with("garbage collection done."));
            }
            Request::Help => help_into(&mut reply, bot),
            // yarpserver's subscriber part answers `announce`; with `bot` in front it never sees
            // the word and the name service does not know it.
            Request::Announce { .. } if bot => reply.push("old"),
            Request::Announce { .. } => return Ok(Reply::ok()),
            Request::Other(_) => reply.push("old"),
        }
        Ok(Reply(reply))
    }

    /// The answer to `list` and `runners`: a `query` entry for each of `names`.
    fn list_into(&self, reply: &mut Bottle, bot: bool, names: Vec<String>) {
        reply.push(if bot { "ports" } else { "old" });
        for n in names {
            self.query_into(reply, bot, true, &n);
        }
    }

    /// The registered names `list PREFIX` shows: all, or those at or below `prefix`.
    fn names_under(&self, prefix: Option<&str>) -> Vec<String> {
        self.ports
            .keys()
            .filter(|n| match prefix {
                None => true,
                Some(p) => {
                    n.starts_with(p)
                        && (n.len() == p.len() || n.as_bytes()[p.len()] == b'/' || p.ends_with('/'))
                }
            })
            .cloned()
            .collect()
    }

    /// The names whose `yarprun` property is `true` (what `runners` lists).
    fn runner_names(&self) -> Vec<String> {
        self.ports
            .iter()
            .filter(|(_, props)| {
                props
                    .get("yarprun")
                    .is_some_and(|v| v.iter().any(|x| x == "true"))
            })
            .map(|(n, _)| n.clone())
            .collect()
    }

    /// Sets (or, with no values, removes) property `key` of `name`, values sorted as the
    /// server stores them; false when `name` is not registered.
    fn set_property(&mut self, name: &str, key: &str, values: &[String]) -> bool {
        let Some(props) = self.ports.get_mut(name) else {
            return false;
        };
        let mut v = values.to_vec();
        v.sort();
        if v.is_empty() {
            props.remove(key);
        } else {
            props.insert(key.to_string(), v);
        }
        true
    }

    /// The `check` answer line (`port N property K value V present true|false`), or `None` when
    /// `name` is not registered.
    fn check_line(&self, name: &str, key: &str, value: &str) -> Option<Bottle> {
        let props = self.ports.get(name)?;
        let present = props.get(key).is_some_and(|v| v.iter().any(|x| x == value));
        let mut q = Bottle::new();
        for w in ["port", name, "property", key, "value", value, "present"] {
            q.push(w);
        }
        q.push(if present { "true" } else { "false" });
        Some(q)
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

/// The reply to a `register` refused because a live port on another host holds the name.
fn refusal(bot: bool, holder: &Registration, new_host: &str) -> Reply {
    let why = format!(
        "{name} is held by a live port at {host}:{port} (another host than {new_host}); close \
         that port or choose another name (if it is stale, `yarp name unregister {name}` frees it)",
        name = holder.name,
        host = holder.host,
        port = holder.port,
    );
    if bot {
        let err = Bottle::new().with("error").with(-3).with(why.as_str());
        return Reply(Bottle::new().with("port").with(err));
    }
    Reply(
        Bottle::new()
            .with("old")
            .with(format!("{REGISTER_REFUSED} {why}")),
    )
}

/// The `route` answer line: yarpserver always names a tcp route.
fn route_line(from: &str, to: &str) -> Bottle {
    let mut q = Bottle::new();
    for w in ["port", from, "route", to, "="] {
        q.push(w);
    }
    q.push(format!("tcp:/{to}"));
    q
}

/// The `help` answer: yarpserver's lines, with its heading in the classic form.
fn help_into(reply: &mut Bottle, bot: bool) {
    if !bot {
        reply.push("old");
        reply.push("Here are some ways to use the name server:");
    }
    for line in HELP_LINES {
        reply.push(*line);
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
    use crate::bottle::Vocab;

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

    /// A port's open as YARP's does it (§1.5): the full register form with its host, then the
    /// four `set`s; the server answers `get` for each and `query /net=PREFIX/name` picks the
    /// address in `ips` that starts with PREFIX, as yarpserver's `ParseName` and `query` do.
    #[test]
    fn ports_properties_and_network_choice() {
        let mut db = NameDb::new("/root", "10.0.0.1", 10000);
        assert_eq!(
            run(&mut db, "register /cam ... 10.0.0.5 ..."),
            "registration name /cam ip 10.0.0.5 port 10002 type tcp\r\n*** end of message\r\n"
        );
        run(
            &mut db,
            "set /cam offers tcp fast_tcp text text_ack udp http",
        );
        run(
            &mut db,
            "set /cam accepts tcp fast_tcp text text_ack udp http",
        );
        assert_eq!(
            run(&mut db, "set /cam ips 127.0.0.1 10.0.0.5 192.168.9.5 fe80::1"),
            "port /cam property ips = 10.0.0.5 127.0.0.1 192.168.9.5 fe80::1\r\n*** end of message\r\n"
        );
        run(&mut db, "set /cam process 4242");
        assert_eq!(
            run(&mut db, "get /cam process"),
            "port /cam property process = 4242\r\n*** end of message\r\n"
        );
        assert_eq!(
            run(&mut db, "get /cam accepts"),
            "port /cam property accepts = fast_tcp http tcp text text_ack udp\r\n*** end of message\r\n"
        );
        assert_eq!(run(&mut db, "bot get /cam process"), "4242\r\n");
        let q = |db: &mut NameDb, name: &str| {
            let text = run(db, &format!("query {name}"));
            Registration::parse_line(text.lines().next().unwrap()).unwrap()
        };
        // The registration line names the port without the qualifier, at the chosen address.
        let r = q(&mut db, "/net=192.168/cam");
        assert_eq!(
            (r.name.as_str(), r.host.as_str(), r.port),
            ("/cam", "192.168.9.5", 10002)
        );
        assert_eq!(q(&mut db, "/NET=127/cam").host, "127.0.0.1");
        assert_eq!(q(&mut db, "tcp://net=192.168.9./cam").host, "192.168.9.5");
        // No address matches, or an empty choice: the registered host.
        assert_eq!(q(&mut db, "/net=172.17/cam").host, "10.0.0.5");
        assert_eq!(q(&mut db, "/net=/cam").host, "10.0.0.5");
        assert_eq!(q(&mut db, "/cam").host, "10.0.0.5");
        // `/net=` without a closing slash is just a name.
        assert_eq!(run(&mut db, "query /net=10"), "*** end of message\r\n");
        // A port without `ips` keeps its host whatever the choice.
        run(&mut db, "register /old");
        assert_eq!(q(&mut db, "/net=10.0/old").host, "127.0.0.1");
    }

    fn cmd(line: &str) -> Command {
        Command::parse_line(line)
    }

    #[test]
    fn only_a_register_from_another_host_over_a_held_name_is_probed() {
        let mut db = NameDb::new("/root", "10.0.0.1", 10000);
        db.apply(&Bottle::parse_text("register /foo"), Some("10.0.0.2"))
            .unwrap();
        let holder = db.lookup("/foo").unwrap();
        assert_eq!(holder.host, "10.0.0.2");
        let probe = |c: &str, from: &str| db.holder_to_probe(&cmd(c), Some(from));
        assert_eq!(probe("register /foo", "10.0.0.3"), Some(holder.clone()));
        assert_eq!(
            probe("register /foo ... 10.0.0.3 ...", "10.0.0.2"),
            Some(holder.clone())
        );
        assert_eq!(
            probe("NAME_SERVER register /foo tcp", "10.0.0.3"),
            Some(holder)
        );
        // The same host coming back, a free name, other requests, invented names, mcast.
        assert_eq!(probe("register /foo", "10.0.0.2"), None);
        assert_eq!(probe("register /foo ... 10.0.0.2 10020", "10.0.0.3"), None);
        assert_eq!(probe("register /bar", "10.0.0.3"), None);
        assert_eq!(probe("query /foo", "10.0.0.3"), None);
        assert_eq!(probe("unregister /foo", "10.0.0.3"), None);
        assert_eq!(probe("register ...", "10.0.0.3"), None);
        assert_eq!(probe("register /foo mcast", "10.0.0.3"), None);
    }

    #[test]
    fn a_live_holder_elsewhere_keeps_its_name_a_dead_one_loses_it() {
        let mut db = NameDb::new("/root", "10.0.0.1", 10000);
        db.apply(&Bottle::parse_text("register /foo"), Some("10.0.0.2"))
            .unwrap();
        db.apply(&Bottle::parse_text("set /foo process 7"), None)
            .unwrap();
        let holder = db.lookup("/foo").unwrap();
        let alive = HolderProbe {
            holder: holder.clone(),
            alive: true,
        };
        assert!(!may_replace(&holder, "10.0.0.3", true));
        assert!(may_replace(&holder, "10.0.0.3", false));
        assert!(may_replace(&holder, "10.0.0.2", true));
        let r = db
            .execute_probed(&cmd("register /foo"), Some("10.0.0.3"), Some(&alive))
            .unwrap();
        let text = String::from_utf8(r.render(true)).unwrap();
        let first = text.lines().next().unwrap();
        assert!(first.starts_with(REGISTER_REFUSED), "{text}");
        assert!(first.contains("10.0.0.2:10002"), "{text}");
        assert!(crate::names::is_final_reply_line(first));
        assert_eq!(
            crate::names::register_refusal(&r.classic_lines()).as_deref(),
            Some(first[REGISTER_REFUSED.len()..].trim())
        );
        // Nothing changed: same record, properties kept, no number handed out.
        assert_eq!(db.lookup("/foo"), Some(holder.clone()));
        assert_eq!(db.property("/foo", "process"), Some(vec!["7".to_string()]));
        let bot = db
            .execute_probed(&cmd("bot register /foo"), Some("10.0.0.3"), Some(&alive))
            .unwrap();
        assert!(
            bot.0.to_text().starts_with("port (error -3 "),
            "{}",
            bot.0.to_text()
        );
        // The same host re-registering is allowed whatever the probe said.
        let r = db
            .execute_probed(&cmd("register /foo"), Some("10.0.0.2"), Some(&alive))
            .unwrap();
        assert!(r.classic_lines()[0].starts_with("registration name /foo ip 10.0.0.2"));
        // A dead holder elsewhere: the newcomer takes the name (and its number).
        let holder = db.lookup("/foo").unwrap();
        let dead = HolderProbe {
            holder,
            alive: false,
        };
        let r = db
            .execute_probed(&cmd("register /foo"), Some("10.0.0.3"), Some(&dead))
            .unwrap();
        assert_eq!(
            r.classic_lines(),
            ["registration name /foo ip 10.0.0.3 port 10002 type tcp"]
        );
        // A probe of a holder that has changed since is not applied to the new one.
        let stale = HolderProbe {
            holder: Registration::parse_line(
                "registration name /foo ip 10.0.0.9 port 10002 type tcp",
            )
            .unwrap(),
            alive: true,
        };
        let r = db
            .execute_probed(&cmd("register /foo"), Some("10.0.0.4"), Some(&stale))
            .unwrap();
        assert!(r.classic_lines()[0].contains("ip 10.0.0.4"));
    }
}
