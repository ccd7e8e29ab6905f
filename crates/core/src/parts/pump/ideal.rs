//! `ideal`: the pump delivers the command clamped to [0, u_max] (the cohort's
//! `u_max_u_per_h`), continuously and at once. WGSL twin: shaders/parts/pump/ideal.wgsl.

use crate::error::TrialError;
use crate::parts::env::Env;
use crate::parts::fields::Elem;
use crate::parts::{Empty, Grid, NoParams, Part, PartCx, Pump};
use crate::sim::real::Real;
use crate::sim::sampling::LaneSpec;

pub struct IdealPump;

crate::fields! {
    /// The pump's maximum, µU/min.
    pub struct IdealPumpNominal { u_max }
}

impl Part for IdealPump {
    const KIND: &'static str = "ideal";
    const ABOUT: &'static str = "delivers the command clamped to [0, u_max_u_per_h], continuously";
    const FIELDS: &'static [&'static str] = &[];
    const WGSL: &'static str = include_str!("../../../../../shaders/parts/pump/ideal.wgsl");
    type File = NoParams;
    type Config = NoParams;
    type Nominal<T: Elem> = IdealPumpNominal<T>;
    type Lane<T: Elem> = Empty<T>;
    type State<T: Elem> = Empty<T>;

    fn resolve(_: &PartCx, file: NoParams) -> Result<NoParams, TrialError> {
        Ok(file)
    }
}

impl Pump for IdealPump {
    fn nominal(env: &Env, _: &NoParams) -> IdealPumpNominal<f64> {
        IdealPumpNominal { u_max: env.u_max_uu_per_min }
    }
    fn lane(_: &Env, _: &LaneSpec) -> Empty<f64> {
        Empty::new()
    }
    fn initial(_: &Env, _: &LaneSpec) -> Empty<f64> {
        Empty::new()
    }
    /// max then min, not clamp: the WGSL twin's order, and no panic path. WGSL twin:
    /// `pump_deliver`.
    #[inline(always)]
    fn deliver<T: Real>(n: &IdealPumpNominal<T>, _: &Empty<T>, _: &Empty<T>, command: T) -> T {
        #[allow(clippy::manual_clamp)]
        let u = command.max(T::ZERO).min(n.u_max);
        u
    }
    /// The request, if positive, at once. WGSL twin: `pump_bolus`.
    #[inline(always)]
    fn bolus<T: Real>(_: &IdealPumpNominal<T>, s: &Empty<T>, uu: T) -> (T, Empty<T>) {
        (uu.max(T::ZERO), *s)
    }
    #[inline(always)]
    fn step<T: Real>(_: &IdealPumpNominal<T>, _: &Grid<T>, _: &Empty<T>, s: &Empty<T>, _: T) -> Empty<T> {
        *s
    }
    #[inline(always)]
    fn in_box<T: Real>(_: &Empty<T>) -> bool {
        true
    }
}
