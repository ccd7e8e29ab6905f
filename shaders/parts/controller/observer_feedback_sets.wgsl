// The `observer_feedback_sets` controller: the twin of
// crates/core/src/parts/controller/observer_feedback_sets.rs. Its functions are observer_core.wgsl's
// (prepended to this file); the gains are the lane's.

// Twin: `core` in observer_feedback_sets.rs: the cohort's model and operating point, the lane's gains.
fn observer_core(n: ControllerNominal, p: ControllerLane) -> ObserverCore {
    return ObserverCore(
        n.p1, n.p2, n.p3, n.p4, n.p5, n.egp, n.p6,
        array<R, 4>(p.l1, p.l2, p.l3, p.l4),
        array<R, 4>(p.k1, p.k2, p.k3, p.k4),
        n.xs, n.u_b,
    );
}
