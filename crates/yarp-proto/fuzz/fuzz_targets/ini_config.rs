//! `.ini` configuration files (`yarp::ini::Ini::parse`, what `careful serve --from` reads):
//! never panics; what parses writes back to text that parses to the same effective entries.
#![no_main]
use libfuzzer_sys::fuzz_target;
use yarp_proto::ini::Ini;

fn effective(ini: &Ini) -> Vec<(Option<String>, String, Vec<String>)> {
    let mut v: Vec<_> = ini
        .effective()
        .iter()
        .map(|e| (e.group.clone(), e.key.clone(), e.values.clone()))
        .collect();
    v.sort();
    v
}

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(ini) = Ini::parse(text) {
        let written = ini.to_text();
        let again = Ini::parse(&written).expect("the text we write parses");
        assert_eq!(effective(&again), effective(&ini), "{written:?}");
    }
});
