//! `yarp.conf` files (`conf::parse_conf`): never panics; what parses formats to a file that
//! parses to the same address.
#![no_main]
use libfuzzer_sys::fuzz_target;
use std::path::Path;
use yarp_proto::conf::{format_conf, parse_conf};

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let path = Path::new("fuzz/yarp.conf");
    if let Ok(addr) = parse_conf(text, path) {
        let again = parse_conf(&format_conf(&addr), path).expect("our conf file parses");
        assert_eq!(again, addr);
    }
});
