// The paper's extended-Luenberger observer and state feedback on `ObserverCore` (the nominal
// model, L, K, x*, u_b; declared from `ObserverNominal`): shared by `observer_feedback` (gains in
// the nominal uniform) and `observer_feedback_sets` (gains per lane), each of which builds its
// `ObserverCore` with `observer_core`. Twin: ObserverFeedback's command, rhs and step in
// crates/core/src/parts/controller/observer_feedback.rs, the same operation order.

// Twin: ObserverFeedback::command.
fn observer_command(n: ObserverCore, s: ControllerState) -> R {
    let d4 = n.k[3] * (s.h4 - n.xs[3]);
    let d3 = fma(n.k[2], s.h3 - n.xs[2], d4);
    let d2 = fma(n.k[1], s.h2 - n.xs[1], d3);
    let du = fma(n.k[0], s.h1 - n.xs[0], d2);
    return n.u_b + du;
}

// Twin: ObserverFeedback::rhs.
fn observer_rhs(n: ObserverCore, s: ControllerState, u: R, y: R) -> ControllerState {
    let e = s.h1 - y;
    return ControllerState(
        fma(n.l[0], e, fma(-n.p1, s.h1, fma(-s.h2, y, n.egp))),
        fma(n.l[1], e, fma(n.p3, s.h3, -(n.p2 * s.h2))),
        fma(n.l[2], e, n.p4 * (s.h4 - s.h3)),
        fma(n.l[3], e, fma(n.p6, u, -(n.p5 * s.h4))),
    );
}

// Twin: ObserverFeedback::step (parts::rk4).
fn observer_step(n: ObserverCore, g: Grid, s: ControllerState, u: R, y: R) -> ControllerState {
    let k1 = observer_rhs(n, s, u, y);
    let k2 = observer_rhs(n, ControllerState_axpy(g.half_dt, k1, s), u, y);
    var sum = ControllerState_axpy(R(2.0), k2, k1);
    let k3 = observer_rhs(n, ControllerState_axpy(g.half_dt, k2, s), u, y);
    sum = ControllerState_axpy(R(2.0), k3, sum);
    let k4 = observer_rhs(n, ControllerState_axpy(g.dt, k3, s), u, y);
    sum = ControllerState_axpy(R(1.0), k4, sum);
    return ControllerState_axpy(g.dt_6, sum, s);
}

// Twin: the controller's in_box (parts::bounded).
fn controller_in_box(s: ControllerState) -> bool {
    return ControllerState_bounded(s);
}

// Twin: Controller::bolus's default (no boluses).
fn controller_bolus(n: ControllerNominal, p: ControllerLane, s: ControllerState, y: R, grams: R) -> R {
    return R(0.0);
}

// Twin: the controller's command: the state feedback.
fn controller_command(n: ControllerNominal, p: ControllerLane, s: ControllerState, y: R) -> R {
    return observer_command(observer_core(n, p), s);
}

// Twin: the controller's step: the observer's RK4 step.
fn controller_step(n: ControllerNominal, g: Grid, p: ControllerLane, s: ControllerState, u: R, y: R) -> ControllerState {
    return observer_step(observer_core(n, p), g, s, u, y);
}
