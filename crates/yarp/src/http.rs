//! A browser on any port, as YARP's http carrier answers one (`docs/yarp-protocol.md` §2.12):
//! `GET /` is the port's index page (its name, address and connections, each peer linked to its
//! own page; `?format=json` the same as JSON), and an output port whose owner installed an
//! [`ImageEncoder`] streams every image it writes as MJPEG at `GET /?action=stream`
//! (`multipart/x-mixed-replace;boundary=boundarydonotcross`, as YARP's mjpeg carrier), so an
//! `<img src="http://host:port/?action=stream">` shows it live. A browser reading the stream
//! counts as a reader ([`crate::output::OutputPort::has_readers`]) and is sent the newest image
//! only: a slow one loses images and never holds up the port.
//!
//! A port's owner can answer paths of its own with an [`HttpHandler`] (a live page): it sees
//! every request first. The request's parsing and the response framing are
//! [`yarp_proto::http`].

use std::sync::Arc;
pub use yarp_proto::http::{Request, Response};

/// Turns a message the port writes (its payload bytes: an image's header and pixels) into a
/// JPEG; `None` skips that message. Runs on a blocking thread, once per browser and image.
pub type ImageEncoder = Arc<dyn Fn(&[u8]) -> Option<Vec<u8>> + Send + Sync>;

/// Answers a browser's request with a page of the port owner's, or `None` to leave it to the
/// port (the index, the image stream, 404). Runs on the connection's task: keep it quick (a lock
/// and some formatting).
pub type HttpHandler = Arc<dyn Fn(&Request) -> Option<Response> + Send + Sync>;
