//! A fast path for YARP's float text (`%.21g`, plus `.0` for integral values), which dominates
//! the cost of writing marker streams: exact digits by integer arithmetic for the common range,
//! falling back to the exact formatter everywhere else. [`crate::yarp::text::format_float`] uses it;
//! the property tests check it against the exact formatter over random doubles.

use crate::yarp::text::format_float_exact as format_float;

/// Significant digits YARP prints.
const PRECISION: usize = 21;

/// Appends YARP's text for the float `x` to `out`.
pub fn push_float(out: &mut String, x: f64) {
    if !fast(out, x) {
        out.push_str(&format_float(x));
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
    use proptest::prelude::*;

    fn check(x: f64) {
        let mut s = String::new();
        push_float(&mut s, x);
        assert_eq!(s, format_float(x), "{x:e} bits {:#x}", x.to_bits());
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
