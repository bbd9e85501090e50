//! Date-times of TLC records: civil calendar arithmetic, US Eastern daylight-saving rules,
//! and the parser that turns a timestamp (naive, or with an offset / `Z` / ` UTC`) into
//! naive New York local seconds, flagging rows that carried an offset.

/// Naive seconds since 1970 of a civil date-time.
pub fn civil_to_seconds(y: i64, mo: u32, d: u32, h: u32, mi: u32, s: u32) -> i64 {
    // Howard Hinnant's days_from_civil.
    let y = if mo <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let mp = (mo as i64 + 9) % 12;
    let doy = (153 * mp + 2) / 5 + d as i64 - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    let days = era * 146_097 + doe - 719_468;
    days * 86_400 + h as i64 * 3600 + mi as i64 * 60 + s as i64
}

/// Days since 1970-01-01 of a civil date (proleptic Gregorian).
fn days_from_civil(y: i64, mo: u32, d: u32) -> i64 {
    civil_to_seconds(y, mo, d, 0, 0, 0).div_euclid(86_400)
}

/// The civil date of days since 1970-01-01 (Howard Hinnant's civil_from_days).
fn civil_from_days(z: i64) -> (i64, u32, u32) {
    let z = z + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = (if mp < 10 { mp + 3 } else { mp - 9 }) as u32;
    (yoe + era * 400 + i64::from(m <= 2), m, d)
}

fn days_in_month(y: i64, mo: u32) -> u32 {
    match mo {
        4 | 6 | 9 | 11 => 30,
        2 if (y % 4 == 0 && y % 100 != 0) || y % 400 == 0 => 29,
        2 => 28,
        _ => 31,
    }
}

/// Days since 1970 of the `n`-th (1-based; 0 = last) Sunday of a month.
fn sunday(y: i64, mo: u32, n: u32) -> i64 {
    let weekday = |days: i64| (days + 4).rem_euclid(7); // 0 = Sunday; 1970-01-01 a Thursday
    if n == 0 {
        let last = days_from_civil(y, mo, days_in_month(y, mo));
        last - weekday(last)
    } else {
        let first = days_from_civil(y, mo, 1);
        first + (7 - weekday(first)) % 7 + 7 * (n as i64 - 1)
    }
}

/// New York local (naive) seconds of a UTC instant: US Eastern time, UTC−5, and UTC−4
/// in daylight-saving time (since 2007 from the second Sunday of March to the first of
/// November, 1987–2006 from the first Sunday of April to the last of October, changing at
/// 2 a.m. local; earlier years take the 1987 rule). The TLC's records are New York local.
pub fn utc_to_new_york(utc_s: i64) -> i64 {
    let standard = utc_s - 5 * 3600;
    let (y, _, _) = civil_from_days(standard.div_euclid(86_400));
    let (start, end) = if y >= 2007 {
        (sunday(y, 3, 2), sunday(y, 11, 1))
    } else {
        (sunday(y, 4, 1), sunday(y, 10, 0))
    };
    // 2 a.m. standard time starts DST; 2 a.m. daylight (1 a.m. standard) ends it.
    let (from, to) = (start * 86_400 + 2 * 3600, end * 86_400 + 3600);
    if standard >= from && standard < to {
        standard + 3600
    } else {
        standard
    }
}

/// Parses `YYYY-MM-DD HH:MM:SS` (or with `T`, optional fractional seconds) as naive New
/// York local seconds. An offset after the time (`Z`, `+02:00`, `-0500`, `+02`, ` UTC`,
/// optionally after a space) makes it an instant, converted to New York local; the flag
/// says so. Impossible dates (`2016-06-31`) and anything else after the time are `None`.
pub fn parse_datetime_zoned(b: &[u8]) -> Option<(i64, bool)> {
    if b.len() < 19
        || b[4] != b'-'
        || b[7] != b'-'
        || !(b[10] == b' ' || b[10] == b'T')
        || b[13] != b':'
        || b[16] != b':'
    {
        return None;
    }
    let num = |r: std::ops::Range<usize>| -> Option<u32> {
        let mut v = 0u32;
        for &c in &b[r] {
            if !c.is_ascii_digit() {
                return None;
            }
            v = v * 10 + (c - b'0') as u32;
        }
        Some(v)
    };
    let (y, mo, d, h, mi, s) = (
        num(0..4)?,
        num(5..7)?,
        num(8..10)?,
        num(11..13)?,
        num(14..16)?,
        num(17..19)?,
    );
    if !(1..=12).contains(&mo)
        || d == 0
        || d > days_in_month(y as i64, mo)
        || h > 23
        || mi > 59
        || s > 60
    {
        return None;
    }
    let naive = civil_to_seconds(y as i64, mo, d, h, mi, s);
    let mut rest = &b[19..];
    if let Some(r) = rest.strip_prefix(b".") {
        let digits = r.iter().take_while(|c| c.is_ascii_digit()).count();
        if digits == 0 {
            return None;
        }
        rest = &r[digits..];
    }
    let rest = rest.strip_prefix(b" ").unwrap_or(rest);
    let offset_s: i64 = match rest {
        [] => return Some((naive, false)),
        b"Z" | b"z" | b"UTC" | b"GMT" => 0,
        [sign @ (b'+' | b'-'), tail @ ..] => {
            let digits: Vec<u8> = tail.iter().copied().filter(|c| *c != b':').collect();
            if digits.iter().any(|c| !c.is_ascii_digit())
                || !(digits.len() == 2 || digits.len() == 4)
                || (tail.len() == 5 && tail[2] != b':')
            {
                return None;
            }
            let v = |i: usize| (digits[i] - b'0') as i64;
            let (oh, om) = (
                v(0) * 10 + v(1),
                if digits.len() == 4 {
                    v(2) * 10 + v(3)
                } else {
                    0
                },
            );
            if oh > 14 || om > 59 {
                return None;
            }
            let o = oh * 3600 + om * 60;
            if *sign == b'-' { -o } else { o }
        }
        _ => return None,
    };
    Some((utc_to_new_york(naive - offset_s), true))
}

/// [`parse_datetime_zoned`] without the flag.
pub fn parse_datetime(b: &[u8]) -> Option<i64> {
    parse_datetime_zoned(b).map(|(s, _)| s)
}
