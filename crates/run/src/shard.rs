//! Deterministic slices of a trial (`aptrial run --shard I/N`): shard I of N runs, in every cohort,
//! the lanes [⌊I·L/N⌋, ⌊(I+1)·L/N⌋) of the cohort's L; lane k is lane k whatever the split (its
//! draws are keyed by its index), so the shards together are the whole trial, lane for lane.

use crate::error::{Error, Result};
use crate::trial::Trial;
use crate::trial::limits::MAX_SHARDS;
use serde::{Deserialize, Serialize};
use std::ops::Range;

/// One slice of N.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    /// 0-based: 0 to count − 1 (Slurm's `SLURM_ARRAY_TASK_ID` of `--array=0-(N-1)`).
    pub index: usize,
    pub count: usize,
}

impl Shard {
    /// The whole trial as one shard.
    pub const WHOLE: Shard = Shard { index: 0, count: 1 };

    /// Parses `I/N` (the `--shard` option): 0 ≤ I < N ≤ [`MAX_SHARDS`].
    pub fn parse(s: &str) -> std::result::Result<Shard, String> {
        let expected = format!("expected I/N with 0 <= I < N <= {MAX_SHARDS} (I counts from 0), found `{s}`");
        let (i, n) = s.split_once('/').ok_or_else(|| expected.clone())?;
        let (Ok(index), Ok(count)) = (i.trim().parse::<usize>(), n.trim().parse::<usize>()) else {
            return Err(expected);
        };
        if count == 0 || count > MAX_SHARDS || index >= count {
            return Err(expected);
        }
        Ok(Shard { index, count })
    }

    /// [`Shard::parse`] as a usage error of `--shard`.
    pub fn from_option(s: &str) -> Result<Shard> {
        Shard::parse(s).map_err(|message| Error::Usage { option: "--shard".into(), message })
    }

    /// The lanes of a cohort of `lanes` lanes that this shard runs.
    pub fn range(self, lanes: usize) -> Range<usize> {
        let at = |i: usize| ((i as u128 * lanes as u128) / self.count as u128) as usize;
        at(self.index)..at(self.index + 1)
    }

    /// This shard's range of every cohort of `trial`, in cohort order.
    pub fn ranges(self, trial: &Trial) -> Vec<Range<usize>> {
        trial.cohorts.iter().map(|c| self.range(c.lanes)).collect()
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_and_rejects() {
        assert_eq!(Shard::parse("0/1"), Ok(Shard::WHOLE));
        assert_eq!(Shard::parse("2/3"), Ok(Shard { index: 2, count: 3 }));
        for bad in ["3/3", "1", "a/b", "0/0", "-1/3", "1/2/3", "", "/", "0/1000001"] {
            assert!(Shard::parse(bad).is_err(), "{bad}");
        }
    }

    /// The slices of any split are disjoint, in order and cover every lane; sizes differ by at
    /// most one.
    #[test]
    fn slices_cover_every_lane_once() {
        for lanes in [0usize, 1, 2, 7, 10, 1000, 333_334] {
            for count in [1usize, 2, 3, 4, 7, 13, 1000] {
                let mut next = 0;
                let (mut lo, mut hi) = (usize::MAX, 0);
                for index in 0..count {
                    let r = Shard { index, count }.range(lanes);
                    assert_eq!(r.start, next, "lanes {lanes} count {count} index {index}");
                    next = r.end;
                    lo = lo.min(r.len());
                    hi = hi.max(r.len());
                }
                assert_eq!(next, lanes);
                assert!(hi - lo <= 1, "lanes {lanes} count {count}: sizes {lo}..{hi}");
            }
        }
    }
}
