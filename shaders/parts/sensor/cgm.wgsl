// The `cgm` sensor: the twin of src/parts/sensor/cgm.rs (read, measure, step, in_box), the same
// operation order.

// Twin: Cgm::read (sinh through one exp).
fn sensor_read(n: SensorNominal, p: SensorLane, s: SensorState, z: R) -> SensorState {
    let e = n.pacf * (s.e + z);
    let t = real_exp((e - n.gamma) * n.inv_delta);
    let eps = fma(n.lambda, R(0.5) * (t - R(1.0) / t), n.xi);
    let reading = min(max(floor(s.ig + eps + R(0.5)), n.lo), n.hi);
    return SensorState(s.ig, e, reading);
}

// Twin: Cgm::measure (the held reading).
fn sensor_measure(n: SensorNominal, p: SensorLane, s: SensorState, g: R) -> R {
    return s.reading;
}

// Twin: Cgm::step (RK4 of the interstitial delay with g held).
fn sensor_step(n: SensorNominal, gr: Grid, p: SensorLane, s: SensorState, g: R) -> SensorState {
    let k1 = (g - s.ig) * p.inv_tau;
    let k2 = (g - fma(gr.half_dt, k1, s.ig)) * p.inv_tau;
    var sum = fma(R(2.0), k2, k1);
    let k3 = (g - fma(gr.half_dt, k2, s.ig)) * p.inv_tau;
    sum = fma(R(2.0), k3, sum);
    let k4 = (g - fma(gr.dt, k3, s.ig)) * p.inv_tau;
    sum = fma(R(1.0), k4, sum);
    return SensorState(fma(gr.dt_6, sum, s.ig), s.e, s.reading);
}

// Twin: Cgm::in_box.
fn sensor_in_box(s: SensorState) -> bool {
    return SensorState_bounded(s);
}
