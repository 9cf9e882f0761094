//! Sans-IO alignment of input streams by YARP envelope time: items from several streams, each on
//! its own connection, go in as they arrive and come out in envelope-time order.
//!
//! The service reads key presses, MoCap frames (100 Hz) and camera images (22 Hz) on separate
//! TCP connections. A key press starts a trial, so it must reach the pipeline before the frames
//! stamped after it, even when its own connection delivered it later. An [`Aligner`] holds each
//! item until that order is safe, or until waiting longer would cost more than it is worth.
//! It imports nothing of ours and is generic over the item; time is given by the caller (the
//! arrival clock), so it is deterministic and testable without sockets or sleeps.
//!
//! # Times
//! - An item's **time** is its envelope Stamp plus its stream's [`StreamConfig::clock_offset_s`]
//!   (which maps the sender's clock onto the local one). An item without a valid envelope (none,
//!   or not finite, also after the offset) is timed by its arrival instead
//!   ([`Timing::Arrival`], counted in [`StreamCounts::arrival_timed`]): that is the best
//!   estimate left, and it keeps the item instead of losing it. Arrival and envelope times are
//!   compared, so the arrival clock must be on the envelopes' time base (YARP stamps are the
//!   sender's system clock; the service's arrival clock is the system clock too).
//! - The **arrival clock** is the `arrival` given to [`Aligner::push`] and the `now` given to
//!   [`Aligner::poll`]. It is taken as non-decreasing: a value earlier than one already seen
//!   counts as the newest seen (a clock step back must not release or hold anything by
//!   surprise), and a non-finite one as the newest seen (0 before any).
//! - **Order** is by (time, stream index in [`AlignerConfig::streams`], arrival). List the key
//!   stream first so that a press stamped equal to a frame goes before it; arrival breaks the
//!   remaining ties (same stream, same time: only arrival-timed items, as envelope-timed ones
//!   would be duplicates).
//!
//! # When an item is released
//! An item is released, in order, by the first [`Aligner::poll`] at which either holds:
//! - **every counted stream has moved past it**: each stream's *watermark* (the newest time it
//!   has delivered) is at or after the item's time (strictly after, for a stream listed before
//!   the item's own, because of the tie rule). This assumes each connection delivers its own
//!   stream in time order, as a TCP connection from one sender does; an item that breaks that
//!   is counted in [`StreamCounts::out_of_order`] and still placed by its time if it can be;
//! - **it has waited [`AlignerConfig::lateness_s`]** on the arrival clock since it arrived.
//!   Every item before it in order and already held is released first.
//!
//! Whatever releases an item, everything held before it in the order goes out before it, so
//! the on-time sequence is non-decreasing in (time, stream) by construction.
//!
//! Which streams are counted: a [`StreamKind::Continuous`] stream while it is
//! [`Presence::Waiting`] or [`Presence::Present`], and a [`StreamKind::Sporadic`] stream always.
//! A sporadic stream (key presses, a few a minute) has a watermark that says nothing about the
//! next item (a press can come at any moment), so the other streams' items wait for it the full
//! lateness bound: that bound *is* how much slower the key connection may be than the frame
//! connection for a press still to be applied before the frames stamped after it. The bound is
//! therefore the latency price of ordering key presses; a consumer that takes no key stream
//! pays only for the streams it takes.
//!
//! # Late items
//! An item whose place in the order is before an item already released is *late* (counted in
//! [`StreamCounts::late`], logged once per stream). It never enters the on-time sequence. Per
//! stream, [`StreamConfig::on_late`] says what happens to it:
//! - [`LatePolicy::Deliver`] (the default for sporadic streams): handed out at once by the push,
//!   with [`Aligned::late`] set and its true time, ahead of everything still held. A key press
//!   is never redundant: lost, it loses a whole trial, so the consumer gets it and decides.
//! - [`LatePolicy::Drop`] (the default for continuous streams): dropped and counted in
//!   [`StreamCounts::late_dropped`]. A late frame is a sample its consumers have already run
//!   their filters past; the next frames carry the same information.
//!
//! # Duplicates and out-of-order items
//! An envelope-timed item with the same time as one its stream delivered before (the newest,
//! one still held, or one of the last [`DUPLICATE_MEMORY`] envelope times of the stream) is a
//! duplicate (the same message on a second connection, a re-sent frame): dropped, counted in
//! [`StreamCounts::duplicates`], logged once per stream. An older re-sent item beyond that memory
//! is counted as out of order (and as late if it is behind the release). Arrival-timed items are
//! never duplicates: several may share an arrival instant.
//!
//! # Absent streams
//! A continuous stream that has delivered nothing for [`AlignerConfig::silence_timeout_s`] on
//! the arrival clock is declared [`Presence::Absent`] (counted, logged): the others stop waiting
//! for it and flow at once. It is present again with its next item ([`StreamCounts::returns`]);
//! whatever of its backlog is behind the release then is late. A stream never heard from is
//! [`Presence::Waiting`] and counted as present for one silence timeout after the aligner's
//! first time (its first push or poll), then absent: the service starts before its sources
//! connect, and must not stall the others forever for one that never comes. A sporadic stream is
//! never declared absent: silence is its normal state.
//!
//! # Memory
//! Each stream holds at most [`AlignerConfig::max_buffered`] items. A push onto a full stream
//! releases, in order and into `out`, everything up to the oldest item of that stream (new item
//! included), so one slot is free again: those items go out earlier than the rules would have
//! let them (counted in [`StreamCounts::forced`], logged once per stream) but still in order.
//! Nothing is lost and nothing panics; memory is bounded by configuration, not by the input rate
//! or by how rarely the caller polls. The other state is bounded the same way (the duplicate
//! memory is a fixed ring; the deadline queue is compacted at twice the total capacity).
//!
//! # Runs
//! The aligner takes time as going forward within a stream. When the envelopes go back by
//! seconds (a recording replayed again, a source's clock stepped back), [`runs::RunWatch`],
//! in front of the aligners, says whether a new run began (the consumers start over) or one
//! stream's clock changed (it is re-timed), before the aligner ever sees those items.
//!
//! # Clocks
//! The envelopes are the senders' clocks. [`clock::ClockWatch`] estimates each stream's offset
//! from this host's clock (smallest delay over a sliding window), classifies it, and gives the
//! time to align an item by when the service corrects clocks (`--align-clock auto`).
//!
//! # Driving it
//! On each message: [`Aligner::push`] then [`Aligner::poll`] with the same time; on a timer at
//! [`Aligner::next_deadline`]: [`Aligner::poll`]; at end of input: [`Aligner::flush`]. Both
//! `push` and `poll` may add items to `out`; the caller drains it.

mod aligner;
pub mod clock;
pub mod runs;

#[cfg(test)]
mod tests;

pub use aligner::Aligner;

/// Envelope times remembered per stream for duplicate detection beyond the newest and the held
/// ones (a fixed ring: bounded memory).
pub const DUPLICATE_MEMORY: usize = 64;

/// Which stream of an aligner an item comes from: an index into [`AlignerConfig::streams`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct StreamId(pub usize);

/// How a stream delivers, which decides whether its silence means anything.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StreamKind {
    /// Sends at a steady rate (MoCap frames, camera images): silence for the silence timeout
    /// means the source is gone, and the other streams stop waiting for it.
    Continuous,
    /// Sends events at any moment (key presses): silence is normal, it is never declared
    /// absent, and the other streams' items always wait the lateness bound for it.
    Sporadic,
}

/// What to do with an item of a stream that arrives behind items already released.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LatePolicy {
    /// Hand it out at once, flagged [`Aligned::late`].
    Deliver,
    /// Drop it (counted in [`StreamCounts::late_dropped`]).
    Drop,
}

/// One stream an aligner waits for.
#[derive(Debug, Clone, PartialEq)]
pub struct StreamConfig {
    /// Name for logs and status (e.g. the input port's name); unique within an aligner.
    pub name: String,
    /// Added to every envelope time of this stream: maps the sender's clock onto the local one.
    pub clock_offset_s: f64,
    /// Whether the stream's silence means it is gone.
    pub kind: StreamKind,
    /// What happens to its late items.
    pub on_late: LatePolicy,
}

impl StreamConfig {
    /// A steady-rate stream (frames): no clock offset, late items dropped.
    pub fn continuous(name: impl Into<String>) -> StreamConfig {
        StreamConfig {
            name: name.into(),
            clock_offset_s: 0.0,
            kind: StreamKind::Continuous,
            on_late: LatePolicy::Drop,
        }
    }

    /// An event stream (key presses): no clock offset, late items delivered flagged.
    pub fn sporadic(name: impl Into<String>) -> StreamConfig {
        StreamConfig {
            name: name.into(),
            clock_offset_s: 0.0,
            kind: StreamKind::Sporadic,
            on_late: LatePolicy::Deliver,
        }
    }

    /// The same stream with this clock offset (seconds added to its envelopes).
    pub fn with_clock_offset(mut self, clock_offset_s: f64) -> StreamConfig {
        self.clock_offset_s = clock_offset_s;
        self
    }

    /// The same stream with this late policy.
    pub fn with_late_policy(mut self, on_late: LatePolicy) -> StreamConfig {
        self.on_late = on_late;
        self
    }
}

/// Configuration of one aligner: the streams one consumer waits for and the bounds.
#[derive(Debug, Clone, PartialEq)]
pub struct AlignerConfig {
    /// The streams this consumer waits for, in tie-break order (key presses first).
    pub streams: Vec<StreamConfig>,
    /// Longest an item waits for the other streams, seconds on the arrival clock (≥ 0; may be
    /// infinite: then only watermarks, absence, a full buffer or `flush` release).
    pub lateness_s: f64,
    /// A continuous stream silent this long (arrival clock, seconds, > 0; may be infinite:
    /// never) is declared absent.
    pub silence_timeout_s: f64,
    /// Most items held per stream (≥ 1).
    pub max_buffered: usize,
}

/// Why an aligner cannot be built from a configuration.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AlignError {
    /// The configuration lists no stream.
    #[error("an aligner needs at least one stream")]
    NoStreams,
    /// A stream has an empty name.
    #[error("stream {index} has an empty name")]
    EmptyName {
        /// Its index in the configuration.
        index: usize,
    },
    /// Two streams share a name.
    #[error("stream name {0:?} is listed twice")]
    DuplicateName(String),
    /// A stream's clock offset is not finite.
    #[error("stream {name:?}: clock offset {offset} s is not finite")]
    BadClockOffset {
        /// The stream's name.
        name: String,
        /// The offset given.
        offset: f64,
    },
    /// The lateness bound is negative or NaN.
    #[error("lateness {0} s is not a non-negative number")]
    BadLateness(f64),
    /// The silence timeout is not positive, or NaN.
    #[error("silence timeout {0} s is not a positive number")]
    BadSilenceTimeout(f64),
    /// `max_buffered` is zero.
    #[error("max_buffered must be at least 1")]
    ZeroBuffer,
}

/// What [`Aligner::push`] did with an item.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Admission {
    /// Held until its release (possibly already released into `out` because a buffer was full).
    Held,
    /// Behind items already released: handed out at once into `out`, flagged late.
    Late,
    /// Behind items already released, and its stream drops late items: dropped.
    LateDropped,
    /// Same stream and same envelope time as an item already seen: dropped.
    Duplicate,
}

/// How an item's time was obtained.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Timing {
    /// Envelope Stamp plus the stream's clock offset.
    Envelope,
    /// Arrival on the local clock (the message had no valid envelope).
    Arrival,
}

/// Whether an aligner is waiting for a stream.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Presence {
    /// Never heard from (counted as present until one silence timeout after the start).
    Waiting,
    /// Delivering: the other streams wait for it.
    Present,
    /// Silent since `since` (arrival clock, seconds): the other streams do not wait for it.
    Absent {
        /// When it was declared absent: its last arrival (or the start) plus the silence
        /// timeout.
        since: f64,
    },
}

/// One released item.
#[derive(Debug, Clone, PartialEq)]
pub struct Aligned<T> {
    /// The stream it came from.
    pub stream: StreamId,
    /// Its time: envelope plus clock offset, or arrival (see `timing`).
    pub time: f64,
    /// How `time` was obtained.
    pub timing: Timing,
    /// When it arrived (arrival clock, seconds): for latency measurements.
    pub arrival: f64,
    /// It arrived behind items already released: it is out of order with them.
    pub late: bool,
    /// The item.
    pub item: T,
}

/// What happened to one stream's items so far.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct StreamCounts {
    /// Items pushed.
    pub received: u64,
    /// Items released on time, in order (by the rules, a full buffer or `flush`).
    pub released: u64,
    /// Of `released`, those released early because a stream's buffer was full.
    pub forced: u64,
    /// Items that arrived behind items already released (delivered flagged, or dropped).
    pub late: u64,
    /// Of `late`, those dropped by [`LatePolicy::Drop`].
    pub late_dropped: u64,
    /// Items dropped as duplicates (same stream, same envelope time).
    pub duplicates: u64,
    /// Items older than the newest time their stream had delivered (duplicates excluded).
    pub out_of_order: u64,
    /// Items without a valid envelope, timed by arrival.
    pub arrival_timed: u64,
    /// Times the stream was declared absent.
    pub absences: u64,
    /// Times it became present again after being absent.
    pub returns: u64,
    /// Most items of this stream held at once.
    pub peak_held: usize,
}
