// The `ideal` pump: the twin of crates/core/src/parts/pump/ideal.rs.

// Twin: IdealPump::deliver (max then min).
fn pump_deliver(n: PumpNominal, p: PumpLane, s: PumpState, command: R) -> R {
    return real_min(real_max(command, R(0.0)), n.u_max);
}

// Twin: Pump::account's default (nothing carried).
fn pump_account(n: PumpNominal, s: PumpState, command: R, u: R) -> PumpState {
    return s;
}

// Twin: IdealPump::bolus.
fn pump_bolus(n: PumpNominal, s: PumpState, uu: R) -> PumpBolus {
    return PumpBolus(real_max(uu, R(0.0)), s);
}

// Twin: IdealPump::step.
fn pump_step(n: PumpNominal, g: Grid, p: PumpLane, s: PumpState, u: R) -> PumpState {
    return s;
}

// Twin: IdealPump::in_box.
fn pump_in_box(s: PumpState) -> bool {
    return true;
}
