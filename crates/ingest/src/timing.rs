//! Frame order and recorded timestamps of a directory of frames.
//!
//! Order: file names in *natural* order (digit runs compare as numbers, so
//! `frame_2` comes before `frame_10`, and zero-padded names sort as
//! expected).
//!
//! Recorded time of a frame, for `--timing recorded`, from the first that
//! applies:
//! 1. a timestamps file (`timestamps.txt` in the directory, or given
//!    explicitly): one line per frame, `# comments` and blank lines ignored,
//!    either `<time>` (frames in order) or `<file name> <time>`;
//! 2. the PCD header comment `# timestamp <time>`;
//! 3. the last number in the file name (`scan_1700000000.125.pcd`,
//!    `000123.png`), in a unit the user states (`--name-time-unit`), because a
//!    bare integer could be anything.
//!
//! `<time>` in files and comments: an integer is **nanoseconds**, a number
//! with a decimal point is **seconds**. Only differences matter: the replay
//! maps the first frame to "now" on the monotonic clock and keeps the
//! recorded gaps.

use std::cmp::Ordering;

use crate::error::IngestError;

/// Parses a time value: integer → ns, decimal with a point → seconds (to ns,
/// exact to the nanosecond, no float rounding). `None` if malformed or
/// beyond `u64` ns.
pub fn parse_time_ns(s: &str) -> Option<u64> {
    let (int, frac) = match s.split_once('.') {
        Some((i, f)) => (i, Some(f)),
        None => (s, None),
    };
    if int.is_empty() && frac.is_none_or(str::is_empty) {
        return None;
    }
    let digits = |t: &str| t.bytes().all(|b| b.is_ascii_digit());
    if !digits(int) || !frac.is_none_or(digits) {
        return None;
    }
    let int_v: u64 = if int.is_empty() { 0 } else { int.parse().ok()? };
    match frac {
        None => Some(int_v),
        Some(f) => {
            let mut ns = 0u64;
            for (i, b) in f.bytes().take(9).enumerate() {
                ns += u64::from(b - b'0') * 10u64.pow(8 - i as u32);
            }
            int_v.checked_mul(1_000_000_000)?.checked_add(ns)
        }
    }
}

/// Unit of the number in a frame's file name.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TimeUnit {
    /// Nanoseconds.
    Ns,
    /// Microseconds.
    Us,
    /// Milliseconds.
    Ms,
    /// Seconds.
    S,
}

impl std::str::FromStr for TimeUnit {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "ns" => Ok(Self::Ns),
            "us" => Ok(Self::Us),
            "ms" => Ok(Self::Ms),
            "s" => Ok(Self::S),
            other => Err(format!("{other:?}: expected ns, us, ms or s")),
        }
    }
}

impl TimeUnit {
    const fn ns_per_unit(self) -> u64 {
        match self {
            Self::Ns => 1,
            Self::Us => 1_000,
            Self::Ms => 1_000_000,
            Self::S => 1_000_000_000,
        }
    }
}

/// The last number in a file stem (digits, optionally `.digits`), in
/// `unit`, as ns. `scan_1700000000.125` with `S` → 1 700 000 000 125 000 000.
pub fn time_from_name(stem: &str, unit: TimeUnit) -> Option<u64> {
    let b = stem.as_bytes();
    let end = b.iter().rposition(u8::is_ascii_digit)? + 1;
    let mut start = end;
    while start > 0 && b[start - 1].is_ascii_digit() {
        start -= 1;
    }
    // A fractional part: "<digits>.<digits>" ending at `end`.
    let mut int_start = start;
    let mut frac = None;
    if start >= 2 && b[start - 1] == b'.' && b[start - 2].is_ascii_digit() {
        frac = Some(&stem[start..end]);
        int_start = start - 1;
        while int_start > 0 && b[int_start - 1].is_ascii_digit() {
            int_start -= 1;
        }
    }
    let int_end = if frac.is_some() { start - 1 } else { end };
    let int_v: u64 = stem[int_start..int_end].parse().ok()?;
    let per = u128::from(unit.ns_per_unit());
    let mut ns = u128::from(int_v) * per;
    if let Some(f) = frac {
        // fraction × per, exact for up to 18 digits
        let digits = &f[..f.len().min(18)];
        let num: u128 = digits.parse().ok()?;
        ns += num * per / 10u128.pow(digits.len() as u32);
    }
    u64::try_from(ns).ok()
}

/// Natural order of file names: runs of digits compare by value.
pub fn natural_cmp(a: &str, b: &str) -> Ordering {
    let (mut a, mut b) = (a.as_bytes(), b.as_bytes());
    loop {
        match (a.first(), b.first()) {
            (None, None) => return Ordering::Equal,
            (None, Some(_)) => return Ordering::Less,
            (Some(_), None) => return Ordering::Greater,
            (Some(x), Some(y)) if x.is_ascii_digit() && y.is_ascii_digit() => {
                let la = a.iter().take_while(|c| c.is_ascii_digit()).count();
                let lb = b.iter().take_while(|c| c.is_ascii_digit()).count();
                let (da, db) = (&a[..la], &b[..lb]);
                let strip = |d: &[u8]| -> usize { d.iter().take_while(|&&c| c == b'0').count() };
                let (ta, tb) = (&da[strip(da)..], &db[strip(db)..]);
                let ord = ta.len().cmp(&tb.len()).then_with(|| ta.cmp(tb));
                if ord != Ordering::Equal {
                    return ord;
                }
                a = &a[la..];
                b = &b[lb..];
            }
            (Some(x), Some(y)) => {
                if x != y {
                    return x.cmp(y);
                }
                a = &a[1..];
                b = &b[1..];
            }
        }
    }
}

/// One line of a timestamps file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StampLine {
    /// 1-based line number.
    pub line: usize,
    /// The frame's file name, when the line names one.
    pub name: Option<String>,
    /// The time, ns.
    pub time_ns: u64,
}

/// Parses a timestamps file (see module docs). `file` names it in errors.
pub fn parse_timestamps(file: &str, text: &str) -> Result<Vec<StampLine>, IngestError> {
    let mut out = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line = i + 1;
        let content = raw.split('#').next().unwrap_or("").trim();
        if content.is_empty() {
            continue;
        }
        let words: Vec<&str> = content.split_whitespace().collect();
        let (name, time) = match words.as_slice() {
            [t] => (None, *t),
            [n, t] => (Some((*n).to_owned()), *t),
            _ => {
                return Err(IngestError::line(
                    file,
                    line,
                    format!("expected `<time>` or `<file name> <time>`, got {content:?}"),
                ))
            }
        };
        let time_ns = parse_time_ns(time).ok_or_else(|| {
            IngestError::line(
                file,
                line,
                format!("{time:?} is not a time (integer ns or decimal seconds)"),
            )
        })?;
        out.push(StampLine {
            line,
            name,
            time_ns,
        });
    }
    let named = out.iter().filter(|s| s.name.is_some()).count();
    if named != 0 && named != out.len() {
        let bad = out.iter().find(|s| s.name.is_none()).map_or(1, |s| s.line);
        return Err(IngestError::line(
            file,
            bad,
            "mixes `<time>` lines with `<file name> <time>` lines; use one form",
        ));
    }
    Ok(out)
}

/// Gaps between consecutive recorded times (ns), checking that time does
/// not run backwards. `names[i]` labels frame `i` in errors.
pub fn recorded_gaps(times_ns: &[u64], names: &[String]) -> Result<Vec<u64>, IngestError> {
    let mut gaps = Vec::with_capacity(times_ns.len().saturating_sub(1));
    for i in 1..times_ns.len() {
        if times_ns[i] < times_ns[i - 1] {
            return Err(IngestError::file(
                names.get(i).cloned().unwrap_or_default(),
                format!(
                    "recorded time {} ns is before the previous frame's {} ns ({}); frames are \
                     replayed in file-name order",
                    times_ns[i],
                    times_ns[i - 1],
                    names.get(i - 1).cloned().unwrap_or_default()
                ),
            ));
        }
        gaps.push(times_ns[i] - times_ns[i - 1]);
    }
    Ok(gaps)
}
