//! Times as the archive's command line takes and its tables print them: Unix nanoseconds,
//! or RFC 3339 UTC (`YYYY-MM-DD[THH:MM[:SS]]Z`), with no time-zone database.

use crate::ArchiveError;

/// Unix ns, or an RFC 3339 UTC time `YYYY-MM-DD[THH:MM[:SS]]Z`.
pub fn parse_time(s: &str) -> Result<u64, ArchiveError> {
    if let Ok(ns) = s.parse::<u64>() {
        return Ok(ns);
    }
    let bad = format!("{s}: not a time; write 2026-05-01T08:00:00Z or Unix nanoseconds");
    let numbers = |part: &str, sep: char| -> Result<Vec<i64>, ArchiveError> {
        part.split(sep)
            .map(str::parse)
            .collect::<Result<_, _>>()
            .map_err(|e| ArchiveError::Other(format!("{bad}: {e}")))
    };
    let t = s.trim_end_matches('Z');
    let (date, time) = t.split_once('T').unwrap_or((t, "00:00:00"));
    let (d, h) = (numbers(date, '-')?, numbers(time, ':')?);
    let (&[y, m, day], [hh, mm, rest @ ..]) = (d.as_slice(), h.as_slice()) else {
        return Err(ArchiveError::Other(bad));
    };
    let ss = rest.first().copied().unwrap_or(0);
    let secs = days_from_civil(y, m, day) * 86_400 + hh * 3600 + mm * 60 + ss;
    u64::try_from(secs)
        .map(|s| s * 1_000_000_000)
        .map_err(|_| ArchiveError::Other(bad))
}

/// Days since 1970-01-01 of a proleptic Gregorian date (Howard Hinnant's algorithm).
fn days_from_civil(y: i64, m: i64, d: i64) -> i64 {
    let y = if m <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let mp = (m + 9) % 12;
    let doy = (153 * mp + 2) / 5 + d - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    era * 146_097 + doe - 719_468
}

/// `YYYY-MM-DDTHH:MM:SSZ` of Unix ns.
pub fn format_time(ns: u64) -> String {
    let secs = (ns / 1_000_000_000) as i64;
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn times_round_trip() {
        let ns = parse_time("2026-05-01T08:30:15Z").unwrap();
        assert_eq!(format_time(ns), "2026-05-01T08:30:15Z");
        assert_eq!(parse_time("1970-01-02").unwrap(), 86_400 * 1_000_000_000);
        assert_eq!(parse_time("42").unwrap(), 42);
    }

    #[test]
    fn bad_times_say_what_to_write() {
        let e = parse_time("yesterday").unwrap_err().to_string();
        assert_eq!(
            e,
            "yesterday: not a time; write 2026-05-01T08:00:00Z or Unix nanoseconds: \
             invalid digit found in string"
        );
        let e = parse_time("2026-05").unwrap_err().to_string();
        assert_eq!(
            e,
            "2026-05: not a time; write 2026-05-01T08:00:00Z or Unix nanoseconds"
        );
        assert!(parse_time("1969-12-31T00:00Z").is_err(), "before 1970");
    }
}
