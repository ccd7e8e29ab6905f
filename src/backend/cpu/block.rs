//! A block of lanes in struct-of-arrays form: the parts' rows in one slab whose places are known
//! at run time ([`At`]), the engine's rows (held infusion and measurement, status,
//! accumulators) and the scratch rows through which one step's passes hand values to the next.

use crate::parts::Fields;
use crate::sim::kernel::{ACC_FIELDS, Acc};
use crate::sim::real::Real;

/// One value of every lane of a block; 64-byte aligned so a vector load never splits a line
/// at a row's start.
#[derive(Clone, Copy)]
#[repr(C, align(64))]
pub struct Row<T, const N: usize>(pub [T; N]);

impl<T: Real, const N: usize> Row<T, N> {
    pub const ZERO: Self = Row([T::ZERO; N]);
}

/// Where one part's values are: its per-lane values at `lane..lane + lanes` of the slab's lane
/// rows, its state at `state..state + states` of its state rows.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct At {
    pub lane: usize,
    pub lanes: usize,
    pub state: usize,
    pub states: usize,
}

/// The rows of one block of N lanes. Lanes past the real count are copies of the first one and
/// are dropped on output.
pub struct Block<T, const N: usize> {
    /// Every part's per-lane values (model, sensor, pump, controller), then every part's state
    /// in the same order, from `lanes_end` on.
    pub slab: Vec<Row<T, N>>,
    pub lanes_end: usize,
    /// Infusion (µU/min) and measurement (mg/dL) held since the last control instant.
    pub u: Row<T, N>,
    pub y: Row<T, N>,
    /// Negative while the lane is alive; else the step at which it was found outside the box.
    pub status: Row<T, N>,
    pub acc: [Row<T, N>; ACC_FIELDS],
    /// Scratch of one step: the model's glucose, the glucose the metrics count, the sensor's
    /// measurement, the controller's command or bolus, the pump's bolus, a meal's grams and
    /// announced grams, the reading's normal deviate, the circadian amplitude scale.
    pub g: Row<T, N>,
    pub mg: Row<T, N>,
    pub ym: Row<T, N>,
    pub cmd: Row<T, N>,
    pub given: Row<T, N>,
    pub grams: Row<T, N>,
    pub announced: Row<T, N>,
    pub z: Row<T, N>,
    pub scale: [T; N],
    /// The lanes a meal or bolus pass applies to; the lanes inside every part's box.
    pub mask: [bool; N],
    pub ok: [bool; N],
    /// Each lane's virtual patient (the index of its draws).
    pub patient: [u32; N],
    /// The step's values every pass of it sees: the circadian profile's deviation, whether a
    /// reading draws and which draw it is, whether a sample starts a new day, the step (for the
    /// status).
    pub dev: T,
    pub draw: bool,
    pub draw_index: u32,
    pub new_day: bool,
    pub now: T,
}

impl<T: Real, const N: usize> Block<T, N> {
    /// A block with `rows` slab rows of which the first `lanes_end` are per-lane values.
    pub fn new(rows: usize, lanes_end: usize) -> Box<Self> {
        let empty = Acc::<T>::empty().to_array();
        Box::new(Block {
            slab: vec![Row::ZERO; rows],
            lanes_end,
            u: Row::ZERO,
            y: Row::ZERO,
            status: Row([T::c(crate::sim::ALIVE); N]),
            acc: std::array::from_fn(|j| Row([empty[j]; N])),
            g: Row::ZERO,
            mg: Row::ZERO,
            ym: Row::ZERO,
            cmd: Row::ZERO,
            given: Row::ZERO,
            grams: Row::ZERO,
            announced: Row::ZERO,
            z: Row::ZERO,
            scale: [T::ONE; N],
            mask: [false; N],
            ok: [true; N],
            patient: [0; N],
            dev: T::ZERO,
            draw: false,
            draw_index: 0,
            new_day: false,
            now: T::ZERO,
        })
    }

    /// The part at `at`: its per-lane rows and its state rows (exactly `at.lanes`, `at.states`
    /// long, so a constant index into them needs no check in the lane loop).
    #[inline(always)]
    pub fn part(&mut self, at: At) -> (&[Row<T, N>], &mut [Row<T, N>]) {
        let (lanes, states) = self.slab.split_at_mut(self.lanes_end);
        let lane = lanes.get(at.lane..at.lane + at.lanes).unwrap_or(&[]);
        let state = states.get_mut(at.state..at.state + at.states).unwrap_or(&mut []);
        (lane, state)
    }

    /// The state rows (every part's), read only.
    pub fn states(&self) -> &[Row<T, N>] {
        self.slab.get(self.lanes_end..).unwrap_or(&[])
    }

    #[inline(always)]
    pub fn alive(&self, i: usize) -> bool {
        self.status.0[i] < T::ZERO
    }

    #[inline(always)]
    pub fn lane_acc(&self, i: usize) -> Acc<T> {
        Acc::from_array(std::array::from_fn(|j| self.acc[j].0[i]))
    }

    #[inline(always)]
    pub fn set_acc(&mut self, i: usize, a: &Acc<T>) {
        for (j, v) in a.to_array().into_iter().enumerate() {
            self.acc[j].0[i] = v;
        }
    }

    /// Lane i's values as f64 at slab rows `at..at + v.len()`.
    pub fn write(&mut self, at: usize, i: usize, v: &[f64]) {
        for (row, &x) in self.slab.iter_mut().skip(at).zip(v) {
            row.0[i] = T::c(x);
        }
    }
}

/// Lane i's values of `rows` as `F` (`rows` is `F::LEN` long: [`Block::part`]).
#[inline(always)]
pub fn get<T: Real, F: Fields<Elem = T>, const N: usize>(rows: &[Row<T, N>], i: usize) -> F {
    F::from_fn(|k| rows[k].0[i])
}

/// Stores `v` as lane i's values of `rows`.
#[inline(always)]
pub fn put<T: Real, F: Fields<Elem = T>, const N: usize>(rows: &mut [Row<T, N>], i: usize, v: &F) {
    v.for_each(|k, e| rows[k].0[i] = e);
}
