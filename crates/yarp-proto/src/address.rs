//! Which of this host's addresses a port registers (`docs/yarp-protocol.md` §1.5), as a pure
//! choice over the interfaces the caller lists: an explicit address (`--ip`), else the first
//! address that starts with a `YARP_IP` prefix, else the first IPv4 address other hosts can
//! reach. Loopback and the interfaces of containers, bridges, VPNs and virtual machines
//! (`docker*`, `br-*`, `veth*`, `virbr*`, `tun*`, `tap*`, `lxc*`, `cni*`, `flannel*`) are skipped
//! unless the explicit address or the prefix names one: on a robot's PC with Docker installed,
//! YARP registers ports at the docker bridge's 172.17.0.1, which no other host reaches
//! (yarp#2457).
//!
//! Listing the interfaces and reading `YARP_IP` are the caller's (`yarp::addr`, `yarp::conf`);
//! nothing here does I/O.

use std::fmt;
use std::net::{IpAddr, Ipv4Addr};

/// One address of one network interface of this host.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Interface {
    /// The interface's name (`eth0`, `docker0`, `lo`).
    pub name: String,
    /// One of its addresses.
    pub ip: IpAddr,
}

impl Interface {
    /// An interface address from a name and an address.
    pub fn new(name: impl Into<String>, ip: IpAddr) -> Interface {
        Interface {
            name: name.into(),
            ip,
        }
    }
}

impl fmt::Display for Interface {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} {}", self.name, self.ip)
    }
}

/// Name prefixes of interfaces that belong to containers, bridges, VPN tunnels and virtual
/// machines: their addresses are rarely reachable from the other hosts of a lab.
pub const VIRTUAL_INTERFACE_PREFIXES: &[&str] = &[
    "docker", "br-", "veth", "virbr", "tun", "tap", "lxc", "cni", "flannel",
];

/// Whether the interface named `name` is a container's, bridge's, tunnel's or virtual machine's
/// ([`VIRTUAL_INTERFACE_PREFIXES`]).
pub fn is_virtual_interface(name: &str) -> bool {
    VIRTUAL_INTERFACE_PREFIXES
        .iter()
        .any(|p| name.starts_with(p))
}

/// What the caller asks for: an explicit address, a `YARP_IP`-style prefix, or neither.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct AddressWanted {
    /// An explicit address (`--ip`): used if it is one of this host's, whatever its interface.
    pub ip: Option<String>,
    /// A prefix of the address's text (`YARP_IP`: `10.0`, `192.168.1.`, a whole address).
    pub prefix: Option<String>,
}

impl AddressWanted {
    /// Nothing asked: the name server fills in the address it sees the request come from.
    pub fn is_empty(&self) -> bool {
        self.ip.is_none() && self.prefix.is_none()
    }

    /// An explicit address or prefix (an empty prefix counts as none, as `YARP_IP=` in YARP).
    pub fn new(ip: Option<String>, prefix: Option<String>) -> AddressWanted {
        let some = |s: Option<String>| s.map(|x| x.trim().to_string()).filter(|x| !x.is_empty());
        AddressWanted {
            ip: some(ip),
            prefix: some(prefix),
        }
    }
}

/// Why the address was chosen.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Reason {
    /// The explicit address.
    Explicit,
    /// The first address that starts with the prefix.
    Prefix(String),
    /// The first IPv4 address of an interface that is neither loopback nor virtual.
    Reachable,
    /// No such address: loopback, so only this host can connect. `skipped` are the addresses
    /// passed over (virtual interfaces), for the message that says so.
    LoopbackOnly {
        /// The virtual interfaces' IPv4 addresses that were not taken.
        skipped: Vec<Interface>,
    },
}

/// The address chosen and why.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct OwnAddress {
    /// The address to register.
    pub ip: IpAddr,
    /// The interface it belongs to (`lo` for the loopback fallback when none was listed).
    pub interface: String,
    /// Why it was chosen.
    pub reason: Reason,
}

impl OwnAddress {
    /// One line for the log when the choice leaves other hosts unable to connect (only
    /// loopback was left); `None` otherwise.
    pub fn warning(&self) -> Option<String> {
        let Reason::LoopbackOnly { skipped } = &self.reason else {
            return None;
        };
        let mut s = format!(
            "no address of this host that other hosts can reach: registering {}, so only this \
             host can connect",
            self.ip
        );
        if !skipped.is_empty() {
            s.push_str(&format!(
                "; skipped {} (container, bridge or VPN interfaces: set YARP_IP to a prefix of \
                 the one the other hosts reach, e.g. YARP_IP={})",
                list(skipped),
                skipped[0].ip
            ));
        }
        Some(s)
    }
}

/// Why no address could be chosen.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum AddressError {
    /// The explicit address is not an IP address.
    #[error("--ip {ip:?} is not an IP address (give one of this host's: {})", list(.seen))]
    NotAnAddress {
        /// What was given.
        ip: String,
        /// The interfaces seen.
        seen: Vec<Interface>,
    },
    /// The explicit address belongs to no interface of this host.
    #[error("--ip {ip} is not an address of this host (its interfaces: {})", list(.seen))]
    NotLocal {
        /// What was given.
        ip: String,
        /// The interfaces seen.
        seen: Vec<Interface>,
    },
    /// No address starts with the prefix.
    #[error("YARP_IP={prefix} matches no address of this host (its interfaces: {}); set YARP_IP to a prefix of one of them, or unset it", list(.seen))]
    NoMatch {
        /// The prefix.
        prefix: String,
        /// The interfaces seen.
        seen: Vec<Interface>,
    },
}

/// `name ip, name ip, …`, or `none` for an empty list.
fn list(seen: &[Interface]) -> String {
    if seen.is_empty() {
        return "none".into();
    }
    seen.iter()
        .map(Interface::to_string)
        .collect::<Vec<_>>()
        .join(", ")
}

fn is_loopback(ip: &IpAddr) -> bool {
    match ip {
        IpAddr::V4(v4) => v4.is_loopback(),
        IpAddr::V6(v6) => v6.is_loopback(),
    }
}

/// Chooses the address to register from `interfaces` (in the order the system lists them):
///
/// 1. `wanted.ip`, if it is one of the listed addresses (any interface, loopback included);
/// 2. else, with `wanted.prefix`, the first address whose text starts with it (as YARP's
///    `YARP_IP`), preferring IPv4 and an interface that is neither loopback nor virtual, but
///    taking any that matches: a prefix that names a virtual interface's address means it;
/// 3. else the first IPv4 address of an interface that is neither loopback, nor virtual
///    ([`is_virtual_interface`]), nor link-local (169.254/16) (then a link-local one);
/// 4. else 127.0.0.1 ([`Reason::LoopbackOnly`], with the virtual addresses passed over).
///
/// YARP differs in two ways. Where it picks an address itself (`NameConfig::getHostName`, what
/// `yarpserver` registers) it takes a non-loopback IPv4 address whatever its interface, the
/// shortest in text among them; here interface order decides and bridges lose. With a
/// `YARP_IP` that matches nothing it registers the prefix text itself as the host; here that is
/// an error that names the prefix and the interfaces seen.
pub fn choose_own_address(
    interfaces: &[Interface],
    wanted: &AddressWanted,
) -> Result<OwnAddress, AddressError> {
    if let Some(ip) = &wanted.ip {
        let Ok(parsed) = ip.parse::<IpAddr>() else {
            return Err(AddressError::NotAnAddress {
                ip: ip.clone(),
                seen: interfaces.to_vec(),
            });
        };
        return match interfaces.iter().find(|i| i.ip == parsed) {
            Some(i) => Ok(OwnAddress {
                ip: parsed,
                interface: i.name.clone(),
                reason: Reason::Explicit,
            }),
            None => Err(AddressError::NotLocal {
                ip: ip.clone(),
                seen: interfaces.to_vec(),
            }),
        };
    }
    let ordinary = |i: &Interface| !is_loopback(&i.ip) && !is_virtual_interface(&i.name);
    if let Some(prefix) = &wanted.prefix {
        let matching: Vec<&Interface> = interfaces
            .iter()
            .filter(|i| i.ip.to_string().starts_with(prefix.as_str()))
            .collect();
        // Best first: IPv4 on an ordinary interface, IPv4, then any.
        let best = matching
            .iter()
            .find(|i| i.ip.is_ipv4() && ordinary(i))
            .or_else(|| matching.iter().find(|i| i.ip.is_ipv4()))
            .or_else(|| matching.first());
        return match best {
            Some(i) => Ok(OwnAddress {
                ip: i.ip,
                interface: i.name.clone(),
                reason: Reason::Prefix(prefix.clone()),
            }),
            None => Err(AddressError::NoMatch {
                prefix: prefix.clone(),
                seen: interfaces.to_vec(),
            }),
        };
    }
    let link_local = |i: &Interface| matches!(i.ip, IpAddr::V4(v4) if v4.is_link_local());
    let candidates = || {
        interfaces
            .iter()
            .filter(|i| i.ip.is_ipv4() && !i.ip.is_unspecified() && ordinary(i))
    };
    if let Some(i) = candidates()
        .find(|i| !link_local(i))
        .or_else(|| candidates().next())
    {
        return Ok(OwnAddress {
            ip: i.ip,
            interface: i.name.clone(),
            reason: Reason::Reachable,
        });
    }
    let skipped: Vec<Interface> = interfaces
        .iter()
        .filter(|i| i.ip.is_ipv4() && is_virtual_interface(&i.name))
        .cloned()
        .collect();
    let lo = interfaces
        .iter()
        .find(|i| i.ip == IpAddr::V4(Ipv4Addr::LOCALHOST))
        .map_or_else(|| "lo".to_string(), |i| i.name.clone());
    Ok(OwnAddress {
        ip: IpAddr::V4(Ipv4Addr::LOCALHOST),
        interface: lo,
        reason: Reason::LoopbackOnly { skipped },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn i(name: &str, ip: &str) -> Interface {
        Interface::new(name, ip.parse().unwrap())
    }

    /// A robot PC: loopback, Docker's bridge listed first, a container's veth, the lab's
    /// Ethernet, a VPN, and IPv6.
    fn robot_pc() -> Vec<Interface> {
        vec![
            i("lo", "127.0.0.1"),
            i("docker0", "172.17.0.1"),
            i("br-5f1c2a", "172.18.0.1"),
            i("vethab12", "169.254.10.1"),
            i("enp3s0", "10.0.0.5"),
            i("tun0", "10.8.0.2"),
            i("enp3s0", "fe80::1"),
            i("lo", "::1"),
        ]
    }

    fn want(ip: Option<&str>, prefix: Option<&str>) -> AddressWanted {
        AddressWanted::new(ip.map(String::from), prefix.map(String::from))
    }

    fn chosen(ifaces: &[Interface], w: &AddressWanted) -> String {
        choose_own_address(ifaces, w).unwrap().ip.to_string()
    }

    #[test]
    fn without_a_wish_the_lab_address_wins_over_bridges_and_loopback() {
        let c = choose_own_address(&robot_pc(), &want(None, None)).unwrap();
        assert_eq!(c.ip.to_string(), "10.0.0.5");
        assert_eq!(c.interface, "enp3s0");
        assert_eq!(c.reason, Reason::Reachable);
        assert_eq!(c.warning(), None);
    }

    #[test]
    fn each_virtual_kind_is_skipped() {
        for name in [
            "docker0",
            "br-0a1b",
            "veth9",
            "virbr0",
            "tun0",
            "tap1",
            "lxcbr0",
            "cni0",
            "flannel.1",
        ] {
            assert!(is_virtual_interface(name), "{name}");
            let ifaces = vec![
                i("lo", "127.0.0.1"),
                i(name, "172.30.0.1"),
                i("wlan0", "192.168.1.20"),
            ];
            assert_eq!(chosen(&ifaces, &want(None, None)), "192.168.1.20", "{name}");
        }
        for name in ["eth0", "enp3s0", "wlan0", "eno1", "bond0", "cfl1h1"] {
            assert!(!is_virtual_interface(name), "{name}");
        }
    }

    #[test]
    fn a_prefix_picks_its_address_even_on_a_virtual_interface() {
        let pc = robot_pc();
        assert_eq!(chosen(&pc, &want(None, Some("10.0"))), "10.0.0.5");
        // The VPN is what the lab uses: the prefix names it, so it is taken.
        let c = choose_own_address(&pc, &want(None, Some("10.8"))).unwrap();
        assert_eq!(
            (c.ip.to_string(), c.interface.as_str()),
            ("10.8.0.2".into(), "tun0")
        );
        assert_eq!(c.reason, Reason::Prefix("10.8".into()));
        assert_eq!(chosen(&pc, &want(None, Some("172.17"))), "172.17.0.1");
        // `10.` matches the Ethernet and the VPN: the ordinary interface first.
        assert_eq!(chosen(&pc, &want(None, Some("10."))), "10.0.0.5");
        // A whole address is a prefix of itself; IPv6 only when nothing IPv4 matches.
        assert_eq!(chosen(&pc, &want(None, Some("10.8.0.2"))), "10.8.0.2");
        assert_eq!(chosen(&pc, &want(None, Some("fe80"))), "fe80::1");
        assert_eq!(chosen(&pc, &want(None, Some("127"))), "127.0.0.1");
    }

    #[test]
    fn a_prefix_that_matches_nothing_names_itself_and_the_interfaces() {
        let e = choose_own_address(&robot_pc(), &want(None, Some("192.168"))).unwrap_err();
        assert!(matches!(&e, AddressError::NoMatch { prefix, .. } if prefix == "192.168"));
        let text = e.to_string();
        assert!(text.contains("YARP_IP=192.168"), "{text}");
        for seen in [
            "lo 127.0.0.1",
            "docker0 172.17.0.1",
            "enp3s0 10.0.0.5",
            "tun0 10.8.0.2",
        ] {
            assert!(text.contains(seen), "{seen} missing from {text}");
        }
        let none = choose_own_address(&[], &want(None, Some("10"))).unwrap_err();
        assert!(none.to_string().contains("interfaces: none"), "{none}");
    }

    #[test]
    fn an_explicit_address_must_be_this_hosts() {
        let pc = robot_pc();
        let c = choose_own_address(&pc, &want(Some("172.17.0.1"), Some("10.0"))).unwrap();
        assert_eq!(
            (c.ip.to_string(), c.reason),
            ("172.17.0.1".into(), Reason::Explicit)
        );
        assert_eq!(chosen(&pc, &want(Some("127.0.0.1"), None)), "127.0.0.1");
        let e = choose_own_address(&pc, &want(Some("10.0.0.99"), None)).unwrap_err();
        assert!(matches!(e, AddressError::NotLocal { .. }));
        assert!(e.to_string().contains("10.0.0.99") && e.to_string().contains("enp3s0 10.0.0.5"));
        let e = choose_own_address(&pc, &want(Some("lab-pc"), None)).unwrap_err();
        assert!(matches!(e, AddressError::NotAnAddress { .. }), "{e}");
    }

    #[test]
    fn with_only_loopback_and_bridges_it_registers_loopback_and_says_what_it_skipped() {
        let ifaces = vec![
            i("lo", "127.0.0.1"),
            i("docker0", "172.17.0.1"),
            i("lo", "::1"),
        ];
        let c = choose_own_address(&ifaces, &want(None, None)).unwrap();
        assert_eq!(c.ip.to_string(), "127.0.0.1");
        assert_eq!(c.interface, "lo");
        let w = c.warning().expect("a warning");
        assert!(
            w.contains("docker0 172.17.0.1") && w.contains("YARP_IP"),
            "{w}"
        );
        let bare = choose_own_address(&[], &want(None, None)).unwrap();
        assert_eq!(bare.ip.to_string(), "127.0.0.1");
        assert!(!bare.warning().unwrap().contains("skipped"));
    }

    #[test]
    fn link_local_is_a_last_resort() {
        let ifaces = vec![i("eth1", "169.254.3.4"), i("eth0", "192.168.7.2")];
        assert_eq!(chosen(&ifaces, &want(None, None)), "192.168.7.2");
        assert_eq!(chosen(&ifaces[..1], &want(None, None)), "169.254.3.4");
    }

    #[test]
    fn empty_wishes_count_as_none() {
        let w = AddressWanted::new(Some(" ".into()), Some(String::new()));
        assert!(w.is_empty());
        assert!(!want(None, Some("10")).is_empty());
    }
}
