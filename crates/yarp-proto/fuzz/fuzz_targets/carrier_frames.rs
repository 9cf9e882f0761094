//! Connection framing: headers, the tcp index and messages, acks, sender names, text lines and
//! the incremental text reader. Never panics; a decoded index re-encodes to one that decodes to
//! the same blocks; the text
//! reader gives the same messages however the bytes are split.
#![no_main]
use libfuzzer_sys::fuzz_target;
use yarp_proto::bottle::BottleLimits;
use yarp_proto::carrier::{
    decode_connection_header, decode_index, decode_line, decode_message, decode_sender_name,
    decode_tcp_ack, decode_text_ack, encode_index, Limits, Progress, TextReader,
};

fn all_messages(mut reader: TextReader, chunks: &[&[u8]]) -> Result<Vec<String>, String> {
    let mut out = Vec::new();
    for chunk in chunks {
        let mut rest: &[u8] = chunk;
        while !rest.is_empty() {
            let (used, m) = reader.feed(rest).map_err(|e| e.to_string())?;
            if let Some(m) = m {
                out.push(format!("{:?}", m));
            }
            rest = &rest[used..];
        }
    }
    Ok(out)
}

fuzz_target!(|data: &[u8]| {
    let limits = Limits {
        max_message: 1 << 16,
        bottle: BottleLimits::default(),
    };
    let _ = decode_connection_header(data);
    let _ = decode_sender_name(data);
    let _ = decode_tcp_ack(data, limits);
    let _ = decode_text_ack(data);
    let _ = decode_line(data, 4096);
    if let Ok(Progress::Done(index, used)) = decode_index(data, limits) {
        assert!(used <= data.len());
        assert!(index.total() <= limits.max_message);
        // The 8 bytes after the counts are ignored on decode, and we always write one reply
        // slot of 0 (as YARP does), so compare what was decoded, for such indexes.
        if index.reply_slots == [0] && index.total() > 0 {
            let mut again = Vec::new();
            encode_index(&index.blocks, &mut again);
            let (round, n) = decode_index(&again, limits).unwrap().done().unwrap();
            assert_eq!((round.blocks, n), (index.blocks, again.len()));
        }
    }
    if let Ok(Progress::Done(range, used)) = decode_message(data, limits) {
        assert!(range.end <= used && used <= data.len());
    }
    // The text reader: whole, and split at a point chosen by the first byte.
    let cut = data
        .first()
        .map(|&b| b as usize % (data.len() + 1))
        .unwrap_or(0);
    let whole = all_messages(TextReader::messages(limits), &[data]);
    let split = all_messages(TextReader::messages(limits), &[&data[..cut], &data[cut..]]);
    assert_eq!(whole, split);
    let _ = all_messages(TextReader::bottle(limits), &[data]);
});
