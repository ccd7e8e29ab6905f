//! docs/MODEL.md's metric check values, computed three ways: the reference formulas, the kernel's
//! accumulators in f64 (the engine's path) and in f32; and every CVGA boundary.

use aptrial::metrics::{CvgaZone, LaneMetrics, idx, risk_signed};
use aptrial::sim::kernel::{Acc, accumulate, risk_f};
use aptrial::sim::real::Real;

const TRACE: [f64; 8] = [60.0, 80.0, 100.0, 120.0, 150.0, 200.0, 250.0, 300.0];

fn via_acc<T: Real>(trace: &[f64], shift: f64) -> LaneMetrics {
    let mut a = Acc::<T>::empty();
    for &g in trace {
        accumulate(&mut a, T::c(g), T::c(shift), true);
    }
    let a64 = a.map(T::to_f64);
    LaneMetrics::from_acc(&a64, shift).unwrap()
}

#[test]
fn risk_check_values() {
    for (g, r) in [(54.0, 18.461365), (70.0, 7.755206), (180.0, 7.729312), (250.0, 22.436200)] {
        assert!((risk_signed(g).abs() - r).abs() < 1e-6, "reference r({g}) = {}", risk_signed(g));
        let f = risk_f::<f64>(g);
        assert!((10.0 * f * f - r).abs() < 1e-6, "kernel r({g}) = {}", 10.0 * f * f);
    }
    assert!(risk_signed(70.0) < 0.0 && risk_signed(180.0) > 0.0);
}

#[test]
fn trace_check_values() {
    let expect = [(idx::LBGI, 2.258501), (idx::HBGI, 8.877840), (idx::EA1C, 7.114983), (idx::GMI, 7.077400)];
    for m in [LaneMetrics::from_trace(&TRACE).unwrap(), via_acc::<f64>(&TRACE, 120.0), via_acc::<f64>(&TRACE, 0.0)] {
        for (j, v) in expect {
            assert!((m.values[j] - v).abs() < 1e-6, "metric {j}: {} vs {v}", m.values[j]);
        }
        // docs/MODEL.md gives CV to 3 decimals: 54.168
        assert!((m.values[idx::CV] - 54.168).abs() < 5e-4, "cv {}", m.values[idx::CV]);
        assert_eq!(m.values[idx::TBR70], 12.5);
        assert_eq!(m.values[idx::TIR], 50.0);
        assert_eq!(m.values[idx::TAR180], 37.5);
        assert_eq!(m.values[idx::TAR250], 12.5);
        assert_eq!((m.values[idx::MIN], m.values[idx::MAX]), (60.0, 300.0));
        assert_eq!(m.zone, CvgaZone::E);
    }
    // the engine's f64 path against the two-pass reference, every metric
    let a = via_acc::<f64>(&TRACE, 120.0);
    let r = LaneMetrics::from_trace(&TRACE).unwrap();
    for j in 0..15 {
        assert!((a.values[j] - r.values[j]).abs() <= 1e-9 * r.values[j].abs().max(1.0), "metric {j}");
    }
    // f32 accumulation stays within f32 accuracy of the reference
    let f = via_acc::<f32>(&TRACE, 120.0);
    for j in 0..15 {
        assert!((f.values[j] - r.values[j]).abs() <= 2e-5 * r.values[j].abs().max(1.0), "f32 metric {j}");
    }
}

#[test]
fn cvga_zones_at_every_boundary() {
    use CvgaZone::*;
    let cases = [
        // (min, max, zone): the inequality sides of docs/MODEL.md
        (90.01, 179.99, A),
        (90.0, 179.99, LowerB),
        (70.01, 179.99, LowerB),
        (70.0, 179.99, LowerC),
        (90.01, 180.0, UpperB),
        (90.01, 299.99, UpperB),
        (90.0, 180.0, B),
        (70.01, 299.99, B),
        (90.01, 300.0, UpperC),
        (70.0, 180.0, LowerD),
        (70.0, 299.99, LowerD),
        (90.0, 300.0, UpperD),
        (70.01, 300.0, UpperD),
        (70.0, 300.0, E),
        // clamping: beyond the axes the zone is the corner's
        (30.0, 100.0, LowerC),
        (130.0, 100.0, A),
        (130.0, 900.0, UpperC),
        (20.0, 900.0, E),
    ];
    for (lo, hi, z) in cases {
        assert_eq!(CvgaZone::of(lo, hi), z, "min {lo} max {hi}");
    }
    assert_eq!(CvgaZone::point(30.0, 900.0), (50.0, 400.0));
    assert_eq!(CvgaZone::point(130.0, 100.0), (110.0, 110.0));
    assert_eq!(CvgaZone::point(75.0, 250.0), (75.0, 250.0));
}
