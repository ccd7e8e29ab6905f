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
            assert_eq!((b.group, b.binding), (0, layout::binding(name)));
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
