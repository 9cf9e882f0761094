//! Temporary stand-in for `net::nameclient::NameClient` (written on the `names` branch) with the
//! same method signatures, so the ports compile and run before that branch is merged. It speaks
//! only the raw `NAME_SERVER …` line dialogue (protocol notes §1.3 (A)). Replaced by the real
//! client at merge time.

use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

/// One `registration name N ip H port P type C` entry.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Registration {
    /// The port name.
    pub name: String,
    /// The host (an IP address in practice).
    pub host: String,
    /// The TCP port number.
    pub port: u16,
    /// The registered carrier.
    pub carrier: String,
}

/// Why a name-server request failed.
#[derive(Debug, thiserror::Error)]
pub enum NameClientError {
    /// The socket failed.
    #[error("name server {addr}: {source}")]
    Io {
        /// Server address.
        addr: String,
        /// The failure.
        source: std::io::Error,
    },
    /// The reply did not say what was asked.
    #[error("name server {addr}: {reason}")]
    Protocol {
        /// Server address.
        addr: String,
        /// What was wrong.
        reason: String,
    },
}

type Result<T> = std::result::Result<T, NameClientError>;

/// A handle on one name server (cheap to clone; connects per request).
#[derive(Clone, Debug)]
pub struct NameClient {
    host: String,
    port: u16,
}

impl NameClient {
    /// A client for the server at `host:port`.
    pub fn new(host: impl Into<String>, port: u16) -> NameClient {
        NameClient {
            host: host.into(),
            port,
        }
    }

    /// `host:port` of the server.
    pub fn addr(&self) -> String {
        format!("{}:{}", self.host, self.port)
    }

    fn io(&self, source: std::io::Error) -> NameClientError {
        NameClientError::Io {
            addr: self.addr(),
            source,
        }
    }

    async fn request(&self, words: &str) -> Result<Vec<String>> {
        let fut = async {
            let mut s = TcpStream::connect((self.host.as_str(), self.port)).await?;
            s.write_all(format!("NAME_SERVER {words}\n").as_bytes())
                .await?;
            let mut buf = Vec::new();
            let mut chunk = [0u8; 4096];
            loop {
                let n = s.read(&mut chunk).await?;
                if n == 0 {
                    break;
                }
                buf.extend_from_slice(&chunk[..n]);
                let text = String::from_utf8_lossy(&buf);
                if text
                    .split('\n')
                    .any(|l| l.trim_end().len() > 1 && (l.starts_with('*') || l.starts_with('[')))
                {
                    break;
                }
                if buf.len() > 1 << 20 {
                    break;
                }
            }
            Ok::<_, std::io::Error>(
                String::from_utf8_lossy(&buf)
                    .lines()
                    .map(|l| l.trim_end().to_string())
                    .collect(),
            )
        };
        tokio::time::timeout(Duration::from_secs(10), fut)
            .await
            .map_err(|_| self.io(std::io::ErrorKind::TimedOut.into()))?
            .map_err(|e| self.io(e))
    }

    fn registration(&self, lines: &[String], what: &str) -> Result<Option<Registration>> {
        let Some(l) = lines.iter().find(|l| l.starts_with("registration ")) else {
            return Ok(None);
        };
        let t: Vec<&str> = l.split_whitespace().collect();
        if t.len() != 9 {
            return Err(NameClientError::Protocol {
                addr: self.addr(),
                reason: format!("bad registration line for {what}: {l:?}"),
            });
        }
        let port = t[6].parse().map_err(|_| NameClientError::Protocol {
            addr: self.addr(),
            reason: format!("bad port in {l:?}"),
        })?;
        Ok(Some(Registration {
            name: t[2].into(),
            host: t[4].into(),
            port,
            carrier: t[8].into(),
        }))
    }

    fn expect(&self, r: Option<Registration>, what: &str) -> Result<Registration> {
        r.ok_or_else(|| NameClientError::Protocol {
            addr: self.addr(),
            reason: format!("no registration in reply to {what}"),
        })
    }

    /// Registers `name`; the server picks host and port number.
    pub async fn register(&self, name: &str) -> Result<Registration> {
        let lines = self.request(&format!("register {name}")).await?;
        let r = self.registration(&lines, name)?;
        self.expect(r, "register")
    }

    /// Registers `name` at an explicit host and port (carrier `tcp`).
    pub async fn register_at(&self, name: &str, host: &str, port: u16) -> Result<Registration> {
        let lines = self
            .request(&format!("register {name} tcp {host} {port}"))
            .await?;
        let r = self.registration(&lines, name)?;
        self.expect(r, "register")
    }

    /// Removes `name`.
    pub async fn unregister(&self, name: &str) -> Result<()> {
        self.request(&format!("unregister {name}"))
            .await
            .map(|_| ())
    }

    /// Looks `name` up; `None` if the server does not know it.
    pub async fn query(&self, name: &str) -> Result<Option<Registration>> {
        let lines = self.request(&format!("query {name}")).await?;
        self.registration(&lines, name)
    }

    /// Tells the server the port is up (`[ok]`).
    pub async fn announce(&self, name: &str) -> Result<()> {
        self.request(&format!("announce {name}")).await.map(|_| ())
    }
}
