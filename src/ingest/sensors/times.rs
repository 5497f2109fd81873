//! Times as loggers write them: Unix seconds, local date-times converted with an explicit
//! time zone (with the flags of daylight-saving changes), seconds since a start.

use super::quality;
use chrono::{LocalResult, NaiveDateTime, TimeZone};

/// Where the time of a line comes from.
#[derive(Debug, Clone, PartialEq)]
pub enum Times {
    /// Unix seconds (integer or decimal).
    UnixSeconds,
    /// A local date-time without zone, converted with this zone; an RFC 3339 time with an
    /// offset is taken as it is.
    Local(chrono_tz::Tz),
    /// Seconds since `start_ns` (UTC ns).
    Elapsed { start_ns: i64 },
}

/// Unix seconds (integer or decimal) to nanoseconds, exactly for integers.
pub fn parse_unix_seconds(s: &str) -> Option<i64> {
    if let Ok(secs) = s.parse::<i64>() {
        return secs.checked_mul(1_000_000_000);
    }
    let f: f64 = fast_float2::parse(s).ok()?;
    let ns = (f * 1e9).round();
    (f.is_finite() && ns.abs() < 9.2e18).then_some(ns as i64)
}

/// A local date-time as loggers write it: `2016-11-07 09:00:00`, with `:` or `.` before a
/// fractional part (`09:00:00:000000`, `09:00:00.25`), `T` instead of the space, or
/// `20161107-090000`.
pub fn parse_local(s: &str) -> Option<NaiveDateTime> {
    let s = s.trim();
    if let Ok(t) = NaiveDateTime::parse_from_str(s, "%Y%m%d-%H%M%S") {
        return Some(t);
    }
    let (date, time) = s.split_once([' ', 'T'])?;
    let parts: Vec<&str> = time.split(':').collect();
    let time = match parts.len() {
        3 => time.to_string(),
        4 => format!("{}:{}:{}.{}", parts[0], parts[1], parts[2], parts[3]),
        _ => return None,
    };
    NaiveDateTime::parse_from_str(&format!("{date} {time}"), "%Y-%m-%d %H:%M:%S%.f").ok()
}

/// A local time in `tz` to UTC ns, with the flags of a daylight-saving change: an ambiguous
/// time (the repeated hour) takes the earlier instant unless that would go back before
/// `prev_ns`; a time that does not exist (the skipped hour) is moved an hour later.
pub fn local_to_utc(
    t: NaiveDateTime,
    tz: chrono_tz::Tz,
    prev_ns: Option<i64>,
) -> Option<(i64, i32)> {
    let ns = |d: chrono::DateTime<chrono_tz::Tz>| d.timestamp_nanos_opt();
    match tz.from_local_datetime(&t) {
        LocalResult::Single(d) => Some((ns(d)?, 0)),
        LocalResult::Ambiguous(early, late) => {
            let (e, l) = (ns(early)?, ns(late)?);
            let pick = if prev_ns.is_some_and(|p| p > e) { l } else { e };
            Some((pick, quality::AMBIGUOUS_TIME))
        }
        LocalResult::None => {
            let later = t.checked_add_signed(chrono::Duration::hours(1))?;
            let shifted = tz.from_local_datetime(&later).earliest()?;
            Some((ns(shifted)?, quality::NONEXISTENT_TIME))
        }
    }
}

/// A time cell to UTC ns under `times` (None if it does not parse); `prev_ns` resolves the
/// repeated hour of a daylight-saving change.
pub fn time_of(times: &Times, cell: &str, prev_ns: Option<i64>) -> Option<i64> {
    time_and_flags(times, cell, prev_ns).map(|t| t.0)
}

pub(super) fn time_and_flags(
    times: &Times,
    cell: &str,
    prev_ns: Option<i64>,
) -> Option<(i64, i32)> {
    match times {
        Times::UnixSeconds => parse_unix_seconds(cell).map(|t| (t, 0)),
        Times::Elapsed { start_ns } => {
            let s: f64 = fast_float2::parse(cell).ok()?;
            let ns = (s * 1e9).round();
            if !ns.is_finite() || ns.abs() >= 9.2e18 {
                return None;
            }
            start_ns.checked_add(ns as i64).map(|t| (t, 0))
        }
        Times::Local(tz) => {
            if let Ok(t) = chrono::DateTime::parse_from_rfc3339(cell) {
                return t.timestamp_nanos_opt().map(|t| (t, 0));
            }
            local_to_utc(parse_local(cell)?, *tz, prev_ns)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use chrono_tz::Europe::Copenhagen;

    #[test]
    fn local_times_in_every_logged_spelling() {
        let want = NaiveDateTime::parse_from_str("2016-11-07 09:00:00.25", "%Y-%m-%d %H:%M:%S%.f")
            .unwrap();
        assert_eq!(parse_local("2016-11-07 09:00:00:250000"), Some(want));
        assert_eq!(parse_local("2016-11-07 09:00:00.25"), Some(want));
        assert_eq!(parse_local("2016-11-07T09:00:00.250"), Some(want));
        assert!(parse_local("20161107-090000").is_some());
        assert!(parse_local("07/11/2016 09:00").is_none());
    }

    #[test]
    fn daylight_saving_changes_are_flagged() {
        // 2016-10-30 02:30 happened twice in Copenhagen; 2016-03-27 02:30 never.
        let amb = parse_local("2016-10-30 02:30:00").unwrap();
        let (first, q) = local_to_utc(amb, Copenhagen, None).unwrap();
        assert_eq!(q, quality::AMBIGUOUS_TIME);
        assert_eq!(first, 1_477_787_400_000_000_000); // 00:30 UTC (CEST)
        let (second, _) = local_to_utc(amb, Copenhagen, Some(first + 1)).unwrap();
        assert_eq!(
            second - first,
            3_600_000_000_000,
            "after the first pass, the later instant"
        );
        let gap = parse_local("2016-03-27 02:30:00").unwrap();
        let (t, q) = local_to_utc(gap, Copenhagen, None).unwrap();
        assert_eq!(q, quality::NONEXISTENT_TIME);
        assert_eq!(t, 1_459_042_200_000_000_000); // 03:30 CEST = 01:30 UTC
        let (t, q) = local_to_utc(
            parse_local("2016-07-01 12:00:00").unwrap(),
            Copenhagen,
            None,
        )
        .unwrap();
        assert_eq!((t, q), (1_467_367_200_000_000_000, 0));
    }
}
