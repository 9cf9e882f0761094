//! `careful yarp …`: YARP tools built on the library. This file holds the nested command enum
//! (other tools add their variants to [`YarpCommand`]) and the name-server commands:
//! `careful yarp server` (an embedded `yarpserver`) and `careful yarp name …` (like `yarp name`).

use super::yarp_io::NameServerArg;
use anyhow::{bail, Context};
use clap::{Args, Subcommand};
use std::process::ExitCode;
use yarp::nameserver::{NameServer, NameServerConfig};
use yarp_proto::conf::{self, ServerAddress, ServerFlags};
use yarp_proto::names::{Registration, END_OF_MESSAGE};

/// The `careful yarp` sub-commands.
#[derive(Subcommand, Debug)]
pub enum YarpCommand {
    /// Runs a YARP name server (like `yarpserver`) until Ctrl-C or SIGTERM.
    Server(ServerArgs),
    /// Finds the name server by multicast (like `yarp detect`).
    Detect(DetectArgs),
    /// Asks the name server (like `yarp name …`).
    #[command(subcommand)]
    Name(NameCommand),
    /// Opens an input port and prints what arrives (like `yarp read`).
    Read(super::yarp_io::ReadArgs),
    /// Opens an output port and sends each stdin line as a Bottle (like `yarp write`).
    Write(super::yarp_io::WriteArgs),
    /// Connects two ports (like `yarp connect`).
    Connect(super::yarp_io::ConnectArgs),
    /// Disconnects two ports (like `yarp disconnect`).
    Disconnect(super::yarp_io::DisconnectArgs),
    /// Sends each stdin line to a port and prints the reply (like `yarp rpc`).
    Rpc(super::yarp_io::RpcArgs),
}

/// Options of `careful yarp server`.
#[derive(Args, Debug)]
pub struct ServerArgs {
    /// TCP port to listen on (also the base of the port-number range, P+2…P+9999); default:
    /// the port in the namespace's YARP conf file, else 10000.
    #[arg(long)]
    pub socket: Option<u16>,
    /// IP address to listen on and to register; other machines need a non-loopback address.
    /// Default: the conf file's host if it is an address of this machine, else this host's own
    /// address as a port registers it (`YARP_IP` prefix honoured; loopback, docker, veth and VPN
    /// interfaces skipped), else 127.0.0.1. Naming any address of this host, a bridge's too, wins.
    #[arg(long)]
    pub ip: Option<String>,
    /// Write `IP SOCKET yarp` to the YARP conf file of the namespace so clients find the server.
    #[arg(long)]
    pub write_conf: bool,
    /// Most connections served at once.
    #[arg(long, default_value_t = yarp::nameserver::DEFAULT_MAX_CONNECTIONS)]
    pub max_connections: usize,
}

/// Options of `careful yarp detect`.
#[derive(Args, Debug)]
pub struct DetectArgs {
    /// Write the server found to the namespace's YARP conf file, so clients use it.
    #[arg(long)]
    pub write: bool,
    /// Seconds to wait for an answer.
    #[arg(long, default_value_t = 3.0)]
    pub timeout: f64,
    /// Address of the interface to ask on (default: the one the route to 224.2.1.1 takes).
    #[arg(long, default_value = "0.0.0.0")]
    pub ip: std::net::Ipv4Addr,
}

/// `careful yarp name` sub-commands.
#[derive(Subcommand, Debug)]
pub enum NameCommand {
    /// Lists every registration.
    List(NameServerArg),
    /// Shows where a port is.
    Query {
        /// Port name.
        name: String,
        /// Which name server to ask.
        #[command(flatten)]
        server: NameServerArg,
    },
    /// Registers a port name (server-chosen address, or HOST and PORT).
    Register {
        /// Port name.
        name: String,
        /// Host to register (requires PORT).
        host: Option<String>,
        /// Port number to register.
        port: Option<u16>,
        /// Which name server to ask.
        #[command(flatten)]
        server: NameServerArg,
    },
    /// Removes a registration.
    Unregister {
        /// Port name.
        name: String,
        /// Which name server to ask.
        #[command(flatten)]
        server: NameServerArg,
    },
}

/// Runs one `careful yarp …` command.
pub fn run(cmd: YarpCommand) -> anyhow::Result<ExitCode> {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    rt.block_on(async move {
        match cmd {
            YarpCommand::Server(args) => server(args).await,
            YarpCommand::Detect(args) => detect(args).await,
            YarpCommand::Name(n) => name(n).await,
            YarpCommand::Read(a) => super::yarp_io::read(a).await,
            YarpCommand::Write(a) => super::yarp_io::write(a).await,
            YarpCommand::Connect(a) => super::yarp_io::connect(a).await,
            YarpCommand::Disconnect(a) => super::yarp_io::disconnect(a).await,
            YarpCommand::Rpc(a) => super::yarp_io::rpc_session(a).await,
        }
    })
}

async fn detect(args: DetectArgs) -> anyhow::Result<ExitCode> {
    let env = yarp::conf::process_env();
    let namespace = yarp::conf::namespace(&env);
    let (group, port) = yarp_proto::discovery::DISCOVERY_GROUP;
    let wait = std::time::Duration::from_secs_f64(args.timeout.clamp(0.1, 600.0));
    let found = yarp::discovery::detect(&namespace, args.ip, wait)
        .await
        .with_context(|| {
            format!(
                "cannot ask on the multicast group {group}:{port} from {} (does this host have \
                 a multicast route? `ip route add 224.0.0.0/4 dev IFACE`)",
                args.ip
            )
        })?;
    let Some(reg) = found else {
        eprintln!(
            "no name server for {namespace} answered on {group}:{port} within {:.1} s; multicast \
             may not cross between these hosts: write the server's address to the conf file by \
             hand (`HOST PORT yarp` in {})",
            wait.as_secs_f64(),
            env.conf_path(&namespace).display()
        );
        return Ok(ExitCode::from(1));
    };
    println!(
        "{} is available at ip {} port {}",
        reg.name, reg.host, reg.port
    );
    if args.write {
        let path = env.conf_path(&namespace);
        let sa = ServerAddress {
            host: reg.host.clone(),
            port: reg.port,
            mode: "yarp".into(),
        };
        yarp::conf::write_conf(&path, &sa)?;
        println!("wrote {}", path.display());
    }
    Ok(ExitCode::SUCCESS)
}

async fn server(args: ServerArgs) -> anyhow::Result<ExitCode> {
    let env = yarp::conf::process_env();
    let namespace = yarp::conf::namespace(&env);
    let flags = ServerFlags {
        ip: args.ip,
        socket: args.socket,
        write_conf: args.write_conf,
    };
    let own_ip = match &flags.ip {
        // Not needed, and a YARP_IP that matches nothing must not stop an explicit --ip.
        Some(_) => conf::DEFAULT_SERVER_IP.to_string(),
        None => own_ip(&env)?,
    };
    let listen =
        conf::choose_server_listen(&flags, &yarp::conf::locate(&env), is_local_host, &own_ip);
    for note in &listen.notes {
        eprintln!("{note}");
    }
    let config = NameServerConfig {
        namespace: namespace.clone(),
        registered_host: Some(listen.ip.clone()),
        max_connections: args.max_connections,
        ..NameServerConfig::default()
    };
    // As yarpserver, on every interface when the address is one other hosts reach, so clients
    // on this host can come through 127.0.0.1 too (they are registered at listen.ip); a server
    // on loopback stays there.
    let bind_ip = match listen.ip.parse::<std::net::IpAddr>() {
        Ok(ip) if ip.is_loopback() => listen.ip.as_str(),
        Ok(std::net::IpAddr::V6(_)) => "::",
        _ => "0.0.0.0",
    };
    let handle = NameServer::bind_with((bind_ip, listen.port), config)
        .await
        .with_context(|| {
            format!(
                "cannot listen on {}:{} (another name server there? pick another with --socket)",
                listen.ip, listen.port
            )
        })?;
    let addr = handle.local_addr();
    if args.write_conf {
        let path = env.conf_path(&namespace);
        let sa = ServerAddress {
            host: listen.ip.clone(),
            port: addr.port(),
            mode: "yarp".into(),
        };
        yarp::conf::write_conf(&path, &sa)?;
        eprintln!(
            "wrote {} ({})",
            path.display(),
            conf::format_conf(&sa).trim_end()
        );
    }
    eprintln!(
        "name server {namespace} at tcp://{}:{}/ (listening on {addr}; Ctrl-C stops it)",
        listen.ip,
        addr.port()
    );
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        .context("installing the SIGTERM handler")?;
    tokio::select! {
        r = tokio::signal::ctrl_c() => r.context("waiting for Ctrl-C")?,
        _ = term.recv() => {}
    }
    handle.shutdown().await;
    eprintln!("name server stopped");
    Ok(ExitCode::SUCCESS)
}

/// This host's address for a server that is not told where to listen: as a port's
/// (`YARP_IP` honoured; no loopback, no docker, veth or VPN interface unless the prefix names
/// one), loopback when there is no other. Says so when other hosts cannot reach it.
fn own_ip(env: &yarp_proto::conf::ConfEnv) -> anyhow::Result<String> {
    let (own, warning) = yarp::addr::own_address_or_loopback(&yarp::conf::address_wanted(env))
        .map_err(|e| anyhow::anyhow!("{e} (or pass --ip)"))?;
    if let Some(w) = warning {
        eprintln!("{w} (pass --ip with the address other hosts should use)");
    }
    Ok(own.ip.to_string())
}

/// Whether `host` names an address of this machine: one a socket can be bound to (what
/// `yarpserver --read` checks before it listens on the conf file's host). The unspecified
/// address counts as not local: clients cannot be sent to it.
fn is_local_host(host: &str) -> bool {
    use std::net::ToSocketAddrs;
    let Ok(addrs) = (host, 0u16).to_socket_addrs() else {
        return false;
    };
    addrs
        .filter(|a| !a.ip().is_unspecified())
        .any(|a| std::net::UdpSocket::bind((a.ip(), 0)).is_ok())
}

fn print_registration(r: &Registration) {
    println!("{}", r.to_line());
}

async fn name(cmd: NameCommand) -> anyhow::Result<ExitCode> {
    match cmd {
        NameCommand::List(server) => {
            for r in server.client()?.list().await? {
                print_registration(&r);
            }
            println!("{END_OF_MESSAGE}");
        }
        NameCommand::Query { name, server } => match server.client()?.query(&name).await? {
            Some(r) => print_registration(&r),
            None => {
                eprintln!("{name} is not registered (`careful yarp name list` shows what is)");
                return Ok(ExitCode::FAILURE);
            }
        },
        NameCommand::Register {
            name,
            host,
            port,
            server,
        } => {
            let client = server.client()?;
            let r = match (host, port) {
                (None, None) => client.register(&name).await?,
                (Some(h), Some(p)) => client.register_at(&name, &h, p).await?,
                _ => bail!("register {name}: give both HOST and PORT, or neither"),
            };
            print_registration(&r);
        }
        NameCommand::Unregister { name, server } => {
            server.client()?.unregister(&name).await?;
            println!("{END_OF_MESSAGE}");
        }
    }
    Ok(ExitCode::SUCCESS)
}
