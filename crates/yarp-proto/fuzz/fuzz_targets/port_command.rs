//! Port commands, binary and text: never panic; a decoded command re-encodes to one that
//! decodes to itself.
#![no_main]
use libfuzzer_sys::fuzz_target;
use yarp_proto::command::PortCommand;

fuzz_target!(|data: &[u8]| {
    if let Ok((c, used)) = PortCommand::decode_binary(data) {
        assert!(used <= data.len());
        let bytes = c.to_binary();
        let (again, n) = PortCommand::decode_binary(&bytes).expect("our own encoding decodes");
        assert_eq!((again, n), (c, bytes.len()));
    }
    if let Ok(line) = std::str::from_utf8(data) {
        // CR, LF and NUL never reach a command on a text line (the line rules drop them).
        if !line.contains(['\r', '\n', '\0']) {
            if let Ok(c) = PortCommand::from_text_line(line) {
                let text = c.to_text_line();
                let text = text.trim_end_matches(['\r', '\n']);
                assert_eq!(PortCommand::from_text_line(text).ok(), Some(c));
            }
        }
    }
});
