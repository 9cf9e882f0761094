//! Stamp envelopes (`Stamp::parse`, YARP's `sscanf("%d %lg")`): never panics, linear in the
//! input; a parsed Stamp prints to an envelope that parses back bit for bit.
#![no_main]
use libfuzzer_sys::fuzz_target;
use yarp_proto::stamp::Stamp;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Some(s) = Stamp::parse(text) {
        if s.time.is_finite() {
            let again = Stamp::parse(&s.to_envelope()).expect("our envelope parses");
            assert_eq!(again.count, s.count);
            assert_eq!(again.time.to_bits(), s.time.to_bits(), "{text:?}");
        }
    }
});
