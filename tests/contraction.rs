mod common;
use aptrial::contraction::design;
use common::shipped;

#[test]
fn scratch_design() {
    let t = common::trial(&shipped("scenario2c.toml"));
    for c in &t.cohorts {
        for rho in design::OBSERVER_GAIN_BOUNDS {
            let o = design::observer(&c.nominal, (40.0, 400.0), rho);
            println!("{} rho {rho}: {:?}", c.label, o);
        }
        for r in design::CONTROLLER_RATES {
            let k = design::controller(&c.nominal, c.u_max_u_per_h, (40.0, 400.0), r);
            println!("{} rate {r}: {:?}", c.label, k);
        }
    }
}
