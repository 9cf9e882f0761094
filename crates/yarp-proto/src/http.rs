//! HTTP on a YARP port (`docs/yarp-protocol.md` §2.12), as YARP's http and mjpeg carriers answer
//! a browser: the request (request line and headers, parsed with limits), its query
//! (`?action=stream`, `format=json`), and the framing of the answers: a whole response, and the
//! MJPEG stream (`multipart/x-mixed-replace;boundary=boundarydonotcross`) of an image port.
//!
//! Sans-IO, like [`crate::carrier`]: [`decode_request`] takes the bytes received so far and says
//! [`Progress::Done`] with the request and the bytes it used, [`Progress::Need`], or an
//! [`HttpError`] when the bytes can never become a request.

use crate::carrier::Progress;
use std::fmt::Write as _;

/// Default most bytes of a request's head (request line and headers): a browser sends under 2 KB.
pub const DEFAULT_MAX_HEAD: usize = 16 * 1024;

/// Default most header lines in a request.
pub const DEFAULT_MAX_HEADERS: usize = 64;

/// The boundary between MJPEG parts, YARP's mjpeg carrier's.
pub const MJPEG_BOUNDARY: &str = "boundarydonotcross";

/// The content type of an MJPEG stream, as YARP's mjpeg carrier sends it.
pub const MJPEG_CONTENT_TYPE: &str = "multipart/x-mixed-replace;boundary=boundarydonotcross";

/// Size limits of a request's head.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct HttpLimits {
    /// Most bytes of the request line and headers, the empty line included.
    pub max_head: usize,
    /// Most header lines.
    pub max_headers: usize,
}

impl Default for HttpLimits {
    fn default() -> Self {
        HttpLimits {
            max_head: DEFAULT_MAX_HEAD,
            max_headers: DEFAULT_MAX_HEADERS,
        }
    }
}

/// Why bytes can never become an HTTP request.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum HttpError {
    /// The head did not end within the limit.
    #[error("request head longer than {max} bytes")]
    HeadTooLong {
        /// The limit.
        max: usize,
    },
    /// More header lines than the limit.
    #[error("more than {max} header lines")]
    TooManyHeaders {
        /// The limit.
        max: usize,
    },
    /// The head is not UTF-8.
    #[error("request head is not UTF-8")]
    NotUtf8,
    /// A request line that is not `METHOD /target HTTP/1.x`.
    #[error("bad request line {0:?}")]
    BadRequestLine(String),
    /// A header line without `name:`.
    #[error("bad header line {0:?}")]
    BadHeader(String),
}

/// A request's head.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Request {
    /// `GET`, `POST`, …
    pub method: String,
    /// The target as sent: path and query (`/?action=stream`).
    pub target: String,
    /// `HTTP/1.1` or `HTTP/1.0`.
    pub version: String,
    /// The header lines, names as sent, values trimmed.
    pub headers: Vec<(String, String)>,
}

impl Request {
    /// The path: the target before `?`, percent-decoded.
    pub fn path(&self) -> String {
        let raw = self
            .target
            .split_once('?')
            .map_or(&*self.target, |(p, _)| p);
        percent_decode(raw, false)
    }

    /// The query's parameters, in order.
    pub fn query(&self) -> Query {
        Query::parse(self.target.split_once('?').map_or("", |(_, q)| q))
    }

    /// The value of header `name` (case-insensitive).
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(k, _)| k.eq_ignore_ascii_case(name))
            .map(|(_, v)| v.as_str())
    }

    /// Whether the query asks for JSON (`format=json`, as YARP's http carrier reads it).
    pub fn wants_json(&self) -> bool {
        self.query().get("format") == Some("json")
    }

    /// Whether the query asks for the image stream (`action=stream`, YARP's mjpeg carrier).
    pub fn wants_stream(&self) -> bool {
        self.query().get("action") == Some("stream")
    }
}

/// A query's parameters (`a=1&b=two+words`), decoded.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Query(pub Vec<(String, String)>);

impl Query {
    /// Parses a query string: `&`-separated `key=value` pairs, `+` as a space, `%XX` decoded
    /// (a `%` not followed by two hex digits is kept as it is). A key without `=` has an empty
    /// value.
    pub fn parse(q: &str) -> Query {
        Query(
            q.split('&')
                .filter(|p| !p.is_empty())
                .map(|p| {
                    let (k, v) = p.split_once('=').unwrap_or((p, ""));
                    (percent_decode(k, true), percent_decode(v, true))
                })
                .collect(),
        )
    }

    /// The first value of `key`.
    pub fn get(&self, key: &str) -> Option<&str> {
        self.0
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, v)| v.as_str())
    }
}

fn hex(b: u8) -> Option<u8> {
    (b as char).to_digit(16).map(|d| d as u8)
}

/// `%XX` decoding (and `+` as a space in a query); invalid UTF-8 after decoding is replaced.
fn percent_decode(s: &str, plus_is_space: bool) -> String {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        match b[i] {
            b'%' if i + 2 < b.len() => match (hex(b[i + 1]), hex(b[i + 2])) {
                (Some(h), Some(l)) => {
                    out.push(h << 4 | l);
                    i += 3;
                    continue;
                }
                _ => out.push(b'%'),
            },
            b'+' if plus_is_space => out.push(b' '),
            c => out.push(c),
        }
        i += 1;
    }
    String::from_utf8_lossy(&out).into_owned()
}

/// Decodes a request's head from the bytes received so far (a connection's first bytes, the
/// carrier magic `GET /` included). Lines end in CR LF or LF alone (YARP's own mjpeg client
/// sends LF); the head ends at the first empty line. A body (a `POST`'s) is left to the caller.
pub fn decode_request(buf: &[u8], limits: &HttpLimits) -> Result<Progress<Request>, HttpError> {
    let mut lines: Vec<&[u8]> = Vec::new();
    let mut start = 0;
    let end = loop {
        let Some(nl) = buf[start..].iter().position(|&c| c == b'\n') else {
            if buf.len() > limits.max_head {
                return Err(HttpError::HeadTooLong {
                    max: limits.max_head,
                });
            }
            return Ok(Progress::Need(1));
        };
        let stop = start + nl + 1;
        if stop > limits.max_head {
            return Err(HttpError::HeadTooLong {
                max: limits.max_head,
            });
        }
        let line = &buf[start..start + nl];
        let line = line.strip_suffix(b"\r").unwrap_or(line);
        start = stop;
        if line.is_empty() {
            if lines.is_empty() {
                // A stray empty line before the request line (RFC 9112 §2.2 lets a server skip it).
                continue;
            }
            break stop;
        }
        if lines.len() > limits.max_headers {
            return Err(HttpError::TooManyHeaders {
                max: limits.max_headers,
            });
        }
        lines.push(line);
    };
    fn text(l: &[u8]) -> Result<&str, HttpError> {
        std::str::from_utf8(l).map_err(|_| HttpError::NotUtf8)
    }
    let first = text(lines[0])?;
    let mut parts = first.split(' ');
    let (Some(method), Some(target), Some(version), None) =
        (parts.next(), parts.next(), parts.next(), parts.next())
    else {
        return Err(HttpError::BadRequestLine(first.to_string()));
    };
    let token = |s: &str| !s.is_empty() && s.bytes().all(|c| c.is_ascii_uppercase());
    if !token(method)
        || !target.starts_with('/')
        || target.bytes().any(|c| c.is_ascii_control())
        || !(version == "HTTP/1.0" || version == "HTTP/1.1")
    {
        return Err(HttpError::BadRequestLine(first.to_string()));
    }
    let mut headers = Vec::with_capacity(lines.len() - 1);
    for l in &lines[1..] {
        let l = text(l)?;
        let Some((name, value)) = l.split_once(':') else {
            return Err(HttpError::BadHeader(l.to_string()));
        };
        if name.is_empty() || name.bytes().any(|c| c <= b' ' || c == 0x7f) {
            return Err(HttpError::BadHeader(l.to_string()));
        }
        headers.push((name.to_string(), value.trim().to_string()));
    }
    Ok(Progress::Done(
        Request {
            method: method.to_string(),
            target: target.to_string(),
            version: version.to_string(),
            headers,
        },
        end,
    ))
}

/// A whole response, sent with `Connection: close` (each request has its own connection).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Response {
    /// The status code.
    pub status: u16,
    /// The `Content-Type`.
    pub content_type: String,
    /// The body.
    pub body: Vec<u8>,
}

impl Response {
    /// A 200 response.
    pub fn ok(content_type: &str, body: impl Into<Vec<u8>>) -> Response {
        Response {
            status: 200,
            content_type: content_type.to_string(),
            body: body.into(),
        }
    }

    /// A 200 HTML page.
    pub fn html(body: impl Into<Vec<u8>>) -> Response {
        Response::ok("text/html; charset=utf-8", body)
    }

    /// A 200 JSON document.
    pub fn json(body: impl Into<Vec<u8>>) -> Response {
        Response::ok("application/json", body)
    }

    /// A plain-text error page with `status`.
    pub fn error(status: u16, text: &str) -> Response {
        Response {
            status,
            content_type: "text/plain; charset=utf-8".to_string(),
            body: format!("{text}\n").into_bytes(),
        }
    }

    /// The bytes on the wire: status line, headers, body.
    pub fn encode(&self) -> Vec<u8> {
        let mut head = format!(
            "HTTP/1.1 {} {}\r\nContent-Type: {}\r\nContent-Length: {}\r\n\
             Cache-Control: no-store\r\nAccess-Control-Allow-Origin: *\r\nConnection: close\r\n\r\n",
            self.status,
            reason(self.status),
            self.content_type,
            self.body.len()
        )
        .into_bytes();
        head.extend_from_slice(&self.body);
        head
    }
}

/// The reason phrase of the status codes a port sends.
pub fn reason(status: u16) -> &'static str {
    match status {
        200 => "OK",
        400 => "Bad Request",
        404 => "Not Found",
        405 => "Method Not Allowed",
        408 => "Request Timeout",
        431 => "Request Header Fields Too Large",
        500 => "Internal Server Error",
        503 => "Service Unavailable",
        _ => "Unknown",
    }
}

/// What an image port answers `GET /?action=stream` with before its first image, as YARP's
/// mjpeg carrier (`respondToHeader`): the headers and the first boundary.
pub fn mjpeg_head() -> Vec<u8> {
    format!(
        "HTTP/1.0 200 OK\r\nConnection: close\r\nServer: yarp-rs/mjpeg\r\n\
         Cache-Control: no-store, no-cache, must-revalidate, pre-check=0, post-check=0, max-age=0\r\n\
         Pragma: no-cache\r\nExpires: Mon, 3 Jan 2000 12:34:56 GMT\r\n\
         Content-Type: {MJPEG_CONTENT_TYPE}\r\n\r\n--{MJPEG_BOUNDARY}\r\n"
    )
    .into_bytes()
}

/// Appends one image of an MJPEG stream to `out`, as YARP's mjpeg carrier frames it: its two
/// headers, the JPEG, and the boundary that ends it.
pub fn mjpeg_part(jpeg: &[u8], out: &mut Vec<u8>) {
    let _ = write!(
        Sink(out),
        "Content-Type: image/jpeg\r\nContent-Length: {}\r\n\r\n",
        jpeg.len()
    );
    out.extend_from_slice(jpeg);
    let _ = write!(Sink(out), "\r\n--{MJPEG_BOUNDARY}\r\n");
}

struct Sink<'a>(&'a mut Vec<u8>);

impl std::fmt::Write for Sink<'_> {
    fn write_str(&mut self, s: &str) -> std::fmt::Result {
        self.0.extend_from_slice(s.as_bytes());
        Ok(())
    }
}

/// `s` with `& < > " '` escaped, for HTML text and attribute values.
pub fn html_escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

/// `s` as a JSON string literal, quotes included.
pub fn json_string(s: &str) -> String {
    let mut out = String::with_capacity(s.len() + 2);
    out.push('"');
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            '\n' => out.push_str("\\n"),
            '\r' => out.push_str("\\r"),
            '\t' => out.push_str("\\t"),
            c if (c as u32) < 0x20 => {
                let _ = write!(out, "\\u{:04x}", c as u32);
            }
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(b: &[u8]) -> Result<Progress<Request>, HttpError> {
        decode_request(b, &HttpLimits::default())
    }

    // A browser's request for an `<img src="http://host:port/?action=stream">`, its headers in
    // the shape Chromium sends them.
    const CHROMIUM: &[u8] = b"GET /?action=stream HTTP/1.1\r\nHost: 127.0.0.1:10002\r\n\
Connection: keep-alive\r\nUser-Agent: Mozilla/5.0 (X11; Linux x86_64) HeadlessChrome/120.0.0.0 Safari/537.36\r\n\
Accept: image/avif,image/webp,image/apng,image/svg+xml,image/*,*/*;q=0.8\r\n\
Accept-Encoding: gzip, deflate, br\r\n\r\n";

    #[test]
    fn a_browsers_request_parses_and_its_query_asks_for_the_stream() {
        let Progress::Done(r, used) = parse(CHROMIUM).unwrap() else {
            panic!("a whole head")
        };
        assert_eq!(used, CHROMIUM.len());
        assert_eq!((r.method.as_str(), r.path().as_str()), ("GET", "/"));
        assert!(r.wants_stream());
        assert!(!r.wants_json());
        assert_eq!(r.header("host"), Some("127.0.0.1:10002"));
        assert_eq!(r.headers.len(), 5);
        // Every shorter prefix needs more.
        for n in 0..CHROMIUM.len() {
            assert_eq!(parse(&CHROMIUM[..n]), Ok(Progress::Need(1)), "{n}");
        }
    }

    #[test]
    fn yarps_own_mjpeg_client_request_with_bare_lf_parses() {
        // MjpegCarrier::sendHeader: "GET /?action=stream\n\n" is its default (no version: refused),
        // with a path modifier "GET /PATH HTTP/1.1\n" then "\n".
        let req = b"GET /?action=stream HTTP/1.1\nHost: 10.0.0.2\r\n\n";
        let Progress::Done(r, used) = parse(req).unwrap() else {
            panic!()
        };
        assert_eq!(used, req.len());
        assert!(r.wants_stream());
        assert!(matches!(
            parse(b"GET /?action=stream\n\n"),
            Err(HttpError::BadRequestLine(_))
        ));
    }

    #[test]
    fn the_query_is_decoded() {
        let q = Query::parse("format=json&data=10.0+30.0%2C40&x&bad=%zz%4");
        assert_eq!(q.get("format"), Some("json"));
        assert_eq!(q.get("data"), Some("10.0 30.0,40"));
        assert_eq!(q.get("x"), Some(""));
        assert_eq!(q.get("bad"), Some("%zz%4"));
        assert_eq!(q.get("none"), None);
        let r = Request {
            method: "GET".into(),
            target: "/state%20x?format=json".into(),
            version: "HTTP/1.1".into(),
            headers: vec![],
        };
        assert_eq!(r.path(), "/state x");
        assert!(r.wants_json());
    }

    #[test]
    fn malformed_heads_are_errors_not_waits() {
        for bad in [
            &b"GET / HTTP/2.0\r\n\r\n"[..],
            b"GET noslash HTTP/1.1\r\n\r\n",
            b"get / HTTP/1.1\r\n\r\n",
            b"GET /  HTTP/1.1\r\n\r\n",
            b"GET / HTTP/1.1 extra\r\n\r\n",
        ] {
            assert!(
                matches!(parse(bad), Err(HttpError::BadRequestLine(_))),
                "{bad:?}"
            );
        }
        assert!(matches!(
            parse(b"GET / HTTP/1.1\r\nno colon here\r\n\r\n"),
            Err(HttpError::BadHeader(_))
        ));
        assert!(matches!(
            parse(b"GET / HTTP/1.1\r\nBad Name: x\r\n\r\n"),
            Err(HttpError::BadHeader(_))
        ));
        assert_eq!(
            parse(b"GET /\xff HTTP/1.1\r\n\r\n"),
            Err(HttpError::NotUtf8)
        );
    }

    #[test]
    fn limits_hold_before_the_head_ends() {
        let limits = HttpLimits {
            max_head: 64,
            max_headers: 2,
        };
        // No line end at all, past the limit: refused without waiting for more.
        let long = [b'a'; 65];
        let mut req = b"GET /".to_vec();
        req.extend_from_slice(&long);
        assert_eq!(
            decode_request(&req, &limits),
            Err(HttpError::HeadTooLong { max: 64 })
        );
        // Within the limit and unfinished: wait.
        assert_eq!(
            decode_request(b"GET / HTTP/1.1\r\nA: b\r\n", &limits),
            Ok(Progress::Need(1))
        );
        let many = b"GET / HTTP/1.1\r\nA: 1\r\nB: 2\r\nC: 3\r\n\r\n";
        assert_eq!(
            decode_request(many, &limits),
            Err(HttpError::TooManyHeaders { max: 2 })
        );
    }

    #[test]
    fn responses_and_mjpeg_parts_frame_as_yarps_carriers() {
        let r = Response::html("<p>hi</p>").encode();
        let text = String::from_utf8(r).unwrap();
        assert!(text.starts_with("HTTP/1.1 200 OK\r\n"), "{text}");
        assert!(text.contains("Content-Length: 9\r\n"), "{text}");
        assert!(text.ends_with("\r\n\r\n<p>hi</p>"), "{text}");
        let head = String::from_utf8(mjpeg_head()).unwrap();
        assert!(head.starts_with("HTTP/1.0 200 OK\r\n"));
        assert!(head.contains(
            "\r\nContent-Type: multipart/x-mixed-replace;boundary=boundarydonotcross\r\n\r\n"
        ));
        assert!(head.ends_with("\r\n\r\n--boundarydonotcross\r\n"));
        let mut part = Vec::new();
        mjpeg_part(b"\xff\xd8JPEG\xff\xd9", &mut part);
        assert_eq!(
            part,
            b"Content-Type: image/jpeg\r\nContent-Length: 8\r\n\r\n\xff\xd8JPEG\xff\xd9\r\n--boundarydonotcross\r\n"
        );
    }

    #[test]
    fn escapes() {
        assert_eq!(
            html_escape("<a href=\"x\">&'"),
            "&lt;a href=&quot;x&quot;&gt;&amp;&#39;"
        );
        let s = "a\"b\\c\nd\u{1}é";
        assert_eq!(json_string(s), "\"a\\\"b\\\\c\\nd\\u0001é\"");
        let back: String = serde_json::from_str(&json_string(s)).unwrap();
        assert_eq!(back, s);
    }
}
