//! The [`Aligner`] state machine (rules in the module docs of [`crate::align`]).

use super::{
    Admission, AlignError, Aligned, AlignerConfig, LatePolicy, Presence, StreamConfig,
    StreamCounts, StreamId, StreamKind, Timing, DUPLICATE_MEMORY,
};
use std::cmp::Ordering;
use std::collections::{HashSet, VecDeque};

/// Place of an item in the release order: (time, stream index, arrival sequence).
#[derive(Debug, Clone, Copy)]
struct Key {
    time: f64,
    stream: usize,
    seq: u64,
}

impl Key {
    /// After every item: the limit that releases everything.
    const MAX: Key = Key {
        time: f64::INFINITY,
        stream: usize::MAX,
        seq: u64::MAX,
    };
}

impl Ord for Key {
    fn cmp(&self, other: &Key) -> Ordering {
        self.time
            .total_cmp(&other.time)
            .then(self.stream.cmp(&other.stream))
            .then(self.seq.cmp(&other.seq))
    }
}

impl PartialOrd for Key {
    fn partial_cmp(&self, other: &Key) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

impl PartialEq for Key {
    fn eq(&self, other: &Key) -> bool {
        self.cmp(other) == Ordering::Equal
    }
}

impl Eq for Key {}

/// An item waiting for its release.
#[derive(Debug)]
struct Held<T> {
    key: Key,
    timing: Timing,
    arrival: f64,
    item: T,
}

/// When a held item is due by the lateness bound (queued in arrival order, so in deadline
/// order; entries of items released otherwise are stale and skipped).
#[derive(Debug, Clone, Copy)]
pub(super) struct Deadline {
    due: f64,
    key: Key,
}

/// Anomalies logged once per stream (bit flags).
mod logged {
    pub const LATE: u8 = 1;
    pub const DUPLICATE: u8 = 2;
    pub const OUT_OF_ORDER: u8 = 4;
    pub const ARRIVAL_TIMED: u8 = 8;
    pub const FORCED: u8 = 16;
}

/// Per-stream state.
#[derive(Debug)]
struct Stream<T> {
    config: StreamConfig,
    /// Held items, sorted by key.
    buffer: VecDeque<Held<T>>,
    /// Newest time delivered (envelope- or arrival-timed).
    watermark: Option<f64>,
    /// Newest envelope time delivered (duplicate fast path).
    newest_envelope: Option<f64>,
    /// Last envelope times delivered, oldest first (at most `DUPLICATE_MEMORY`).
    recent: VecDeque<f64>,
    last_arrival: f64,
    presence: Presence,
    counts: StreamCounts,
    logged: u8,
}

impl<T> Stream<T> {
    fn new(config: StreamConfig) -> Stream<T> {
        Stream {
            config,
            buffer: VecDeque::new(),
            watermark: None,
            newest_envelope: None,
            recent: VecDeque::with_capacity(DUPLICATE_MEMORY),
            last_arrival: f64::NEG_INFINITY,
            presence: Presence::Waiting,
            counts: StreamCounts::default(),
            logged: 0,
        }
    }

    /// Whether an envelope time was already delivered on this stream (as far as remembered).
    fn is_duplicate(&self, time: f64) -> bool {
        match self.newest_envelope {
            None => false,
            Some(newest) if time > newest => false,
            Some(newest) if time == newest => true,
            Some(_) => {
                let first = self.buffer.partition_point(|h| h.key.time < time);
                self.recent.contains(&time)
                    || self
                        .buffer
                        .range(first..)
                        .take_while(|h| h.key.time == time)
                        .any(|h| h.timing == Timing::Envelope)
            }
        }
    }

    /// Remembers an admitted envelope time for duplicate detection.
    fn remember(&mut self, time: f64) {
        if self.recent.len() == DUPLICATE_MEMORY {
            self.recent.pop_front();
        }
        self.recent.push_back(time);
        self.newest_envelope = Some(self.newest_envelope.map_or(time, |n| n.max(time)));
    }

    /// Inserts a held item at its place (at the back for an in-order stream).
    fn insert(&mut self, held: Held<T>) {
        if self.buffer.back().is_none_or(|b| b.key <= held.key) {
            self.buffer.push_back(held);
        } else {
            let at = self.buffer.partition_point(|h| h.key <= held.key);
            self.buffer.insert(at, held);
        }
        self.counts.peak_held = self.counts.peak_held.max(self.buffer.len());
    }

    /// Whether the other streams wait for this one.
    fn counted(&self) -> bool {
        match self.config.kind {
            StreamKind::Sporadic => true,
            StreamKind::Continuous => !matches!(self.presence, Presence::Absent { .. }),
        }
    }

    /// Logs an anomaly the first time it happens on this stream.
    fn log_once(&mut self, flag: u8, time: f64) {
        if self.logged & flag != 0 {
            return;
        }
        self.logged |= flag;
        let name = &self.config.name;
        let what = anomaly(flag);
        tracing::warn!(
            stream = %name,
            time,
            "align: {what} on stream {name}; further ones are counted, not logged"
        );
    }
}

/// What happened, what became of the item, and what the user can do about it.
fn anomaly(flag: u8) -> &'static str {
    match flag {
        logged::LATE => {
            "late item (behind items already released), handed on flagged late or dropped as \
             the stream is set up; if this is frequent, raise --align-lateness-ms"
        }
        logged::DUPLICATE => {
            "duplicate item (same envelope time) dropped, nothing else lost; if the sender \
             means them as distinct, it must give each its own Stamp"
        }
        logged::OUT_OF_ORDER => {
            "item older than the stream's newest (the sender's envelopes went back), placed by \
             its time; check the sender's clock and Stamp if it keeps happening"
        }
        logged::ARRIVAL_TIMED => {
            "item without a valid envelope, timed by its arrival (less exact); give the \
             sender's port a Stamp (setEnvelope) for exact alignment"
        }
        _ => {
            "buffer full: items released before their time, so order across streams may \
             break; raise --align-max-buffered, or check that every stream still sends"
        }
    }
}

/// Releases items of several streams in envelope-time order (see [`crate::align`]).
#[derive(Debug)]
pub struct Aligner<T> {
    streams: Vec<Stream<T>>,
    lateness_s: f64,
    silence_timeout_s: f64,
    max_buffered: usize,
    /// Newest arrival-clock time seen (the clock never goes back).
    clock: f64,
    /// First arrival-clock time seen: waiting streams count from it.
    start: Option<f64>,
    /// Last item released on time: items before it are late.
    released: Option<Key>,
    /// Lateness deadlines of held items, in arrival order.
    pub(super) deadlines: VecDeque<Deadline>,
    /// Arrival sequence number of the next item.
    next_seq: u64,
}

impl<T> Aligner<T> {
    /// An aligner for the configured streams, or why the configuration is unusable.
    pub fn new(config: AlignerConfig) -> Result<Aligner<T>, AlignError> {
        if config.streams.is_empty() {
            return Err(AlignError::NoStreams);
        }
        let mut names = HashSet::new();
        for (index, s) in config.streams.iter().enumerate() {
            if s.name.is_empty() {
                return Err(AlignError::EmptyName { index });
            }
            if !names.insert(s.name.as_str()) {
                return Err(AlignError::DuplicateName(s.name.clone()));
            }
            if !s.clock_offset_s.is_finite() {
                return Err(AlignError::BadClockOffset {
                    name: s.name.clone(),
                    offset: s.clock_offset_s,
                });
            }
        }
        if config.lateness_s.is_nan() || config.lateness_s < 0.0 {
            return Err(AlignError::BadLateness(config.lateness_s));
        }
        if config.silence_timeout_s.is_nan() || config.silence_timeout_s <= 0.0 {
            return Err(AlignError::BadSilenceTimeout(config.silence_timeout_s));
        }
        if config.max_buffered == 0 {
            return Err(AlignError::ZeroBuffer);
        }
        Ok(Aligner {
            streams: config.streams.into_iter().map(Stream::new).collect(),
            lateness_s: config.lateness_s,
            silence_timeout_s: config.silence_timeout_s,
            max_buffered: config.max_buffered,
            clock: f64::NEG_INFINITY,
            start: None,
            released: None,
            deadlines: VecDeque::new(),
            next_seq: 0,
        })
    }

    /// Takes one item: `envelope` is the message's Stamp time if it had one, `arrival` the local
    /// clock (s) when it arrived. Items a full buffer or lateness forces out go into `out`.
    ///
    /// # Panics
    /// If `stream` is not an index into the configured streams (a programming error).
    pub fn push(
        &mut self,
        stream: StreamId,
        envelope: Option<f64>,
        arrival: f64,
        item: T,
        out: &mut Vec<Aligned<T>>,
    ) -> Admission {
        let arrival = self.advance_clock(arrival);
        let s = stream.0;
        self.hear(s, arrival);
        self.update_presence();

        let st = &mut self.streams[s];
        st.counts.received += 1;
        let (time, timing) = match envelope.map(|e| e + st.config.clock_offset_s) {
            // `+ 0.0` turns −0 into +0, so equal times compare equal in the total order.
            Some(t) if t.is_finite() => (t + 0.0, Timing::Envelope),
            _ => {
                st.counts.arrival_timed += 1;
                st.log_once(logged::ARRIVAL_TIMED, arrival);
                (arrival + 0.0, Timing::Arrival)
            }
        };
        if timing == Timing::Envelope {
            if st.is_duplicate(time) {
                st.counts.duplicates += 1;
                st.log_once(logged::DUPLICATE, time);
                return Admission::Duplicate;
            }
            st.remember(time);
        }
        if st.watermark.is_some_and(|w| time < w) {
            st.counts.out_of_order += 1;
            st.log_once(logged::OUT_OF_ORDER, time);
        }
        st.watermark = Some(st.watermark.map_or(time, |w| w.max(time)));

        let key = Key {
            time,
            stream: s,
            seq: self.next_seq,
        };
        self.next_seq += 1;
        let held = Held {
            key,
            timing,
            arrival,
            item,
        };
        if self.is_late(key) {
            return self.take_late(held, out);
        }
        if self.streams[s].buffer.len() >= self.max_buffered {
            // Full: free one slot by releasing, in order, up to the oldest of this stream's
            // held items and the new one. If the new one is that oldest it goes out itself.
            let oldest = self.streams[s].buffer.front().map(|h| h.key);
            match oldest {
                Some(front) if front < key => {
                    self.release_up_to(front, true, out);
                }
                _ => {
                    // Every held key is before `key` exactly when it is at most this one
                    // (the new item has the largest sequence number).
                    if let Some(seq) = key.seq.checked_sub(1) {
                        self.release_up_to(Key { seq, ..key }, true, out);
                    }
                    self.emit(held, true, out);
                    self.prune_deadlines();
                    return Admission::Held;
                }
            }
            self.prune_deadlines();
        }
        self.streams[s].insert(held);
        self.deadlines.push_back(Deadline {
            due: arrival + self.lateness_s,
            key,
        });
        self.compact_deadlines();
        Admission::Held
    }

    /// Releases, in order, every item that is safe to release at local time `now`.
    pub fn poll(&mut self, now: f64, out: &mut Vec<Aligned<T>>) {
        let now = self.advance_clock(now);
        self.update_presence();
        let mut limit = self.safe_limit();
        while let Some(d) = self.deadlines.front().copied() {
            if d.due <= now {
                limit = limit.max(Some(d.key));
            } else if !self.is_stale(d.key) {
                break;
            }
            self.deadlines.pop_front();
        }
        if let Some(limit) = limit {
            self.release_up_to(limit, false, out);
        }
    }

    /// End of input: releases everything still held, in order.
    pub fn flush(&mut self, out: &mut Vec<Aligned<T>>) {
        self.release_up_to(Key::MAX, false, out);
        self.deadlines.clear();
    }

    /// What happened to a stream's items so far.
    ///
    /// # Panics
    /// If `stream` is not an index into the configured streams.
    pub fn counts(&self, stream: StreamId) -> &StreamCounts {
        &self.streams[stream.0].counts
    }

    /// Whether the aligner waits for a stream (as of the last push or poll).
    ///
    /// # Panics
    /// If `stream` is not an index into the configured streams.
    pub fn presence(&self, stream: StreamId) -> Presence {
        self.streams[stream.0].presence
    }

    /// Items of a stream held now (at most `max_buffered`).
    ///
    /// # Panics
    /// If `stream` is not an index into the configured streams.
    pub fn held(&self, stream: StreamId) -> usize {
        self.streams[stream.0].buffer.len()
    }

    /// The stream with this name, if configured.
    pub fn stream_id(&self, name: &str) -> Option<StreamId> {
        self.streams
            .iter()
            .position(|s| s.config.name == name)
            .map(StreamId)
    }

    /// The configuration of a stream.
    ///
    /// # Panics
    /// If `stream` is not an index into the configured streams.
    pub fn stream_config(&self, stream: StreamId) -> &StreamConfig {
        &self.streams[stream.0].config
    }

    /// Number of configured streams (ids are `0..len`).
    pub fn stream_count(&self) -> usize {
        self.streams.len()
    }

    /// Earliest local time at which `poll` could release something or declare a stream absent
    /// (for the caller's timer); `None` if nothing is pending. It is the newest time already
    /// seen when something can be released now (poll at once).
    pub fn next_deadline(&self) -> Option<f64> {
        let oldest = self
            .streams
            .iter()
            .filter_map(|s| s.buffer.front().map(|h| h.key))
            .min();
        if let (Some(oldest), Some(safe)) = (oldest, self.safe_limit()) {
            if oldest <= safe {
                return Some(self.clock);
            }
        }
        let due = self
            .deadlines
            .iter()
            .find(|d| !self.is_stale(d.key))
            .map(|d| d.due);
        let silences = self
            .streams
            .iter()
            .filter(|s| s.config.kind == StreamKind::Continuous)
            .filter_map(|s| match s.presence {
                Presence::Present => Some(s.last_arrival + self.silence_timeout_s),
                Presence::Waiting => self.start.map(|t| t + self.silence_timeout_s),
                Presence::Absent { .. } => None,
            });
        due.into_iter()
            .chain(silences)
            .filter(|t| t.is_finite())
            .min_by(f64::total_cmp)
    }

    // --- internals ---------------------------------------------------------------------------

    /// Moves the clock to `t` if it is later, and returns the clock.
    fn advance_clock(&mut self, t: f64) -> f64 {
        if t.is_finite() && t > self.clock {
            self.clock = t;
        }
        if self.clock == f64::NEG_INFINITY {
            self.clock = 0.0;
        }
        self.start.get_or_insert(self.clock);
        self.clock
    }

    /// A stream delivered at `arrival`: it is present.
    fn hear(&mut self, s: usize, arrival: f64) {
        let st = &mut self.streams[s];
        st.last_arrival = arrival;
        match st.presence {
            Presence::Present => {}
            Presence::Waiting => st.presence = Presence::Present,
            Presence::Absent { since } => {
                st.presence = Presence::Present;
                st.counts.returns += 1;
                tracing::info!(
                    stream = %st.config.name,
                    "align: stream {} is back after being absent since {since:.3} s",
                    st.config.name
                );
            }
        }
    }

    /// Declares absent the continuous streams silent for the silence timeout.
    fn update_presence(&mut self) {
        let (clock, timeout) = (self.clock, self.silence_timeout_s);
        let Some(start) = self.start else { return };
        for st in &mut self.streams {
            if st.config.kind != StreamKind::Continuous {
                continue;
            }
            let silent_since = match st.presence {
                Presence::Present => st.last_arrival,
                Presence::Waiting => start,
                Presence::Absent { .. } => continue,
            };
            if clock - silent_since >= timeout {
                let since = silent_since + timeout;
                st.presence = Presence::Absent { since };
                st.counts.absences += 1;
                tracing::info!(
                    stream = %st.config.name,
                    "align: stream {} silent for {timeout} s: absent, the others no longer wait for it",
                    st.config.name
                );
            }
        }
    }

    /// Last key every counted stream has moved past (`None`: some counted stream has delivered
    /// nothing yet; everything when no stream is counted).
    fn safe_limit(&self) -> Option<Key> {
        let mut limit = Key::MAX;
        for (i, st) in self.streams.iter().enumerate() {
            if !st.counted() {
                continue;
            }
            let w = Key {
                time: st.watermark?,
                stream: i,
                seq: u64::MAX,
            };
            limit = limit.min(w);
        }
        Some(limit)
    }

    /// Whether an item with this key belongs before one already released.
    fn is_late(&self, key: Key) -> bool {
        self.released.is_some_and(|r| key < r)
    }

    /// Whether a deadline's item was already released.
    fn is_stale(&self, key: Key) -> bool {
        self.released.is_some_and(|r| key <= r)
    }

    /// Handles an item behind the release: delivered flagged, or dropped, per its stream.
    fn take_late(&mut self, held: Held<T>, out: &mut Vec<Aligned<T>>) -> Admission {
        let st = &mut self.streams[held.key.stream];
        st.counts.late += 1;
        st.log_once(logged::LATE, held.key.time);
        match st.config.on_late {
            LatePolicy::Deliver => {
                out.push(Aligned {
                    stream: StreamId(held.key.stream),
                    time: held.key.time,
                    timing: held.timing,
                    arrival: held.arrival,
                    late: true,
                    item: held.item,
                });
                Admission::Late
            }
            LatePolicy::Drop => {
                st.counts.late_dropped += 1;
                Admission::LateDropped
            }
        }
    }

    /// Releases, in order, every held item with a key up to `limit`.
    fn release_up_to(&mut self, limit: Key, forced: bool, out: &mut Vec<Aligned<T>>) {
        loop {
            let mut best: Option<(usize, Key)> = None;
            for (i, st) in self.streams.iter().enumerate() {
                if let Some(h) = st.buffer.front() {
                    if h.key <= limit && best.is_none_or(|(_, k)| h.key < k) {
                        best = Some((i, h.key));
                    }
                }
            }
            let Some((i, _)) = best else { break };
            let Some(held) = self.streams[i].buffer.pop_front() else {
                break;
            };
            self.emit(held, forced, out);
        }
    }

    /// Hands one item out on time.
    fn emit(&mut self, held: Held<T>, forced: bool, out: &mut Vec<Aligned<T>>) {
        let st = &mut self.streams[held.key.stream];
        st.counts.released += 1;
        if forced {
            st.counts.forced += 1;
            st.log_once(logged::FORCED, held.key.time);
        }
        self.released = Some(held.key);
        out.push(Aligned {
            stream: StreamId(held.key.stream),
            time: held.key.time,
            timing: held.timing,
            arrival: held.arrival,
            late: false,
            item: held.item,
        });
    }

    /// Drops the deadlines of released items at the front of the queue.
    fn prune_deadlines(&mut self) {
        while self.deadlines.front().is_some_and(|d| self.is_stale(d.key)) {
            self.deadlines.pop_front();
        }
    }

    /// Keeps the deadline queue bounded by the held items: once it is twice their bound,
    /// stale entries (of items released by watermarks or a full buffer) are removed.
    fn compact_deadlines(&mut self) {
        let bound = self
            .max_buffered
            .saturating_mul(self.streams.len())
            .saturating_mul(2);
        if self.deadlines.len() > bound {
            let released = self.released;
            self.deadlines
                .retain(|d| released.is_none_or(|r| d.key > r));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::{anomaly, logged};

    #[test]
    fn anomaly_lines_read_as_sentences() {
        let flags = [
            logged::LATE,
            logged::DUPLICATE,
            logged::OUT_OF_ORDER,
            logged::ARRIVAL_TIMED,
            logged::FORCED,
        ];
        for flag in flags {
            let text = anomaly(flag);
            assert!(!text.contains("  "), "a run of spaces in {text:?}");
            assert!(text.contains("; "), "no advice in {text:?}");
        }
    }
}
