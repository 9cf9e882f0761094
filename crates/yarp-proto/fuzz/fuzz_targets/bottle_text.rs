//! Text Bottles (`Bottle::from_text`, `Bottle::parse_text`): never panic or overflow the stack;
//! on short input the fast parser equals the test oracle (`tests/it/oracle/`: YARP's tokenizer
//! transcribed, token values by a specification); values whose text form is unambiguous survive
//! print → parse.
#![no_main]
use libfuzzer_sys::fuzz_target;
use yarp_proto::bottle::{Bottle, BottleLimits, Value, Vocab};

#[path = "../../tests/it/oracle/mod.rs"]
mod oracle;

/// Whether every vocab in `b` is plain letters and digits with no NUL between them (a vocab
/// like `[a b]`, `[(x]` or `[\0l]` prints as text that YARP itself reads back differently:
/// found by this target, it is YARP's printing, not a parser bug).
fn plain(b: &Bottle) -> bool {
    b.iter().all(|v| match v {
        Value::Vocab(w) => {
            let s = w.as_string();
            w.0 == 0
                || w.0 == 0x31
                || (!s.is_empty()
                    && s.bytes().all(|c| c.is_ascii_alphanumeric())
                    && Vocab::new(&s) == *w)
        }
        Value::List(l) | Value::Dict(l) => plain(l),
        _ => true,
    })
}

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let limits = BottleLimits {
        max_values: 1 << 16,
        max_bytes: 4 << 20,
        ..BottleLimits::default()
    };
    let parsed = Bottle::from_text(text, &limits);
    let lenient = Bottle::parse_text(text);
    if text.len() <= 512 && text.matches(['(', '{']).count() < 48 {
        let expected = oracle::parse_text(text);
        assert_eq!(
            lenient.to_bytes(),
            expected.to_bytes(),
            "parser != oracle for {text:?}"
        );
    }
    if let Ok(b) = parsed {
        assert_eq!(b.to_bytes(), lenient.to_bytes());
        if plain(&b) {
            let printed = b.to_text();
            let again = Bottle::parse_text(&printed);
            assert_eq!(
                again.to_bytes(),
                b.to_bytes(),
                "print/parse of {text:?} via {printed:?}"
            );
        }
    }
});
