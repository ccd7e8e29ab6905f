//! The WGSL kernel parses and validates with naga (no GPU needed), and every struct shared with
//! the host has the size and offsets the host assumes.

use aptrial::analysis::stability::PaperLoop;
use aptrial::backend::gpu::layout::{self, Dispatch, LoopLayout, loop_layout};
use aptrial::sim::Precision;
use naga::valid::{Capabilities, ValidationFlags, Validator};

fn paper() -> LoopLayout {
    loop_layout::<PaperLoop>()
}

fn module(p: Precision) -> (naga::Module, naga::valid::ModuleInfo) {
    let src = layout::shader_source(p, &paper());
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
        for u in aptrial::backend::gpu::bodies::BODY_STEPS {
            for v in aptrial::backend::gpu::bodies::Variant::ALL {
                let name = aptrial::backend::gpu::bodies::entry_point(u, v);
                assert!(m.entry_points.iter().any(|e| e.name == name), "{name}");
            }
        }
    }
}

#[test]
fn a_reading_sensors_kernel_validates_with_its_nodes() {
    use aptrial::backend::gpu::bodies::{BODY_STEPS, NODE_READINGS, Variant, node_entry_point};
    use aptrial::parts::controller::observer_feedback::ObserverFeedback;
    use aptrial::parts::model::ivp::Ivp;
    use aptrial::parts::pump::quantized::QuantizedPump;
    use aptrial::parts::sensor::cgm::Cgm;
    let lay = loop_layout::<(Ivp, Cgm, QuantizedPump, ObserverFeedback)>();
    for p in [Precision::F32, Precision::F64] {
        let src = layout::shader_source(p, &lay);
        let module = match naga::front::wgsl::parse_str(&src) {
            Ok(m) => m,
            Err(e) => panic!("{p:?}: does not parse:\n{}", e.emit_to_string(&src)),
        };
        let caps = if p == Precision::F64 { Capabilities::FLOAT64 } else { Capabilities::empty() };
        if let Err(e) = Validator::new(ValidationFlags::all(), caps).validate(&module) {
            panic!("{p:?}: does not validate:\n{}", e.emit_to_string(&src));
        }
        for u in BODY_STEPS.into_iter().filter(|&u| u > 1) {
            for v in Variant::ALL {
                for n in NODE_READINGS {
                    let name = node_entry_point(u, v, n);
                    assert!(module.entry_points.iter().any(|e| e.name == name), "{name}");
                }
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
        // the parts' structs: dense R elements in their fields! order, with the host's names
        let size = layout::real_size(p);
        let lay = paper();
        for (name, n) in [
            ("ModelState", 6),
            ("ModelLane", 8),
            ("ModelNominal", 12),
            ("ControllerState", 4),
            ("ControllerNominal", 20),
            ("PumpNominal", 1),
            ("Acc", aptrial::sim::kernel::ACC_FIELDS),
            ("Episode", aptrial::sim::kernel::EPISODE_FIELDS),
        ] {
            let (members, span) = struct_members(&m, name);
            assert_eq!(span as usize, n * size, "{p:?} {name}");
            assert!(!members.is_empty());
        }
        let (members, _) = struct_members(&m, "ControllerNominal");
        let names: Vec<&str> = members.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(names, ["p1", "p2", "p3", "p4", "p5", "egp", "p6", "l", "k", "xs", "u_b"]);
        assert_eq!(members[8].1 as usize, 11 * size, "k after seven scalars and l[4]");
        // Nominal: the four parts' then the engine's, and the uniform that carries it packed
        let (members, _) = struct_members(&m, "Nominal");
        let names: Vec<&str> = members.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(
            names,
            ["model", "sensor", "pump", "controller", "grid", "g_shift", "u_bucket_scale", "episode_samples"]
        );
        assert_eq!(lay.nominal.len(), 12 + 1 + 20 + 6);
        let (members, span) = struct_members(&m, "NominalU");
        assert_eq!(members.len(), 1);
        assert_eq!(span as usize, lay.nominal_vec4() * 4 * size);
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
    use aptrial::sim::EngineNominal;
    let t = aptrial::trial::Trial::from_toml(
        std::path::Path::new("t.toml"),
        &std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/trials/scenario2d.toml")).unwrap(),
        &Default::default(),
    )
    .unwrap();
    let c = &t.cohorts[0];
    let of = c.parts.observer_feedback().unwrap();
    let nom = aptrial::analysis::stability::paper_nominals(&t, c).unwrap();
    let e = EngineNominal::new(&t, c);
    let lay = paper();
    let packed: Vec<f64> = layout::pack_nominal(&nom, &e, &lay);
    assert_eq!(packed.len(), lay.nominal_vec4() * 4);
    // every element where its name says: the gains, the pump's maximum, the engine's last
    let at = |name: &str| lay.nominal.iter().position(|n| n == name).unwrap_or_else(|| panic!("{name}"));
    assert_eq!(packed[at("controller.l[0]")..at("controller.l[3]") + 1], of.observer_gains);
    assert_eq!(packed[at("controller.k[0]")..at("controller.k[3]") + 1], of.controller_gains);
    assert_eq!(packed[at("pump.u_max")], c.u_max_uu_per_min);
    assert_eq!(packed[at("model.inv_tmax")], 1.0 / t.meal_model.tmax_min);
    assert_eq!(packed[at("grid.dt")], t.dt_min);
    assert_eq!(packed[at("g_shift")], c.target_mg_dl);
    assert_eq!(packed[at("u_bucket_scale")], e.u_bucket_scale);
    // 2D samples every 5 minutes: 3 samples start and end an episode
    assert_eq!(packed[at("episode_samples")], 3.0);
    assert_eq!(at("episode_samples"), lay.nominal.len() - 1);
    // and the shader reads element e at nominal.v[e / 4]: the last one's place is in load_nominal
    let src = layout::shader_source(Precision::F32, &lay);
    let last = lay.nominal.len() - 1;
    assert!(src.contains(&format!("nominal.v[{}].{}", last / 4, ["x", "y", "z", "w"][last % 4])));
}

/// The per-lane buffers hold each value once, in the order the host reads them back: the
/// parts' states then u and y; the status then the accumulators; the parts' per-lane values.
/// block_at maps (value, lane) one to one onto the buffer.
#[test]
fn lane_buffers_place_every_value_once() {
    use aptrial::backend::gpu::layout::{ACC_AT, LaneBuffer, STATUS_AT, block_at};
    use aptrial::sim::kernel::ACC_NAMES;
    let lay = paper();
    let state = LaneBuffer::State.places(&lay);
    let names = aptrial::sim::state_names::<PaperLoop>();
    assert_eq!(state.len(), names.len() + 2);
    for (j, n) in names.iter().enumerate() {
        let slot = if j < 6 { "m" } else { "c" };
        assert_eq!(state[j], format!("s.{slot}.{n}"));
    }
    assert_eq!((state[names.len()].as_str(), state[names.len() + 1].as_str()), ("u", "y"));
    let acc = LaneBuffer::Acc.places(&lay);
    assert_eq!(acc[STATUS_AT], "status");
    for (j, n) in ACC_NAMES.iter().enumerate() {
        assert_eq!(acc[ACC_AT + j], format!("a.{n}"));
    }
    let plant = LaneBuffer::Plant.places(&lay);
    assert_eq!(plant.len(), 8);
    assert_eq!(plant.last().map(String::as_str), Some("p.m.meal_gain"));
    let src = layout::shader_source(Precision::F32, &lay);
    for b in LaneBuffer::ALL {
        assert_eq!(b.blocks(&lay), b.len(&lay).div_ceil(4));
        // every value is loaded (the plant's into the context) and, but for the plant, stored
        for p in b.places(&lay) {
            let prefix = if b == LaneBuffer::Plant { "(*x)." } else { "l." };
            assert!(src.contains(&format!("{prefix}{p} = ")), "{p} is never loaded");
            if b != LaneBuffer::Plant {
                assert!(src.contains(&format!("l.{p},")) || src.contains(&format!("l.{p})")), "{p} is never stored");
            }
        }
        let cap = 128;
        let mut seen = vec![false; b.blocks(&lay) * 4 * cap];
        for v in 0..b.len(&lay) {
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
    for (se, ce) in [(5u32, 1u32), (5, 5), (3, 2), (1, 1), (7, 3)] {
        for n in 0..60u32 {
            let mut d = Dispatch { step_begin: n, sample_every: se, control_every: ce, ..Dispatch::default() };
            d.set_clock();
            // the first sample instant at or after n, counted by brute force
            let k = (0..).find(|k| k * se >= n).unwrap_or(0);
            assert_eq!(d.next_sample, k);
            assert_eq!(d.to_sample, k * se - n);
            let c = (0..).find(|c| c * ce >= n).unwrap_or(0);
            assert_eq!(d.to_control, c * ce - n);
        }
    }
}
