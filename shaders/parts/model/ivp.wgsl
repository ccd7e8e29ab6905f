// The `ivp` patient model: the twin of crates/core/src/parts/model/ivp.rs (core_rhs, step, add_meal,
// in_box), the same operation order, every fused multiply-add explicit. ModelLane, ModelState,
// ModelNominal, Grid and the generated helpers (IvpCore_axpy) come from the prelude
// (crates/gpu/src/backend/gpu/layout.rs, from the Rust declarations).

// Twin: Model::glucose.
fn model_glucose(s: ModelState) -> R {
    return s.x1;
}

// Twin: ivp::core_rhs.
fn ivp_core_rhs(p: ModelLane, s: IvpCore, ra: R, u: R) -> IvpCore {
    return IvpCore(
        fma(-(p.p1 + s.x2), s.x1, p.egp + ra),
        fma(p.p3, s.x3, -(p.p2 * s.x2)),
        p.p4 * (s.x4 - s.x3),
        fma(p.p6, u, -(p.p5 * s.x4)),
    );
}

// Twin: Ivp::step. The gut's Ra per stage is written out with literal indices: an index that
// is a function parameter makes naga copy the coefficient array to local memory, which cost a
// third of the kernel's instructions on lavapipe.
fn model_step(n: ModelNominal, g: Grid, p: ModelLane, s: ModelState, u: R) -> ModelState {
    let c = IvpCore(s.x1, s.x2, s.x3, s.x4);
    let k1 = ivp_core_rhs(p, c, s.d2 * n.inv_tmax, u);
    let k2 = ivp_core_rhs(p, IvpCore_axpy(g.half_dt, k1, c), fma(n.gut_ra[2], s.d1, n.gut_ra[3] * s.d2), u);
    var sum = IvpCore_axpy(R(2.0), k2, k1);
    let k3 = ivp_core_rhs(p, IvpCore_axpy(g.half_dt, k2, c), fma(n.gut_ra[4], s.d1, n.gut_ra[5] * s.d2), u);
    sum = IvpCore_axpy(R(2.0), k3, sum);
    let k4 = ivp_core_rhs(p, IvpCore_axpy(g.dt, k3, c), fma(n.gut_ra[6], s.d1, n.gut_ra[7] * s.d2), u);
    sum = IvpCore_axpy(R(1.0), k4, sum);
    let x = IvpCore_axpy(g.dt_6, sum, c);
    return ModelState(x.x1, x.x2, x.x3, x.x4, n.gut_d1 * s.d1, fma(n.gut_d2[0], s.d1, n.gut_d2[1] * s.d2));
}

// Twin: Ivp::add_meal.
fn model_add_meal(p: ModelLane, s: ModelState, grams: R, alive: bool) -> ModelState {
    var o = s;
    o.d1 = select(s.d1, fma(grams, p.meal_gain, s.d1), alive);
    return o;
}

// Twin: Ivp::add_bolus.
fn model_add_bolus(p: ModelLane, s: ModelState, uu: R, alive: bool) -> ModelState {
    var o = s;
    o.x4 = select(s.x4, fma(uu, p.p6, s.x4), alive);
    return o;
}

// Twin: Ivp::sensitize (SI = p3/p2: p3 times f).
fn model_sensitize(p: ModelLane, f: R) -> ModelLane {
    var o = p;
    o.p3 = p.p3 * f;
    return o;
}

// Twin: Ivp::in_box.
fn model_in_box(s: ModelState) -> bool {
    let b = STATE_BOUND;
    let neg = -INSULIN_NEG_TOL;
    return (s.x1 > 0.0) & (s.x1 <= GLUCOSE_MAX_MG_DL) & (s.x2 >= neg) & (s.x2 <= b) & (s.x3 >= neg)
        & (s.x3 <= b) & (s.x4 >= neg) & (s.x4 <= b) & (s.d1 >= -b) & (s.d1 <= b) & (s.d2 >= -b) & (s.d2 <= b);
}
