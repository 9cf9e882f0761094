//! `Bottle::parse_text` against the test oracle (`tests/it/oracle/`: YARP's tokenizer transcribed,
//! each token's value by a rule written as a specification, checked itself against real YARP in
//! `tests/it/text_vectors.rs`) on random text full of the tokenizer's special characters.

use crate::oracle;

use proptest::prelude::*;
use yarp_proto::bottle::{Bottle, Value};
use yarp_proto::floattext::push_shortest;

proptest! {
    #![proptest_config(ProptestConfig::with_cases(4000))]
    /// The same values, bit for bit, on text full of the tokenizer's special characters.
    #[test]
    fn same_values_as_the_oracle(s in "[0-9a-fxXeEinul.+\\- \"(){}\\[\\],\t\n\\\\é]{0,40}") {
        prop_assert_eq!(Bottle::parse_text(&s).to_bytes(), oracle::parse_text(&s).to_bytes(), "{:?}", s);
    }

    /// The same values on lines of number-like words, hex and the special words.
    #[test]
    fn same_values_for_number_and_word_soup(words in proptest::collection::vec("[-+]?(0x[0-9a-f]{1,10}|[0-9]{0,22}(\\.[0-9]{0,22})?([eE][-+]?[0-9]{1,3})?|inf|nan|null|true|false|[a-z]{1,5}|\\[[a-z]{0,5}\\])", 0..12)) {
        let s = words.join(" ");
        prop_assert_eq!(Bottle::parse_text(&s).to_bytes(), oracle::parse_text(&s).to_bytes(), "{:?}", s);
    }

    /// The shortest spelling of any float reads back, through the parser and the oracle alike,
    /// as a float with the same bits (a NaN as a NaN).
    #[test]
    fn shortest_floats_read_back_bit_exactly(bits in any::<u64>()) {
        let x = f64::from_bits(bits);
        let mut s = String::new();
        push_shortest(&mut s, x);
        for (who, b) in [("parse_text", Bottle::parse_text(&s)), ("oracle", oracle::parse_text(&s))] {
            prop_assert_eq!(b.len(), 1, "{}", who);
            match b.get(0) {
                Some(Value::Float64(y)) if x.is_nan() => prop_assert!(y.is_nan(), "{}", who),
                Some(Value::Float64(y)) => prop_assert_eq!(y.to_bits(), bits, "{}: {}", who, s),
                other => prop_assert!(false, "{}: {:?} read as {:?}", who, s, other),
            }
        }
    }
}
