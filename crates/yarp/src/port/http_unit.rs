//! A browser on the port (the http carrier, as YARP's `HttpCarrier` and mjpeg carrier answer
//! one): the request is read with limits, then the owner's handler gets the first word
//! ([`crate::http::HttpHandler`]), else `GET /` is the port's index page (`?format=json`: the same
//! as JSON) and, on an output port with an image encoder, `GET /?action=stream` streams each image
//! the port writes as MJPEG. One request per connection (`Connection: close`). A malformed request
//! gets `400` and its connection is closed, with one rate-limited warning.

use super::core::{Core, Role};
use super::queue::SendQueue;
use crate::http::{HttpHandler, ImageEncoder};
use bytes::BytesMut;
use std::net::SocketAddr;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use yarp_proto::carrier::Progress;
use yarp_proto::http::{
    decode_request, html_escape, json_string, mjpeg_head, mjpeg_part, HttpError, HttpLimits,
    Response,
};

/// What the owner of a port installed for browsers.
#[derive(Clone, Default)]
pub(crate) struct HttpSettings {
    pub(crate) handler: Option<HttpHandler>,
    pub(crate) encoder: Option<ImageEncoder>,
}

/// A browser reading an output port's images: the newest one waits for it (keep newest).
#[derive(Debug)]
pub(crate) struct HttpReader {
    pub(crate) id: u64,
    pub(crate) queue: Arc<SendQueue>,
}

/// Time a name-server lookup for a link on the index page may take.
const LINK_LOOKUP: Duration = Duration::from_millis(500);

/// Serves one browser connection; `head` holds the bytes already read (from `GET /`).
pub(crate) async fn serve_http(
    core: Arc<Core>,
    mut stream: TcpStream,
    mut head: BytesMut,
    peer: SocketAddr,
    id: u64,
) {
    let limits = HttpLimits::default();
    let read = async {
        loop {
            match decode_request(&head, &limits) {
                Ok(Progress::Done(r, _)) => return Ok(r),
                Ok(Progress::Need(_)) => {}
                Err(e) => return Err(Some(e)),
            }
            head.reserve(1024);
            match stream.read_buf(&mut head).await {
                Ok(0) | Err(_) => return Err(None),
                Ok(_) => {}
            }
        }
    };
    let request = match tokio::time::timeout(core.opts.handshake_timeout, read).await {
        Ok(Ok(r)) => r,
        Ok(Err(None)) => return, // the browser went away mid-request
        Ok(Err(Some(e))) => {
            let status = match e {
                HttpError::HeadTooLong { .. } | HttpError::TooManyHeaders { .. } => 431,
                _ => 400,
            };
            return refuse(&core, &mut stream, peer, &e.to_string(), status).await;
        }
        Err(_) => {
            let why = format!("no whole request within {:?}", core.opts.handshake_timeout);
            return refuse(&core, &mut stream, peer, &why, 408).await;
        }
    };
    core.register_input(id, "web", yarp_proto::carrier::Carrier::Http);
    tracing::debug!(port = %core.name, "{peer}: {} {}", request.method, request.target);
    let settings = core.http.lock().expect("http lock").clone();
    if let Some(handler) = &settings.handler {
        if let Some(response) = handler(&request) {
            return send(&mut stream, &response).await;
        }
    }
    let response = if request.method != "GET" {
        Response::error(405, "this YARP port answers GET only")
    } else if request.path() != "/" {
        Response::error(
            404,
            "not found: this YARP port serves / and /?action=stream",
        )
    } else if request.wants_stream() {
        match (&core.role, settings.encoder) {
            (Role::Output, Some(encoder)) => {
                return stream_images(&core, stream, id, encoder).await;
            }
            _ => Response::error(
                404,
                "this port has no image stream (an output port whose owner installed an image \
                 encoder has one)",
            ),
        }
    } else if request.wants_json() {
        Response::json(index_json(&core))
    } else {
        Response::html(index_html(&core, settings.encoder.is_some()).await)
    };
    send(&mut stream, &response).await;
}

/// Answers a malformed request with 400 and closes, logging it (rate-limited per peer).
async fn refuse(core: &Core, stream: &mut TcpStream, peer: SocketAddr, why: &str, status: u16) {
    core.warnings.warn(
        &core.name,
        peer.ip(),
        "bad http request",
        &format!(
            "closing the http connection from {peer}: {why}; the port keeps serving the others \
             (a browser sends `GET / HTTP/1.1`; check what {peer} sends)"
        ),
    );
    send(stream, &Response::error(status, why)).await;
}

async fn send(stream: &mut TcpStream, response: &Response) {
    let _ = stream.write_all(&response.encode()).await;
    let _ = stream.shutdown().await;
}

/// The connections, as the index shows them: (direction, other port, carrier).
fn connections(core: &Core) -> Vec<(&'static str, String, String)> {
    let st = core.state.lock().expect("state lock");
    let outs = st
        .outputs
        .iter()
        .map(|o| ("output", o.to.clone(), o.carrier.to_string()));
    let ins = st
        .inputs
        .iter()
        .filter(|i| i.from.starts_with('/'))
        .map(|i| ("input", i.from.clone(), i.carrier.to_string()));
    let web = (!st.http_readers.is_empty()).then(|| {
        (
            "output",
            format!("{} browser(s) reading images", st.http_readers.len()),
            "http".to_string(),
        )
    });
    outs.chain(web).chain(ins).collect()
}

fn role_name(core: &Core) -> &'static str {
    match core.role {
        Role::Output => "output",
        Role::Input(_) => "input",
        Role::Rpc(..) => "rpc",
    }
}

/// The index as JSON: name, address, kind, connections.
fn index_json(core: &Core) -> String {
    let conns: Vec<String> = connections(core)
        .iter()
        .map(|(dir, other, carrier)| {
            format!(
                "{{\"direction\":{},\"port\":{},\"carrier\":{}}}",
                json_string(dir),
                json_string(other),
                json_string(carrier)
            )
        })
        .collect();
    format!(
        "{{\"name\":{},\"address\":{},\"kind\":{},\"connections\":[{}]}}",
        json_string(&core.name),
        json_string(&format!("tcp://{}/", core.addr)),
        json_string(role_name(core)),
        conns.join(",")
    )
}

/// The index page, as YARP's: the port's name and address, its connections (each rooted peer
/// linked to its own index when the name server knows where it is), links.
async fn index_html(core: &Core, streams: bool) -> String {
    let mut rows = String::new();
    let conns = connections(core);
    for (dir, other, carrier) in &conns {
        let link = if other.starts_with('/') {
            match tokio::time::timeout(LINK_LOOKUP, core.names.query(other)).await {
                Ok(Ok(Some(r))) => Some(format!("http://{}:{}/", r.host, r.port)),
                _ => None,
            }
        } else {
            None
        };
        let who = match link {
            Some(l) => format!("<a href=\"{}\">{}</a>", html_escape(&l), html_escape(other)),
            None => html_escape(other),
        };
        let (from, to) = if *dir == "output" {
            (html_escape(&core.name), who)
        } else {
            (who, html_escape(&core.name))
        };
        rows.push_str(&format!(
            "<li class=\"{dir}\">There is an {dir} connection from {from} to {to} using {}</li>\n",
            html_escape(carrier)
        ));
    }
    if conns.is_empty() {
        rows.push_str("<li>There are no connections</li>\n");
    }
    let name = html_escape(&core.name);
    let stream = if streams {
        "&nbsp;&nbsp;(<a href=\"/?action=stream\">image stream</a>)"
    } else {
        ""
    };
    format!(
        "<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>yarp port {name}</title></head>\n\
         <body bgcolor=\"#ffffcc\"><h1>yarp port {name}</h1>\n\
         <p>(<a href=\"/\">connections</a>)&nbsp;&nbsp;(<a href=\"/?format=json\">json</a>){stream}</p>\n\
         <p id=\"address\">This is {name} at tcp://{}/ ({} port)</p>\n<ul id=\"connections\">\n{rows}</ul>\n\
         </body></html>\n",
        core.addr,
        role_name(core)
    )
}

/// Streams the images the port writes, each through `encoder`, as MJPEG parts, until the
/// browser goes or the port closes. The newest image waits while the browser is behind: a slow
/// browser loses images, never holds up the port.
async fn stream_images(core: &Arc<Core>, mut stream: TcpStream, id: u64, encoder: ImageEncoder) {
    let queue = Arc::new(SendQueue::new(1));
    core.state
        .lock()
        .expect("state lock")
        .http_readers
        .push(HttpReader {
            id,
            queue: queue.clone(),
        });
    tracing::debug!(port = %core.name, "a browser reads the images (mjpeg)");
    let (mut reader, mut writer) = stream.split();
    let run = async {
        writer.write_all(&mjpeg_head()).await?;
        let mut scratch = [0u8; 512];
        loop {
            let notified = queue.notify.notified();
            let Some(m) = queue.pop() else {
                if queue.closing.load(Ordering::SeqCst) {
                    return Ok(());
                }
                // Waiting for an image; a browser that goes is noticed by its EOF.
                tokio::select! {
                    _ = notified => continue,
                    r = reader.read(&mut scratch) => match r {
                        Ok(0) | Err(_) => return Ok(()),
                        Ok(_) => continue,
                    },
                }
            };
            let payload: Vec<u8> = m.payload.blocks().concat();
            let enc = encoder.clone();
            let jpeg = tokio::task::spawn_blocking(move || enc(&payload))
                .await
                .ok()
                .flatten();
            queue.sent();
            match jpeg {
                Some(j) => {
                    let mut part = Vec::with_capacity(j.len() + 96);
                    mjpeg_part(&j, &mut part);
                    writer.write_all(&part).await?;
                }
                None => {
                    tracing::debug!(port = %core.name, "the image encoder made nothing of a message")
                }
            }
        }
    };
    let r: std::io::Result<()> = run.await;
    if let Err(e) = r {
        tracing::debug!(port = %core.name, "browser reading the images went: {e}");
    }
    core.state
        .lock()
        .expect("state lock")
        .http_readers
        .retain(|h| h.id != id);
    let _ = stream.shutdown().await;
}
