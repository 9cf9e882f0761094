//! Binary Bottles (`Bottle::decode`): never panics, never costs more than its limits, what
//! decodes re-encodes to bytes that decode to the same Bottle, and the incremental extent
//! scanner (`BottleExtent`, fed the bytes in two pieces) finds the same end as the decoder and
//! never asks for bytes past it.
#![no_main]
use libfuzzer_sys::fuzz_target;
use yarp_proto::bottle::{Bottle, BottleExtent, BottleLimits};

fuzz_target!(|data: &[u8]| {
    let limits = BottleLimits {
        max_values: 1 << 16,
        max_bytes: 4 << 20,
        ..BottleLimits::default()
    };
    if let Ok((b, used)) = Bottle::decode_prefix_with(data, &limits) {
        assert!(used <= data.len());
        let cut = data[0] as usize % (used + 1);
        let mut extent = BottleExtent::default();
        let first = extent
            .scan(&data[..cut])
            .expect("a valid Bottle's prefix scans");
        assert!(
            first.is_none() || cut == used,
            "extent {first:?} before the end {used}"
        );
        // What it says it lacks never reaches past the Bottle (a reader asks for that much).
        if first.is_none() {
            assert!(
                cut + extent.need() <= used,
                "need {} at {cut} past the end {used}",
                extent.need()
            );
        }
        assert_eq!(extent.scan(data), Ok(Some(used)));
        let bytes = b.to_bytes();
        assert_eq!(bytes.len(), b.encoded_len());
        let again = Bottle::decode(&bytes).expect("our own encoding decodes");
        assert_eq!(again.to_bytes(), bytes, "decode(encode(b)) == b");
        // The text form never panics either.
        let _ = b.to_text();
    }
});
