//! The WGSL kernel parses and validates with naga (no GPU needed), and every struct shared with
//! the host has the size and offsets the host assumes.

use aptrial::engine::Precision;
use aptrial::gpu::layout::{self, Dispatch, NOMINAL_LAYOUT, NOMINAL_LEN};
use naga::valid::{Capabilities, ValidationFlags, Validator};

fn module(p: Precision) -> (naga::Module, naga::valid::ModuleInfo) {
    let src = layout::shader_source(p);
    let module = match naga::front::wgsl::parse_str(&src) {
        Ok(m) => m,
        Err(e) => panic!("{p:?} shader does not parse:\n{}", e.emit_to_string(&src)),
    };
    let caps = match p {
        Precision::F64 => Capabilities::FLOAT64,
        Precision::F32 => Capabilities::empty(),
    };
    let info = match Validator::new(ValidationFlags::all(), caps).validate(&module) {
        Ok(i) => i,
        Err(e) => panic!("{p:?} shader does not validate:\n{}", e.emit_to_string(&src)),
    };
    (module, info)
}

fn struct_members(m: &naga::Module, name: &str) -> (Vec<(String, u32)>, u32) {
    for (_, ty) in m.types.iter() {
        if ty.name.as_deref() == Some(name)
            && let naga::TypeInner::Struct { members, span } = &ty.inner
        {
            return (members.iter().map(|mb| (mb.name.clone().unwrap_or_default(), mb.offset)).collect(), *span);
        }
    }
    panic!("no struct {name}");
}

#[test]
fn both_precisions_validate() {
    for p in [Precision::F32, Precision::F64] {
        let (m, _) = module(p);
        for u in aptrial::gpu::bodies::BODY_STEPS {
            for v in aptrial::gpu::bodies::Variant::ALL {
                let name = aptrial::gpu::bodies::entry_point(u, v);
                assert!(m.entry_points.iter().any(|e| e.name == name), "{name}");
            }
        }
    }
}

#[test]
fn shared_structs_have_the_hosts_layout() {
    for p in [Precision::F32, Precision::F64] {
        let (m, _) = module(p);
        let (members, span) = struct_members(&m, "Dispatch");
        let names: Vec<&str> = members.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(names, Dispatch::FIELDS);
        assert_eq!(span as usize, std::mem::size_of::<Dispatch>());
        for (k, (_, off)) in members.iter().enumerate() {
            assert_eq!(*off as usize, 4 * k);
        }
        // Nominal: dense R elements in NOMINAL_LAYOUT order
        let size = layout::real_size(p);
        let (members, span) = struct_members(&m, "Nominal");
        assert_eq!(members.len(), NOMINAL_LAYOUT.len());
        let mut at = 0;
        for ((name, off), f) in members.iter().zip(NOMINAL_LAYOUT) {
            assert_eq!(name, f.name);
            assert_eq!(*off as usize, at * size, "{p:?} Nominal.{name}");
            at += f.elements();
        }
        assert_eq!(at, NOMINAL_LEN);
        assert_eq!(span as usize, NOMINAL_LEN * size);
        // the uniform that carries it: whole vec4s
        let (members, span) = struct_members(&m, "NominalU");
        assert_eq!(members.len(), 1);
        assert_eq!(span as usize, layout::NOMINAL_VEC4 * 4 * size);
        for (name, n) in [("State", 10), ("Acc", 12), ("Plant", 7)] {
            let (members, span) = struct_members(&m, name);
            assert_eq!(members.len(), n);
            assert_eq!(span as usize, n * size);
        }
        // the bindings are declared in BINDINGS order, group 0
        for (name, _, _) in layout::BINDINGS {
            let gv = m.global_variables.iter().find(|(_, v)| v.name.as_deref() == Some(name)).map(|(_, v)| v);
            let b = gv.and_then(|v| v.binding).unwrap_or_else(|| panic!("no binding {name}"));
            assert_eq!((b.group, Some(b.binding)), (0, layout::binding(name)));
        }
    }
}

#[test]
fn packed_nominal_follows_the_layout() {
    let t = aptrial::trial::Trial::from_toml(
        std::path::Path::new("t.toml"),
        &std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/trials/scenario2d.toml")).unwrap(),
        &Default::default(),
    )
    .unwrap();
    let nom = aptrial::engine::nominal::<f64>(&t, &t.cohorts[0]);
    let fields = layout::nominal_fields(&nom);
    for ((name, v), f) in fields.iter().zip(NOMINAL_LAYOUT) {
        assert_eq!(*name, f.name);
        assert_eq!(v.len(), f.elements(), "{name}");
    }
    let packed = layout::pack_nominal(&nom);
    assert_eq!(packed.len(), NOMINAL_LEN);
    // spot checks of position: gains, dt, and the last field
    assert_eq!(packed[7..11], nom.l);
    assert_eq!(packed[11..15], nom.k);
    assert_eq!(packed[NOMINAL_LEN - 2], nom.g_shift);
    assert_eq!(packed[NOMINAL_LEN - 1], nom.u_bucket_scale);
}

/// The per-lane buffers hold each value once, in the order the host reads them back: the ten
/// states then u and y; the status then the accumulators; the plant values. block_at maps
/// (value, lane) one to one onto the buffer.
#[test]
fn lane_buffers_place_every_value_once() {
    use aptrial::engine::PLANT_NAMES;
    use aptrial::gpu::layout::{ACC_AT, LaneBuffer, STATUS_AT, U_AT, Y_AT, block_at};
    use aptrial::kernel::ACC_NAMES;
    use aptrial::model::STATE_NAMES;
    let state = LaneBuffer::State.places();
    assert_eq!(state.len(), LaneBuffer::State.len());
    for (j, n) in STATE_NAMES.iter().enumerate() {
        assert_eq!(state[j], format!("s.{n}"));
    }
    assert_eq!((state[U_AT].as_str(), state[Y_AT].as_str()), ("u", "y"));
    let acc = LaneBuffer::Acc.places();
    assert_eq!(acc.len(), LaneBuffer::Acc.len());
    assert_eq!(acc[STATUS_AT], "status");
    for (j, n) in ACC_NAMES.iter().enumerate() {
        assert_eq!(acc[ACC_AT + j], format!("a.{n}"));
    }
    let plant = LaneBuffer::Plant.places();
    assert_eq!(plant.len(), PLANT_NAMES.len());
    assert_eq!(plant.last().map(String::as_str), Some("meal_gain"));
    let src = layout::shader_source(Precision::F32);
    for b in LaneBuffer::ALL {
        assert_eq!(b.blocks(), b.len().div_ceil(4));
        // every value is loaded (the plant's into the context) and, but for the plant, stored
        for p in b.places() {
            let prefix = if b == LaneBuffer::Plant { "(*x)." } else { "l." };
            assert!(src.contains(&format!("{prefix}{p} = ")), "{p} is never loaded");
            if b != LaneBuffer::Plant {
                assert!(src.contains(&format!("l.{p},")) || src.contains(&format!("l.{p})")), "{p} is never stored");
            }
        }
        let cap = 128;
        let mut seen = vec![false; b.blocks() * 4 * cap];
        for v in 0..b.len() {
            for i in 0..cap {
                let at = block_at(v, i, cap);
                assert!(!seen[at], "{b:?} value {v} lane {i}");
                seen[at] = true;
            }
        }
    }
}

/// The clock the host works out for a dispatch is where the time grid is at its first step.
#[test]
fn the_dispatch_clock_is_the_grid_at_step_begin() {
    for (se, ce, be) in [(5u32, 1u32, 1u32), (5, 5, 1), (3, 2, 4), (1, 1, 0), (7, 3, 2)] {
        for n in 0..60u32 {
            let mut d =
                Dispatch { step_begin: n, sample_every: se, control_every: ce, band_every: be, ..Dispatch::default() };
            d.set_clock();
            // the first sample instant at or after n, counted by brute force
            let k = (0..).find(|k| k * se >= n).unwrap_or(0);
            assert_eq!(d.next_sample, k);
            assert_eq!(d.to_sample, k * se - n);
            let c = (0..).find(|c| c * ce >= n).unwrap_or(0);
            assert_eq!(d.to_control, c * ce - n);
            let be = be.max(1);
            assert_eq!(d.bin, k / be);
            // samples left in bin k / be, k's own included
            assert_eq!(d.to_bin, (0..).find(|j| (k + j) % be == be - 1).unwrap_or(0) + 1);
        }
    }
}
