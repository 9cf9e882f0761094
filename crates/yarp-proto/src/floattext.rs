//! Float text, both ways, in one place: YARP's `%.21g` printing (an exact fast path for the
//! common range, falling back to Rust's exact decimal conversion everywhere else; the property
//! tests check one against the other over random doubles), C's `%g`, and the float reading of
//! the text tokenizer and of Stamp envelopes (`strtod`'s longest valid prefix, found in one pass).

/// YARP's float `from_string`: `inf`/`-inf`/`nan`, else the whole token as a C decimal or hex
/// float; anything only partly numeric is 0.0.
pub fn parse_float(s: &str) -> f64 {
    match s {
        "inf" => return f64::INFINITY,
        "-inf" => return f64::NEG_INFINITY,
        "nan" => return f64::NAN,
        _ => {}
    }
    if let Ok(v) = s.parse::<f64>() {
        // Rust also accepts "infinity" and "NaN" spellings; strtod does too, so keep them.
        return v;
    }
    parse_hex_float(s).unwrap_or(0.0)
}

/// C99 hexadecimal float without exponent (`0x1.8`), the only hex form YARP's tokenizer passes on.
fn parse_hex_float(s: &str) -> Option<f64> {
    let (neg, rest) = match s.as_bytes().first() {
        Some(b'-') => (true, &s[1..]),
        Some(b'+') => (false, &s[1..]),
        _ => (false, s),
    };
    let rest = rest
        .strip_prefix("0x")
        .or_else(|| rest.strip_prefix("0X"))?;
    let (int, frac) = rest.split_once('.').unwrap_or((rest, ""));
    if int.is_empty() && frac.is_empty() {
        return None;
    }
    let mut v = 0f64;
    for c in int.chars() {
        v = v * 16.0 + c.to_digit(16)? as f64;
    }
    let mut scale = 1.0 / 16.0;
    for c in frac.chars() {
        v += c.to_digit(16)? as f64 * scale;
        scale /= 16.0;
    }
    Some(if neg { -v } else { v })
}

/// Formats a float as YARP does: C `%.21g`, then `.0` appended when the result would otherwise
/// read back as an integer.
pub fn format_float(x: f64) -> String {
    let mut s = String::with_capacity(24);
    push_float(&mut s, x);
    s
}

/// [`format_float`] by way of Rust's exact decimal conversion: the reference the fast path in
/// `floattext` is checked against, and its fallback outside the range it handles.
pub fn format_float_exact(x: f64) -> String {
    let mut s = format_g(x, 21);
    if !s.contains('.') && !s.contains('e') && s != "inf" && s != "-inf" && s != "nan" {
        // Faithful to YARP: glibc prints "-nan" for a negative NaN, which then gets ".0".
        s.push_str(".0");
    }
    s
}

/// C's `%.{prec}g` (glibc output, including `-nan`).
pub fn format_g(x: f64, prec: usize) -> String {
    if x.is_nan() {
        return if x.is_sign_negative() {
            "-nan".into()
        } else {
            "nan".into()
        };
    }
    if x.is_infinite() {
        return if x < 0.0 { "-inf".into() } else { "inf".into() };
    }
    let p = prec.max(1);
    if x == 0.0 {
        return if x.is_sign_negative() {
            "-0".into()
        } else {
            "0".into()
        };
    }
    // Exact, correctly rounded digits in scientific form decide the exponent, as %g specifies.
    let sci = format!("{:.*e}", p - 1, x);
    let (mant, exp) = sci
        .split_once('e')
        .expect("Rust {:e} always has an exponent");
    let exp: i32 = exp.parse().expect("Rust {:e} exponent is an integer");
    if exp < -4 || exp >= p as i32 {
        let mant = trim_fraction_zeros(mant);
        let sign = if exp < 0 { '-' } else { '+' };
        format!("{mant}e{sign}{:02}", exp.abs())
    } else {
        let decimals = (p as i32 - 1 - exp).max(0) as usize;
        trim_fraction_zeros(&format!("{:.*}", decimals, x)).to_string()
    }
}

fn trim_fraction_zeros(s: &str) -> &str {
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.')
    } else {
        s
    }
}

/// The length of the longest prefix of `s` that C's `strtod` reads as a decimal float
/// (`[+-] (digits [. digits] | . digits) [(e|E) [+-] digits]`, or `inf`/`nan`), 0 if none.
/// One pass over the bytes, so a hostile envelope costs linear time.
pub fn float_prefix_len(s: &str) -> usize {
    let b = s.as_bytes();
    let mut i = usize::from(matches!(b.first(), Some(b'+' | b'-')));
    for word in ["infinity", "inf", "nan"] {
        if b.len() >= i + word.len() && b[i..i + word.len()].eq_ignore_ascii_case(word.as_bytes()) {
            return i + word.len();
        }
    }
    let int_digits = b[i..].iter().take_while(|c| c.is_ascii_digit()).count();
    i += int_digits;
    let mut frac_digits = 0;
    if b.get(i) == Some(&b'.') {
        frac_digits = b[i + 1..].iter().take_while(|c| c.is_ascii_digit()).count();
        if int_digits + frac_digits > 0 {
            i += 1 + frac_digits;
        }
    }
    if int_digits + frac_digits == 0 {
        return 0;
    }
    if matches!(b.get(i), Some(b'e' | b'E')) {
        let mut j = i + 1;
        if matches!(b.get(j), Some(b'+' | b'-')) {
            j += 1;
        }
        let exp_digits = b[j.min(b.len())..]
            .iter()
            .take_while(|c| c.is_ascii_digit())
            .count();
        if exp_digits > 0 {
            i = j + exp_digits;
        }
    }
    i
}

/// How a writer spells floats in text.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum FloatText {
    /// YARP's `%.21g` ([`push_float`]): what `yarpdatadumper` and `yarp read` print, so a
    /// recording of a real port stays byte-faithful.
    #[default]
    Yarp,
    /// The shortest text that reads back as the same double ([`push_shortest`]): 17 significant
    /// digits at most instead of 21, for files this program makes itself.
    Shortest,
}

impl FloatText {
    /// Appends `x` in this spelling.
    pub fn push(self, out: &mut String, x: f64) {
        match self {
            FloatText::Yarp => push_float(out, x),
            FloatText::Shortest => push_shortest(out, x),
        }
    }
}

/// Appends the shortest text of `x` that YARP's text tokenizer reads back as a float with the
/// same bits (every finite double; NaN reads back as a NaN, its sign and payload are not kept).
///
/// Rust's `{:?}` of an `f64` is the shortest round-trip form and always has a `.` or an
/// exponent (`1.0`, `0.1`, `1e-7`, `1.5e300`), which the tokenizer needs to make a float rather
/// than an integer of it; the non-finite values are spelt as YARP spells them (`inf`, `-inf`,
/// `nan`), since `{:?}` would write `NaN`, which YARP reads as a string.
pub fn push_shortest(out: &mut String, x: f64) {
    use std::fmt::Write;
    if x.is_nan() {
        out.push_str("nan");
    } else if x.is_infinite() {
        out.push_str(if x < 0.0 { "-inf" } else { "inf" });
    } else {
        write!(out, "{x:?}").expect("writing to a String cannot fail");
    }
}

/// Significant digits YARP prints.
const PRECISION: usize = 21;

/// Appends YARP's text for the float `x` to `out`.
pub fn push_float(out: &mut String, x: f64) {
    if !fast(out, x) {
        out.push_str(&format_float_exact(x));
    }
}

/// Tries the integer-arithmetic path; returns false (having written nothing) when it does not
/// apply.
fn fast(out: &mut String, x: f64) -> bool {
    if x == 0.0 {
        if x.is_sign_negative() {
            return false;
        }
        out.push_str("0.0");
        return true;
    }
    if !x.is_finite() {
        return false;
    }
    let bits = x.to_bits();
    let neg = bits >> 63 == 1;
    let exp_bits = ((bits >> 52) & 0x7ff) as i32;
    if exp_bits == 0 {
        return false; // subnormal
    }
    let m = (bits & ((1u64 << 52) - 1)) | (1u64 << 52);
    let e = exp_bits - 1075; // |x| = m · 2^e
    let (int, frac, k) = if e >= 0 {
        if e > 10 {
            return false;
        }
        (m << e, 0u64, 0u32)
    } else {
        let k = (-e) as u32;
        if k > 60 {
            return false;
        }
        (m >> k, m & ((1u64 << k) - 1), k)
    };
    let mut digits = [0u8; 64];
    let mut n = 0usize;
    let mut frac = frac;
    // Fraction digits by repeated ×10 (exact: frac < 2^60, ×10 < 2^64).
    let next_digit = |frac: &mut u64| -> u8 {
        if k == 0 {
            return 0;
        }
        let v = *frac * 10;
        *frac = v & ((1u64 << k) - 1);
        (v >> k) as u8
    };
    let int_text;
    let decimals;
    let mut leading_zeros = 0usize;
    if int > 0 {
        int_text = int.to_string();
        if int_text.len() > PRECISION {
            return false;
        }
        decimals = PRECISION - int_text.len();
    } else {
        int_text = String::from("0");
        // Count leading zero digits of the fraction; %g switches to exponent form below 1e-4.
        loop {
            let d = next_digit(&mut frac);
            if d != 0 {
                digits[0] = d;
                n = 1;
                break;
            }
            leading_zeros += 1;
            if leading_zeros >= 4 {
                return false;
            }
        }
        decimals = PRECISION + leading_zeros;
    }
    let first = if int > 0 { 0 } else { leading_zeros };
    // `digits` holds fraction digits after `first` leading zeros.
    let wanted = decimals - first;
    while n < wanted {
        digits[n] = next_digit(&mut frac);
        n += 1;
    }
    // Round half to even on the exact remainder.
    let round_up = if k == 0 {
        false
    } else {
        let half = 1u64 << (k - 1);
        match frac.cmp(&half) {
            std::cmp::Ordering::Greater => true,
            std::cmp::Ordering::Less => false,
            std::cmp::Ordering::Equal => {
                let last = if n > 0 {
                    digits[n - 1]
                } else {
                    (int % 10) as u8
                };
                last % 2 == 1
            }
        }
    };
    let mut int_text = int_text;
    if round_up {
        let mut i = n;
        loop {
            if i == 0 {
                // Carry into the integer part (or past the first significant digit).
                if int == 0 {
                    return false;
                }
                let bumped = (int + 1).to_string();
                if bumped.len() != int_text.len() {
                    return false;
                }
                int_text = bumped;
                break;
            }
            i -= 1;
            if digits[i] == 9 {
                digits[i] = 0;
            } else {
                digits[i] += 1;
                break;
            }
        }
        if int == 0 && digits[0] == 0 {
            return false;
        }
    }
    // Trim trailing zeros of the fraction.
    let mut end = n;
    while end > 0 && digits[end - 1] == 0 {
        end -= 1;
    }
    if neg {
        out.push('-');
    }
    out.push_str(&int_text);
    out.push('.');
    if end == 0 && (int > 0 || leading_zeros == 0) {
        out.push('0');
        return true;
    }
    for _ in 0..leading_zeros {
        out.push('0');
    }
    for &d in &digits[..end] {
        out.push((b'0' + d) as char);
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn float_prefix_like_strtod() {
        for (s, n) in [
            ("1.5 x", 3),
            ("-2e10", 5),
            ("3e", 1),
            ("3e+", 1),
            (".5", 2),
            (".", 0),
            ("-", 0),
            ("inf0", 3),
            ("-NaN", 4),
            ("12.34.56", 5),
            ("1x1x1", 1),
        ] {
            assert_eq!(float_prefix_len(s), n, "{s:?}");
        }
    }
    use proptest::prelude::*;

    fn check(x: f64) {
        let mut s = String::new();
        push_float(&mut s, x);
        assert_eq!(s, format_float_exact(x), "{x:e} bits {:#x}", x.to_bits());
    }

    #[test]
    fn known_values() {
        for x in [
            0.0,
            -0.0,
            1.0,
            -1.0,
            0.25,
            0.5,
            0.1,
            160.36667324265568,
            1600000000.01,
            1797168795.481794,
            9.999999999999999,
            0.00012,
            0.0009999999999999,
            123456789012345678.0,
            -3.697314e28,
            f64::NAN,
            f64::INFINITY,
            1e-300,
            2.5,
            1023.999999999999,
            0.001,
            1e-4,
            99999.99999999999,
        ] {
            check(x);
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(20_000))]
        #[test]
        fn same_as_format_float_for_any_bits(bits in any::<u64>()) {
            check(f64::from_bits(bits));
        }

        #[test]
        fn same_as_format_float_in_the_marker_range(x in -3000.0f64..3000.0) {
            check(x);
        }

        #[test]
        fn same_as_format_float_for_grid_values(k in -3_000_000i64..3_000_000, d in 0u32..12) {
            check(k as f64 / (1u64 << d) as f64);
            check(k as f64 / 10f64.powi((d % 7) as i32));
        }
    }
}
