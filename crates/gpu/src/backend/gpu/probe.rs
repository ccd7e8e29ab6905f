//! Test entry points for the kernel's functions one by one: [`source`] appends to a loop's
//! kernel module one compute entry point per [`Probe`], which reads each record's arguments
//! from `probe_in`, calls the function and writes its result to `probe_out`;
//! `Context::probe` runs one. The tests compare every result with the Rust twin's on the same
//! arguments (tests/suite/twins.rs).

use super::layout::{self, LoopLayout};
use crate::parts::fields::wgsl_construct_layout;
use crate::sim::Precision;
use std::fmt::Write;

/// The bindings of the probe entry points (group 0, after the kernel's).
pub const PROBE_IN: u32 = layout::BINDINGS.len() as u32;
pub const PROBE_OUT: u32 = PROBE_IN + 1;

/// A WGSL value a probe passes or returns, flattened to `R`s in the buffers.
#[derive(Clone, Copy, Debug)]
pub enum Ty {
    R,
    /// A bool, as 0 or 1.
    Bool,
    /// `vec2<u32>` (the histogram buckets), each as an `R`.
    U32x2,
    /// `vec4<u32>` (a Philox counter or output), each as an `R` (exact only in f64).
    U32x4,
    /// A `u32`, as an `R`.
    U32,
    /// A struct of `R`s declared with `fields!`: its WGSL name and layout.
    Struct(&'static str, &'static [(&'static str, usize)]),
}

impl Ty {
    /// `R`s in the flat form.
    pub fn len(&self) -> usize {
        match self {
            Ty::R | Ty::Bool | Ty::U32 => 1,
            Ty::U32x2 => 2,
            Ty::U32x4 => 4,
            Ty::Struct(_, l) => l.iter().map(|(_, n)| (*n).max(1)).sum(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The WGSL expression of this type from flat elements `el(k)`.
    fn build(&self, el: &mut dyn FnMut(usize) -> String) -> String {
        match self {
            Ty::R => el(0),
            Ty::Bool => format!("({} > 0.5)", el(0)),
            Ty::U32x2 => format!("vec2<u32>(u32({}), u32({}))", el(0), el(1)),
            Ty::U32x4 => format!("vec4<u32>(u32({}), u32({}), u32({}), u32({}))", el(0), el(1), el(2), el(3)),
            Ty::U32 => format!("u32({})", el(0)),
            Ty::Struct(name, l) => wgsl_construct_layout(name, l, el),
        }
    }

    /// The flat elements of `v`, a value of this type, as `R` expressions.
    fn flatten(&self, v: &str) -> Vec<String> {
        match self {
            Ty::R => vec![v.to_string()],
            Ty::Bool => vec![format!("select(R(0.0), R(1.0), {v})")],
            Ty::U32x2 => vec![format!("R({v}.x)"), format!("R({v}.y)")],
            Ty::U32x4 => ["x", "y", "z", "w"].iter().map(|c| format!("R({v}.{c})")).collect(),
            Ty::U32 => vec![format!("R({v})")],
            Ty::Struct(_, l) => l
                .iter()
                .flat_map(|&(f, n)| {
                    if n == 0 { vec![format!("{v}.{f}")] } else { (0..n).map(|j| format!("{v}.{f}[{j}]")).collect() }
                })
                .collect(),
        }
    }
}

/// One function under test: `call(args…)` with arguments of types `args`, returning `out`.
#[derive(Clone, Debug)]
pub struct Probe {
    pub call: String,
    pub args: Vec<Ty>,
    pub out: Ty,
}

impl Probe {
    pub fn new(call: &str, args: &[Ty], out: Ty) -> Self {
        Probe { call: call.to_string(), args: args.to_vec(), out }
    }

    /// `R`s of one record's arguments.
    pub fn inputs(&self) -> usize {
        self.args.iter().map(Ty::len).sum()
    }

    /// The entry point's name: `probe_` and the function's.
    pub fn entry(&self) -> String {
        format!("probe_{}", self.call)
    }
}

/// The kernel module of loop `lay` in precision `p` with an entry point per probe appended.
pub fn source(p: Precision, lay: &LoopLayout, probes: &[Probe]) -> String {
    let mut o = layout::shader_source(p, lay);
    let _ = writeln!(o, "@group(0) @binding({PROBE_IN}) var<storage, read> probe_in: array<R>;");
    let _ = writeln!(o, "@group(0) @binding({PROBE_OUT}) var<storage, read_write> probe_out: array<R>;");
    for pr in probes {
        let (n_in, n_out) = (pr.inputs(), pr.out.len());
        let _ = writeln!(o, "@compute @workgroup_size(WORKGROUP_SIZE)");
        let _ = writeln!(o, "fn {}(@builtin(global_invocation_id) gid: vec3<u32>) {{", pr.entry());
        let _ = writeln!(o, "    let i = gid.x;");
        let _ = writeln!(o, "    if i >= arrayLength(&probe_out) / {}u {{\n        return;\n    }}", n_out.max(1));
        let _ = writeln!(o, "    let b = i * {n_in}u;");
        let mut at = 0;
        let mut args = Vec::new();
        for (k, ty) in pr.args.iter().enumerate() {
            let base = at;
            let e = ty.build(&mut |j| format!("probe_in[b + {}u]", base + j));
            at += ty.len();
            let _ = writeln!(o, "    let a{k} = {e};");
            args.push(format!("a{k}"));
        }
        let _ = writeln!(o, "    let r = {}({});", pr.call, args.join(", "));
        for (j, v) in pr.out.flatten("r").iter().enumerate() {
            let _ = writeln!(o, "    probe_out[i * {n_out}u + {j}u] = {v};");
        }
        let _ = writeln!(o, "}}");
    }
    o
}
