// The circadian profile's per-lane values: the twin of crates/core/src/sim/circadian.rs (circadian_scale,
// circadian_factor, CircadianTable::lane_scale), with the same operation order. Its table (the
// amplitude's cv, then p − 1 at each step's middle over a day) is in `meals` from
// dispatch.circ_at; CIRCADIAN (whether the trial has a profile) and CIRCADIAN_STREAM come from
// the prelude (crates/gpu/src/backend/gpu/layout.rs).

// Twin: circadian::circadian_scale. A lane's amplitude scale from its normal deviate z.
fn circadian_scale(cv: R, z: R) -> R {
    return real_max(fma(cv, z, R(1.0)), R(0.0));
}

// Twin: circadian::circadian_factor. The factor on the sensitivity over a step of deviation dev.
fn circadian_factor(scale: R, dev: R) -> R {
    return real_max(fma(scale, dev, R(1.0)), R(0.0));
}

// Twin: circadian::CircadianTable::lane_scale. Lane `lane`'s (its patient's) scale: draw 0 of
// its CIRCADIAN stream.
fn circadian_lane_scale(lane: u32) -> R {
    let w = philox(vec4<u32>(lane, CIRCADIAN_STREAM, 0u, dispatch.rng_cohort), vec2<u32>(dispatch.key_lo, dispatch.key_hi));
    return circadian_scale(meals[dispatch.circ_at], normal01(uniform01(w.x, w.y)));
}
