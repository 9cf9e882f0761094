//! Where the YARP name server is, read from this machine: the process environment and the conf
//! files, as `yarp_proto::conf` says to interpret them (`docs/yarp-protocol.md` §1.1).

use std::path::Path;
use yarp_proto::address::AddressWanted;
use yarp_proto::conf::{format_conf, parse_conf, ConfEnv, ConfError, LocatedServer, ServerAddress};

/// The conf-discovery values of the process environment (`YARP_NAMESPACE`, `YARP_CONFIG_HOME`,
/// `XDG_CONFIG_HOME`, `HOME`), and `YARP_IP`.
pub fn process_env() -> ConfEnv {
    let get = |k: &str| std::env::var(k).ok();
    ConfEnv {
        yarp_namespace: get("YARP_NAMESPACE"),
        yarp_config_home: get("YARP_CONFIG_HOME"),
        xdg_config_home: get("XDG_CONFIG_HOME"),
        home: get("HOME"),
        yarp_ip: get("YARP_IP"),
    }
}

/// The address the ports of `env` should register: `YARP_IP`'s prefix when it is set, else
/// none asked for (the name server fills in the address it sees).
pub fn address_wanted(env: &ConfEnv) -> AddressWanted {
    AddressWanted::new(None, env.ip_prefix().map(String::from))
}

/// The active namespace of `env`, reading its namespace file when `YARP_NAMESPACE` does not
/// say; an unreadable file counts as absent, as in YARP.
pub fn namespace(env: &ConfEnv) -> String {
    let file = env
        .namespace_file()
        .and_then(|p| std::fs::read_to_string(p).ok());
    env.namespace_from(file.as_deref())
}

/// Finds and reads the conf file of the active namespace.
pub fn locate(env: &ConfEnv) -> Result<LocatedServer, ConfError> {
    let namespace = namespace(env);
    let path = env.conf_path(&namespace);
    let text = std::fs::read_to_string(&path).map_err(|cause| ConfError::Read {
        path: path.clone(),
        cause,
    })?;
    let address = parse_conf(&text, &path)?;
    Ok(LocatedServer {
        namespace,
        path,
        address,
    })
}

/// Writes the plain form (`HOST PORT MODE`) to `path`, creating its directory.
pub fn write_conf(path: &Path, addr: &ServerAddress) -> Result<(), ConfError> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|cause| ConfError::Write {
            path: path.to_path_buf(),
            cause,
        })?;
    }
    std::fs::write(path, format_conf(addr)).map_err(|cause| ConfError::Write {
        path: path.to_path_buf(),
        cause,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn namespace_comes_from_the_file_unless_the_environment_names_it() {
        let dir = tempfile::tempdir().unwrap();
        let mut env = ConfEnv::with_config_home(dir.path());
        assert_eq!(namespace(&env), "/root");
        std::fs::write(
            dir.path().join(yarp_proto::conf::NAMESPACE_FILE),
            "/from/file\n",
        )
        .unwrap();
        assert_eq!(namespace(&env), "/from/file");
        env.yarp_namespace = Some("/env/ns /extra".into());
        assert_eq!(namespace(&env), "/env/ns");
    }

    #[test]
    fn yarp_ip_is_a_prefix_wish_and_empty_means_none() {
        let mut env = ConfEnv::default();
        assert!(address_wanted(&env).is_empty());
        env.yarp_ip = Some(String::new());
        assert!(address_wanted(&env).is_empty());
        env.yarp_ip = Some("10.0".into());
        assert_eq!(
            address_wanted(&env),
            AddressWanted {
                ip: None,
                prefix: Some("10.0".into())
            }
        );
    }

    #[test]
    fn write_then_locate() {
        let dir = tempfile::tempdir().unwrap();
        let e = ConfEnv::with_config_home(dir.path().join("sub"));
        let addr = ServerAddress {
            host: "127.0.0.1".into(),
            port: 10123,
            mode: "yarp".into(),
        };
        write_conf(&e.conf_path("/root"), &addr).unwrap();
        assert_eq!(
            std::fs::read_to_string(dir.path().join("sub/yarp.conf")).unwrap(),
            "127.0.0.1 10123 yarp\n"
        );
        let found = locate(&e).unwrap();
        assert_eq!(found.address, addr);
        assert_eq!(found.namespace, "/root");
        let missing = locate(&ConfEnv::with_config_home(dir.path().join("none"))).unwrap_err();
        assert!(matches!(missing, ConfError::Read { .. }));
    }
}
