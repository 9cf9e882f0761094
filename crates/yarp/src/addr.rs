//! This host's network addresses, listed by the system (`if-addrs`), and the one a port or the
//! embedded name server registers, chosen by the pure [`yarp_proto::address`] rules
//! (`YARP_IP`, `--ip`, bridges and loopback skipped).

use std::io;
use std::net::IpAddr;
use yarp_proto::address::{choose_own_address, AddressError, AddressWanted, Interface, OwnAddress};

/// Why this host's address could not be chosen.
#[derive(Debug, thiserror::Error)]
pub enum OwnAddressError {
    /// The system would not list the interfaces.
    #[error("cannot list this host's network interfaces: {0}")]
    Interfaces(io::Error),
    /// No address fits what was asked.
    #[error(transparent)]
    Choice(#[from] AddressError),
}

/// Every address of every interface of this host, in the order the system lists them.
pub fn interfaces() -> io::Result<Vec<Interface>> {
    Ok(if_addrs::get_if_addrs()?
        .into_iter()
        .map(|i| {
            let ip = i.ip();
            Interface::new(i.name, ip)
        })
        .collect())
}

/// The address to register, chosen from this host's interfaces as `wanted` asks
/// ([`choose_own_address`]).
pub fn own_address(wanted: &AddressWanted) -> Result<OwnAddress, OwnAddressError> {
    let seen = interfaces().map_err(OwnAddressError::Interfaces)?;
    Ok(choose_own_address(&seen, wanted)?)
}

/// The address a server registers when nobody names one: [`own_address`], or loopback when the
/// interfaces cannot be listed; with the line to tell the user when other hosts cannot reach it
/// (`None` when they can). Only a choice that fits nothing (a `YARP_IP` no address starts with)
/// is an error.
pub fn own_address_or_loopback(
    wanted: &AddressWanted,
) -> Result<(OwnAddress, Option<String>), AddressError> {
    match own_address(wanted) {
        Ok(own) => {
            let warning = own.warning();
            Ok((own, warning))
        }
        Err(OwnAddressError::Interfaces(e)) => {
            let own = OwnAddress {
                ip: IpAddr::V4(std::net::Ipv4Addr::LOCALHOST),
                interface: "lo".into(),
                reason: yarp_proto::address::Reason::LoopbackOnly {
                    skipped: Vec::new(),
                },
            };
            let warning = format!(
                "cannot list this host's network interfaces ({e}): registering 127.0.0.1, so only \
                 this host can connect"
            );
            Ok((own, Some(warning)))
        }
        Err(OwnAddressError::Choice(e)) => Err(e),
    }
}

/// Every address of this host as text, each once, in the order the system lists them: a
/// port's `ips` property (`set NAME ips …`), which `query /net=PREFIX/NAME` chooses from. As
/// YARP writes them: IPv6 link-local addresses with their `%` scope (`fe80::fc:ff:fe00:1%4`,
/// `proto/vectors/bottles-tcp.txt` connection 3).
pub fn local_ips() -> io::Result<Vec<String>> {
    let mut out: Vec<String> = Vec::new();
    for i in if_addrs::get_if_addrs()? {
        let text = match (i.ip(), i.index) {
            (IpAddr::V6(v6), Some(scope)) if v6.is_unicast_link_local() => format!("{v6}%{scope}"),
            (ip, _) => ip.to_string(),
        };
        if !out.contains(&text) {
            out.push(text);
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn this_host_lists_loopback_and_chooses_one_of_its_own_addresses() {
        let seen = interfaces().unwrap();
        assert!(
            seen.iter().any(|i| i.ip.is_loopback()),
            "no loopback address in {seen:?}"
        );
        let chosen = own_address(&AddressWanted::default()).unwrap();
        assert!(
            seen.iter().any(|i| i.ip == chosen.ip),
            "{chosen:?} not in {seen:?}"
        );
        let lo = own_address(&AddressWanted::new(None, Some("127.".into()))).unwrap();
        assert!(lo.ip.is_loopback());
        assert!(local_ips().unwrap().contains(&"127.0.0.1".to_string()));
        let e = own_address(&AddressWanted::new(None, Some("300.".into()))).unwrap_err();
        assert!(e.to_string().contains("YARP_IP=300."), "{e}");
    }
}
