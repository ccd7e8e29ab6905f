//! The bin pass that turns the kernel's per-lane samples into the histograms: on a GPU one of
//! the two entry points of shaders/bands.wgsl, on a software adapter the host ([`count`], their
//! Rust twin); how many samples a dispatch may record, and the grid of bin workgroups.

use super::layout::NO_SAMPLE;
use super::layout::{BAND_SAMPLES_BYTES, BIN_LANES, BIN_ROWS, MAX_BIN_LANES, ROW_WORDS};
use crate::metrics::bands::{BAND_BUCKETS, CohortBands, GLUCOSE_BUCKETS, INSULIN_BUCKETS};
use rayon::prelude::*;

/// The fewest lanes per chunk [`software_chunk_lanes`] gives: enough workgroups for every thread
/// of a software adapter.
pub const MIN_SOFTWARE_CHUNK_LANES: usize = 16384;

/// Who counts the samples a dispatch wrote (`--gpu-binning`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Binning {
    /// Workgroups of atomic counters in workgroup memory (`bands_shared`), then one global add
    /// per bucket met: native on a GPU.
    Shared,
    /// Workgroups of a row of 16-bit counters per invocation, no atomics (`bands_private`).
    #[value(name = "private")]
    PrivateRows,
    /// The host, from the samples read back after each dispatch (binning::count): on a software
    /// adapter every shader access to a lane's own address is a scalar loop over the
    /// invocations, so either entry point costs about 15 ns per lane and sample on lavapipe, as
    /// the global atomics did; the host counts one in about 1 ns.
    Host,
}

impl Binning {
    pub const ALL: [Binning; 3] = [Binning::Shared, Binning::PrivateRows, Binning::Host];

    /// Shared counters on a GPU, the host on a software adapter (whose memory is the host's).
    pub fn for_adapter(hardware: bool) -> Binning {
        if hardware { Binning::Shared } else { Binning::Host }
    }

    /// The bin pass's entry point (none: the host counts).
    pub fn entry_point(self) -> Option<&'static str> {
        match self {
            Binning::Shared => Some("bands_shared"),
            Binning::PrivateRows => Some("bands_private"),
            Binning::Host => None,
        }
    }

    /// The workgroup memory its entry point uses.
    pub fn workgroup_bytes(self) -> u32 {
        match self {
            Binning::Shared => BAND_BUCKETS as u32 * 4,
            Binning::PrivateRows => BIN_ROWS * ROW_WORDS * 4,
            Binning::Host => 0,
        }
    }
}

/// Copies of the histogram a row of samples is counted into ([`count`]).
const COPIES: usize = 4;

/// Adds the samples of one dispatch to `h`: `samples[s * stride + i]` is lane i's sample
/// `first + s` (i < lanes), packed as shaders/bands.wgsl reads it. Twin of `bands_shared` and
/// `bands_private`, the same counts. Per sample in parallel, then added in order. Err (a
/// defect) for a bucket out of range.
pub fn count(h: &mut CohortBands, samples: &[u32], stride: usize, lanes: usize, first: usize) -> Result<(), String> {
    let rows: Vec<Result<Vec<u32>, String>> = samples
        .par_chunks(stride.max(1))
        .map(|row| {
            // lane i counts into copy i % COPIES: consecutive lanes in one bucket (a third of
            // the samples are in insulin bucket 0) then do not wait on each other's add
            let mut c = vec![0u32; COPIES * BAND_BUCKETS];
            for (i, &v) in row[..lanes.min(row.len())].iter().enumerate() {
                if v == NO_SAMPLE {
                    continue;
                }
                let (g, u) = ((v & 0xffff) as usize, (v >> 16) as usize);
                if g >= GLUCOSE_BUCKETS || u >= INSULIN_BUCKETS {
                    return Err(format!("a sample of buckets ({g}, {u}) is out of range"));
                }
                let copy = &mut c[(i % COPIES) * BAND_BUCKETS..][..BAND_BUCKETS];
                copy[g] += 1;
                copy[GLUCOSE_BUCKETS + u] += 1;
            }
            let (sum, rest) = c.split_at_mut(BAND_BUCKETS);
            for copy in rest.chunks_exact(BAND_BUCKETS) {
                for (a, b) in sum.iter_mut().zip(copy) {
                    *a += b;
                }
            }
            c.truncate(BAND_BUCKETS);
            Ok(c)
        })
        .collect();
    for (s, row) in rows.into_iter().enumerate() {
        let row = row?;
        if (first + s) / h.grid.band_every.max(1) >= h.grid.times {
            return Err(format!("sample {} is past the trial's {}", first + s, h.grid.samples));
        }
        let bin = h.time_bin_mut(first + s);
        for (a, b) in bin.iter_mut().zip(&row) {
            *a += b;
        }
    }
    Ok(())
}

/// Lanes per bin workgroup: `asked` (default [`BIN_LANES`]) within [1, MAX_BIN_LANES], and
/// enough that `lanes` lanes need at most `max_groups` workgroups along x.
pub fn bin_lanes(asked: Option<u32>, lanes: usize, max_groups: u32) -> u32 {
    let least = lanes.div_ceil(max_groups.max(1) as usize).min(MAX_BIN_LANES as usize) as u32;
    asked.unwrap_or(BIN_LANES).clamp(1, MAX_BIN_LANES).max(least)
}

/// The most samples one dispatch of chunks of `cap` lanes may record: its `band_samples` within
/// [`BAND_SAMPLES_BYTES`] and `binding_limit`, at least one, at most `max_groups` (the bin
/// pass's workgroups along y) and `samples` (the trial's).
pub fn max_dispatch_samples(cap: usize, binding_limit: u64, max_groups: u32, samples: usize) -> usize {
    let bytes = (BAND_SAMPLES_BYTES as u64).min(binding_limit) as usize;
    (bytes / (4 * cap.max(1))).clamp(1, (max_groups.max(1) as usize).min(samples.max(1)))
}

/// The most lanes per chunk on a software adapter when recording histograms: as many as let one
/// dispatch record all `samples` of the trial (a multiple of `wg`), but at least
/// [`MIN_SOFTWARE_CHUNK_LANES`] (longer trials then split into dispatches).
pub fn software_chunk_lanes(samples: usize, binding_limit: u64, wg: usize) -> usize {
    let bytes = (BAND_SAMPLES_BYTES as u64).min(binding_limit) as usize;
    (bytes / (4 * samples.max(1))).max(MIN_SOFTWARE_CHUNK_LANES) / wg.max(1) * wg.max(1)
}

/// The sample instants (multiples of `sample_every` below `samples · sample_every`) in steps
/// [begin, end): the samples a dispatch over them records.
pub fn samples_between(begin: usize, end: usize, sample_every: usize, samples: usize) -> usize {
    let se = sample_every.max(1);
    let k = |n: usize| n.div_ceil(se).min(samples);
    k(end).saturating_sub(k(begin))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn samples_between_counts_the_instants() {
        for se in 1..8 {
            for samples in [0, 1, 5, 40] {
                for b in 0..50 {
                    for e in b..60 {
                        let brute = (b..e).filter(|n| n % se == 0 && n / se < samples).count();
                        assert_eq!(samples_between(b, e, se, samples), brute, "{se} {samples} {b} {e}");
                    }
                }
            }
        }
    }

    #[test]
    fn the_sample_buffer_and_the_grid_stay_bounded() {
        assert_eq!(max_dispatch_samples(1_000_000, u64::MAX, 65535, 288), 67);
        assert_eq!(max_dispatch_samples(1000, u64::MAX, 65535, 288), 288);
        assert_eq!(max_dispatch_samples(100_000_000, u64::MAX, 65535, 288), 1);
        assert_eq!(max_dispatch_samples(1000, 8000, 65535, 288), 2);
        assert_eq!(max_dispatch_samples(10, u64::MAX, 100, 288), 100);
        // a day of 5-minute samples in 128 MiB: 116 480 lanes (a multiple of 64)
        assert_eq!(software_chunk_lanes(288, 128 << 20, 64), 116_480);
        assert_eq!(software_chunk_lanes(288 * 100, 128 << 20, 64), MIN_SOFTWARE_CHUNK_LANES);
        assert_eq!(bin_lanes(None, 1_000_000, 65535), BIN_LANES);
        assert_eq!(bin_lanes(Some(0), 100, 65535), 1);
        assert_eq!(bin_lanes(Some(1), 1_000_000, 65535), 16);
        assert_eq!(bin_lanes(Some(u32::MAX), 10, 65535), MAX_BIN_LANES);
    }

    #[test]
    fn entry_points_fit_the_least_workgroup_memory() {
        assert_eq!(Binning::for_adapter(false), Binning::Host);
        assert_eq!(Binning::for_adapter(true), Binning::Shared);
        // both entry points fit WebGPU's least workgroup memory (16 KiB, 16352 bytes on GL)
        for b in Binning::ALL {
            assert!(b.workgroup_bytes() <= 16352, "{b:?}");
        }
    }

    #[test]
    fn the_host_counts_living_samples_into_their_bins() {
        use crate::metrics::bands::BandGrid;
        let grid = BandGrid { samples: 6, band_every: 2, times: 3 };
        let mut h = CohortBands::new(grid);
        // samples 1 and 2 of 3 lanes in a buffer of stride 4 (the 4th slot is past the chunk)
        let pack = |g: u32, u: u32| g | (u << 16);
        let s = [pack(100, 0), NO_SAMPLE, pack(600, 399), 7, pack(100, 5), pack(101, 5), pack(100, 0), 7];
        assert_eq!(count(&mut h, &s, 4, 3, 1), Ok(()));
        let at = |t: usize, b: usize| h.counts[t * BAND_BUCKETS + b];
        // sample 1 is in bin 0, sample 2 in bin 1
        assert_eq!((at(0, 100), at(0, 600), at(0, GLUCOSE_BUCKETS), at(0, GLUCOSE_BUCKETS + 399)), (1, 1, 1, 1));
        assert_eq!((at(1, 100), at(1, 101), at(1, GLUCOSE_BUCKETS + 5), at(1, GLUCOSE_BUCKETS)), (2, 1, 2, 1));
        assert_eq!(h.counts.iter().sum::<u32>(), 2 * 5);
        assert!(count(&mut h, &[pack(601, 0)], 1, 1, 0).is_err());
        assert!(count(&mut h, &[pack(0, 400)], 1, 1, 0).is_err());
        assert!(count(&mut h, &[pack(0, 0)], 1, 1, 6).is_err());
    }
}
