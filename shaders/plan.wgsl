// The daily meal plan's draws: the twin of crates/core/src/sim/plan.rs (plan_meal, Plan::draw), with the
// same operation order. The structs (PlanEntry, PlanDraw), load_plan_entry and the constants
// (MEAL_TIME, MEAL_SIZE, NO_MEAL_STEP) come from the prelude (crates/gpu/src/backend/gpu/layout.rs).

// Twin: plan::plan_meal. The lane's instance of plan meal e on the day that starts at step
// day_step: the time shifted by the rounded normal deviate times sd, clamped to ±max_shift; the
// size carbs × max(0, 1 + cv × a normal deviate); 0 g when skipped.
fn plan_meal(e: PlanEntry, day_step: R, u_time: R, u_skip: R, u_size: R) -> PlanDraw {
    let shift = real_min(real_max(floor(fma(e.sd_steps, normal01(u_time), R(0.5))), -e.max_shift), e.max_shift);
    let size = e.carbs_g * real_max(fma(e.size_cv, normal01(u_size), R(1.0)), R(0.0));
    let grams = select(size, R(0.0), u_skip < e.skip_probability);
    return PlanDraw(day_step + e.step + shift, grams, grams * e.announced);
}

// Twin: plan::Plan::draw. Lane `lane`'s (its patient's) instance of slot q (day q / meals, plan
// meal q % meals); past the last slot, a meal that never comes.
fn plan_draw(lane: u32, q: u32) -> PlanDraw {
    if q >= dispatch.plan_slots {
        return PlanDraw(NO_MEAL_STEP, R(0.0), R(0.0));
    }
    let key = vec2<u32>(dispatch.key_lo, dispatch.key_hi);
    let w = philox(vec4<u32>(lane, MEAL_TIME, q, dispatch.rng_cohort), key);
    let v = philox(vec4<u32>(lane, MEAL_SIZE, q, dispatch.rng_cohort), key);
    let m = dispatch.plan_meals;
    let day_step = R((q / m) * dispatch.steps_per_day);
    return plan_meal(load_plan_entry(q % m), day_step, uniform01(w.x, w.y), uniform01(w.z, w.w), uniform01(v.x, v.y));
}
