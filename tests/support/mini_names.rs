//! A minimal in-test name server (raw `NAME_SERVER` lines: register, query, unregister,
//! announce, list), used until the embedded server of the `names` branch is merged. Port numbers
//! are found by binding port 0 on loopback, so tests never collide.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use tokio::io::{AsyncBufReadExt, AsyncWriteExt, BufReader};
use tokio::net::TcpListener;

/// A running mini name server.
pub struct MiniNames {
    /// Its address.
    pub addr: SocketAddr,
    db: Arc<Mutex<BTreeMap<String, u16>>>,
    task: tokio::task::JoinHandle<()>,
}

impl MiniNames {
    /// Starts one on 127.0.0.1 port 0.
    pub async fn start() -> MiniNames {
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let db: Arc<Mutex<BTreeMap<String, u16>>> = Arc::default();
        let db2 = db.clone();
        let task = tokio::spawn(async move {
            loop {
                let Ok((s, _)) = listener.accept().await else {
                    return;
                };
                let db = db2.clone();
                tokio::spawn(async move {
                    let (r, mut w) = s.into_split();
                    let mut lines = BufReader::new(r).lines();
                    while let Ok(Some(line)) = lines.next_line().await {
                        let reply = answer(&db, &line).await;
                        if w.write_all(reply.as_bytes()).await.is_err() {
                            return;
                        }
                    }
                });
            }
        });
        MiniNames { addr, db, task }
    }

    /// Whether `name` is registered.
    pub fn has(&self, name: &str) -> bool {
        self.db.lock().unwrap().contains_key(name)
    }

    /// Registers a name at a port directly (for mock peers).
    pub fn insert(&self, name: &str, port: u16) {
        self.db.lock().unwrap().insert(name.to_string(), port);
    }
}

impl Drop for MiniNames {
    fn drop(&mut self) {
        self.task.abort();
    }
}

fn registration(name: &str, port: u16) -> String {
    format!("registration name {name} ip 127.0.0.1 port {port} type tcp\r\n")
}

async fn answer(db: &Mutex<BTreeMap<String, u16>>, line: &str) -> String {
    let words: Vec<&str> = line.split_whitespace().collect();
    let words = match words.first() {
        Some(&"NAME_SERVER") => &words[1..],
        _ => &words[..],
    };
    let end = "*** end of message\r\n";
    match words {
        ["register", name, _carrier, _host, port, ..] if *port != "..." => {
            let p: u16 = port.parse().unwrap_or(0);
            db.lock().unwrap().insert(name.to_string(), p);
            registration(name, p) + end
        }
        ["register", name, ..] => {
            let free = std::net::TcpListener::bind("127.0.0.1:0")
                .and_then(|l| l.local_addr())
                .map(|a| a.port())
                .unwrap_or(0);
            db.lock().unwrap().insert(name.to_string(), free);
            registration(name, free) + end
        }
        ["query", name] => match db.lock().unwrap().get(*name) {
            Some(p) => registration(name, *p) + end,
            None => end.to_string(),
        },
        ["unregister", name] => {
            db.lock().unwrap().remove(*name);
            end.to_string()
        }
        ["announce", ..] => "[ok]\r\n".to_string(),
        ["list", ..] => {
            let db = db.lock().unwrap();
            db.iter()
                .map(|(n, p)| registration(n, *p))
                .collect::<String>()
                + end
        }
        _ => end.to_string(),
    }
}
