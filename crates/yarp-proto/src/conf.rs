//! Where the YARP name server is: `yarp.conf` discovery as YARP 3.5 does it
//! (`docs/yarp-protocol.md` §1.1).
//!
//! The namespace comes from `YARP_NAMESPACE` (first element), else from `yarp_namespace.conf` in
//! the config dir, else `/root`. The config dir is `$YARP_CONFIG_HOME`, else
//! `${XDG_CONFIG_HOME:-$HOME/.config}/yarp`. The file is `yarp.conf` for `/root` and otherwise the
//! namespace with every non-alphanumeric character turned into `_`, plus `.conf`. The file holds
//! `HOST PORT [MODE]` (what servers write) or an ini `[name]` group with `host`, `port`, `mode`.
//!
//! Pure: the environment comes in as a [`ConfEnv`] value and file contents as text, so callers
//! (and tests) decide where they come from. Reading the process environment and the files is
//! `yarp::conf`.

use super::bottle::Bottle;
use super::names::DEFAULT_NAMESPACE;
use std::fmt;
use std::path::{Path, PathBuf};

/// The file (in the config dir) that may name the namespace.
pub const NAMESPACE_FILE: &str = "yarp_namespace.conf";
/// The conf file of the default namespace.
pub const DEFAULT_CONF_FILE: &str = "yarp.conf";

/// The few environment values conf discovery depends on (empty values count as unset).
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct ConfEnv {
    /// `YARP_NAMESPACE`.
    pub yarp_namespace: Option<String>,
    /// `YARP_CONFIG_HOME`.
    pub yarp_config_home: Option<String>,
    /// `XDG_CONFIG_HOME`.
    pub xdg_config_home: Option<String>,
    /// `HOME`.
    pub home: Option<String>,
    /// `YARP_IP`: a prefix of the address ports register (not used to find the server).
    pub yarp_ip: Option<String>,
}

fn non_empty(v: &Option<String>) -> Option<&str> {
    v.as_deref().filter(|s| !s.is_empty())
}

impl ConfEnv {
    /// An environment where only `YARP_CONFIG_HOME` is set (handy for isolated set-ups).
    pub fn with_config_home(dir: impl AsRef<Path>) -> ConfEnv {
        ConfEnv {
            yarp_config_home: Some(dir.as_ref().display().to_string()),
            ..ConfEnv::default()
        }
    }

    /// `YARP_IP`, if set and not empty: the prefix of the address ports register
    /// ([`crate::address::choose_own_address`]).
    pub fn ip_prefix(&self) -> Option<&str> {
        non_empty(&self.yarp_ip)
    }

    /// YARP's config dir, or `None` if neither `YARP_CONFIG_HOME`, `XDG_CONFIG_HOME` nor `HOME`
    /// is set (YARP then uses bare file names relative to the working directory).
    pub fn config_dir(&self) -> Option<PathBuf> {
        if let Some(d) = non_empty(&self.yarp_config_home) {
            return Some(PathBuf::from(d));
        }
        if let Some(x) = non_empty(&self.xdg_config_home) {
            return Some(Path::new(x).join("yarp"));
        }
        non_empty(&self.home).map(|h| Path::new(h).join(".config").join("yarp"))
    }

    /// A file in the config dir (or the bare name if there is none).
    pub fn config_file(&self, name: &str) -> PathBuf {
        match self.config_dir() {
            Some(d) => d.join(name),
            None => PathBuf::from(name),
        }
    }

    /// The namespace file to read, or `None` when `YARP_NAMESPACE` names the namespace (the
    /// file is then not consulted).
    pub fn namespace_file(&self) -> Option<PathBuf> {
        match non_empty(&self.yarp_namespace) {
            Some(_) => None,
            None => Some(self.config_file(NAMESPACE_FILE)),
        }
    }

    /// The active namespace: first element of `YARP_NAMESPACE`, else of the namespace file's
    /// text (`file`, what [`ConfEnv::namespace_file`] holds; `None` when it is absent or
    /// unreadable, which YARP treats alike), else `/root`.
    pub fn namespace_from(&self, file: Option<&str>) -> String {
        let text = non_empty(&self.yarp_namespace).or(file).unwrap_or_default();
        match Bottle::parse_text(text).get(0).and_then(|v| v.as_str()) {
            Some(s) if !s.is_empty() => s.to_string(),
            _ => DEFAULT_NAMESPACE.to_string(),
        }
    }

    /// Path of the conf file for `namespace`.
    pub fn conf_path(&self, namespace: &str) -> PathBuf {
        self.config_file(&conf_file_name(namespace))
    }
}

/// The conf file name for a namespace: `yarp.conf` for `/root`, else the namespace with every
/// non-alphanumeric character replaced by `_`, plus `.conf` (`/my/root` → `_my_root.conf`).
pub fn conf_file_name(namespace: &str) -> String {
    if namespace == DEFAULT_NAMESPACE {
        return DEFAULT_CONF_FILE.to_string();
    }
    let safe: String = namespace
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
        .collect();
    format!("{safe}.conf")
}

/// What a conf file says: where the name server is.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ServerAddress {
    /// Host name or IP.
    pub host: String,
    /// TCP port.
    pub port: u16,
    /// `yarp` (a YARP name server) or `ros` (a ROS master, not supported by `careful`).
    pub mode: String,
}

impl fmt::Display for ServerAddress {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}:{}", self.host, self.port)
    }
}

/// Why a conf file could not be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfError {
    /// The file could not be read (by `yarp::conf`).
    #[error("cannot read {path}: {cause}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The cause (shown in the message, so not chained as a source).
        cause: std::io::Error,
    },
    /// The file could not be written (by `yarp::conf`).
    #[error("cannot write {path}: {cause}")]
    Write {
        /// The file.
        path: PathBuf,
        /// The cause (shown in the message, so not chained as a source).
        cause: std::io::Error,
    },
    /// The contents are not a server address.
    #[error("{path}: {reason}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
}

fn parse_port(tok: &str, path: &Path, what: &str) -> Result<u16, ConfError> {
    match tok.parse::<u16>() {
        Ok(p) if p != 0 => Ok(p),
        _ => Err(ConfError::Parse {
            path: path.to_path_buf(),
            reason: format!("{what} {tok:?} is not a TCP port number"),
        }),
    }
}

/// Parses conf-file text (`path` is only used in error messages).
pub fn parse_conf(text: &str, path: &Path) -> Result<ServerAddress, ConfError> {
    let toks: Vec<&str> = text
        .split([' ', '\t', '\n', '\r', '"'])
        .filter(|t| !t.is_empty())
        .collect();
    let Some(first) = toks.first() else {
        return Err(ConfError::Parse {
            path: path.to_path_buf(),
            reason: "file is empty".into(),
        });
    };
    if first.starts_with('[') {
        return parse_ini(text, path);
    }
    if toks.len() < 2 {
        return Err(ConfError::Parse {
            path: path.to_path_buf(),
            reason: format!("expected `HOST PORT [MODE]`, found only {first:?}"),
        });
    }
    Ok(ServerAddress {
        host: toks[0].to_string(),
        port: parse_port(toks[1], path, "port (2nd word)")?,
        mode: toks.get(2).unwrap_or(&"yarp").to_string(),
    })
}

/// The ini form: a `[name]` group with `host`, `port` and optional `mode` lines.
fn parse_ini(text: &str, path: &Path) -> Result<ServerAddress, ConfError> {
    let (mut in_group, mut seen_group) = (false, false);
    let (mut host, mut port, mut mode) = (None, None, None);
    for (i, raw) in text.lines().enumerate() {
        let line = raw.trim();
        if line.is_empty() || line.starts_with('#') || line.starts_with("//") {
            continue;
        }
        if let Some(group) = line.strip_prefix('[') {
            in_group = group.trim_end_matches(']').trim() == "name";
            seen_group |= in_group;
            continue;
        }
        if !in_group {
            continue;
        }
        let mut words = line.split_whitespace();
        let key = words.next().unwrap_or("");
        let mut value = words.next().unwrap_or("");
        if value == "=" {
            value = words.next().unwrap_or("");
        }
        let value = value.trim_matches('"');
        match key {
            "host" => host = Some(value.to_string()),
            "port" => port = Some(parse_port(value, path, &format!("line {}: port", i + 1))?),
            "mode" => mode = Some(value.to_string()),
            _ => {}
        }
    }
    let missing = |what: &str| ConfError::Parse {
        path: path.to_path_buf(),
        reason: format!("no `{what}` in group [name]"),
    };
    if !seen_group {
        return Err(ConfError::Parse {
            path: path.to_path_buf(),
            reason: "ini-style file without a [name] group".into(),
        });
    }
    Ok(ServerAddress {
        host: host
            .filter(|h| !h.is_empty())
            .ok_or_else(|| missing("host"))?,
        port: port.ok_or_else(|| missing("port"))?,
        mode: mode.unwrap_or_else(|| "yarp".into()),
    })
}

/// The plain form a server writes: `HOST PORT MODE` and LF.
pub fn format_conf(addr: &ServerAddress) -> String {
    let mode = if addr.mode.is_empty() {
        "yarp"
    } else {
        &addr.mode
    };
    format!("{} {} {}\n", addr.host, addr.port, mode)
}

/// A conf file found and read (what `yarp::conf::locate` returns).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LocatedServer {
    /// The namespace (the server's port name).
    pub namespace: String,
    /// The conf file it came from.
    pub path: PathBuf,
    /// What the file says.
    pub address: ServerAddress,
}

/// The address a name server listens on when neither the command line nor the conf file says
/// and this host has no address other hosts reach: loopback.
pub const DEFAULT_SERVER_IP: &str = "127.0.0.1";

/// What the command line of a name server (`careful yarp server`) asks for.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct ServerFlags {
    /// `--ip`, if given.
    pub ip: Option<String>,
    /// `--socket`, if given.
    pub socket: Option<u16>,
    /// `--write-conf`: the server rewrites the conf file with where it listens.
    pub write_conf: bool,
}

/// Where a name server listens, and what to tell the user about how that was decided.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ServerListen {
    /// IP or host name to listen on and to register.
    pub ip: String,
    /// TCP port (0: one the system picks).
    pub port: u16,
    /// One line each, for the user: where a value came from, or why the conf file lost.
    pub notes: Vec<String>,
}

/// The conf file's server when it names a YARP one, else `None` with a note why it is
/// ignored (none when there is simply no file).
fn usable_conf<'a>(
    flags: &ServerFlags,
    found: &'a Result<LocatedServer, ConfError>,
    notes: &mut Vec<String>,
) -> Option<&'a LocatedServer> {
    let fix = if flags.write_conf {
        "--write-conf rewrites it"
    } else {
        "pass --write-conf to rewrite it"
    };
    match found {
        Ok(l) if l.address.mode == "yarp" || l.address.mode.is_empty() => Some(l),
        Ok(l) => {
            notes.push(format!(
                "{} names a {} server, not a YARP one: ignoring it ({fix})",
                l.path.display(),
                l.address.mode
            ));
            None
        }
        Err(ConfError::Read { cause, .. }) if cause.kind() == std::io::ErrorKind::NotFound => None,
        Err(e) => {
            notes.push(format!("ignoring the YARP conf file: {e} ({fix})"));
            None
        }
    }
}

/// Decides where a name server listens, as `yarpserver --read` does but without refusing to
/// start: a flag wins; without one, the conf file of the namespace gives the port, and its host
/// when `is_local(host)` (an address of this machine, so we can listen on it); otherwise
/// `own_ip`, this host's own address as a port would register it (`yarpserver` 3.5 without a
/// conf file takes a non-loopback address too), and port 10000. Every time the flags and the
/// file disagree a note says which won and what clients that read the file will do. `found` is
/// what `yarp::conf::locate` returned.
pub fn choose_server_listen(
    flags: &ServerFlags,
    found: &Result<LocatedServer, ConfError>,
    is_local: impl Fn(&str) -> bool,
    own_ip: &str,
) -> ServerListen {
    let mut notes = Vec::new();
    let conf = usable_conf(flags, found, &mut notes);
    let Some(conf) = conf else {
        return ServerListen {
            ip: flags.ip.clone().unwrap_or_else(|| own_ip.into()),
            port: flags.socket.unwrap_or(super::names::DEFAULT_PORT),
            notes,
        };
    };
    let (path, file) = (conf.path.display(), &conf.address);
    let after = if flags.write_conf {
        "--write-conf rewrites the file"
    } else {
        "clients that read the file will not find this server; pass --write-conf to rewrite it"
    };
    // What the file gave, said in one line at the end.
    let mut taken = Vec::new();
    let port = match flags.socket {
        Some(p) if p != file.port => {
            notes.push(format!(
                "--socket {p} differs from {path} (port {}): the flag wins; {after}",
                file.port
            ));
            p
        }
        Some(p) => p,
        None => {
            taken.push(format!("port {}", file.port));
            file.port
        }
    };
    let ip = match &flags.ip {
        Some(ip) if *ip != file.host => {
            notes.push(format!(
                "--ip {ip} differs from {path} (host {}): the flag wins; {after}",
                file.host
            ));
            ip.clone()
        }
        Some(ip) => ip.clone(),
        None if is_local(&file.host) => {
            taken.insert(0, format!("address {}", file.host));
            file.host.clone()
        }
        None => {
            notes.push(format!(
                "{path} names host {}, which is not an address of this machine: listening on \
                 {own_ip} instead; pass --ip, or --write-conf to rewrite the file",
                file.host
            ));
            own_ip.into()
        }
    };
    if !taken.is_empty() {
        notes.push(format!("{} from {path}", taken.join(", ")));
    }
    ServerListen { ip, port, notes }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env(ns: Option<&str>, ych: Option<&str>, xdg: Option<&str>, home: Option<&str>) -> ConfEnv {
        let s = |x: Option<&str>| x.map(String::from);
        ConfEnv {
            yarp_namespace: s(ns),
            yarp_config_home: s(ych),
            xdg_config_home: s(xdg),
            home: s(home),
            yarp_ip: None,
        }
    }

    #[test]
    fn config_dir_precedence() {
        assert_eq!(
            env(None, Some("/c"), Some("/x"), Some("/h")).config_dir(),
            Some(PathBuf::from("/c"))
        );
        assert_eq!(
            env(None, None, Some("/x"), Some("/h")).config_dir(),
            Some(PathBuf::from("/x/yarp"))
        );
        assert_eq!(
            env(None, Some(""), Some(""), Some("/h")).config_dir(),
            Some(PathBuf::from("/h/.config/yarp"))
        );
        assert_eq!(env(None, None, None, None).config_dir(), None);
        assert_eq!(
            env(None, None, None, None).conf_path("/root"),
            PathBuf::from("yarp.conf")
        );
    }

    #[test]
    fn file_names() {
        assert_eq!(conf_file_name("/root"), "yarp.conf");
        assert_eq!(conf_file_name("/my/root"), "_my_root.conf");
        assert_eq!(conf_file_name("/a-b.c"), "_a_b_c.conf");
    }

    #[test]
    fn namespace_sources() {
        let e = env(None, Some("/c"), None, None);
        assert_eq!(
            e.namespace_file(),
            Some(PathBuf::from("/c/yarp_namespace.conf"))
        );
        assert_eq!(e.namespace_from(None), "/root");
        assert_eq!(e.namespace_from(Some("")), "/root");
        assert_eq!(e.namespace_from(Some("/from/file\n")), "/from/file");
        let named = env(Some("/env/ns /extra"), Some("/c"), None, None);
        assert_eq!(named.namespace_file(), None);
        assert_eq!(named.namespace_from(Some("/from/file\n")), "/env/ns");
        // An empty YARP_NAMESPACE counts as unset.
        let empty = env(Some(""), Some("/c"), None, None);
        assert!(empty.namespace_file().is_some());
        assert_eq!(empty.namespace_from(Some("/from/file")), "/from/file");
        assert_eq!(
            e.conf_path("/from/file"),
            PathBuf::from("/c/_from_file.conf")
        );
    }

    #[test]
    fn plain_and_ini_forms() {
        let p = Path::new("t.conf");
        let a = parse_conf("127.0.0.1 10000 yarp\n", p).unwrap();
        assert_eq!(
            a,
            ServerAddress {
                host: "127.0.0.1".into(),
                port: 10000,
                mode: "yarp".into()
            }
        );
        assert_eq!(parse_conf("\"10.0.0.2\"\t10010", p).unwrap().mode, "yarp");
        assert_eq!(parse_conf("h 11311 ros", p).unwrap().mode, "ros");
        let ini = "[name]\nhost 192.168.1.4\nport = 10005\n";
        let a = parse_conf(ini, p).unwrap();
        assert_eq!((a.host.as_str(), a.port), ("192.168.1.4", 10005));
        for bad in [
            "",
            "hostonly",
            "h 0",
            "h 99999",
            "h port",
            "[other]\nhost x\n",
            "[name]\nport 1\n",
        ] {
            let e = parse_conf(bad, p).unwrap_err().to_string();
            assert!(e.starts_with("t.conf: "), "{bad:?} → {e}");
        }
    }

    fn located(text: &str) -> Result<LocatedServer, ConfError> {
        let path = PathBuf::from("/c/yarp.conf");
        parse_conf(text, &path).map(|address| LocatedServer {
            namespace: "/root".into(),
            path,
            address,
        })
    }

    fn flags(ip: Option<&str>, socket: Option<u16>) -> ServerFlags {
        ServerFlags {
            ip: ip.map(String::from),
            socket,
            write_conf: false,
        }
    }

    /// This host's own address in the tests: what `yarp::addr::own_address` would choose.
    const OWN: &str = "10.2.2.2";

    #[test]
    fn server_takes_the_conf_file_unless_a_flag_says_otherwise() {
        let local = |h: &str| h == "127.0.0.1" || h == "10.1.1.1";
        let conf = located("127.0.0.1 10350 yarp\n");
        let l = choose_server_listen(&flags(None, None), &conf, local, OWN);
        assert_eq!((l.ip.as_str(), l.port), ("127.0.0.1", 10350));
        assert_eq!(l.notes, ["address 127.0.0.1, port 10350 from /c/yarp.conf"]);

        let l = choose_server_listen(&flags(None, Some(10360)), &conf, local, OWN);
        assert_eq!((l.ip.as_str(), l.port), ("127.0.0.1", 10360));
        assert!(
            l.notes.iter().any(|n| n.contains("--socket 10360 differs")
                && n.contains("port 10350")
                && n.contains("the flag wins")),
            "{l:?}"
        );
        // The flag equal to the file: nothing to say about it.
        let l = choose_server_listen(&flags(Some("127.0.0.1"), Some(10350)), &conf, local, OWN);
        assert_eq!(l.port, 10350);
        assert!(l.notes.is_empty(), "{l:?}");

        let l = choose_server_listen(&flags(Some("10.1.1.1"), None), &conf, local, OWN);
        assert_eq!((l.ip.as_str(), l.port), ("10.1.1.1", 10350));
        assert!(l.notes.iter().any(|n| n.contains("--ip 10.1.1.1 differs")));

        // A host that is not ours: listen on our own address, and say so.
        let far = located("192.0.2.77 10400 yarp\n");
        let l = choose_server_listen(&flags(None, None), &far, local, OWN);
        assert_eq!((l.ip.as_str(), l.port), (OWN, 10400));
        assert!(l
            .notes
            .iter()
            .any(|n| n.contains("not an address of this machine")));

        // No file: the defaults, quietly. A broken or ROS file: the defaults, with a note.
        let none = Err(ConfError::Read {
            path: "/c/yarp.conf".into(),
            cause: std::io::ErrorKind::NotFound.into(),
        });
        let l = choose_server_listen(&flags(None, None), &none, local, OWN);
        assert_eq!((l.ip.as_str(), l.port, l.notes.len()), (OWN, 10000, 0));
        // Only loopback of its own: loopback.
        let l = choose_server_listen(&flags(None, None), &none, local, DEFAULT_SERVER_IP);
        assert_eq!((l.ip.as_str(), l.port), ("127.0.0.1", 10000));
        for bad in [located("hostonly"), located("127.0.0.1 11311 ros")] {
            let l = choose_server_listen(&flags(None, None), &bad, local, OWN);
            assert_eq!((l.ip.as_str(), l.port), (OWN, 10000));
            assert!(
                l.notes.len() == 1 && l.notes[0].contains("--write-conf"),
                "{l:?}"
            );
        }
    }
}
