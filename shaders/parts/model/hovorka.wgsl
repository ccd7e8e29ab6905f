// The `hovorka` patient model: the twin of crates/core/src/parts/model/hovorka.rs (rhs, step, add_meal,
// add_bolus, in_box), the same operation order, every fused multiply-add explicit. ModelLane,
// ModelState, ModelNominal, Grid and the generated helpers (ModelState_axpy, ModelState_bounded)
// come from the prelude (crates/gpu/src/backend/gpu/layout.rs, from the Rust declarations).

// Twin: Model::glucose.
fn model_glucose(s: ModelState) -> R {
    return s.g;
}

// Twin: Hovorka::rhs (f01c and renal written in).
fn hovorka_rhs(n: ModelNominal, p: ModelLane, s: ModelState, u: R) -> ModelState {
    let egp = p.egp0 * real_max(R(1.0) - s.x3, R(0.0));
    let ug = s.d2 * p.inv_tmax_g;
    let f01c = p.f01 * real_min(s.g * n.inv_knee, R(1.0));
    let renal = n.renal_rate * real_max(s.g - n.renal_threshold, R(0.0));
    return ModelState(
        fma(-s.x1, s.g, fma(p.k12, s.q2, egp + ug - f01c - renal)),
        fma(s.x1, s.g, -((p.k12 + s.x2) * s.q2)),
        fma(u, MU_PER_UU, -(s.s1 * p.inv_tmax_i)),
        (s.s1 - s.s2) * p.inv_tmax_i,
        fma(p.i_gain, s.s2, -(p.ke * s.i)),
        fma(p.kb1, s.i, -(p.ka1 * s.x1)),
        fma(p.kb2, s.i, -(p.ka2 * s.x2)),
        fma(p.kb3, s.i, -(p.ka3 * s.x3)),
        -(s.d1 * p.inv_tmax_g),
        (s.d1 - s.d2) * p.inv_tmax_g,
    );
}

// Twin: Hovorka::step (parts::rk4).
fn model_step(n: ModelNominal, g: Grid, p: ModelLane, s: ModelState, u: R) -> ModelState {
    let k1 = hovorka_rhs(n, p, s, u);
    let k2 = hovorka_rhs(n, p, ModelState_axpy(g.half_dt, k1, s), u);
    var sum = ModelState_axpy(R(2.0), k2, k1);
    let k3 = hovorka_rhs(n, p, ModelState_axpy(g.half_dt, k2, s), u);
    sum = ModelState_axpy(R(2.0), k3, sum);
    let k4 = hovorka_rhs(n, p, ModelState_axpy(g.dt, k3, s), u);
    sum = ModelState_axpy(R(1.0), k4, sum);
    return ModelState_axpy(g.dt_6, sum, s);
}

// Twin: Hovorka::add_meal.
fn model_add_meal(p: ModelLane, s: ModelState, grams: R, alive: bool) -> ModelState {
    var o = s;
    o.d1 = select(s.d1, fma(grams, p.meal_gain, s.d1), alive);
    return o;
}

// Twin: Hovorka::add_bolus.
fn model_add_bolus(p: ModelLane, s: ModelState, uu: R, alive: bool) -> ModelState {
    var o = s;
    o.s1 = select(s.s1, fma(uu, MU_PER_UU, s.s1), alive);
    return o;
}

// Twin: Hovorka::sensitize (S_IT, S_ID, S_IE, through kb_j = S_j ka_j, times f).
fn model_sensitize(p: ModelLane, f: R) -> ModelLane {
    var o = p;
    o.kb1 = p.kb1 * f;
    o.kb2 = p.kb2 * f;
    o.kb3 = p.kb3 * f;
    return o;
}

// Twin: Hovorka::in_box.
fn model_in_box(s: ModelState) -> bool {
    let neg = -INSULIN_NEG_TOL;
    return (s.g > 0.0) & (s.g <= GLUCOSE_MAX_MG_DL) & (s.s1 >= neg) & (s.s2 >= neg) & (s.i >= neg)
        & (s.x1 >= neg) & (s.x2 >= neg) & (s.x3 >= neg) & ModelState_bounded(s);
}
