//! The name server's side of the dialogue: a `NAME_SER` stream (filter, line reader, text
//! Bottles) into the name database, as the embedded server runs it. Never panics; every reply
//! renders in both forms; every listed name can be looked up without panicking.
#![no_main]
use libfuzzer_sys::fuzz_target;
use yarp_proto::bottle::{Bottle, BottleLimits};
use yarp_proto::name_db::NameDb;
use yarp_proto::names::{LineReader, NameSerFilter};

fuzz_target!(|data: &[u8]| {
    let mut db = NameDb::new("/root", "127.0.0.1", 10000);
    let mut filter = NameSerFilter::new();
    let mut kept = Vec::new();
    filter.filter(data, &mut kept);
    let mut lines = LineReader::new(4096, 1 << 16);
    if lines.push(&kept).is_err() {
        return;
    }
    while let Ok(Some(text)) = lines.pop_text_bottle() {
        let Ok(cmd) = Bottle::from_text(&text, &BottleLimits::default()) else {
            continue;
        };
        if let Ok(reply) = db.apply(&cmd, Some("127.0.0.1")) {
            let _ = reply.render(true);
            let _ = reply.render(false);
        }
    }
    for name in db.names() {
        let _ = db.lookup(&name);
    }
});
