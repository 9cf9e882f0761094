//! The folder `yarpdatadumper` writes for one port (`docs/yarp-protocol.md` §7): `info.log` (type, stamp
//! mode, connection events), `data.log` (`SEQ STAMPS PAYLOAD` per message) and, for images, one
//! numbered file per frame.
//!
//! [`DumpFolder::read`] reads such folders from real YARP in every stamp mode; [`DumpWriter`]
//! writes them as `yarpdatadumper` does for the same input, byte for byte (stamps `%.6f`, Bottle
//! payloads as `Bottle::toString()`, frames `%08d.ppm`/`.pgm`, the `_00001` directory suffix).

use super::fsutil::{self, Durability};
use super::pnm;
use std::fs::{self, File};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use yarp_proto::bottle::{Bottle, Vocab};
use yarp_proto::floattext::FloatText;
use yarp_proto::image::{Image, PixelCode};
use yarp_proto::stamp::Stamp;

/// What a dumper folder stores, as named on `info.log`'s `Type:` line.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DumpType {
    /// Bottles, one per `data.log` line (`--type bottle`).
    Bottle,
    /// Images as PPM/PGM files (`--type image`).
    Image,
    /// Images as JPEG files (`--type image_jpg`).
    ImageJpg,
    /// Images as PNG files (`--type image_png`).
    ImagePng,
    /// Float depth images as `.float` files (`--type depth`); readable index only.
    Depth,
    /// Compressed float depth images as `.floatzip` (`--type depth_compressed`); index only.
    DepthCompressed,
}

impl DumpType {
    /// The `Type:` value as `yarpdatadumper` writes it, without the trailing `;`.
    pub fn info_name(self) -> &'static str {
        match self {
            DumpType::Bottle => "Bottle",
            DumpType::Image => "Image",
            DumpType::ImageJpg => "Image:jpg",
            DumpType::ImagePng => "Image:png",
            DumpType::Depth => "Depth",
            DumpType::DepthCompressed => "DepthCompressed",
        }
    }

    /// Parses a `Type:` value (`yarpdataplayer` also accepts `Image:ppm`).
    pub fn from_info_name(name: &str) -> Option<DumpType> {
        Some(match name {
            "Bottle" => DumpType::Bottle,
            "Image" | "Image:ppm" => DumpType::Image,
            "Image:jpg" => DumpType::ImageJpg,
            "Image:png" => DumpType::ImagePng,
            "Depth" => DumpType::Depth,
            "DepthCompressed" => DumpType::DepthCompressed,
            _ => return None,
        })
    }

    /// Whether `data.log` payloads name image files.
    pub fn is_image(self) -> bool {
        !matches!(self, DumpType::Bottle)
    }
}

/// Which stamps `data.log` lines carry, from `info.log`'s `Stamp:` line.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StampMode {
    /// `rx;`: one stamp (the envelope time when valid, else reception time; or always reception
    /// time with `--rxTime`).
    Rx,
    /// `tx;` (`--txTime`): the envelope time, plus the reception time when the envelope is invalid.
    Tx,
    /// `tx+rx;` (`--txTime --rxTime`): envelope time then reception time.
    TxRx,
}

impl StampMode {
    /// The `Stamp:` value, without the trailing `;`.
    pub fn info_name(self) -> &'static str {
        match self {
            StampMode::Rx => "rx",
            StampMode::Tx => "tx",
            StampMode::TxRx => "tx+rx",
        }
    }

    /// The mode `yarpdatadumper` reports for its `--txTime` / `--rxTime` flags.
    pub fn from_flags(tx_time: bool, rx_time: bool) -> StampMode {
        match (tx_time, rx_time) {
            (true, true) => StampMode::TxRx,
            (true, false) => StampMode::Tx,
            _ => StampMode::Rx,
        }
    }

    /// How many stamp columns a line with this sequence number has.
    fn columns(self, seq: i32) -> usize {
        match self {
            StampMode::Rx => 1,
            StampMode::Tx => 1 + usize::from(seq < 0),
            StampMode::TxRx => 2,
        }
    }
}

/// One `[time] /port [connected]` line of `info.log`.
#[derive(Clone, Debug, PartialEq)]
pub struct ConnectionEvent {
    /// Local time of the event in seconds.
    pub time: f64,
    /// The sender's port name.
    pub port: String,
    /// `true` for `[connected]`, `false` for `[disconnected]`.
    pub connected: bool,
}

/// The contents of `info.log`.
#[derive(Clone, Debug, PartialEq)]
pub struct InfoLog {
    /// What the folder stores.
    pub kind: DumpType,
    /// The video container when frames also went to a video (`Video:mkv(huffyuv)`).
    pub video: Option<String>,
    /// Which stamps the data lines carry.
    pub stamp_mode: StampMode,
    /// Connection events in file order.
    pub events: Vec<ConnectionEvent>,
}

impl InfoLog {
    /// The first connected sender: the port `yarpdataplayer` republishes on.
    pub fn source_port(&self) -> Option<&str> {
        self.events
            .iter()
            .find(|e| e.connected)
            .map(|e| e.port.as_str())
    }
}

/// What one stored message holds.
#[derive(Clone, Debug, PartialEq)]
pub enum Payload {
    /// A Bottle, parsed from its text form.
    Bottle(Bottle),
    /// An image file in the folder and the pixel code it was received with.
    Image {
        /// File name relative to the folder (`00000000.ppm`).
        file: String,
        /// The code tag (`[rgb]`, `[bgr]`, `[mono]`, …).
        code: PixelCode,
    },
}

/// One line of `data.log`.
#[derive(Clone, Debug, PartialEq)]
pub struct Entry {
    /// Line number in `data.log` (1-based), for error messages.
    pub line: usize,
    /// Envelope count; −1 when the message had no valid envelope.
    pub seq: i32,
    /// First stamp column: what `yarpdataplayer` replays by (tx when present, else rx).
    pub time: f64,
    /// Second stamp column when present (rx in `tx+rx` mode and for invalid envelopes in `tx`).
    pub extra_time: Option<f64>,
    /// The stored message.
    pub payload: Payload,
}

impl Entry {
    /// The envelope the message was sent with, if it had a valid one. In `rx` mode the time is
    /// the envelope time for the default flags but the arrival time under `--rxTime` alone
    /// (both write `Stamp: rx;`), so there it is the best available guess.
    pub fn envelope(&self, _mode: StampMode) -> Option<Stamp> {
        (self.seq >= 0).then(|| Stamp::new(self.seq, self.time))
    }

    /// The reception time when the log recorded it separately.
    pub fn rx_time(&self, mode: StampMode) -> Option<f64> {
        match mode {
            StampMode::TxRx | StampMode::Tx => self.extra_time,
            StampMode::Rx => (self.seq < 0).then_some(self.time),
        }
    }
}

/// Why a dumper folder could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum DumpError {
    /// A file could not be opened, read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating-system error.
        source: std::io::Error,
    },
    /// A line that does not follow the format.
    #[error("{} line {line}: {detail}", path.display())]
    Syntax {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong, naming the field.
        detail: String,
    },
    /// An image file that cannot be decoded or encoded.
    #[error("{}: {detail}", path.display())]
    Image {
        /// The image file.
        path: PathBuf,
        /// What is wrong.
        detail: String,
    },
    /// A payload that does not fit the folder's type.
    #[error("{}: {detail}", path.display())]
    Mismatch {
        /// The folder.
        path: PathBuf,
        /// What is wrong.
        detail: String,
    },
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> DumpError + '_ {
    move |source| DumpError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Parses `info.log` text; `path` only names the file in errors.
pub fn parse_info(text: &str, path: &Path) -> Result<InfoLog, DumpError> {
    let syntax = |line: usize, detail: String| DumpError::Syntax {
        path: path.to_path_buf(),
        line,
        detail,
    };
    let mut lines = text.lines().enumerate().map(|(i, l)| (i + 1, l));
    let (n, first) = lines
        .next()
        .ok_or_else(|| syntax(1, "empty file, expected \"Type: …;\"".into()))?;
    let ty = first
        .strip_prefix("Type: ")
        .ok_or_else(|| syntax(n, format!("expected \"Type: …;\", found {first:?}")))?;
    let mut parts = ty.split(';').map(str::trim).filter(|s| !s.is_empty());
    let ty_name = parts.next().unwrap_or("");
    let kind = DumpType::from_info_name(ty_name).ok_or_else(|| {
        syntax(
            n,
            format!("field Type {ty_name:?} is not a known dump type"),
        )
    })?;
    let video = parts
        .next()
        .map(|v| v.strip_prefix("Video:").unwrap_or(v).to_string());
    let (n, second) = lines
        .next()
        .ok_or_else(|| syntax(2, "missing \"Stamp: …;\" line".into()))?;
    let st = second
        .strip_prefix("Stamp: ")
        .ok_or_else(|| syntax(n, format!("expected \"Stamp: …;\", found {second:?}")))?;
    let st = st.trim().trim_end_matches(';');
    let stamp_mode = match st {
        "rx" => StampMode::Rx,
        "tx" => StampMode::Tx,
        "tx+rx" => StampMode::TxRx,
        other => {
            return Err(syntax(
                n,
                format!("field Stamp {other:?} is not rx, tx or tx+rx"),
            ))
        }
    };
    let mut events = Vec::new();
    for (n, line) in lines {
        let line = line.trim_end_matches('\r');
        if line.trim().is_empty() {
            continue;
        }
        events.push(connection_event(line).map_err(|detail| syntax(n, detail))?);
    }
    Ok(InfoLog {
        kind,
        video,
        stamp_mode,
        events,
    })
}

/// One connection line of `info.log` (`[time] /port [connected]`), or what is wrong with it.
fn connection_event(line: &str) -> Result<ConnectionEvent, String> {
    let rest = line
        .strip_prefix('[')
        .ok_or_else(|| format!("expected \"[time] /port [connected]\", found {line:?}"))?;
    let (time_text, rest) = rest
        .split_once("] ")
        .ok_or("field 1: no \"] \" after the time")?;
    let time =
        parse_time(time_text).ok_or_else(|| format!("field 1 {time_text:?} is not a time"))?;
    let (port, state) = rest
        .rsplit_once(' ')
        .ok_or("field 3: missing [connected]/[disconnected]")?;
    let connected = match state {
        "[connected]" => true,
        "[disconnected]" => false,
        other => {
            return Err(format!(
                "field 3 {other:?} is not [connected] or [disconnected]"
            ))
        }
    };
    Ok(ConnectionEvent {
        time,
        port: port.to_string(),
        connected,
    })
}

fn parse_time(s: &str) -> Option<f64> {
    if s.is_empty()
        || !s
            .bytes()
            .all(|c| c.is_ascii_digit() || matches!(c, b'.' | b'-' | b'+' | b'e' | b'E'))
    {
        return None;
    }
    s.parse::<f64>().ok().filter(|t| t.is_finite())
}

/// How the payload of a Bottle line is parsed.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum BottleParse {
    /// A flat list of plain numbers (a MoCap frame) by [`Bottle::parse_flat_numbers`],
    /// anything else by [`Bottle::parse_text`]: the same Bottles, 2–3× faster for numbers.
    #[default]
    FastNumbers,
    /// Always [`Bottle::parse_text`]: the reference the fast path is checked and measured
    /// against.
    Generic,
}

impl BottleParse {
    /// The Bottle of a line's payload text.
    pub fn parse(self, text: &str) -> Bottle {
        match self {
            BottleParse::FastNumbers => {
                Bottle::parse_flat_numbers(text).unwrap_or_else(|| Bottle::parse_text(text))
            }
            BottleParse::Generic => Bottle::parse_text(text),
        }
    }
}

/// Parses `data.log` text for a folder of the given type and stamp mode. An incomplete last
/// line (no newline: the writer was killed mid-line) is dropped with a warning, see
/// [`parse_data_with_tail`]; a malformed complete line is an error naming file, line and field.
pub fn parse_data(
    text: &str,
    kind: DumpType,
    mode: StampMode,
    path: &Path,
) -> Result<Vec<Entry>, DumpError> {
    parse_data_with(text, kind, mode, path, BottleParse::default())
}

/// [`parse_data`] with the payloads parsed as `parse` says.
pub fn parse_data_with(
    text: &str,
    kind: DumpType,
    mode: StampMode,
    path: &Path,
    parse: BottleParse,
) -> Result<Vec<Entry>, DumpError> {
    let (complete, tail) = split_torn_tail(text.as_bytes());
    let complete = &text[..complete.len()];
    if let Some(t) = tail {
        let line = complete.bytes().filter(|&b| b == b'\n').count() + 1;
        warn_torn_tail(path, line, t.len());
    }
    parse_lines(complete, kind, mode, path, parse)
}

/// Splits a `data.log` into its complete lines and an unterminated tail: the writer always
/// ends a line with `\n`, so text after the last newline is what a crash (or a full disk) cut
/// short, and may parse as wrong values (`0.12` of `0.1234`). A tail of blanks is no tail.
pub fn split_torn_tail(bytes: &[u8]) -> (&[u8], Option<&[u8]>) {
    let cut = bytes.iter().rposition(|&b| b == b'\n').map_or(0, |p| p + 1);
    let (complete, tail) = bytes.split_at(cut);
    if tail.iter().all(u8::is_ascii_whitespace) {
        (bytes, None)
    } else {
        (complete, Some(tail))
    }
}

/// Logs that `path`'s incomplete last line `line` (`bytes` long) was dropped.
pub fn warn_torn_tail(path: &Path, line: usize, bytes: usize) {
    tracing::warn!(
        "{} line {line}: incomplete last line ({bytes} bytes, no newline) dropped: the recording \
         was cut while writing it (killed recorder, full disk); the lines before it are read. \
         Nothing to do unless the recording was meant to end cleanly",
        path.display()
    );
}

/// [`parse_data`], also returning the line number of a dropped incomplete last line.
pub fn parse_data_with_tail(
    text: &str,
    kind: DumpType,
    mode: StampMode,
    path: &Path,
) -> Result<(Vec<Entry>, Option<usize>), DumpError> {
    let (complete, tail) = split_torn_tail(text.as_bytes());
    // The cut is just after a '\n', so it is a char boundary.
    let complete = &text[..complete.len()];
    let torn = tail.map(|t| {
        let line = complete.bytes().filter(|&b| b == b'\n').count() + 1;
        warn_torn_tail(path, line, t.len());
        line
    });
    Ok((
        parse_lines(complete, kind, mode, path, BottleParse::default())?,
        torn,
    ))
}

fn parse_lines(
    text: &str,
    kind: DumpType,
    mode: StampMode,
    path: &Path,
    parse: BottleParse,
) -> Result<Vec<Entry>, DumpError> {
    let mut out = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line = i + 1;
        let raw = raw.strip_suffix('\r').unwrap_or(raw);
        if raw.trim().is_empty() {
            continue;
        }
        out.push(parse_data_line(raw, line, kind, mode, path, parse)?);
    }
    Ok(out)
}

/// Parses one line of `data.log` (no line end), `line` its 1-based number in the file.
pub fn parse_data_line(
    raw: &str,
    line: usize,
    kind: DumpType,
    mode: StampMode,
    path: &Path,
    parse: BottleParse,
) -> Result<Entry, DumpError> {
    let syntax = |detail: String| DumpError::Syntax {
        path: path.to_path_buf(),
        line,
        detail,
    };
    let mut rest = raw;
    fn next_field<'a>(rest: &mut &'a str) -> Option<&'a str> {
        let s = rest.trim_start_matches(' ');
        if s.is_empty() {
            return None;
        }
        let (tok, tail) = s.split_once(' ').unwrap_or((s, ""));
        *rest = tail;
        Some(tok)
    }
    let seq_text =
        next_field(&mut rest).ok_or_else(|| syntax("field 1: missing sequence number".into()))?;
    let seq: i32 = seq_text
        .parse()
        .map_err(|_| syntax(format!("field 1 {seq_text:?} is not a sequence number")))?;
    let mut times = [0.0f64; 2];
    let columns = mode.columns(seq);
    for (k, slot) in times.iter_mut().enumerate().take(columns) {
        let field = k + 2;
        let tok = next_field(&mut rest).ok_or_else(|| {
            syntax(format!(
                "field {field}: missing time ({} mode has {columns})",
                mode.info_name()
            ))
        })?;
        *slot = parse_time(tok)
            .ok_or_else(|| syntax(format!("field {field} {tok:?} is not a time")))?;
    }
    let payload_field = columns + 2;
    let payload = if kind.is_image() {
        let file = next_field(&mut rest)
            .ok_or_else(|| syntax(format!("field {payload_field}: missing image file name")))?;
        if file.contains('/') || file.contains('\\') || file == ".." {
            return Err(syntax(format!(
                "field {payload_field} {file:?} is not a file name inside the folder"
            )));
        }
        let tag = next_field(&mut rest)
            .ok_or_else(|| syntax(format!("field {}: missing [pixel code]", payload_field + 1)))?;
        let code = tag
            .strip_prefix('[')
            .and_then(|t| t.strip_suffix(']'))
            .filter(|t| !t.is_empty() && t.len() <= 4)
            .ok_or_else(|| {
                syntax(format!(
                    "field {} {tag:?} is not a [pixel code]",
                    payload_field + 1
                ))
            })?;
        Payload::Image {
            file: file.to_string(),
            code: PixelCode(Vocab::new(code)),
        }
    } else {
        Payload::Bottle(parse.parse(rest))
    };
    Ok(Entry {
        line,
        seq,
        time: times[0],
        extra_time: (columns == 2).then_some(times[1]),
        payload,
    })
}

/// A dumper folder read from disk: its `info.log` and the index of `data.log`.
#[derive(Clone, Debug)]
pub struct DumpFolder {
    /// The folder.
    pub dir: PathBuf,
    /// `info.log`.
    pub info: InfoLog,
    /// `data.log`, in file order.
    pub entries: Vec<Entry>,
    /// The line number of an incomplete last line of `data.log` that was dropped (a recording
    /// cut by a crash), if there was one.
    pub torn_tail: Option<usize>,
}

impl DumpFolder {
    /// Reads `info.log` and `data.log` of `dir` (image files are loaded on demand).
    pub fn read(dir: &Path) -> Result<DumpFolder, DumpError> {
        let info_path = dir.join("info.log");
        let info_text = fs::read_to_string(&info_path).map_err(io_err(&info_path))?;
        let info = parse_info(&info_text, &info_path)?;
        let data_path = dir.join("data.log");
        let bytes = fs::read(&data_path).map_err(io_err(&data_path))?;
        // The tail is split off as bytes: a cut inside a multi-byte character is a torn tail
        // too, not invalid text.
        let (complete, tail) = split_torn_tail(&bytes);
        let text = std::str::from_utf8(complete).map_err(|e| DumpError::Syntax {
            path: data_path.clone(),
            line: complete[..e.valid_up_to()]
                .iter()
                .filter(|&&b| b == b'\n')
                .count()
                + 1,
            detail: "line is not UTF-8 text".into(),
        })?;
        let entries = parse_lines(
            text,
            info.kind,
            info.stamp_mode,
            &data_path,
            BottleParse::default(),
        )?;
        let torn_tail = tail.map(|t| {
            let line = complete.iter().filter(|&&b| b == b'\n').count() + 1;
            warn_torn_tail(&data_path, line, t.len());
            line
        });
        Ok(DumpFolder {
            dir: dir.to_path_buf(),
            info,
            entries,
            torn_tail,
        })
    }

    /// Loads the image an entry names: PPM/PGM with our codec, PNG/JPEG through OpenCV.
    pub fn load_image(&self, entry: &Entry) -> Result<Image, DumpError> {
        let Payload::Image { file, .. } = &entry.payload else {
            return Err(DumpError::Mismatch {
                path: self.dir.join("data.log"),
                detail: format!("line {} holds a Bottle, not an image", entry.line),
            });
        };
        load_image_file(&self.dir.join(file))
    }
}

impl DumpFolder {
    /// Loads an entry's image in the pixel code it was received with: `bgr` frames (stored as
    /// RGB files) come back as `bgr`, so writing them again reproduces the folder.
    pub fn load_image_as_received(&self, entry: &Entry) -> Result<Image, DumpError> {
        let img = self.load_image(entry)?;
        match &entry.payload {
            Payload::Image { code, .. }
                if *code == PixelCode::BGR && img.code == PixelCode::RGB =>
            {
                let rgb = img.to_rgb8().map_err(|e| DumpError::Image {
                    path: self.dir.clone(),
                    detail: e.to_string(),
                })?;
                let bgr: Vec<u8> = rgb
                    .chunks_exact(3)
                    .flat_map(|p| [p[2], p[1], p[0]])
                    .collect();
                Image::from_packed(PixelCode::BGR, img.width, img.height, &bgr).map_err(|e| {
                    DumpError::Image {
                        path: self.dir.clone(),
                        detail: e.to_string(),
                    }
                })
            }
            _ => Ok(img),
        }
    }
}

/// Loads one frame file, choosing the codec by extension.
pub fn load_image_file(path: &Path) -> Result<Image, DumpError> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    match ext.as_str() {
        "ppm" | "pgm" | "pnm" => {
            let bytes = fs::read(path).map_err(io_err(path))?;
            pnm::decode(&bytes).map_err(|e| DumpError::Image {
                path: path.to_path_buf(),
                detail: e.0,
            })
        }
        "png" | "jpg" | "jpeg" => cv::read(path),
        _ => Err(DumpError::Image {
            path: path.to_path_buf(),
            detail: format!("extension {ext:?} is not ppm, pgm, png or jpg"),
        }),
    }
}

/// PNG and JPEG through OpenCV's imgcodecs.
mod cv {
    use super::DumpError;
    use opencv::core::{Mat, Vec3b, Vector};
    use opencv::imgcodecs;
    use opencv::prelude::*;
    use std::path::Path;
    use yarp_proto::image::{Image, PixelCode};

    fn err(path: &Path, e: impl std::fmt::Display) -> DumpError {
        DumpError::Image {
            path: path.to_path_buf(),
            detail: e.to_string(),
        }
    }

    pub fn read(path: &Path) -> Result<Image, DumpError> {
        let name = path
            .to_str()
            .ok_or_else(|| err(path, "path is not UTF-8"))?;
        if !path.is_file() {
            return Err(err(path, "no such image file"));
        }
        let mat = imgcodecs::imread(name, imgcodecs::IMREAD_UNCHANGED).map_err(|e| err(path, e))?;
        if mat.empty() {
            return Err(err(path, "OpenCV could not decode the image"));
        }
        if mat.depth() != opencv::core::CV_8U {
            return Err(err(path, "only 8-bit images are supported"));
        }
        let (w, h) = (mat.cols() as u32, mat.rows() as u32);
        let ch = mat.channels() as usize;
        let mat = if mat.is_continuous() {
            mat
        } else {
            mat.try_clone().map_err(|e| err(path, e))?
        };
        let data = mat.data_bytes().map_err(|e| err(path, e))?;
        let (code, packed): (PixelCode, Vec<u8>) = match ch {
            1 => (PixelCode::MONO, data.to_vec()),
            3 => (
                PixelCode::RGB,
                data.chunks_exact(3)
                    .flat_map(|p| [p[2], p[1], p[0]])
                    .collect(),
            ),
            4 => (
                PixelCode::RGB,
                data.chunks_exact(4)
                    .flat_map(|p| [p[2], p[1], p[0]])
                    .collect(),
            ),
            n => return Err(err(path, format!("{n} channels not supported"))),
        };
        Image::from_packed(code, w, h, &packed).map_err(|e| err(path, e))
    }

    pub fn write(path: &Path, image: &Image) -> Result<(), DumpError> {
        let name = path
            .to_str()
            .ok_or_else(|| err(path, "path is not UTF-8"))?;
        let (w, h) = (image.width as i32, image.height as i32);
        let params = Vector::<i32>::new();
        let ok = if image.code == PixelCode::MONO {
            let grey = image.to_gray8().map_err(|e| err(path, e))?;
            let mat = Mat::new_rows_cols_with_data::<u8>(h, w, &grey).map_err(|e| err(path, e))?;
            imgcodecs::imwrite(name, &mat, &params)
        } else {
            let bgr: Vec<Vec3b> = image
                .to_rgb8()
                .map_err(|e| err(path, e))?
                .chunks_exact(3)
                .map(|p| Vec3b::from([p[2], p[1], p[0]]))
                .collect();
            let mat =
                Mat::new_rows_cols_with_data::<Vec3b>(h, w, &bgr).map_err(|e| err(path, e))?;
            imgcodecs::imwrite(name, &mat, &params)
        }
        .map_err(|e| err(path, e))?;
        if ok {
            Ok(())
        } else {
            Err(err(path, "OpenCV could not encode the image"))
        }
    }
}

/// How a [`DumpWriter`] behaves: `yarpdatadumper`'s `--type`, `--txTime`, `--rxTime`, `--overwrite`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DumpOptions {
    /// What the folder stores.
    pub kind: DumpType,
    /// `--txTime`: always write the envelope time.
    pub tx_time: bool,
    /// `--rxTime`: always write the reception time.
    pub rx_time: bool,
    /// `--overwrite`: reuse the directory instead of adding `_00001`.
    pub overwrite: bool,
}

impl DumpOptions {
    /// Options for a Bottle folder with both stamps, as the project records by default.
    pub fn bottles() -> DumpOptions {
        DumpOptions {
            kind: DumpType::Bottle,
            tx_time: true,
            rx_time: true,
            overwrite: false,
        }
    }

    /// Options for a PPM/PGM image folder with both stamps.
    pub fn images() -> DumpOptions {
        DumpOptions {
            kind: DumpType::Image,
            ..DumpOptions::bottles()
        }
    }
}

/// The directory `yarpdatadumper --dir NAME` (or `--name NAME`) writes to under `base`:
/// `: * ? | > <` become `_`, and `_00001`, `_00002`, … is appended while the directory exists
/// (unless `overwrite`).
pub fn dump_dir(base: &Path, name: &str, overwrite: bool) -> PathBuf {
    let polished: String = name
        .chars()
        .map(|c| {
            if matches!(c, ':' | '*' | '?' | '|' | '>' | '<') {
                '_'
            } else {
                c
            }
        })
        .collect();
    let relative = polished.trim_start_matches('/');
    let template = base.join(relative);
    if overwrite {
        return template;
    }
    let mut candidate = template.clone();
    let mut i = 0u32;
    while candidate.exists() {
        i += 1;
        let mut s = template.clone().into_os_string();
        s.push(format!("_{i:05}"));
        candidate = PathBuf::from(s);
    }
    candidate
}

/// Writes one port's folder as `yarpdatadumper` does.
///
/// Crash behaviour: `info.log` is rewritten whole (temporary name + rename) at creation and at
/// every connection event, so it is on disk, complete, from the first connection. `data.log`
/// lines are buffered and only ever handed to the file system whole (each line is one write into
/// the buffer, the buffer is written out between lines), so after a `kill -9` the file ends at a
/// line boundary, except when the kill lands inside the `write` call itself; the readers drop
/// such an incomplete last line ([`split_torn_tail`]). [`DumpWriter::flush`] bounds what a crash
/// loses: the recorder calls it at least once a second.
pub struct DumpWriter {
    dir: PathBuf,
    opts: DumpOptions,
    info: String,
    durability: Durability,
    data: BufWriter<File>,
    counter: u64,
    floats: FloatText,
}

/// `data.log` bytes buffered before a write to the file (whole lines at a time).
const DATA_BUFFER: usize = 64 << 10;

impl DumpWriter {
    /// Creates the folder `dump_dir(base, name, overwrite)` and writes the `info.log` header.
    pub fn create(base: &Path, name: &str, opts: DumpOptions) -> Result<DumpWriter, DumpError> {
        DumpWriter::create_at(&dump_dir(base, name, opts.overwrite), opts)
    }

    /// Creates (or reuses) exactly `dir` and writes the `info.log` header.
    pub fn create_at(dir: &Path, opts: DumpOptions) -> Result<DumpWriter, DumpError> {
        DumpWriter::create_durable(dir, opts, Durability::Process)
    }

    /// [`DumpWriter::create_at`], with `info.log` (every rewrite) and, at [`DumpWriter::finish`],
    /// `data.log` made as durable as `durability` says (the recorder asks for
    /// [`Durability::PowerLoss`]; generated sessions can be made again and skip the fsyncs).
    pub fn create_durable(
        dir: &Path,
        opts: DumpOptions,
        durability: Durability,
    ) -> Result<DumpWriter, DumpError> {
        if matches!(opts.kind, DumpType::Depth | DumpType::DepthCompressed) {
            return Err(DumpError::Mismatch {
                path: dir.to_path_buf(),
                detail: "writing depth folders is not supported".into(),
            });
        }
        fs::create_dir_all(dir).map_err(io_err(dir))?;
        let data_path = dir.join("data.log");
        let data = BufWriter::with_capacity(
            DATA_BUFFER,
            File::create(&data_path).map_err(io_err(&data_path))?,
        );
        let mut w = DumpWriter {
            dir: dir.to_path_buf(),
            opts,
            info: String::new(),
            durability,
            data,
            counter: 0,
            floats: FloatText::Yarp,
        };
        w.info = w.info_header();
        w.write_info()?;
        if durability == Durability::PowerLoss {
            fsutil::sync_dir(dir);
        }
        Ok(w)
    }

    fn info_header(&self) -> String {
        let mode = StampMode::from_flags(self.opts.tx_time, self.opts.rx_time);
        format!(
            "Type: {};\nStamp: {};\n",
            self.opts.kind.info_name(),
            mode.info_name()
        )
    }

    /// Replaces `info.log` with its current text, atomically.
    fn write_info(&self) -> Result<(), DumpError> {
        let path = self.dir.join("info.log");
        fsutil::write_atomic(&path, self.info.as_bytes(), self.durability).map_err(io_err(&path))
    }

    /// The folder being written.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// What the folder stores.
    pub fn kind(&self) -> DumpType {
        self.opts.kind
    }

    /// Changes what the folder stores, before its first message (a recorder that learns the
    /// type from the first message has already written `info.log` at the connection).
    pub fn retype(&mut self, kind: DumpType) -> Result<(), DumpError> {
        if kind == self.opts.kind {
            return Ok(());
        }
        if self.counter > 0 || matches!(kind, DumpType::Depth | DumpType::DepthCompressed) {
            return Err(DumpError::Mismatch {
                path: self.dir.clone(),
                detail: format!(
                    "cannot make a {} folder holding {} messages a {} folder",
                    self.opts.kind.info_name(),
                    self.counter,
                    kind.info_name()
                ),
            });
        }
        let old_header = self.info_header();
        self.opts.kind = kind;
        let events = self.info[old_header.len()..].to_string();
        self.info = self.info_header() + &events;
        self.write_info()
    }

    /// Records a sender connecting (`true`) or disconnecting at local time `time`; `info.log`
    /// is on disk with the new line when this returns.
    pub fn connection(
        &mut self,
        time: f64,
        source: &str,
        connected: bool,
    ) -> Result<(), DumpError> {
        let state = if connected {
            "[connected]"
        } else {
            "[disconnected]"
        };
        self.info
            .push_str(&format!("[{time:.6}] {source} {state}\n"));
        self.write_info()
    }

    /// The `SEQ STAMPS ` prefix of a data line, following the dumper's stamp rules.
    fn prefix(&self, envelope: Option<Stamp>, rx_time: f64) -> String {
        let env = envelope.unwrap_or(Stamp::INVALID);
        let valid = env.is_valid();
        let mut s = format!("{} ", env.count);
        if self.opts.tx_time || (valid && !self.opts.rx_time) {
            s.push_str(&format!("{:.6} ", env.time));
        }
        if self.opts.rx_time || !valid {
            s.push_str(&format!("{rx_time:.6} "));
        }
        s
    }

    /// Appends one whole line (ending in `\n`) to `data.log`: one `write_all`, which the buffer
    /// either takes whole or writes out after flushing what it holds, never splitting the line.
    fn push_line(&mut self, line: &str) -> Result<(), DumpError> {
        debug_assert!(line.ends_with('\n'));
        self.counter += 1;
        self.data
            .write_all(line.as_bytes())
            .map_err(io_err(&self.dir.join("data.log")))
    }

    /// Stores a Bottle received with `envelope` at local time `rx_time`.
    pub fn write_bottle(
        &mut self,
        envelope: Option<Stamp>,
        rx_time: f64,
        bottle: &Bottle,
    ) -> Result<(), DumpError> {
        if self.opts.kind != DumpType::Bottle {
            return Err(self.mismatch("a Bottle"));
        }
        let mut line = self.prefix(envelope, rx_time);
        line.push_str(&bottle.to_text());
        line.push('\n');
        self.push_line(&line)
    }

    /// How [`DumpWriter::write_values`] spells floats: YARP's `%.21g` unless set (what
    /// `yarpdatadumper` writes, so recordings stay byte-faithful), or the shortest form that reads
    /// back to the same bits for sessions this program makes (`careful synth`: 20 % smaller and
    /// twice as fast to read).
    pub fn set_float_text(&mut self, floats: FloatText) {
        self.floats = floats;
    }

    /// Stores a Bottle given as values (for streams of numbers without building a Bottle).
    pub fn write_values(
        &mut self,
        envelope: Option<Stamp>,
        rx_time: f64,
        values: &[f64],
    ) -> Result<(), DumpError> {
        if self.opts.kind != DumpType::Bottle {
            return Err(self.mismatch("a Bottle"));
        }
        // The text of a Bottle of Float64 values is the values joined by spaces; building it
        // directly avoids the Bottle and uses the fast float path.
        let mut line = self.prefix(envelope, rx_time);
        line.reserve(values.len() * 24);
        for (i, &v) in values.iter().enumerate() {
            if i > 0 {
                line.push(' ');
            }
            self.floats.push(&mut line, v);
        }
        line.push('\n');
        self.push_line(&line)
    }

    /// Stores an image received with `envelope` at local time `rx_time` as the next frame file
    /// (the file is complete before its line is written).
    pub fn write_image(
        &mut self,
        envelope: Option<Stamp>,
        rx_time: f64,
        image: &Image,
    ) -> Result<(), DumpError> {
        let mono = image.code == PixelCode::MONO;
        let ext = match self.opts.kind {
            DumpType::Image if mono => "pgm",
            DumpType::Image => "ppm",
            DumpType::ImageJpg if mono => "pgm",
            DumpType::ImageJpg => "jpg",
            DumpType::ImagePng => "png",
            _ => return Err(self.mismatch("an image")),
        };
        let file = format!("{:08}.{ext}", self.counter);
        let path = self.dir.join(&file);
        match ext {
            "ppm" | "pgm" => {
                let bytes = pnm::encode(image).map_err(|e| DumpError::Image {
                    path: path.clone(),
                    detail: e.to_string(),
                })?;
                fs::write(&path, bytes).map_err(io_err(&path))?;
            }
            _ => cv::write(&path, image)?,
        }
        let line = format!(
            "{}{file} [{}]\n",
            self.prefix(envelope, rx_time),
            image.code.name()
        );
        self.push_line(&line)
    }

    /// Stores an already encoded frame file (copied unchanged, renamed to the next counter),
    /// tagged with the pixel code it was received with.
    pub fn copy_image_file(
        &mut self,
        envelope: Option<Stamp>,
        rx_time: f64,
        source: &Path,
        code: PixelCode,
    ) -> Result<(), DumpError> {
        if !self.opts.kind.is_image() {
            return Err(self.mismatch("an image"));
        }
        let ext = source
            .extension()
            .and_then(|e| e.to_str())
            .unwrap_or("ppm")
            .to_string();
        let file = format!("{:08}.{ext}", self.counter);
        let target = self.dir.join(&file);
        fs::copy(source, &target).map_err(io_err(source))?;
        let line = format!(
            "{}{file} [{}]\n",
            self.prefix(envelope, rx_time),
            code.name()
        );
        self.push_line(&line)
    }

    fn mismatch(&self, what: &str) -> DumpError {
        DumpError::Mismatch {
            path: self.dir.clone(),
            detail: format!(
                "cannot store {what} in a {} folder",
                self.opts.kind.info_name()
            ),
        }
    }

    /// Whether `data.log` lines are waiting in the buffer.
    pub fn has_unflushed(&self) -> bool {
        !self.data.buffer().is_empty()
    }

    /// Hands the buffered `data.log` lines to the file system: from then on they survive the
    /// process being killed (not the machine losing power; [`DumpWriter::finish`] syncs).
    pub fn flush(&mut self) -> Result<(), DumpError> {
        self.data
            .flush()
            .map_err(io_err(&self.dir.join("data.log")))
    }

    /// Flushes `data.log` (and with [`Durability::PowerLoss`] syncs it) and returns the folder.
    pub fn finish(mut self) -> Result<PathBuf, DumpError> {
        self.flush()?;
        if self.durability == Durability::PowerLoss {
            self.data
                .get_ref()
                .sync_all()
                .map_err(io_err(&self.dir.join("data.log")))?;
        }
        Ok(self.dir)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p() -> PathBuf {
        PathBuf::from("data.log")
    }

    #[test]
    fn stamp_columns_follow_the_mode() {
        let e = parse_data("5 1.5 a b\n", DumpType::Bottle, StampMode::Rx, &p()).unwrap();
        assert_eq!((e[0].seq, e[0].time, e[0].extra_time), (5, 1.5, None));
        assert_eq!(e[0].payload, Payload::Bottle(Bottle::parse_text("a b")));
        let e = parse_data("-1 0.000000 2.5 x\n", DumpType::Bottle, StampMode::Tx, &p()).unwrap();
        assert_eq!((e[0].time, e[0].extra_time), (0.0, Some(2.5)));
        assert_eq!(e[0].rx_time(StampMode::Tx), Some(2.5));
        let e = parse_data("3 1.0 x\n", DumpType::Bottle, StampMode::Tx, &p()).unwrap();
        assert_eq!(e[0].envelope(StampMode::Tx), Some(Stamp::new(3, 1.0)));
    }

    #[test]
    fn errors_name_line_and_field() {
        let err = parse_data(
            "1 2.0 3.0 x\n2 abc 3.0 y\n",
            DumpType::Bottle,
            StampMode::TxRx,
            &p(),
        )
        .unwrap_err()
        .to_string();
        assert_eq!(err, "data.log line 2: field 2 \"abc\" is not a time");
        let err = parse_data("x 1.0 a\n", DumpType::Bottle, StampMode::Rx, &p())
            .unwrap_err()
            .to_string();
        assert!(err.contains("line 1: field 1 \"x\""), "{err}");
        let err = parse_data(
            "1 1.0 2.0 f.ppm rgb\n",
            DumpType::Image,
            StampMode::TxRx,
            &p(),
        )
        .unwrap_err()
        .to_string();
        assert!(err.contains("field 5 \"rgb\""), "{err}");
        let err = parse_data(
            "1 1.0 ../x.ppm [rgb]\n",
            DumpType::Image,
            StampMode::Rx,
            &p(),
        )
        .unwrap_err()
        .to_string();
        assert!(err.contains("not a file name inside"), "{err}");
        let err = parse_info("Type: Bottle;\nStamp: both;\n", Path::new("info.log"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("info.log line 2"), "{err}");
        let err = parse_info(
            "Type: Bottle;\nStamp: rx;\n[12x] /a [connected]\n",
            Path::new("info.log"),
        )
        .unwrap_err()
        .to_string();
        assert!(
            err.contains("line 3: field 1 \"12x\" is not a time"),
            "{err}"
        );
    }

    #[test]
    fn an_incomplete_last_line_is_dropped_but_a_bad_middle_line_is_an_error() {
        let mode = StampMode::TxRx;
        // Cut inside a number: "0.12" of "0.1234" would parse as a wrong value.
        let cut = "1 1.0 1.1 0.5\n2 2.0 2.1 0.12";
        let (e, torn) = parse_data_with_tail(cut, DumpType::Bottle, mode, &p()).unwrap();
        assert_eq!((e.len(), torn), (1, Some(2)));
        assert_eq!(parse_data(cut, DumpType::Bottle, mode, &p()).unwrap(), e);
        // A cut right after the sequence number, and one in an image line.
        let (e, torn) =
            parse_data_with_tail("1 1.0 1.1 a\n\n2", DumpType::Bottle, mode, &p()).unwrap();
        assert_eq!((e.len(), torn), (1, Some(3)));
        let (e, torn) = parse_data_with_tail(
            "1 1.0 1.1 00000000.ppm [rgb]\n2 2.0 2.1 0000",
            DumpType::Image,
            mode,
            &p(),
        )
        .unwrap();
        assert_eq!((e.len(), torn), (1, Some(2)));
        // Complete files and trailing blanks have no tail.
        for text in ["1 1.0 1.1 a\n", "1 1.0 1.1 a\n  ", ""] {
            let (_, torn) = parse_data_with_tail(text, DumpType::Bottle, mode, &p()).unwrap();
            assert_eq!(torn, None, "{text:?}");
        }
        // A malformed line that is not the last stays an error naming line and field, torn
        // tail or not.
        let err = parse_data(
            "1 1.0 1.1 a\n2 x 2.1 b\n3 3.0",
            DumpType::Bottle,
            mode,
            &p(),
        )
        .unwrap_err()
        .to_string();
        assert_eq!(err, "data.log line 2: field 2 \"x\" is not a time");
    }

    #[test]
    fn a_folder_cut_inside_a_character_reads_up_to_the_cut() {
        let tmp = tempfile::tempdir().unwrap();
        let mut w = DumpWriter::create_at(&tmp.path().join("k"), DumpOptions::bottles()).unwrap();
        w.connection(1.0, "/keys", true).unwrap();
        w.write_bottle(
            Some(Stamp::new(0, 1.0)),
            1.5,
            &Bottle::parse_text("key \"é\""),
        )
        .unwrap();
        let dir = w.finish().unwrap();
        let data = dir.join("data.log");
        let mut bytes = fs::read(&data).unwrap();
        bytes.extend_from_slice("1 2.000000 2.500000 key \"é\"".as_bytes());
        bytes.pop();
        bytes.pop(); // inside the two bytes of 'é'
        fs::write(&data, &bytes).unwrap();
        let f = DumpFolder::read(&dir).unwrap();
        assert_eq!((f.entries.len(), f.torn_tail), (1, Some(2)));
        // Invalid UTF-8 in a complete line is still an error naming it.
        fs::write(&data, b"0 1.0 1.5 a\n1 2.0 2.5 \xff\n").unwrap();
        let err = DumpFolder::read(&dir).unwrap_err().to_string();
        assert!(
            err.contains("data.log line 2") && err.contains("UTF-8"),
            "{err}"
        );
    }

    #[test]
    fn info_log_is_on_disk_from_the_first_connection_and_lines_after_a_flush() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("m");
        let mut w = DumpWriter::create_durable(&dir, DumpOptions::bottles(), Durability::PowerLoss)
            .unwrap();
        let info = || fs::read_to_string(dir.join("info.log")).unwrap();
        assert_eq!(info(), "Type: Bottle;\nStamp: tx+rx;\n");
        w.connection(1.0, "/cam", true).unwrap();
        assert_eq!(
            info(),
            "Type: Bottle;\nStamp: tx+rx;\n[1.000000] /cam [connected]\n"
        );
        // The first message decides the type; the events stay.
        w.retype(DumpType::Image).unwrap();
        assert_eq!(
            info(),
            "Type: Image;\nStamp: tx+rx;\n[1.000000] /cam [connected]\n"
        );
        let img = Image::from_packed(PixelCode::RGB, 2, 1, &[1, 2, 3, 4, 5, 6]).unwrap();
        w.write_image(Some(Stamp::new(0, 2.0)), 2.5, &img).unwrap();
        assert!(w.has_unflushed());
        assert_eq!(fs::read_to_string(dir.join("data.log")).unwrap(), "");
        w.flush().unwrap();
        assert!(!w.has_unflushed());
        assert_eq!(
            fs::read_to_string(dir.join("data.log")).unwrap(),
            "0 2.000000 2.500000 00000000.ppm [rgb]\n"
        );
        let err = w.retype(DumpType::Bottle).unwrap_err().to_string();
        assert!(err.contains("holding 1 messages"), "{err}");
        // Nothing else is left in the folder: no temporary files.
        let mut names: Vec<_> = fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        names.sort();
        assert_eq!(names, ["00000000.ppm", "data.log", "info.log"]);
        // Never finished (BufWriter's drop would flush, a crash does not): what was flushed
        // is there.
        std::mem::forget(w);
        assert_eq!(DumpFolder::read(&dir).unwrap().entries.len(), 1);
    }

    #[test]
    fn info_with_video_and_events() {
        let info = parse_info(
            "Type: Image; Video:mkv(huffyuv);\nStamp: rx;\n[1.5] /cam [connected]\n[2.5] /cam [disconnected]\n",
            Path::new("info.log"),
        )
        .unwrap();
        assert_eq!(info.kind, DumpType::Image);
        assert_eq!(info.video.as_deref(), Some("mkv(huffyuv)"));
        assert_eq!(info.source_port(), Some("/cam"));
        assert_eq!(info.events.len(), 2);
        assert!(!info.events[1].connected);
    }

    #[test]
    fn directory_names_follow_the_dumper() {
        // Real yarpdatadumper 3.5 run twice with --name /careful/mo:i makes careful/mo_i and
        // careful/mo_i_00001 (checked by hand on loopback).
        let tmp = tempfile::tempdir().unwrap();
        let d = dump_dir(tmp.path(), "/careful/mocap:i", false);
        assert_eq!(d, tmp.path().join("careful/mocap_i"));
        fs::create_dir_all(&d).unwrap();
        assert_eq!(
            dump_dir(tmp.path(), "/careful/mocap:i", false),
            tmp.path().join("careful/mocap_i_00001")
        );
        assert_eq!(dump_dir(tmp.path(), "/careful/mocap:i", true), d);
    }

    #[test]
    fn stamp_rules_when_writing() {
        let tmp = tempfile::tempdir().unwrap();
        let b = Bottle::parse_text("1 2");
        let cases = [
            (false, false, "7 1.000000 1 2\n-1 9.000000 1 2\n", "rx"),
            (
                true,
                false,
                "7 1.000000 1 2\n-1 0.000000 9.000000 1 2\n",
                "tx",
            ),
            (false, true, "7 9.000000 1 2\n-1 9.000000 1 2\n", "rx"),
            (
                true,
                true,
                "7 1.000000 9.000000 1 2\n-1 0.000000 9.000000 1 2\n",
                "tx+rx",
            ),
        ];
        for (i, (tx, rx, want, mode)) in cases.into_iter().enumerate() {
            let opts = DumpOptions {
                kind: DumpType::Bottle,
                tx_time: tx,
                rx_time: rx,
                overwrite: false,
            };
            let mut w = DumpWriter::create(tmp.path(), &format!("d{i}"), opts).unwrap();
            w.write_bottle(Some(Stamp::new(7, 1.0)), 9.0, &b).unwrap();
            w.write_bottle(None, 9.0, &b).unwrap();
            let dir = w.finish().unwrap();
            assert_eq!(fs::read_to_string(dir.join("data.log")).unwrap(), want);
            let folder = DumpFolder::read(&dir).unwrap();
            assert_eq!(folder.info.stamp_mode.info_name(), mode);
            assert_eq!(folder.entries.len(), 2);
        }
    }

    #[test]
    fn png_and_jpg_through_opencv() {
        let tmp = tempfile::tempdir().unwrap();
        let packed: Vec<u8> = (0..8 * 4 * 3).map(|i| (i * 3) as u8).collect();
        let img = Image::from_packed(PixelCode::RGB, 8, 4, &packed).unwrap();
        let opts = DumpOptions {
            kind: DumpType::ImagePng,
            ..DumpOptions::images()
        };
        let mut w = DumpWriter::create(tmp.path(), "png", opts).unwrap();
        w.write_image(Some(Stamp::new(0, 1.0)), 1.5, &img).unwrap();
        let dir = w.finish().unwrap();
        let folder = DumpFolder::read(&dir).unwrap();
        assert_eq!(folder.info.kind, DumpType::ImagePng);
        let back = folder.load_image(&folder.entries[0]).unwrap();
        assert_eq!(back.to_rgb8().unwrap(), packed, "png is lossless");
        let opts = DumpOptions {
            kind: DumpType::ImageJpg,
            ..DumpOptions::images()
        };
        let mut w = DumpWriter::create(tmp.path(), "jpg", opts).unwrap();
        w.write_image(None, 1.5, &img).unwrap();
        let dir = w.finish().unwrap();
        let folder = DumpFolder::read(&dir).unwrap();
        let back = folder.load_image(&folder.entries[0]).unwrap();
        assert_eq!((back.width, back.height), (8, 4));
        let err = load_image_file(&dir.join("missing.png"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("missing.png"), "{err}");
    }
}
