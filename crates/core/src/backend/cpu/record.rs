//! What one block records at its sample instants: the cohort's histograms (shared by the blocks
//! of one rayon fold), the daily-TIR histogram and the traces of its first lanes. WGSL twin:
//! `record_bands`, `record_day` and `record_trace` in shaders/lanes.wgsl, called at a body's
//! sample instant.

use super::block::{Block, Row};
use super::{CpuReal, Engine};
use crate::metrics::bands::{CohortBands, GLUCOSE_BUCKETS};
use crate::metrics::days::{self, DAY_TIR_BINS, day_tir_bin};
use crate::sim::kernel::band_buckets;
use crate::sim::{EngineNominal, TRACE_ENGINE};
use std::ops::Range;

pub struct BlockRecorder<'a, T, const N: usize> {
    bands: Option<&'a mut CohortBands>,
    /// The cohort's daily-TIR histogram (`metrics::days`; shared like the bands).
    days: &'a mut [u64],
    /// Real lanes in the block (the rest are padding).
    lanes: usize,
    /// Per traced lane, its samples' values, sample-major.
    pub traces: Vec<Vec<T>>,
    /// Glucose (the metrics'), the sensor's measurement and liveness at the current sample
    /// instant (before its step).
    g: [T; N],
    y: [T; N],
    alive: [bool; N],
    /// The model's and the controller's state rows (of the block's slab), and their values at
    /// the instant.
    m_rows: Range<usize>,
    c_rows: Range<usize>,
    m: Vec<Row<T, N>>,
    c: Vec<Row<T, N>>,
}

impl<'a, T: CpuReal, const N: usize> BlockRecorder<'a, T, N> {
    pub fn new(
        en: &Engine<'_, T, N>,
        bands: Option<&'a mut CohortBands>,
        days: &'a mut [u64],
        lanes: usize,
        traced: usize,
    ) -> Self {
        let (m, c) = (&en.m.slot, &en.c.slot);
        let per = TRACE_ENGINE + m.states + c.states;
        let samples = en.sched.steps.div_ceil(en.sched.sample_every.max(1));
        BlockRecorder {
            bands,
            days,
            lanes,
            traces: (0..traced).map(|_| Vec::with_capacity(samples * per)).collect(),
            g: [T::ZERO; N],
            y: [T::ZERO; N],
            alive: [false; N],
            m_rows: m.place.state..m.place.state + m.states,
            c_rows: c.place.state..c.place.state + c.states,
            m: Vec::new(),
            c: Vec::new(),
        }
    }

    pub fn active(&self) -> bool {
        self.bands.is_some() || !self.traces.is_empty()
    }

    /// At a sample that starts a new day (after the box check, before its accumulation): each
    /// living lane's last day, when complete (`day` samples), into the daily-TIR histogram.
    /// WGSL twin: `record_day` in shaders/lanes.wgsl.
    pub fn fold_days(&mut self, b: &Block<T, N>, day: u32) {
        if self.days.len() != DAY_TIR_BINS || !days::records(day) {
            return;
        }
        for i in 0..self.lanes {
            let a = b.lane_acc(i);
            if b.alive(i) && a.day_n.to_f64() == day as f64 {
                self.days[day_tir_bin(a.day_in.to_f64() as u32, day)] += 1;
            }
        }
    }

    /// Before the sample's step: the state at the instant.
    pub fn before(&mut self, en: &Engine<'_, T, N>, b: &mut Block<T, N>) {
        // with metrics on the sensor, metric_glucose has left the measurement in `ym` already
        en.metric_glucose(b);
        self.g = b.mg.0;
        if !en.shared.engine.on_sensor {
            en.run(en.s.measure, &en.s.slot, b);
        }
        self.y = b.ym.0;
        self.alive = std::array::from_fn(|i| b.alive(i));
        if !self.traces.is_empty() {
            let states = &b.slab;
            self.m.clear();
            self.m.extend_from_slice(states.get(self.m_rows.clone()).unwrap_or(&[]));
            self.c.clear();
            self.c.extend_from_slice(states.get(self.c_rows.clone()).unwrap_or(&[]));
        }
    }

    /// After the sample's step: the infusion that step held; records sample `k`. The buckets are
    /// computed for the whole block first (a loop that vectorizes), then counted lane by lane.
    pub fn after(&mut self, e: &EngineNominal<T>, b: &Block<T, N>, k: usize) {
        let u = &b.u.0;
        if let Some(bands) = self.bands.as_deref_mut() {
            let mut gb = [0u32; N];
            let mut ub = [0u32; N];
            for i in 0..N {
                (gb[i], ub[i]) = band_buckets(e.u_bucket_scale, self.g[i], u[i]);
            }
            let hist = bands.time_bin_mut(k);
            for i in 0..self.lanes {
                if self.alive[i] {
                    hist[gb[i] as usize] += 1;
                    hist[GLUCOSE_BUCKETS + ub[i] as usize] += 1;
                }
            }
        }
        for (i, t) in self.traces.iter_mut().enumerate() {
            t.push(self.g[i]);
            t.push(u[i]);
            t.push(self.y[i]);
            t.extend(self.m.iter().map(|row| row.0[i]));
            t.extend(self.c.iter().map(|row| row.0[i]));
        }
    }
}
