//! What coverage-guided fuzzing (`fuzz/` here, run by the repository's `scripts/fuzz.sh`) found,
//! kept as regression tests. None of the findings so far was a crash of the library: each was a
//! case where a target's round trip does not hold because the wire format (YARP's own rule)
//! makes two inputs mean the same thing. The tests pin those rules, so a change that breaks them
//! is noticed here, and the fuzz targets check their round trips only where the format allows
//! one.

use yarp_proto::bottle::{Bottle, Value, Vocab};
use yarp_proto::carrier::{decode_index, encode_index, FrameError, Limits, Progress};
use yarp_proto::command::PortCommand;

/// bottle_text, input `[\0\0\0l\0\0\0\0\0t] …`: a vocab's NUL bytes are packed into its code,
/// and printing skips them (YARP's `Vocab32::decode`), so the printed `[l]` reads back as
/// another vocab. Not a parser bug: the text form cannot say a NUL inside a vocab.
#[test]
fn a_vocab_with_nul_bytes_prints_without_them() {
    let b = Bottle::parse_text("[\0\0\0l]");
    assert_eq!(b.0, vec![Value::Vocab(Vocab(0x6c00_0000))]);
    assert_eq!(b.to_text(), "[l]");
    assert_eq!(
        Bottle::parse_text("[l]").0,
        vec![Value::Vocab(Vocab::new("l"))]
    );
    assert_ne!(Bottle::parse_text(&b.to_text()), b);
}

/// carrier_frames: the 8 bytes after the block counts of a tcp index are ignored, and the
/// reply-slot lengths count into the payload (YARP sums every length), so an index with all
/// blocks empty but a reply slot of 65535 announces 65535 payload bytes, while the same blocks
/// re-encoded (one reply slot of 0, as YARP writes) are an empty message.
#[test]
fn index_reply_slots_count_into_the_payload() {
    let found: [u8; 34] = [
        89, 65, 10, 0, 0, 0, 82, 80, 2, 1, 0, 0, 3, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 255,
        255, 0, 0, 0, 82, 80, 2,
    ];
    let limits = Limits {
        max_message: 1 << 16,
        ..Limits::default()
    };
    let (index, used) = decode_index(&found, limits).unwrap().done().unwrap();
    assert_eq!(used, 30);
    assert_eq!(index.blocks, [0, 0]);
    assert_eq!(index.reply_slots, [65535]);
    assert_eq!(index.total(), 65535);
    let mut again = Vec::new();
    encode_index(&index.blocks, &mut again);
    assert_eq!(decode_index(&again, limits), Err(FrameError::EmptyMessage));
    // Different filler bytes, same index.
    let mut other = found;
    other[10..18].copy_from_slice(&[0xAB; 8]);
    assert!(matches!(decode_index(&other, limits), Ok(Progress::Done(i, 30)) if i == index));
}

/// port_command, input `~~\0\0\r`: a command string may hold CR and NUL when it comes from the
/// binary form or a caller, but a text line never carries them (the line rules drop both), so
/// the text round trip holds only for commands without them.
#[test]
fn text_commands_round_trip_without_cr_or_nul() {
    let c = PortCommand::from_text_line("~~\0\0\r").unwrap();
    assert_eq!(c, PortCommand::RemoveInput("~\0\0\r".into()));
    let c = PortCommand::from_text_line("~/reader").unwrap();
    let line = c.to_text_line();
    assert_eq!(
        PortCommand::from_text_line(line.trim_end_matches(['\r', '\n'])).unwrap(),
        c
    );
}
