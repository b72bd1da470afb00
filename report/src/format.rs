//! Numbers as the report prints them: four significant digits (enough to tell metrics
//! apart, few enough to read), trailing zeros dropped, "—" for missing or NaN.

pub const MISSING: &str = "—";

/// `v` to four significant digits; exponent form outside [1e-3, 1e6).
pub fn num(v: f64) -> String {
    if v.is_nan() {
        return MISSING.to_string();
    }
    if v.is_infinite() {
        return if v > 0.0 { "∞" } else { "−∞" }.to_string();
    }
    if v == 0.0 {
        return "0".to_string();
    }
    let mag = v.abs().log10().floor();
    if !(-3.0..6.0).contains(&mag) {
        return exponent(v);
    }
    let decimals = (3.0 - mag).max(0.0) as usize;
    trim(format!("{v:.decimals$}"))
}

/// `{:.3e}` with the mantissa's trailing zeros dropped: `1.5e-5`, `2e7`.
fn exponent(v: f64) -> String {
    let s = format!("{v:.3e}");
    match s.split_once('e') {
        Some((m, e)) => format!("{}e{e}", trim(m.to_string())),
        None => s,
    }
}

fn trim(s: String) -> String {
    if !s.contains('.') {
        return s;
    }
    let t = s.trim_end_matches('0').trim_end_matches('.');
    // Rounding can leave "-0" for tiny negatives; a sign on zero only confuses.
    if t == "-0" {
        "0".to_string()
    } else {
        t.to_string()
    }
}

pub fn opt(v: Option<f64>) -> String {
    v.map(num).unwrap_or_else(|| MISSING.to_string())
}

pub fn opt_int(v: Option<i64>) -> String {
    v.map(|i| i.to_string())
        .unwrap_or_else(|| MISSING.to_string())
}

pub fn opt_str(v: Option<&str>) -> &str {
    match v {
        Some(s) if !s.is_empty() => s,
        _ => MISSING,
    }
}

pub fn yes_no(v: Option<bool>) -> &'static str {
    match v {
        Some(true) => "yes",
        Some(false) => "no",
        None => MISSING,
    }
}

/// A share as a percentage with one decimal: "93%", "5.8%" (shading carries the rest).
pub fn percent(share: f64) -> String {
    if !share.is_finite() {
        return MISSING.to_string();
    }
    format!("{}%", trim(format!("{:.1}", 100.0 * share)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn four_significant_digits() {
        assert_eq!(num(0.123456), "0.1235");
        assert_eq!(num(0.5), "0.5");
        assert_eq!(num(12.0), "12");
        assert_eq!(num(1234.56), "1235");
        assert_eq!(num(123456.0), "123456");
        assert_eq!(num(-2.5), "-2.5");
        assert_eq!(num(0.001), "0.001");
        assert_eq!(num(0.00001234), "1.234e-5");
        assert_eq!(num(2.0e7), "2e7");
        assert_eq!(num(f64::NAN), "—");
        assert_eq!(num(f64::INFINITY), "∞");
        assert_eq!(opt(None), "—");
        assert_eq!(opt_int(Some(3)), "3");
        assert_eq!(opt_str(Some("")), "—");
        assert_eq!(percent(80.0 / 86.0), "93%");
        assert_eq!(percent(5.0 / 86.0), "5.8%");
    }
}
