//! The messages ports move: a [`Payload`] on its way out (shared by every reader), a
//! [`Delivery`] an input port received.

use bytes::Bytes;
use std::time::SystemTime;
use yarp_proto::bottle::{Bottle, DecodeError};
use yarp_proto::carrier::Carrier;
use yarp_proto::command::PortCommand;
use yarp_proto::image::{Image, ImageError};
use yarp_proto::stamp::Stamp;

/// A message body as blocks of bytes, shared by every reader it goes to.
#[derive(Clone, Debug, Default)]
pub struct Payload {
    pub(crate) blocks: Vec<Bytes>,
}

impl Payload {
    /// A body from already-encoded binary bytes (one block).
    pub fn from_bytes(b: impl Into<Bytes>) -> Payload {
        Payload {
            blocks: vec![b.into()],
        }
    }

    /// The blocks, in order.
    pub fn blocks(&self) -> &[Bytes] {
        &self.blocks
    }

    /// Total length in bytes.
    pub fn len(&self) -> usize {
        self.blocks.iter().map(Bytes::len).sum()
    }

    /// Whether the body is empty.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

impl From<&Bottle> for Payload {
    fn from(b: &Bottle) -> Payload {
        Payload::from_bytes(b.to_bytes())
    }
}

impl From<Bottle> for Payload {
    fn from(b: Bottle) -> Payload {
        Payload::from(&b)
    }
}

impl From<&Image> for Payload {
    /// Header and pixels as two blocks, as YARP sends them.
    fn from(img: &Image) -> Payload {
        Payload {
            blocks: vec![
                Bytes::copy_from_slice(&img.header()),
                // A received image's pixels go back out without a copy.
                img.data.to_bytes(),
            ],
        }
    }
}

impl From<Image> for Payload {
    fn from(img: Image) -> Payload {
        let header = Bytes::copy_from_slice(&img.header());
        Payload {
            blocks: vec![header, img.data.into_bytes()],
        }
    }
}

impl From<Bytes> for Payload {
    fn from(b: Bytes) -> Payload {
        Payload::from_bytes(b)
    }
}

impl From<Vec<u8>> for Payload {
    fn from(b: Vec<u8>) -> Payload {
        Payload::from_bytes(b)
    }
}

/// One message on its way out: port command and body.
#[derive(Debug)]
pub(crate) struct Outgoing {
    pub(crate) command: PortCommand,
    pub(crate) payload: Payload,
}

/// One message an input port received.
#[derive(Clone, Debug)]
pub struct Delivery {
    /// The body in binary form (text-carrier input is re-encoded as binary).
    pub body: Bytes,
    /// The raw envelope text, when the sender attached one.
    pub envelope: Option<String>,
    /// The envelope read as a Stamp (`None` when absent or not a valid Stamp).
    pub stamp: Option<Stamp>,
    /// The sender's port name.
    pub source: String,
    /// The carrier it came over.
    pub carrier: Carrier,
    /// What the connection's `(recv bayer)` asks of the reader: demosaic mono frames.
    pub debayer: Option<yarp_proto::mcast::Debayer>,
    /// When it arrived.
    pub arrival: SystemTime,
}

impl Delivery {
    /// The body as a Bottle.
    pub fn bottle(&self) -> Result<Bottle, DecodeError> {
        Bottle::decode(&self.body)
    }

    /// The body as an image whose pixels are a slice of the body (no copy).
    pub fn image(&self) -> Result<Image, ImageError> {
        Image::decode_shared(&self.body)
    }

    /// The time to use for this message: the Stamp's, else the arrival time (seconds since
    /// the Unix epoch).
    pub fn time(&self) -> f64 {
        self.stamp.map(|s| s.time).unwrap_or_else(|| {
            self.arrival
                .duration_since(SystemTime::UNIX_EPOCH)
                .map(|d| d.as_secs_f64())
                .unwrap_or(0.0)
        })
    }
}
