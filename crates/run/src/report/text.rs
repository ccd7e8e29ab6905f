//! Fast CSV text for the large result files: numbers appended to a byte buffer without
//! allocating, f64 in exactly the text of Rust's `Display` (`{}`) through `ryu`'s shortest
//! digits, and rows formatted in parallel in batches and written in order.

use rayon::prelude::*;
use std::io::{self, Write};

/// Rows formatted at once: a batch's text is held in memory (about 380 bytes a row for
/// lanes.csv, so some 25 MB), then written, so memory stays bounded whatever the row count.
const BATCH_ROWS: usize = 1 << 16;
/// Rows one task formats into one buffer.
const TASK_ROWS: usize = 1 << 11;

/// Appends `v` as `format!("{v}")` would: the shortest digits that read back as `v` (the same
/// digits `ryu` finds), positional, without an exponent; `NaN`, `inf`, `-inf`, `-0`.
pub fn push_f64(out: &mut Vec<u8>, v: f64) {
    if !v.is_finite() {
        // rare: the standard library's text
        let _ = write!(out, "{v}");
        return;
    }
    let mut buf = ryu::Buffer::new();
    let s = buf.format_finite(v).as_bytes();
    if let Some(fast) = positional(v, s) {
        out.extend_from_slice(fast);
        return;
    }
    let (neg, s) = match s.split_first() {
        Some((b'-', rest)) => (true, rest),
        _ => (false, s),
    };
    // ryu writes d.ddd, or d.ddde±x / de±x: the digits, where the point falls among them, the exponent
    let (mant, exp) = match s.iter().position(|&b| b == b'e') {
        Some(i) => (&s[..i], parse_exp(&s[i + 1..])),
        None => (s, 0),
    };
    let point_at = mant.iter().position(|&b| b == b'.').unwrap_or(mant.len());
    // the significant digits (leading zeros skipped, trailing ones cut): v = 0.d1d2d3… × 10^point
    let mut digits = [b'0'; 32];
    let (mut len, mut lead) = (0, 0);
    for &b in mant.iter().filter(|b| b.is_ascii_digit()) {
        if len == 0 && b == b'0' {
            lead += 1;
        } else if len < digits.len() {
            digits[len] = b;
            len += 1;
        }
    }
    let mut point = point_at as i32 + exp - lead;
    len -= digits[..len].iter().rev().take_while(|&&b| b == b'0').count();
    // ryu breaks an exact tie between two shortest candidates to the even one, the standard
    // library to the larger: then take the larger. Two candidates 10^p apart both read back as v
    // only if 10^p is within an ulp of v, so only with 16 or 17 digits.
    if len >= 16 && is_upper_tie(v, &digits[..len], point - len as i32) {
        let mut i = len;
        loop {
            if i == 0 {
                // 99…9 + 1: a 1 and the point one place on
                digits[0] = b'1';
                len = 1;
                point += 1;
                break;
            }
            i -= 1;
            if digits[i] == b'9' {
                digits[i] = b'0';
            } else {
                digits[i] += 1;
                break;
            }
        }
        len -= digits[..len].iter().rev().take_while(|&&b| b == b'0').count();
    }
    let digits = &digits[..len];
    if neg {
        out.push(b'-');
    }
    if digits.is_empty() {
        out.push(b'0');
    } else if point <= 0 {
        out.extend_from_slice(b"0.");
        out.extend(std::iter::repeat_n(b'0', (-point) as usize));
        out.extend_from_slice(digits);
    } else if point as usize >= digits.len() {
        out.extend_from_slice(digits);
        out.extend(std::iter::repeat_n(b'0', point as usize - digits.len()));
    } else {
        out.extend_from_slice(&digits[..point as usize]);
        out.push(b'.');
        out.extend_from_slice(&digits[point as usize..]);
    }
}

/// ryu's text when it already is `Display`'s (the common case, no re-layout): positional (no
/// exponent), its `.0` dropped, and no tie to break (fewer than 16 significant digits, or the
/// powers of two of [`is_upper_tie`] disagree).
fn positional(v: f64, s: &[u8]) -> Option<&[u8]> {
    if s.contains(&b'e') {
        return None;
    }
    let s = s.strip_suffix(b".0").unwrap_or(s);
    let unsigned = s.strip_prefix(b"-").unwrap_or(s);
    let frac = unsigned.iter().position(|&b| b == b'.').map_or(0, |i| unsigned.len() - i - 1);
    let digits = unsigned.len() - usize::from(frac > 0);
    let lead = unsigned.iter().take_while(|&&b| b == b'0' || b == b'.').filter(|&&b| b == b'0').count();
    if digits - lead < 16 {
        return Some(s);
    }
    // 16 or 17 digits: a tie is possible only where v = odd·2^(p − 1), p = −frac (with a fraction)
    (frac > 0 && binary(v).is_some_and(|(_, q)| q != -(frac as i32) - 1)).then_some(s)
}

/// |v| = m·2^q with m odd (finite, non-zero v).
fn binary(v: f64) -> Option<(u64, i32)> {
    let bits = v.to_bits();
    let (frac, biased) = (bits & ((1u64 << 52) - 1), (bits >> 52) as i32 & 0x7ff);
    let (m, q) = if biased == 0 { (frac, -1074) } else { (frac | (1u64 << 52), biased - 1075) };
    (m != 0).then(|| (m >> m.trailing_zeros(), q + m.trailing_zeros() as i32))
}

/// Whether |v| (finite) lies exactly halfway between the decimal `digits` × 10^`p` and
/// the next one up, (2·digits + 1) × 10^p / 2: with v = m·2^q (m odd), whether the powers of two
/// agree (q = p − 1) and the odd parts do (m = (2·digits + 1)·5^p, or m·5^−p = 2·digits + 1).
fn is_upper_tie(v: f64, digits: &[u8], p: i32) -> bool {
    let Some((m, q)) = binary(v) else { return false };
    if q != p - 1 {
        return false;
    }
    let odd = digits.iter().fold(0u128, |d, &b| d * 10 + u128::from(b - b'0')) * 2 + 1;
    let five = |n: i32| (0..n).try_fold(1u128, |f, _| f.checked_mul(5));
    if p >= 0 {
        five(p).and_then(|f| odd.checked_mul(f)) == Some(u128::from(m))
    } else {
        five(-p).and_then(|f| f.checked_mul(u128::from(m))) == Some(odd)
    }
}

/// The exponent after ryu's `e` (a sign and up to three digits).
fn parse_exp(s: &[u8]) -> i32 {
    let (sign, digits) = match s.split_first() {
        Some((b'-', rest)) => (-1, rest),
        _ => (1, s),
    };
    sign * digits.iter().fold(0i32, |e, &b| e * 10 + i32::from(b - b'0'))
}

/// Writes a CSV header line: the names (which need no quoting) joined by commas.
pub fn write_header<W: Write + ?Sized>(w: &mut W, names: &[&str]) -> io::Result<()> {
    w.write_all(names.join(",").as_bytes())?;
    w.write_all(b"\n")
}

/// Appends an unsigned integer in decimal.
pub fn push_usize(out: &mut Vec<u8>, v: usize) {
    let mut buf = itoa::Buffer::new();
    out.extend_from_slice(buf.format(v).as_bytes());
}

/// Writes rows `0..rows` to `w` in order, each formatted by `row(i, &mut buf)` (which appends the
/// row's fields and its line end), in parallel on `threads` threads, a batch at a time into
/// buffers reused from batch to batch.
pub fn write_rows<W, F>(w: &mut W, rows: usize, threads: usize, row: F) -> io::Result<()>
where
    W: Write + ?Sized,
    F: Fn(usize, &mut Vec<u8>) + Sync,
{
    write_rows_per_task(w, rows, threads, TASK_ROWS, row)
}

/// [`write_rows`] with `task_rows` rows a task (a batch is `BATCH_ROWS / TASK_ROWS` tasks), for
/// rows of many lines.
pub fn write_rows_per_task<W, F>(w: &mut W, rows: usize, threads: usize, task_rows: usize, row: F) -> io::Result<()>
where
    W: Write + ?Sized,
    F: Fn(usize, &mut Vec<u8>) + Sync,
{
    const TASKS: usize = BATCH_ROWS / TASK_ROWS;
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads.max(1)).build().map_err(io::Error::other)?;
    let task_rows = task_rows.max(1);
    let batch = TASKS * task_rows;
    let mut bufs: Vec<Vec<u8>> = vec![Vec::new(); batch.min(rows).div_ceil(task_rows)];
    let mut start = 0;
    while start < rows {
        let end = (start + batch).min(rows);
        let used = (end - start).div_ceil(task_rows);
        pool.install(|| {
            bufs[..used].par_iter_mut().enumerate().for_each(|(t, buf)| {
                buf.clear();
                let a = start + t * task_rows;
                for i in a..(a + task_rows).min(end) {
                    row(i, buf);
                }
            })
        });
        for buf in &bufs[..used] {
            w.write_all(buf)?;
        }
        start = end;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn text(v: f64) -> String {
        let mut out = Vec::new();
        push_f64(&mut out, v);
        String::from_utf8(out).unwrap_or_default()
    }

    #[test]
    fn special_values_and_layouts_match_display() {
        for v in [
            0.0,
            -0.0,
            1.0,
            -1.0,
            0.1,
            1e-7,
            1.5e-7,
            123.456,
            1e15,
            1e16,
            1.2345e20,
            1e300,
            5e-324,
            f64::MAX,
            f64::MIN_POSITIVE,
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            100.0,
            0.001,
            12345678901234567890.0,
            // exact ties between two shortest candidates, which ryu and Display break differently
            f64::from(107.693_27_f32),
            f64::from(200.559_36_f32),
            0.5,
            9.5,
        ] {
            assert_eq!(text(v), format!("{v}"), "{v:e}");
        }
    }

    #[test]
    fn rows_come_out_in_order_on_any_thread_count() {
        // more rows than a batch, and a last batch and task cut short
        let rows = 2 * BATCH_ROWS + TASK_ROWS + 7;
        let want: String = (0..rows).map(|i| format!("{i},{}\n", i as f64 / 7.0)).collect();
        for threads in [1, 2, 5] {
            let mut out = Vec::new();
            write_rows(&mut out, rows, threads, |i, b| {
                push_usize(b, i);
                b.push(b',');
                push_f64(b, i as f64 / 7.0);
                b.push(b'\n');
            })
            .unwrap_or_default();
            assert_eq!(String::from_utf8(out).unwrap_or_default(), want, "{threads} threads");
        }
        let mut out = Vec::new();
        write_rows(&mut out, 0, 2, |_, b| b.push(b'x')).unwrap_or_default();
        assert!(out.is_empty());
    }

    #[test]
    fn random_values_match_display() {
        // xorshift64*: any bit pattern (every exponent, subnormals, NaNs), then values of the
        // magnitudes lanes.csv holds (parameters, metrics, minutes)
        let mut x = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = || {
            x ^= x >> 12;
            x ^= x << 25;
            x ^= x >> 27;
            x.wrapping_mul(0x2545_f491_4f6c_dd1d)
        };
        for _ in 0..300_000 {
            let bits = f64::from_bits(next());
            let u = (next() >> 11) as f64 / (1u64 << 53) as f64;
            let scaled = u * 10f64.powi((next() % 16) as i32 - 8);
            let f32_like = f64::from((u * 1000.0) as f32);
            for v in [bits, scaled, -scaled, f32_like, (u * 1e4).round() / 100.0] {
                assert_eq!(text(v), format!("{v}"), "{v:e}");
            }
        }
    }
}
