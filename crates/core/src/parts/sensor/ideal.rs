//! `ideal`: the sensor reads plasma glucose exactly (y = x1), as in the paper.
//! WGSL twin: shaders/parts/sensor/ideal.wgsl.

use crate::error::TrialError;
use crate::parts::env::Env;
use crate::parts::fields::Elem;
use crate::parts::{Empty, Grid, NoParams, Part, PartCx, Sensor};
use crate::sim::real::Real;
use crate::sim::sampling::LaneSpec;

pub struct IdealSensor;

impl Part for IdealSensor {
    const KIND: &'static str = "ideal";
    const ABOUT: &'static str = "reads plasma glucose exactly, no noise and no lag";
    const FIELDS: &'static [&'static str] = &[];
    const WGSL: &'static str = include_str!("../../../../../shaders/parts/sensor/ideal.wgsl");
    type File = NoParams;
    type Config = NoParams;
    type Nominal<T: Elem> = Empty<T>;
    type Lane<T: Elem> = Empty<T>;
    type State<T: Elem> = Empty<T>;

    fn resolve(_: &PartCx, file: NoParams) -> Result<NoParams, TrialError> {
        Ok(file)
    }
}

impl Sensor for IdealSensor {
    fn nominal(_: &Env, _: &NoParams) -> Empty<f64> {
        Empty::new()
    }
    fn lane(_: &Env, _: &NoParams, _: &LaneSpec) -> Empty<f64> {
        Empty::new()
    }
    fn initial(_: &Env, _: &NoParams, _: &LaneSpec, _: f64) -> Empty<f64> {
        Empty::new()
    }
    /// WGSL twin: `sensor_measure`.
    #[inline(always)]
    fn measure<T: Real>(_: &Empty<T>, _: &Empty<T>, _: &Empty<T>, g: T) -> T {
        g
    }
    #[inline(always)]
    fn step<T: Real>(_: &Empty<T>, _: &Grid<T>, _: &Empty<T>, s: &Empty<T>, _: T) -> Empty<T> {
        *s
    }
    #[inline(always)]
    fn in_box<T: Real>(_: &Empty<T>) -> bool {
        true
    }
}
