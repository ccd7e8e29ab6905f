// The `observer_feedback` controller: the twin of crates/core/src/parts/controller/observer_feedback.rs. Its
// functions are observer_core.wgsl's (prepended to this file); the gains are in the nominal
// uniform.

// Twin: ObserverFeedback's nominal as the core (the same values).
fn observer_core(n: ControllerNominal, p: ControllerLane) -> ObserverCore {
    return ObserverCore(n.p1, n.p2, n.p3, n.p4, n.p5, n.egp, n.p6, n.l, n.k, n.xs, n.u_b);
}
