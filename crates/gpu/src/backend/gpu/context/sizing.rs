//! A GPU run's sizes worked out before anything is allocated: lanes per chunk, the chunks, the
//! buffers' bytes, the bin pass, the dispatches' bounds and the entry points' variant, from the
//! trial, the cohorts' loops and what the adapter allows. Pure: tested without an adapter.

use super::super::binning::{self, Binning};
use super::super::bodies::{Record, Variant};
use super::super::layout::{self, LaneBuffer, LoopLayout, WORKGROUP_SIZE};
use super::Chunking;
use crate::error::GpuError;
use crate::metrics::bands::{BAND_BUCKETS, BandGrid};
use crate::metrics::days::{self, DAY_TIR_BINS};
use crate::sim::kernel::day_samples;
use crate::sim::{Precision, Recording};
use crate::trial::Trial;
use crate::trial::limits::DAY_MIN;

/// What the adapter allows, as the sizes need it.
#[derive(Clone, Debug)]
pub struct AdapterFacts {
    /// The adapter's name, for errors.
    pub label: String,
    pub hardware: bool,
    pub precision: Precision,
    /// The largest storage binding (and buffer) in bytes.
    pub binding_limit: u64,
    pub max_groups: u32,
    pub workgroup_bytes: u32,
}

impl AdapterFacts {
    /// The most lanes one chunk may hold when a lane's largest per-lane buffer has `blocks`
    /// vec4s: every per-lane buffer within the binding limit, one dispatch within the
    /// workgroup-count limit; a multiple of the workgroup size.
    pub fn max_chunk_lanes(&self, blocks: usize) -> usize {
        let per_lane = (blocks.max(1) * 4 * layout::real_size(self.precision)) as u64;
        let by_memory = (self.binding_limit / per_lane) as usize;
        let wg = WORKGROUP_SIZE as usize;
        let by_groups = self.max_groups as usize * wg;
        by_memory.min(by_groups) / wg * wg
    }

    fn too_small(&self, message: String) -> GpuError {
        GpuError::TooSmall { adapter: self.label.clone(), message }
    }
}

/// One run's sizes.
#[derive(Clone, Debug, PartialEq)]
pub struct RunPlan {
    /// Lanes per chunk: the per-lane buffers' stride.
    pub cap: usize,
    /// vec4 blocks per lane of each per-lane buffer (the run's widest loop's).
    pub plant_blocks: usize,
    pub state_blocks: usize,
    pub acc_blocks: usize,
    /// Chunks of one cohort each, in trial order: (cohort position, first lane, end).
    pub chunks: Vec<(usize, usize, usize)>,
    /// Samples one dispatch may record, and the bytes of the buffer they go to.
    pub dispatch_samples: usize,
    pub samples_bytes: usize,
    pub binning: Binning,
    pub bin_lanes: u32,
    /// Whether the histograms are counted on the device.
    pub on_device: bool,
    /// The histograms' bytes, then the daily-TIR histograms' after them.
    pub band_bytes: usize,
    pub bands_total: usize,
    /// Samples of a day, and of a day the daily TIR records (0: none).
    pub day_samples: u32,
    pub day_tir_samples: u32,
    /// Values of the traces buffer and of one sample of a traced lane.
    pub trace_len: usize,
    pub trace_stride: usize,
    pub nominal_vec4: usize,
    /// A dispatch's target duration and most steps.
    pub target_ms: f64,
    pub max_steps: usize,
    pub variant: Variant,
}

impl RunPlan {
    /// The sizes for `lanes[i]` lanes of the cohort whose loop is `loops[i]`, with `slots`
    /// traced lanes in all.
    pub fn new(
        trial: &Trial,
        loops: &[&LoopLayout],
        lanes: &[usize],
        slots: usize,
        chunking: &Chunking,
        rec: &Recording,
        facts: &AdapterFacts,
    ) -> Result<RunPlan, GpuError> {
        let grid = BandGrid::new(trial.samples_per_lane);
        let blocks = |b: LaneBuffer| loops.iter().map(|lay| b.blocks(lay)).max().unwrap_or(1);
        let cap = chunk_lanes(grid, lanes, chunking, rec, facts, LaneBuffer::ALL.iter().map(|&b| blocks(b)).max())?;
        let dispatch_samples = binning::max_dispatch_samples(cap, facts.binding_limit, facts.max_groups, grid.samples);
        let binning = chunking.binning.unwrap_or_else(|| Binning::for_adapter(facts.hardware));
        let on_device = rec.bands && binning != Binning::Host;
        let band_bytes = if on_device { lanes.len() * grid.times * BAND_BUCKETS * 4 } else { 0 };
        let day = day_samples(trial.sample_period_min) as u32;
        let day_tir = if days::records(day) { day } else { 0 };
        // a bin's 32-bit counter holds at most every lane-day of a cohort
        let most = lanes.iter().copied().max().unwrap_or(0) as u64 * ((trial.duration_min / DAY_MIN) as u64 + 1);
        if day_tir > 0 && most >= 1 << 32 {
            return Err(facts.too_small(format!(
                "the daily-TIR histogram's 32-bit counters can't hold {most} lane-days of one cohort: run it in shards \
                 (--shard) or on the CPU"
            )));
        }
        if rec.bands && binning.workgroup_bytes() > facts.workgroup_bytes {
            return Err(facts.too_small(format!(
                "the bin pass's {} needs {} bytes of workgroup memory; the adapter has {} (--gpu-binning shared needs {})",
                binning.entry_point().unwrap_or("host"),
                binning.workgroup_bytes(),
                facts.workgroup_bytes,
                Binning::Shared.workgroup_bytes()
            )));
        }
        let trace_stride = trace_stride(loops);
        let sched_every = trial.sample_every.max(1);
        // a dispatch records at most dispatch_samples samples: at most that many sample periods
        let band_steps = if rec.bands { dispatch_samples * sched_every } else { usize::MAX };
        let record = match (slots > 0, rec.bands) {
            (true, _) => Record::Traces,
            (false, true) => Record::Bands,
            (false, false) => Record::Nothing,
        };
        Ok(RunPlan {
            cap,
            plant_blocks: blocks(LaneBuffer::Plant),
            state_blocks: blocks(LaneBuffer::State),
            acc_blocks: blocks(LaneBuffer::Acc),
            chunks: chunks(lanes, cap),
            dispatch_samples,
            samples_bytes: if rec.bands { dispatch_samples * cap * 4 } else { 0 },
            binning,
            bin_lanes: binning::bin_lanes(chunking.bin_lanes, cap, facts.max_groups),
            on_device,
            band_bytes,
            bands_total: band_bytes + lanes.len() * DAY_TIR_BINS * 4,
            day_samples: day,
            day_tir_samples: day_tir,
            trace_len: slots * grid.samples * trace_stride,
            trace_stride,
            nominal_vec4: loops.iter().map(|lay| lay.nominal_vec4()).max().unwrap_or(1),
            target_ms: chunking.target_dispatch_ms.unwrap_or(if facts.hardware { 100.0 } else { 4000.0 }),
            max_steps: chunking.max_steps_per_dispatch.unwrap_or(usize::MAX).min(band_steps).max(1),
            variant: Variant { record, held: trial.control_every > 1 },
        })
    }

    /// Bytes of a chunk's per-lane buffer with `blocks` vec4s per lane, in precision `size`.
    pub fn lane_bytes(&self, blocks: usize, size: usize) -> usize {
        blocks * 4 * self.cap * size
    }
}

/// Values of one sample of a traced lane: the widest loop's trace fields.
pub fn trace_stride(loops: &[&LoopLayout]) -> usize {
    loops.iter().map(|lay| lay.trace_fields()).max().unwrap_or(2)
}

/// Lanes per chunk: the adapter's limit for the widest per-lane buffer, `--gpu-max-lanes-per-chunk`,
/// on a software adapter recording histograms few enough that one dispatch records the whole
/// trial (it pays for every extra dispatch, about 35 steps of its lanes' work), and no more
/// than the run's lanes.
fn chunk_lanes(
    grid: BandGrid,
    lanes: &[usize],
    chunking: &Chunking,
    rec: &Recording,
    facts: &AdapterFacts,
    widest: Option<usize>,
) -> Result<usize, GpuError> {
    let wg = WORKGROUP_SIZE as usize;
    let mut cap = facts.max_chunk_lanes(widest.unwrap_or(1));
    if let Some(m) = chunking.max_lanes_per_chunk {
        cap = cap.min(m.max(wg) / wg * wg);
    }
    if rec.bands && !facts.hardware {
        cap = cap.min(binning::software_chunk_lanes(grid.samples, facts.binding_limit, wg));
    }
    cap = cap.min(lanes.iter().sum::<usize>().div_ceil(wg) * wg);
    if cap == 0 {
        return Err(facts.too_small(format!(
            "a storage binding of {} bytes can't hold one workgroup of lanes",
            facts.binding_limit
        )));
    }
    Ok(cap)
}

/// Chunks of at most `cap` lanes of one cohort each, in trial order.
fn chunks(lanes: &[usize], cap: usize) -> Vec<(usize, usize, usize)> {
    lanes
        .iter()
        .enumerate()
        .flat_map(|(ci, &n)| (0..n).step_by(cap.max(1)).map(move |a| (ci, a, (a + cap).min(n))))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn facts(binding_limit: u64, hardware: bool) -> AdapterFacts {
        AdapterFacts {
            label: "test".into(),
            hardware,
            precision: Precision::F32,
            binding_limit,
            max_groups: 65_535,
            workgroup_bytes: 32_768,
        }
    }

    #[test]
    fn chunks_cover_every_lane_once_in_trial_order() {
        assert_eq!(chunks(&[5, 0, 3], 2), vec![(0, 0, 2), (0, 2, 4), (0, 4, 5), (2, 0, 2), (2, 2, 3)]);
    }

    #[test]
    fn chunk_lanes_are_bounded_by_memory_groups_and_the_run() {
        let wg = WORKGROUP_SIZE as usize;
        let f = facts(1 << 20, true);
        // 16 bytes a block in f32: 2^20 / (10 blocks · 16 bytes) lanes, down to a workgroup multiple
        assert_eq!(f.max_chunk_lanes(10), (1 << 20) / 160 / wg * wg);
        let grid = BandGrid::new(288);
        let rec = Recording { bands: false, traces: 0 };
        let c = Chunking::default();
        let cap = chunk_lanes(grid, &[100], &c, &rec, &f, Some(10));
        assert!(matches!(cap, Ok(n) if n == 100usize.div_ceil(wg) * wg), "{cap:?}");
        let tiny = facts(8, true);
        assert!(matches!(chunk_lanes(grid, &[100], &c, &rec, &tiny, Some(10)), Err(GpuError::TooSmall { .. })));
    }
}
