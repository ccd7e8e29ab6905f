//! `histograms.bin`: a shard's glucose and insulin histograms (`metrics::bands::CohortBands`) as
//! counts, so `aptrial merge` adds them up exactly (bands.csv holds only their percentiles).
//!
//! Layout, little-endian: the 16-byte [`MAGIC`] (its last byte the format version); the cohort
//! count (u64); per cohort a u64 that is 1 when it has histograms, 0 when not, and when it has
//! them its grid (samples, samples per time bin, time bins: u64 each), the number of nonzero
//! counts (u64) and, for each in order, the zeros before it and the count (LEB128 varints: most
//! buckets of a time bin are empty, and a small shard's are nearly all); then the SHA-256 of
//! everything before it. A truncated or damaged file is rejected, never merged.

use crate::metrics::bands::{BAND_BUCKETS, BandGrid, CohortBands};
use sha2::{Digest, Sha256};
use std::io::Write;

/// The file's first bytes; the last one is the format version.
pub const MAGIC: &[u8; 16] = b"aptrial-hist\0\0\0\x01";

/// The histograms file's bytes for one run's cohorts (None: a cohort without histograms).
pub fn encode(cohorts: &[Option<&CohortBands>]) -> Vec<u8> {
    let mut out = Vec::with_capacity(1 << 16);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&(cohorts.len() as u64).to_le_bytes());
    for c in cohorts {
        match c {
            None => out.extend_from_slice(&0u64.to_le_bytes()),
            Some(b) => {
                let nonzero = b.counts.iter().filter(|&&c| c != 0).count();
                for v in [1, b.grid.samples, b.grid.band_every, b.grid.times, nonzero] {
                    out.extend_from_slice(&(v as u64).to_le_bytes());
                }
                let mut zeros = 0u64;
                for &c in &b.counts {
                    if c == 0 {
                        zeros += 1;
                    } else {
                        varint(&mut out, zeros);
                        varint(&mut out, u64::from(c));
                        zeros = 0;
                    }
                }
            }
        }
    }
    let digest = Sha256::digest(&out);
    out.extend_from_slice(&digest);
    out
}

/// Appends `v` as an unsigned LEB128 varint.
fn varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

/// Writes [`encode`]'s bytes.
pub fn write<W: Write>(cohorts: &[Option<&CohortBands>], mut w: W) -> std::io::Result<()> {
    w.write_all(&encode(cohorts))
}

/// The words of a histograms file's payload, read in order.
struct Cursor<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl Cursor<'_> {
    fn take(&mut self, n: usize) -> Result<&[u8], String> {
        let b = self.bytes.get(self.at..self.at + n).ok_or("it ends early (truncated?)")?;
        self.at += n;
        Ok(b)
    }

    fn u64(&mut self) -> Result<u64, String> {
        let b = self.take(8)?;
        Ok(u64::from_le_bytes(std::array::from_fn(|i| b[i])))
    }

    fn varint(&mut self) -> Result<u64, String> {
        let mut v = 0u64;
        for shift in (0..64).step_by(7) {
            let b = self.take(1)?[0];
            v |= u64::from(b & 0x7f) << shift;
            if b < 0x80 {
                return Ok(v);
            }
        }
        Err("a varint longer than 64 bits".into())
    }
}

/// Reads the bytes of a histograms file of a trial with `cohorts` cohorts whose band grid is
/// `grid`; the message says what is wrong.
pub fn decode(bytes: &[u8], cohorts: usize, grid: BandGrid) -> Result<Vec<Option<CohortBands>>, String> {
    let body = bytes
        .len()
        .checked_sub(32)
        .filter(|&n| n >= MAGIC.len() + 8)
        .ok_or_else(|| format!("{} bytes: too short for a histograms file (truncated?)", bytes.len()))?;
    let (payload, digest) = bytes.split_at(body);
    if &payload[..MAGIC.len()] != MAGIC {
        return Err("not a histograms file of this aptrial version (its first bytes differ)".into());
    }
    if Sha256::digest(payload).as_slice() != digest {
        return Err("its checksum does not match its contents (truncated or damaged)".into());
    }
    let mut r = Cursor { bytes: payload, at: MAGIC.len() };
    let n = r.u64()?;
    if n != cohorts as u64 {
        return Err(format!("it holds {n} cohorts; the trial has {cohorts}"));
    }
    let mut out = Vec::with_capacity(cohorts);
    for i in 0..cohorts {
        match r.u64()? {
            0 => out.push(None),
            1 => {
                let got = (r.u64()?, r.u64()?, r.u64()?);
                if got != (grid.samples as u64, grid.band_every as u64, grid.times as u64) {
                    return Err(format!(
                        "cohort {i}: its time grid ({} samples, {} per bin, {} bins) is not the trial's ({} samples, {} per bin, {} bins)",
                        got.0, got.1, got.2, grid.samples, grid.band_every, grid.times
                    ));
                }
                let len = grid.times * BAND_BUCKETS;
                let nonzero = r.u64()?;
                if nonzero > len as u64 {
                    return Err(format!("cohort {i}: {nonzero} nonzero counts in {len} buckets"));
                }
                let mut counts = vec![0u32; len];
                let mut at = 0u64;
                for _ in 0..nonzero {
                    at = at.saturating_add(r.varint()?);
                    let c = u32::try_from(r.varint()?).map_err(|_| format!("cohort {i}: a count beyond 32 bits"))?;
                    let slot =
                        counts.get_mut(at as usize).ok_or_else(|| format!("cohort {i}: a count past its buckets"))?;
                    *slot = c;
                    at += 1;
                }
                out.push(Some(CohortBands { grid, counts, inconsistent: false }));
            }
            k => return Err(format!("cohort {i}: expected 0 or 1 before its histograms, found {k}")),
        }
    }
    if r.at != payload.len() {
        return Err(format!("{} bytes after the last cohort", payload.len() - r.at));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bands(grid: BandGrid, salt: u32) -> CohortBands {
        let mut b = CohortBands::new(grid);
        for (i, c) in b.counts.iter_mut().enumerate() {
            let h = (i as u32).wrapping_mul(2_654_435_761).wrapping_add(salt);
            // mostly empty, some large
            *c = if h.is_multiple_of(3) {
                h % 1000
            } else if h % 17 == 1 {
                u32::MAX - h % 7
            } else {
                0
            };
        }
        b
    }

    #[test]
    fn round_trip_and_damage() {
        let grid = BandGrid::new(300);
        let (a, b) = (bands(grid, 1), bands(grid, 2));
        let bytes = encode(&[Some(&a), None, Some(&b)]);
        assert_eq!(decode(&bytes, 3, grid), Ok(vec![Some(a.clone()), None, Some(b.clone())]));
        // truncated, damaged, another grid, another cohort count
        assert!(decode(&bytes[..bytes.len() - 1], 3, grid).unwrap_err().contains("checksum"));
        assert!(decode(&bytes[..20], 3, grid).unwrap_err().contains("too short"));
        let mut bad = bytes.clone();
        bad[100] ^= 1;
        assert!(decode(&bad, 3, grid).unwrap_err().contains("checksum"));
        assert!(decode(&bytes, 3, BandGrid::new(301)).unwrap_err().contains("time grid"));
        assert!(decode(&bytes, 2, grid).unwrap_err().contains("3 cohorts"));
        let mut magic = bytes;
        magic[0] = b'A';
        assert!(decode(&magic, 3, grid).is_err());
    }
}
