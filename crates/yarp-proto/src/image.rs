//! `yarp::sig::Image` / `FlexImage` on the wire (`docs/yarp-protocol.md` §6): a 60-byte header that
//! is itself a valid Bottle, `[mat] [code] (depth imgSize quantum|topIsLow<<16 width height)
//! {pixels}`, followed by the pixel rows, each padded to the header's quantum.

use super::bottle::{Vocab, TAG_BLOB, TAG_INT32, TAG_LIST, TAG_VOCAB};
use bytes::Bytes;
use std::fmt;
use std::ops::{Deref, DerefMut};

/// Length of the image header in bytes.
pub const HEADER_LEN: usize = 60;

/// YARP's default row alignment in bytes.
pub const DEFAULT_QUANTUM: u32 = 8;

/// Largest width or height accepted when decoding (YARP has no limit; this catches garbage).
pub const MAX_SIDE: u32 = 1 << 16;

/// A pixel format, identified on the wire by its vocab (`[rgb]`, `[mono]`, …).
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct PixelCode(pub Vocab);

impl PixelCode {
    /// 8-bit grey.
    pub const MONO: PixelCode = PixelCode(Vocab(0x6f6e_6f6d)); // "mono"
    /// 16-bit grey.
    pub const MONO16: PixelCode = PixelCode(Vocab(0x3631_6f6d)); // "mo16"
    /// 8-bit red, green, blue.
    pub const RGB: PixelCode = PixelCode(Vocab(0x0062_6772)); // "rgb"
    /// 8-bit blue, green, red.
    pub const BGR: PixelCode = PixelCode(Vocab(0x0072_6762)); // "bgr"
    /// 8-bit red, green, blue, alpha.
    pub const RGBA: PixelCode = PixelCode(Vocab(0x6162_6772)); // "rgba"
    /// 8-bit blue, green, red, alpha.
    pub const BGRA: PixelCode = PixelCode(Vocab(0x6172_6762)); // "bgra"
    /// 32-bit float grey ("dec", YARP's MONO_FLOAT, used for depth).
    pub const MONO_FLOAT: PixelCode = PixelCode(Vocab(0x0063_6564)); // "dec"

    /// Bytes per pixel for the codes YARP defines, `None` for codes we do not know.
    pub fn depth(&self) -> Option<usize> {
        let s = self.0.as_string();
        Some(match s.as_str() {
            "mono" | "sign" | "grbg" | "bggr" | "gbrg" | "rggb" => 1,
            "mo16" | "gr16" | "bg16" | "gb16" | "rg16" => 2,
            "rgb" | "bgr" | "hsv" | "rgb-" => 3,
            "rgba" | "bgra" | "int" | "dec" => 4,
            "rgbi" | "rgb." | "hsv." => 12,
            _ => return None,
        })
    }

    /// The code's name as YARP prints it (`rgb`, `mono`, …).
    pub fn name(&self) -> String {
        self.0.as_string()
    }
}

impl fmt::Debug for PixelCode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "[{}]", self.name())
    }
}

/// An image's pixel bytes: either a slice of a received message (shared, never copied out of
/// the buffer the socket filled) or a buffer of our own. Reads see one `[u8]`; the first write to
/// a shared buffer copies it once (copy on write), so images are as easy to build and edit as
/// with a `Vec<u8>`.
#[derive(Clone)]
pub enum Pixels {
    /// A slice of a buffer shared with others (a received message body).
    Shared(Bytes),
    /// A buffer this image owns.
    Owned(Vec<u8>),
}

impl Pixels {
    /// Whether the bytes are a slice of a shared buffer (no copy was made).
    pub fn is_shared(&self) -> bool {
        matches!(self, Pixels::Shared(_))
    }

    /// The bytes as a `Bytes`, without a copy (an owned buffer is moved).
    pub fn into_bytes(self) -> Bytes {
        match self {
            Pixels::Shared(b) => b,
            Pixels::Owned(v) => Bytes::from(v),
        }
    }

    /// The bytes as a `Bytes`: a new handle on a shared buffer, a copy of an owned one.
    pub fn to_bytes(&self) -> Bytes {
        match self {
            Pixels::Shared(b) => b.clone(),
            Pixels::Owned(v) => Bytes::copy_from_slice(v),
        }
    }
}

impl Default for Pixels {
    fn default() -> Pixels {
        Pixels::Owned(Vec::new())
    }
}

impl Deref for Pixels {
    type Target = [u8];
    fn deref(&self) -> &[u8] {
        match self {
            Pixels::Shared(b) => b,
            Pixels::Owned(v) => v,
        }
    }
}

impl DerefMut for Pixels {
    /// Copies a shared buffer into one of our own first (once).
    fn deref_mut(&mut self) -> &mut [u8] {
        if let Pixels::Shared(b) = self {
            *self = Pixels::Owned(b.to_vec());
        }
        match self {
            Pixels::Owned(v) => v,
            Pixels::Shared(_) => &mut [],
        }
    }
}

impl AsRef<[u8]> for Pixels {
    fn as_ref(&self) -> &[u8] {
        self
    }
}

impl<'a> IntoIterator for &'a Pixels {
    type Item = &'a u8;
    type IntoIter = std::slice::Iter<'a, u8>;
    fn into_iter(self) -> Self::IntoIter {
        self.iter()
    }
}

impl PartialEq for Pixels {
    fn eq(&self, other: &Pixels) -> bool {
        **self == **other
    }
}

impl fmt::Debug for Pixels {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let kind = if self.is_shared() { "shared" } else { "owned" };
        write!(f, "Pixels({kind}, {} bytes)", self.len())
    }
}

impl From<Vec<u8>> for Pixels {
    fn from(v: Vec<u8>) -> Pixels {
        Pixels::Owned(v)
    }
}

impl From<Bytes> for Pixels {
    fn from(b: Bytes) -> Pixels {
        Pixels::Shared(b)
    }
}

impl From<Pixels> for Bytes {
    fn from(p: Pixels) -> Bytes {
        p.into_bytes()
    }
}

/// An image as YARP carries it: format, size, row alignment and the padded pixel rows.
#[derive(Clone, PartialEq)]
pub struct Image {
    /// Pixel format.
    pub code: PixelCode,
    /// Bytes per pixel as sent in the header.
    pub depth: usize,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Row alignment in bytes (never 0: a 0 on the wire means the default 8).
    pub quantum: u32,
    /// Whether row 0 is the bottom row (YARP `topIsLow` = 1); normally false.
    pub bottom_up: bool,
    /// Pixel rows, each `stride()` bytes long.
    pub data: Pixels,
}

impl fmt::Debug for Image {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "Image({:?} {}x{} depth {} quantum {}, {} bytes)",
            self.code,
            self.width,
            self.height,
            self.depth,
            self.quantum,
            self.data.len()
        )
    }
}

/// Why bytes could not be decoded as an image.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ImageError {
    /// Fewer bytes than the header or the pixel data need.
    #[error("image truncated: {have} bytes, need {need}")]
    Truncated {
        /// Bytes present.
        have: usize,
        /// Bytes needed.
        need: usize,
    },
    /// A header field that does not match the image layout.
    #[error("bad image header field {field}: {detail}")]
    BadHeader {
        /// Which header field.
        field: &'static str,
        /// What was wrong with it.
        detail: String,
    },
    /// Bytes after the pixel data.
    #[error("{0} unexpected bytes after the image pixels")]
    TrailingBytes(usize),
    /// An operation that needs a pixel format this code does not have.
    #[error("pixel format {0:?} not supported here")]
    Unsupported(PixelCode),
}

fn stride_for(width: u32, depth: usize, quantum: u32) -> usize {
    let row = width as usize * depth;
    let q = quantum.max(1) as usize;
    row.div_ceil(q) * q
}

impl Image {
    /// A black image of a known pixel format with YARP's default row alignment.
    pub fn new(code: PixelCode, width: u32, height: u32) -> Result<Image, ImageError> {
        let depth = code.depth().ok_or(ImageError::Unsupported(code))?;
        let stride = stride_for(width, depth, DEFAULT_QUANTUM);
        Ok(Image {
            code,
            depth,
            width,
            height,
            quantum: DEFAULT_QUANTUM,
            bottom_up: false,
            data: Pixels::Owned(vec![0; stride * height as usize]),
        })
    }

    /// An image from tightly packed rows (`width * depth` bytes each), padded to the default
    /// alignment.
    pub fn from_packed(
        code: PixelCode,
        width: u32,
        height: u32,
        packed: &[u8],
    ) -> Result<Image, ImageError> {
        let mut img = Image::new(code, width, height)?;
        let row = width as usize * img.depth;
        if packed.len() != row * height as usize {
            return Err(ImageError::BadHeader {
                field: "pixels",
                detail: format!(
                    "{} bytes given for {}x{}x{} packed pixels ({} expected)",
                    packed.len(),
                    width,
                    height,
                    img.depth,
                    row * height as usize
                ),
            });
        }
        for y in 0..height as usize {
            img.row_mut(y)
                .copy_from_slice(&packed[y * row..(y + 1) * row]);
        }
        Ok(img)
    }

    /// Bytes from one row to the next, padding included.
    pub fn stride(&self) -> usize {
        stride_for(self.width, self.depth, self.quantum)
    }

    /// The pixel bytes of row `y` (no padding), counted in storage order.
    pub fn row(&self, y: usize) -> &[u8] {
        let s = self.stride();
        &self.data[y * s..y * s + self.width as usize * self.depth]
    }

    /// Mutable pixel bytes of row `y` (no padding).
    pub fn row_mut(&mut self, y: usize) -> &mut [u8] {
        let s = self.stride();
        let w = self.width as usize * self.depth;
        &mut self.data[y * s..y * s + w]
    }

    /// Length of the wire form: header plus padded pixels.
    pub fn encoded_len(&self) -> usize {
        HEADER_LEN + self.data.len()
    }

    /// Appends the wire form (header and pixels) to `out`.
    pub fn encode(&self, out: &mut Vec<u8>) {
        out.reserve(self.encoded_len());
        out.extend_from_slice(&self.header());
        out.extend_from_slice(&self.data);
    }

    /// The wire form as a new buffer.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut v = Vec::new();
        self.encode(&mut v);
        v
    }

    /// The 60-byte header for this image.
    pub fn header(&self) -> [u8; HEADER_LEN] {
        let mut h = [0u8; HEADER_LEN];
        let mut put = |at: usize, v: i32| h[at..at + 4].copy_from_slice(&v.to_le_bytes());
        put(0, TAG_LIST);
        put(4, 4);
        put(8, TAG_VOCAB);
        put(12, Vocab::new("mat").0);
        put(16, TAG_VOCAB);
        put(20, self.code.0 .0);
        put(24, TAG_LIST | TAG_INT32);
        put(28, 5);
        put(32, self.depth as i32);
        put(36, self.data.len() as i32);
        put(
            40,
            (self.quantum & 0xFFFF) as i32 | ((self.bottom_up as i32) << 16),
        );
        put(44, self.width as i32);
        put(48, self.height as i32);
        put(52, TAG_BLOB);
        put(56, self.data.len() as i32);
        h
    }

    /// Decodes exactly one image filling `bytes`, copying the pixels into a buffer of its own.
    pub fn decode(bytes: &[u8]) -> Result<Image, ImageError> {
        let (img, used) = Image::decode_prefix(bytes)?;
        if used != bytes.len() {
            return Err(ImageError::TrailingBytes(bytes.len() - used));
        }
        Ok(img)
    }

    /// Decodes exactly one image filling `bytes`, its pixels a slice of `bytes` (no copy): how a
    /// received message becomes an image.
    pub fn decode_shared(bytes: &Bytes) -> Result<Image, ImageError> {
        let (mut img, end) = Image::decode_geometry(bytes)?;
        if end != bytes.len() {
            return Err(ImageError::TrailingBytes(bytes.len() - end));
        }
        img.data = Pixels::Shared(bytes.slice(HEADER_LEN..end));
        Ok(img)
    }

    /// Decodes one image from the start of `bytes`, returning it and the bytes it used.
    pub fn decode_prefix(bytes: &[u8]) -> Result<(Image, usize), ImageError> {
        let (mut img, end) = Image::decode_geometry(bytes)?;
        img.data = Pixels::Owned(bytes[HEADER_LEN..end].to_vec());
        Ok((img, end))
    }

    /// Checks the header and that the pixels are all there; returns the image without its
    /// pixels and where they end.
    fn decode_geometry(bytes: &[u8]) -> Result<(Image, usize), ImageError> {
        if bytes.len() < HEADER_LEN {
            return Err(ImageError::Truncated {
                have: bytes.len(),
                need: HEADER_LEN,
            });
        }
        let get = |at: usize| {
            i32::from_le_bytes([bytes[at], bytes[at + 1], bytes[at + 2], bytes[at + 3]])
        };
        let expect = |at: usize, want: i32, field: &'static str| {
            let v = get(at);
            if v == want {
                Ok(())
            } else {
                Err(ImageError::BadHeader {
                    field,
                    detail: format!("{v:#x}, expected {want:#x}"),
                })
            }
        };
        expect(0, TAG_LIST, "list tag")?;
        expect(4, 4, "list length")?;
        expect(8, TAG_VOCAB, "mat tag")?;
        expect(12, Vocab::new("mat").0, "mat vocab")?;
        expect(16, TAG_VOCAB, "pixel code tag")?;
        expect(24, TAG_LIST | TAG_INT32, "geometry tag")?;
        expect(28, 5, "geometry count")?;
        expect(52, TAG_BLOB, "blob tag")?;
        let code = PixelCode(Vocab(get(20)));
        let bad = |field: &'static str, detail: String| ImageError::BadHeader { field, detail };
        let depth = get(32);
        if !(1..=64).contains(&depth) {
            return Err(bad("depth", format!("{depth}")));
        }
        let depth = depth as usize;
        if let Some(known) = code.depth() {
            if known != depth {
                return Err(bad(
                    "depth",
                    format!("{depth} for {code:?}, which has {known}"),
                ));
            }
        }
        let q = get(40);
        let quantum = match (q & 0xFFFF) as u32 {
            0 => DEFAULT_QUANTUM,
            v => v,
        };
        let bottom_up = (q >> 16) & 0xFFFF != 0;
        let (w, h) = (get(44), get(48));
        if !(0..=MAX_SIDE as i32).contains(&w) || !(0..=MAX_SIDE as i32).contains(&h) {
            return Err(bad("size", format!("{w}x{h}")));
        }
        let (width, height) = (w as u32, h as u32);
        let size = get(36);
        let blob = get(56);
        if size != blob {
            return Err(bad("imgSize", format!("{size}, but the blob holds {blob}")));
        }
        let stride = stride_for(width, depth, quantum);
        let need_pixels = stride * height as usize;
        if size < 0 || size as usize != need_pixels {
            return Err(bad(
                "imgSize",
                format!("{size}, but {width}x{height}x{depth} with quantum {quantum} needs {need_pixels}"),
            ));
        }
        let end = HEADER_LEN + need_pixels;
        if bytes.len() < end {
            return Err(ImageError::Truncated {
                have: bytes.len(),
                need: end,
            });
        }
        Ok((
            Image {
                code,
                depth,
                width,
                height,
                quantum,
                bottom_up,
                data: Pixels::default(),
            },
            end,
        ))
    }

    /// Rows top to bottom in storage-independent order: index `y` of the visible image.
    fn visible_row(&self, y: usize) -> &[u8] {
        if self.bottom_up {
            self.row(self.height as usize - 1 - y)
        } else {
            self.row(y)
        }
    }

    /// Tightly packed 8-bit RGB, top row first (from rgb, bgr, rgba, bgra or mono).
    pub fn to_rgb8(&self) -> Result<Vec<u8>, ImageError> {
        let (w, h) = (self.width as usize, self.height as usize);
        let mut out = Vec::with_capacity(w * h * 3);
        let order: fn(&[u8]) -> [u8; 3] = match self.code {
            PixelCode::RGB | PixelCode::RGBA => |p| [p[0], p[1], p[2]],
            PixelCode::BGR | PixelCode::BGRA => |p| [p[2], p[1], p[0]],
            PixelCode::MONO => |p| [p[0], p[0], p[0]],
            other => return Err(ImageError::Unsupported(other)),
        };
        for y in 0..h {
            for p in self.visible_row(y).chunks_exact(self.depth) {
                out.extend_from_slice(&order(p));
            }
        }
        Ok(out)
    }

    /// Tightly packed 8-bit grey, top row first, with ITU-R BT.601 luma weights for colour.
    pub fn to_gray8(&self) -> Result<Vec<u8>, ImageError> {
        if self.code == PixelCode::MONO {
            let mut out = Vec::with_capacity(self.width as usize * self.height as usize);
            for y in 0..self.height as usize {
                out.extend_from_slice(self.visible_row(y));
            }
            return Ok(out);
        }
        let rgb = self.to_rgb8()?;
        Ok(rgb
            .chunks_exact(3)
            .map(|p| {
                ((299 * p[0] as u32 + 587 * p[1] as u32 + 114 * p[2] as u32 + 500) / 1000) as u8
            })
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_from_the_protocol_notes() {
        let rgb = Image::new(PixelCode::RGB, 320, 240).unwrap();
        assert_eq!(rgb.stride(), 960);
        assert_eq!(rgb.data.len(), 230_400);
        assert_eq!(rgb.encoded_len(), 230_460);
        let mono = Image::new(PixelCode::MONO, 320, 240).unwrap();
        assert_eq!(mono.data.len(), 76_800);
        let odd = Image::new(PixelCode::RGB, 321, 240).unwrap();
        assert_eq!(odd.stride(), 968);
    }

    #[test]
    fn vocab_constants_spell_their_names() {
        for (c, n) in [
            (PixelCode::MONO, "mono"),
            (PixelCode::MONO16, "mo16"),
            (PixelCode::RGB, "rgb"),
            (PixelCode::BGR, "bgr"),
            (PixelCode::RGBA, "rgba"),
            (PixelCode::BGRA, "bgra"),
            (PixelCode::MONO_FLOAT, "dec"),
        ] {
            assert_eq!(c.0, Vocab::new(n), "{n}");
            assert!(c.depth().is_some());
        }
    }

    #[test]
    fn padded_round_trip_and_conversion() {
        let packed: Vec<u8> = (0..5 * 3 * 3).map(|i| i as u8).collect();
        let img = Image::from_packed(PixelCode::BGR, 5, 3, &packed).unwrap();
        assert_eq!(img.stride(), 16);
        let back = Image::decode(&img.to_bytes()).unwrap();
        assert_eq!(back, img);
        let rgb = back.to_rgb8().unwrap();
        assert_eq!(&rgb[..3], &[2, 1, 0]);
        assert_eq!(rgb.len(), 45);
    }

    #[test]
    fn lying_headers_are_refused() {
        let img = Image::new(PixelCode::RGB, 4, 2).unwrap();
        let mut b = img.to_bytes();
        b[36..40].copy_from_slice(&1_000_000i32.to_le_bytes());
        b[56..60].copy_from_slice(&1_000_000i32.to_le_bytes());
        assert!(matches!(
            Image::decode(&b),
            Err(ImageError::BadHeader {
                field: "imgSize",
                ..
            })
        ));
        let mut b = img.to_bytes();
        b[32..36].copy_from_slice(&1i32.to_le_bytes());
        assert!(matches!(
            Image::decode(&b),
            Err(ImageError::BadHeader { field: "depth", .. })
        ));
        let b = img.to_bytes();
        assert!(matches!(
            Image::decode(&b[..30]),
            Err(ImageError::Truncated { .. })
        ));
        assert!(matches!(
            Image::decode(&b[..b.len() - 1]),
            Err(ImageError::Truncated { .. })
        ));
    }

    #[test]
    fn shared_decode_borrows_the_body_and_copies_on_first_write() {
        let packed: Vec<u8> = (0..7 * 2 * 3).map(|i| i as u8).collect();
        let img = Image::from_packed(PixelCode::RGB, 7, 2, &packed).unwrap();
        let body = Bytes::from(img.to_bytes());
        let mut got = Image::decode_shared(&body).unwrap();
        assert!(got.data.is_shared());
        assert_eq!(got.data.as_ptr(), body[HEADER_LEN..].as_ptr());
        assert_eq!(got, img);
        assert_eq!(Image::decode(&body).unwrap(), got);
        got.row_mut(1)[0] = 99;
        assert!(!got.data.is_shared());
        assert_eq!(body[HEADER_LEN + got.stride()], packed[21]);
        assert_eq!(got.row(1)[0], 99);
        let mut long = body.to_vec();
        long.push(0);
        assert_eq!(
            Image::decode_shared(&Bytes::from(long)),
            Err(ImageError::TrailingBytes(1))
        );
    }
}
