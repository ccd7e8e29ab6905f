//! Per-lane parameters and initial states from a counter-based random stream keyed by
//! (seed, cohort index, lane index): lane k is the same whatever the lane or thread count. (The
//! lane index is its patient's, `Cohort::patient`, where a cohort's lanes repeat its patients.)

use crate::parts::model::Draws;
use crate::parts::model::ivp::params::Params;
use crate::trial::{Cohort, Trial};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

/// One lane's perturbed plant and initial plant state [x1, x2, x3, x4].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LaneSpec {
    /// The lane's index in its cohort.
    pub index: usize,
    /// Its virtual patient (`Cohort::patient`: the index itself unless the cohort's lanes repeat
    /// its patients): the counter of its random draws (`random::draw`).
    pub patient: usize,
    pub params: Params,
    pub x0: [f64; 4],
}

/// Domain-separation tag in the key, so other streams keyed by the same seed never collide.
const STREAM_TAG: &[u8; 8] = b"aptrial1";

/// The stream of one lane: ChaCha8 keyed by (seed, cohort, tag), stream id = lane index.
fn stream(seed: u64, cohort: usize, lane: usize) -> ChaCha8Rng {
    let mut key = [0u8; 32];
    key[..8].copy_from_slice(&seed.to_le_bytes());
    key[8..16].copy_from_slice(&(cohort as u64).to_le_bytes());
    key[16..24].copy_from_slice(STREAM_TAG);
    let mut rng = ChaCha8Rng::from_seed(key);
    rng.set_stream(lane as u64);
    rng
}

/// A uniform number in [0, 1) with 53 random bits.
fn uniform01(rng: &mut ChaCha8Rng) -> f64 {
    (rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// Lane `lane` of cohort `c`, from what its model draws (`Parts::draws`). Always draws 8
/// parameter factors then 4 initial values, in `PARAM_NAMES` and x1..x4 order, whether or not
/// they vary, so adding variability to one parameter does not reshuffle the others.
pub fn lane(trial: &Trial, c: &Cohort, lane: usize) -> LaneSpec {
    lane_of(trial.seed, c, &c.parts.draws(), lane)
}

fn lane_of(seed: u64, c: &Cohort, d: &Draws, lane: usize) -> LaneSpec {
    let patient = c.patient(lane);
    let mut rng = stream(seed, c.index, patient);
    let nominal = d.nominal.map_or([0.0; 8], |p| p.to_array());
    let half = d.half;
    let mut p = [0.0; 8];
    for j in 0..8 {
        let u = uniform01(&mut rng);
        p[j] = nominal[j] * (1.0 + half[j] * (2.0 * u - 1.0));
    }
    let mut x0 = [0.0; 4];
    for (j, x) in x0.iter_mut().enumerate() {
        *x = d.initial[j].at(uniform01(&mut rng));
    }
    LaneSpec { index: lane, patient, params: Params::from_array(p), x0 }
}

/// Every lane of cohort `c`, in lane order (in parallel).
pub fn cohort(trial: &Trial, c: &Cohort) -> Vec<LaneSpec> {
    lanes(trial, c, 0..c.lanes)
}

/// Lanes `range` of cohort `c` (a shard's slice), in lane order (in parallel). The engines take
/// such a run of consecutive lanes: its first spec's index is the slice's first lane.
pub fn lanes(trial: &Trial, c: &Cohort, range: std::ops::Range<usize>) -> Vec<LaneSpec> {
    let d = c.parts.draws();
    range.into_par_iter().map(|k| lane_of(trial.seed, c, &d, k)).collect()
}
