//! Reading a run's buffers back to the host (copy → map → poll, or mapped where they live) and
//! into its results: each chunk's outcomes and final states, the whole run's histograms and
//! traces.

use super::{Context, GpuLoop};
use crate::backend::gpu::layout::{ACC_AT, STATUS_AT, block_at};
use crate::backend::gpu::run_plan::TraceSlots;
use crate::error::GpuError;
use crate::metrics::bands::{BAND_BUCKETS, BandGrid, CohortBands};
use crate::metrics::days::DAY_TIR_BINS;
use crate::sim::kernel::{ACC_FIELDS, Acc};
use crate::sim::real::Real;
use crate::sim::{CohortRun, LaneOutcome, LaneTrace};
use rayon::prelude::*;

/// A chunk's lanes: `n` of them, `states` state values each, in buffers of `cap` lanes.
#[derive(Clone, Copy)]
pub(super) struct ChunkLanes {
    pub n: usize,
    pub states: usize,
    pub cap: usize,
}

/// The buffers a run records into, read back at its end: the histograms (`bands`: the glucose
/// and insulin histograms' bytes, then the daily-TIR histograms', up to the total), counted on
/// the device (`on_device`) or by the host, and the traces (values).
pub(super) struct Recorded<'b> {
    pub bands: (&'b wgpu::Buffer, usize, usize),
    pub grid: BandGrid,
    pub traces: (&'b wgpu::Buffer, usize),
    pub on_device: bool,
}

impl Context {
    /// Copies the first `bytes` of each buffer to the host: copy → map → poll → read.
    pub(super) fn read_back<T: bytemuck::Pod + Send + Sync>(
        &self,
        what: &str,
        bufs: &[(&wgpu::Buffer, usize)],
    ) -> Result<Vec<Vec<T>>, GpuError> {
        self.read_back_with(what, bufs, |views| views.iter().map(|v| v.to_vec()).collect())
    }

    /// Copies the first `bytes` of each buffer to the host (copy → map → poll) and hands `f`
    /// the mapped values, one slice per buffer, without copying them out first.
    pub(super) fn read_back_with<T: bytemuck::Pod, R>(
        &self,
        what: &str,
        bufs: &[(&wgpu::Buffer, usize)],
        f: impl FnOnce(&[&[T]]) -> R,
    ) -> Result<R, GpuError> {
        use wgpu::BufferUsages as U;
        let mut enc = self.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some(what) });
        let labels: Vec<String> = (0..bufs.len()).map(|i| format!("{what} staging {i}")).collect();
        let staging: Vec<wgpu::Buffer> = bufs
            .iter()
            .zip(&labels)
            .map(|(&(b, bytes), label)| {
                let s = self.buffer(label, bytes, U::MAP_READ | U::COPY_DST);
                enc.copy_buffer_to_buffer(b, 0, &s, 0, bytes as u64);
                s
            })
            .collect();
        self.queue.submit([enc.finish()]);
        let mapped: Vec<(&wgpu::Buffer, usize)> = staging.iter().zip(bufs).map(|(s, &(_, bytes))| (s, bytes)).collect();
        let r = self.mapped(what, &mapped, f);
        self.recycle(labels.into_iter().zip(staging));
        r
    }

    /// Maps the first `bytes` of each (MAP_READ) buffer once the queue is idle and hands `f` the
    /// values, one slice per buffer; unmaps them after.
    pub(super) fn mapped<T: bytemuck::Pod, R>(
        &self,
        what: &str,
        bufs: &[(&wgpu::Buffer, usize)],
        f: impl FnOnce(&[&[T]]) -> R,
    ) -> Result<R, GpuError> {
        let (tx, rx) = std::sync::mpsc::channel();
        for &(s, bytes) in bufs {
            let tx = tx.clone();
            s.slice(..bytes as u64).map_async(wgpu::MapMode::Read, move |r| {
                let _ = tx.send(r);
            });
        }
        self.wait(what)?;
        let failed = bufs.iter().find_map(|_| match rx.try_recv() {
            Ok(Ok(())) => None,
            Ok(Err(e)) => Some(e.to_string()),
            Err(e) => Some(e.to_string()),
        });
        let r = match failed {
            None => self.view(what, bufs, f),
            Some(m) => Err(self.internal(what, m)),
        };
        for &(s, _) in bufs {
            s.unmap();
        }
        r
    }

    /// `f` over the mapped ranges of `bufs`, typed.
    pub(super) fn view<T: bytemuck::Pod, R>(
        &self,
        what: &str,
        bufs: &[(&wgpu::Buffer, usize)],
        f: impl FnOnce(&[&[T]]) -> R,
    ) -> Result<R, GpuError> {
        let mut views = Vec::with_capacity(bufs.len());
        for &(s, bytes) in bufs {
            views.push(s.slice(..bytes as u64).get_mapped_range().map_err(|e| self.internal(what, e.to_string()))?);
        }
        // mapped ranges are aligned to wgpu::MAP_ALIGNMENT (8 bytes): the casts hold
        let typed: Vec<&[T]> = views
            .iter()
            .map(|v| bytemuck::try_cast_slice::<u8, T>(v).map_err(|e| self.internal(what, e.to_string())))
            .collect::<Result<_, _>>()?;
        Ok(f(&typed))
    }

    /// The outcomes and final states of a chunk's lanes, appended to `run`.
    pub(super) fn read_outcomes<T: Real + bytemuck::Pod>(
        &self,
        run: &mut CohortRun,
        c: ChunkLanes,
        state: (&wgpu::Buffer, usize),
        acc: (&wgpu::Buffer, usize),
        dt_min: f64,
    ) -> Result<(), GpuError> {
        let what = "reading results back";
        let ChunkLanes { n, states: ns, cap } = c;
        let read = self.read_back_with::<T, _>(what, &[state, acc], |v| {
            let &[state, acc] = v else { return false };
            run.outcomes.par_extend((0..n).into_par_iter().map(|i| {
                let a = Acc::from_array(std::array::from_fn::<T, ACC_FIELDS, _>(|j| acc[block_at(ACC_AT + j, i, cap)]));
                LaneOutcome::from_lane(&a, acc[block_at(STATUS_AT, i, cap)], dt_min)
            }));
            run.final_states
                .par_extend((0..n * ns).into_par_iter().map(|k| state[block_at(k % ns, k / ns, cap)].to_f64()));
            true
        })?;
        if !read {
            return Err(self.internal(what, "wrong buffer count".into()));
        }
        Ok(())
    }

    /// The whole run's histograms (those the host counted are in `out` already), its daily-TIR
    /// histograms and its traces, read back into `out`.
    pub(super) fn read_recorded<T: Real + bytemuck::Pod>(
        &self,
        out: &mut [CohortRun],
        loops: &[GpuLoop<'_, T>],
        tr: &TraceSlots,
        r: Recorded<'_>,
    ) -> Result<(), GpuError> {
        let size = std::mem::size_of::<T>();
        let ((b_bands, band_bytes, bands_total), grid) = (r.bands, r.grid);
        let counts = self.read_back::<u32>("reading the histograms", &[(b_bands, bands_total)])?;
        let (bands, day_counts) = counts[0].split_at(band_bytes / 4);
        if r.on_device {
            let per = grid.times * BAND_BUCKETS;
            for (run, part) in out.iter_mut().zip(bands.chunks_exact(per)) {
                let mut h = CohortBands::new(grid);
                h.counts.copy_from_slice(part);
                run.bands = Some(h);
            }
        }
        for (run, part) in out.iter_mut().zip(day_counts.chunks_exact(DAY_TIR_BINS)) {
            run.day_tir = part.iter().map(|&c| u64::from(c)).collect();
        }
        if tr.slots == 0 {
            return Ok(());
        }
        let (b_traces, trace_len) = r.traces;
        let values = self.read_back::<T>("reading the traces", &[(b_traces, trace_len * size)])?;
        let per = grid.samples * tr.stride;
        for (ci, run) in out.iter_mut().enumerate() {
            let fields = loops[ci].lay.trace_fields();
            run.traces = (0..tr.traced[ci])
                .map(|k| {
                    let at = (tr.slot_base[ci] + k) * per;
                    let v = &values[0][at..at + per];
                    LaneTrace {
                        lane: tr.lane0[ci] + k,
                        fields,
                        values: v
                            .chunks_exact(tr.stride)
                            .flat_map(|s| s[..fields].iter().map(|x| x.to_f64()))
                            .collect(),
                    }
                })
                .collect();
        }
        Ok(())
    }
}
