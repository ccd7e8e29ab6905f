//! Everything the host and the WGSL kernel must agree on, defined once here: the bindings, the
//! `Dispatch` and `Nominal` structs, the per-lane buffer rows, the workgroup size and the
//! precision-specific constants of `real.rs`. [`shader_source`] generates the WGSL declarations
//! from these and prepends them to `shaders/real.wgsl` and `shaders/lanes.wgsl`; the tests check
//! every size and offset against naga's reflection of the assembled shader.

use crate::bands::{BAND_BUCKETS, GLUCOSE_BUCKETS, INSULIN_BUCKETS};
use crate::engine::{ALIVE, Precision, TRACE_FIELDS};
use crate::kernel::{ACC_FIELDS, ACC_NAMES, Acc, FLUSH_BELOW, Nominal, RISK_FLOOR_MG_DL, STATE_BOUND, STATE_FIELDS};
use crate::model::{GLUCOSE_MAX_MG_DL, INSULIN_NEG_TOL, STATE_NAMES};
use crate::real::{self, Real};
use std::fmt::Write;

/// Invocations per workgroup (one lane each).
pub const WORKGROUP_SIZE: u32 = 64;

/// Values of the `plant` buffer: `engine::PLANT_NAMES`, the last one the meal gain.
pub use crate::engine::{PLANT_FIELDS, PLANT_NAMES};

/// A per-lane buffer. A lane's values are packed four to a `vec4<R>` block: value v of lane i is
/// component v % 4 of element (v / 4) * stride + i ([`block_at`]). A software adapter (lavapipe)
/// loops over the invocations for every load and store and a vec4 costs it about what a scalar
/// does: scalar rows made the loads and stores half of a dispatch's fixed cost.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LaneBuffer {
    /// `plant`: `PLANT_NAMES` (read only).
    Plant,
    /// `lane_state`: the ten states, then the held infusion and measurement ([`U_AT`], [`Y_AT`]).
    State,
    /// `acc`: the status ([`STATUS_AT`]: negative while alive, else the step at which the lane
    /// was found outside the box), then the accumulators from [`ACC_AT`] in `ACC_NAMES` order.
    Acc,
}

/// The trace slot of an untraced lane.
pub const NO_TRACE: u32 = u32::MAX;

pub const U_AT: usize = STATE_FIELDS;
pub const Y_AT: usize = STATE_FIELDS + 1;
pub const STATUS_AT: usize = 0;
pub const ACC_AT: usize = 1;

impl LaneBuffer {
    pub const ALL: [LaneBuffer; 3] = [LaneBuffer::Plant, LaneBuffer::State, LaneBuffer::Acc];

    /// The binding's name in [`BINDINGS`].
    pub const fn binding(self) -> &'static str {
        match self {
            LaneBuffer::Plant => "plant",
            LaneBuffer::State => "lane_state",
            LaneBuffer::Acc => "acc",
        }
    }

    /// Values per lane (never 0: a buffer kind, not a collection, so no `is_empty`).
    #[allow(clippy::len_without_is_empty)]
    pub const fn len(self) -> usize {
        match self {
            LaneBuffer::Plant => PLANT_FIELDS,
            LaneBuffer::State => STATE_FIELDS + 2,
            LaneBuffer::Acc => 1 + ACC_FIELDS,
        }
    }

    /// `vec4<R>` blocks per lane.
    pub const fn blocks(self) -> usize {
        self.len().div_ceil(4)
    }

    /// Each value's place in WGSL: a field of the kernel's `Ctx` (plant) or `Lane` (the others).
    pub fn places(self) -> Vec<String> {
        let under = |prefix: &str, names: &[&str]| names.iter().map(|n| format!("{prefix}.{n}")).collect::<Vec<_>>();
        match self {
            LaneBuffer::Plant => {
                let mut v = under("p", &PLANT_NAMES[..PLANT_FIELDS - 1]);
                v.push("meal_gain".into());
                v
            }
            LaneBuffer::State => {
                let mut v = under("s", &STATE_NAMES);
                v.extend(["u".into(), "y".into()]);
                v
            }
            LaneBuffer::Acc => {
                let mut v = vec!["status".to_string()];
                v.extend(under("a", &ACC_NAMES));
                v
            }
        }
    }
}

/// Where value `v` of lane `i` lies in a per-lane buffer of `cap` lanes, in elements of R.
pub const fn block_at(v: usize, i: usize, cap: usize) -> usize {
    ((v / 4) * cap + i) * 4 + v % 4
}

/// At most this many copies of a cohort's histograms (`Dispatch::band_copies`): with one, the
/// two atomic adds per lane and sample were half of a default run on lavapipe, whose two threads
/// hit the same counters; eight took a fifth of that off. On a GPU, where thousands of lanes
/// add to the same insulin bucket at once, copies cut the serialization of those adds.
pub const MAX_BAND_COPIES: usize = 8;
/// The histograms' share of a binding: copies are added only while they fit in this.
pub const BAND_COPIES_BYTES: usize = 64 << 20;

/// Values per meal in the `meals` buffer: the step (exact in R up to `trial::MAX_STEPS`) and the
/// grams.
pub const MEAL_FIELDS: usize = 2;

/// Per-dispatch parameters (uniform buffer, binding 0). WGSL twin: `struct Dispatch`, generated
/// from [`Dispatch::FIELDS`] by [`shader_source`].
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Dispatch {
    /// Lanes in this chunk (invocations past it return at once).
    pub lane_count: u32,
    /// Distance in elements between two rows of a per-lane buffer (the chunk capacity).
    pub stride: u32,
    /// Global steps [step_begin, step_end) advanced by this dispatch.
    pub step_begin: u32,
    pub step_end: u32,
    /// Meals [meal_begin, meal_end) fall in those steps.
    pub meal_begin: u32,
    pub meal_end: u32,
    pub control_every: u32,
    pub sample_every: u32,
    /// Samples per lane (the stride of a trace slot in `traces`).
    pub samples: u32,
    /// Samples per band time bin, 0 when no histograms are recorded.
    pub band_every: u32,
    /// Band time bins per cohort.
    pub band_times: u32,
    /// The chunk's cohort (its histograms in `bands`; its nominal values are in `nominal`).
    pub cohort: u32,
    /// Copies of each cohort's histograms in `bands` ([`MAX_BAND_COPIES`] at most): workgroup w
    /// counts into copy w % band_copies, so fewer lanes share a counter, and the host adds them.
    pub band_copies: u32,
    /// 1 when step_end is the trial's last step: the box is checked once more after it.
    pub final_check: u32,
    /// The chunk's first `trace_lanes` lanes are traced, lane i in slot `trace_slot + i` of
    /// `traces` (the traced lanes are the first of each cohort).
    pub trace_lanes: u32,
    pub trace_slot: u32,
    /// Where step_begin is on the sample, control and band grids ([`Dispatch::set_clock`]): the
    /// next sample's index, the steps to it and to the next control instant, its band time bin
    /// and the samples left in that bin. The same for every lane, so the host works them out:
    /// integer division is scalar code on a software adapter.
    pub next_sample: u32,
    pub to_sample: u32,
    pub to_control: u32,
    pub bin: u32,
    pub to_bin: u32,
}

impl Dispatch {
    /// The fields in declaration order (all u32).
    pub const FIELDS: [&str; 21] = [
        "lane_count",
        "stride",
        "step_begin",
        "step_end",
        "meal_begin",
        "meal_end",
        "control_every",
        "sample_every",
        "samples",
        "band_every",
        "band_times",
        "cohort",
        "band_copies",
        "final_check",
        "trace_lanes",
        "trace_slot",
        "next_sample",
        "to_sample",
        "to_control",
        "bin",
        "to_bin",
    ];

    /// Sets the clock fields from step_begin, sample_every, control_every and band_every (both
    /// periods at least 1). Twin: `start_clock` in shaders/lanes.wgsl, which copies them.
    pub fn set_clock(&mut self) {
        let n = self.step_begin;
        let (se, ce) = (self.sample_every.max(1), self.control_every.max(1));
        // sample k falls on step k * se
        let k = n.div_ceil(se);
        let be = self.band_every.max(1);
        self.next_sample = k;
        self.to_sample = (se - n % se) % se;
        self.to_control = (ce - n % ce) % ce;
        self.bin = k / be;
        self.to_bin = be - k % be;
    }
}

/// One field of the WGSL `Nominal` struct: a name and its shape (scalar, array, array of arrays).
#[derive(Clone, Copy, Debug)]
pub struct Field {
    pub name: &'static str,
    pub dims: &'static [usize],
}

impl Field {
    /// Elements of `R` in the field.
    pub fn elements(&self) -> usize {
        self.dims.iter().product()
    }

    fn wgsl_type(&self) -> String {
        self.dims.iter().rev().fold("R".to_string(), |t, n| format!("array<{t}, {n}>"))
    }
}

const fn f(name: &'static str, dims: &'static [usize]) -> Field {
    Field { name, dims }
}

/// The WGSL `Nominal` struct, field by field (every element an `R`, densely packed: storage
/// buffers lay out arrays of scalars with the scalar's stride). The gut's coefficients are
/// flattened into `gut_ra`, `gut_d1`, `gut_d2` (`nom.gut.ra` in Rust is `nom.gut_ra` in WGSL).
pub const NOMINAL_LAYOUT: [Field; 21] = [
    f("p1", &[]),
    f("p2", &[]),
    f("p3", &[]),
    f("p4", &[]),
    f("p5", &[]),
    f("egp", &[]),
    f("p6", &[]),
    f("l", &[4]),
    f("k", &[4]),
    f("xs", &[4]),
    f("u_b", &[]),
    f("u_max", &[]),
    f("inv_tmax", &[]),
    f("gut_ra", &[4, 2]),
    f("gut_d1", &[]),
    f("gut_d2", &[2]),
    f("dt", &[]),
    f("half_dt", &[]),
    f("dt_6", &[]),
    f("g_shift", &[]),
    f("u_bucket_scale", &[]),
];

/// Elements of one packed `Nominal`.
pub const NOMINAL_LEN: usize = 38;
/// The `vec4<R>`s of the uniform buffer that carries a chunk's `Nominal` (WGSL `NominalU`;
/// uniform arrays need a 16-byte stride, so the elements are packed four to a vec4).
pub const NOMINAL_VEC4: usize = NOMINAL_LEN.div_ceil(4);

/// `n`'s values in [`NOMINAL_LAYOUT`] order, each with its field name (checked against the
/// layout in the tests).
pub fn nominal_fields<T: Real>(n: &Nominal<T>) -> [(&'static str, Vec<T>); 21] {
    let g = &n.gut;
    [
        ("p1", vec![n.p1]),
        ("p2", vec![n.p2]),
        ("p3", vec![n.p3]),
        ("p4", vec![n.p4]),
        ("p5", vec![n.p5]),
        ("egp", vec![n.egp]),
        ("p6", vec![n.p6]),
        ("l", n.l.to_vec()),
        ("k", n.k.to_vec()),
        ("xs", n.xs.to_vec()),
        ("u_b", vec![n.u_b]),
        ("u_max", vec![n.u_max]),
        ("inv_tmax", vec![n.inv_tmax]),
        ("gut_ra", g.ra.iter().flatten().copied().collect()),
        ("gut_d1", vec![g.d1]),
        ("gut_d2", g.d2.to_vec()),
        ("dt", vec![n.dt]),
        ("half_dt", vec![n.half_dt]),
        ("dt_6", vec![n.dt_6]),
        ("g_shift", vec![n.g_shift]),
        ("u_bucket_scale", vec![n.u_bucket_scale]),
    ]
}

/// `n` packed in [`NOMINAL_LAYOUT`] order.
pub fn pack_nominal<T: Real>(n: &Nominal<T>) -> Vec<T> {
    nominal_fields(n).into_iter().flat_map(|(_, v)| v).collect()
}

/// `n` packed for the `nominal` uniform buffer: [`pack_nominal`] padded to whole vec4s.
pub fn pack_nominal_uniform<T: Real>(n: &Nominal<T>) -> Vec<T> {
    let mut v = pack_nominal(n);
    v.resize(NOMINAL_VEC4 * 4, T::ZERO);
    v
}

/// How a binding is declared.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Access {
    Uniform,
    Read,
    ReadWrite,
}

/// The kernel's bindings (group 0, binding = index): name, access, WGSL type.
/// Eight storage buffers at most: wgpu's default limit per shader stage (GL adapters have no more).
pub const BINDINGS: [(&str, Access, &str); 8] = [
    ("dispatch", Access::Uniform, "Dispatch"),
    // the chunk's cohort's nominal values, uniform: a software adapter loads them once per
    // invocation group, not once per lane (38 per-lane loads per dispatch were a third of its
    // fixed cost)
    ("nominal", Access::Uniform, "NominalU"),
    ("meals", Access::Read, "array<R>"),
    // the per-lane buffers (LaneBuffer)
    ("plant", Access::Read, "array<vec4<R>>"),
    ("lane_state", Access::ReadWrite, "array<vec4<R>>"),
    ("acc", Access::ReadWrite, "array<vec4<R>>"),
    // (cohort, time bin, bucket) counts: crate::bands
    ("bands", Access::ReadWrite, "array<atomic<u32>>"),
    // (slot, sample, field) values: engine::TRACE_NAMES
    ("traces", Access::ReadWrite, "array<R>"),
];

/// Index of a binding by name; None for a name not in [`BINDINGS`] (a defect the context
/// reports instead of binding slot u32::MAX).
pub fn binding(name: &str) -> Option<u32> {
    BINDINGS.iter().position(|b| b.0 == name).map(|i| i as u32)
}

const REAL_WGSL: &str = include_str!("../../shaders/real.wgsl");
const SPLIT_F32_WGSL: &str = include_str!("../../shaders/split_f32.wgsl");
const SPLIT_F64_WGSL: &str = include_str!("../../shaders/split_f64.wgsl");
const LANES_WGSL: &str = include_str!("../../shaders/lanes.wgsl");

/// A float as a WGSL abstract literal that converts exactly to `R`: Rust prints the shortest
/// decimal that reads back as the same f64 (an f32 value widened to f64 reads back exactly), and
/// the exponent form is a float literal in WGSL.
fn lit(x: f64) -> String {
    format!("{x:e}")
}

/// The precision-specific constants of `real.rs` as (ln coefficients, exp coefficients, ln2 hi,
/// ln2 lo, exp range).
fn real_consts(p: Precision) -> (Vec<f64>, Vec<f64>, f64, f64, (f64, f64)) {
    let w = |v: &[f32]| v.iter().map(|&x| x as f64).collect::<Vec<_>>();
    match p {
        Precision::F64 => {
            (real::LN_POLY_F64.to_vec(), real::EXP_POLY_F64.to_vec(), real::LN2_HI, real::LN2_LO, real::EXP_RANGE_F64)
        }
        Precision::F32 => (
            w(&real::LN_POLY_F32),
            w(&real::EXP_POLY_F32),
            real::LN2_HI_F32 as f64,
            real::LN2_LO_F32 as f64,
            (real::EXP_RANGE_F32.0 as f64, real::EXP_RANGE_F32.1 as f64),
        ),
    }
}

fn horner_fn(out: &mut String, name: &str, coef: &[f64]) {
    let _ = writeln!(out, "fn {name}(x: R) -> R {{\n    var p: R = {};", lit(coef[0]));
    for c in &coef[1..] {
        let _ = writeln!(out, "    p = fma(p, x, {});", lit(*c));
    }
    let _ = writeln!(out, "    return p;\n}}");
}

/// The generated declarations for precision `p`.
pub fn prelude(p: Precision) -> String {
    let mut o = String::new();
    let r = match p {
        Precision::F64 => "f64",
        Precision::F32 => "f32",
    };
    let _ = writeln!(o, "// Generated by src/gpu/layout.rs (the Rust twin of every declaration here).");
    let _ = writeln!(o, "alias R = {r};");
    let _ = writeln!(o, "const WORKGROUP_SIZE: u32 = {WORKGROUP_SIZE}u;");
    let consts = [
        ("GLUCOSE_MAX_MG_DL", GLUCOSE_MAX_MG_DL),
        ("INSULIN_NEG_TOL", INSULIN_NEG_TOL),
        ("STATE_BOUND", STATE_BOUND),
        ("FLUSH_BELOW", FLUSH_BELOW),
        ("RISK_FLOOR_MG_DL", RISK_FLOOR_MG_DL),
    ];
    for (name, v) in consts {
        let _ = writeln!(o, "const {name}: R = {};", lit(v));
    }
    let (ln_poly, exp_poly, ln2_hi, ln2_lo, (exp_lo, exp_hi)) = real_consts(p);
    // the value `T::c(x)` has in Rust
    let round = |x: f64| match p {
        Precision::F64 => x,
        Precision::F32 => x as f32 as f64,
    };
    for (name, v) in [
        ("LN2_HI", ln2_hi),
        ("LN2_LO", ln2_lo),
        ("LOG2_E", round(real::LOG2_E)),
        ("SQRT_2", round(real::SQRT_2)),
        ("EXP_MIN", exp_lo),
        ("EXP_MAX", exp_hi),
    ] {
        let _ = writeln!(o, "const {name}: R = {};", lit(v));
    }
    horner_fn(&mut o, "ln_poly", &ln_poly);
    horner_fn(&mut o, "exp_poly", &exp_poly);

    let _ = writeln!(o, "struct Dispatch {{");
    for name in Dispatch::FIELDS {
        let _ = writeln!(o, "    {name}: u32,");
    }
    let _ = writeln!(o, "}}\nstruct Nominal {{");
    for fl in NOMINAL_LAYOUT {
        let _ = writeln!(o, "    {}: {},", fl.name, fl.wgsl_type());
    }
    let _ = writeln!(o, "}}");
    let _ = writeln!(o, "struct NominalU {{\n    v: array<vec4<R>, {NOMINAL_VEC4}>,\n}}");
    let names = |n: &[&str]| n.iter().map(|s| format!("    {s}: R,\n")).collect::<String>();
    let _ = writeln!(o, "struct Plant {{\n{}}}", names(&PLANT_NAMES[..7]));
    let _ = writeln!(o, "struct State {{\n{}}}", names(&STATE_NAMES));
    let _ = writeln!(o, "struct Acc {{\n{}}}", names(&ACC_NAMES));
    for (i, (name, access, ty)) in BINDINGS.iter().enumerate() {
        let space = match access {
            Access::Uniform => "uniform",
            Access::Read => "storage, read",
            Access::ReadWrite => "storage, read_write",
        };
        let _ = writeln!(o, "@group(0) @binding({i}) var<{space}> {name}: {ty};");
    }
    for (name, v) in [
        ("NO_TRACE", NO_TRACE),
        ("MEAL_FIELDS", MEAL_FIELDS as u32),
        ("GLUCOSE_BUCKETS", GLUCOSE_BUCKETS as u32),
        ("INSULIN_BUCKETS", INSULIN_BUCKETS as u32),
        ("BAND_BUCKETS", BAND_BUCKETS as u32),
        ("TRACE_FIELDS", TRACE_FIELDS as u32),
    ] {
        let _ = writeln!(o, "const {name}: u32 = {v}u;");
    }
    o += &lane_buffer_fns();
    // a lane's values before its first step (twin: engine::cpu's Block::new)
    let _ = writeln!(o, "const ALIVE: R = {};", lit(ALIVE));
    let empty = Acc::<f64>::empty().to_array().map(round);
    let _ = writeln!(o, "fn empty_acc() -> Acc {{ return Acc({}); }}", empty.map(lit).join(", "));
    let _ = writeln!(o, "{}", load_nominal_fn());
    o
}

/// The loaders and storers of the per-lane buffers ([`LaneBuffer`], one vec4 per block):
/// `load_plant(i, x)` fills the `Ctx` x's plant and meal gain; `load_lane(i)` is the lane as the
/// last dispatch left it, `load_state(i)` only its ten states (the trial's first dispatch);
/// `store_lane(i, l)` writes all of it back.
fn lane_buffer_fns() -> String {
    let block = |b: LaneBuffer, k: usize| format!("{}[{k}u * dispatch.stride + i]", b.binding());
    // the statements that set `var.place` from the blocks that hold the values `keep` selects
    let load = |b: LaneBuffer, var: &str, keep: &dyn Fn(&str) -> bool| {
        let places = b.places();
        let mut o = String::new();
        for (k, chunk) in places.chunks(4).enumerate() {
            if !chunk.iter().any(|p| keep(p)) {
                continue;
            }
            let v = format!("{}{k}", &b.binding()[..1]);
            let _ = writeln!(o, "    let {v} = {};", block(b, k));
            for (c, p) in chunk.iter().enumerate() {
                if keep(p) {
                    let _ = writeln!(o, "    {var}{p} = {v}.{};", ["x", "y", "z", "w"][c]);
                }
            }
        }
        o
    };
    let all = |_: &str| true;
    let mut o = String::new();
    let _ =
        writeln!(o, "fn load_plant(i: u32, x: ptr<function, Ctx>) {{\n{}}}", load(LaneBuffer::Plant, "(*x).", &all));
    let _ = writeln!(
        o,
        "fn load_lane(i: u32) -> Lane {{\n    var l: Lane;\n{}{}    return l;\n}}",
        load(LaneBuffer::State, "l.", &all),
        load(LaneBuffer::Acc, "l.", &all)
    );
    let _ = writeln!(
        o,
        "fn load_state(i: u32) -> State {{\n    var l: Lane;\n{}    return l.s;\n}}",
        load(LaneBuffer::State, "l.", &|p| p.starts_with("s."))
    );
    let mut store = String::new();
    for b in [LaneBuffer::State, LaneBuffer::Acc] {
        let places = b.places();
        for (k, chunk) in places.chunks(4).enumerate() {
            let mut c: Vec<String> = chunk.iter().map(|p| format!("l.{p}")).collect();
            c.resize(4, "R(0.0)".into());
            let _ = writeln!(store, "    {} = vec4<R>({});", block(b, k), c.join(", "));
        }
    }
    let _ = writeln!(o, "fn store_lane(i: u32, l: Lane) {{\n{store}}}");
    o
}

/// The WGSL constructor of a value of shape `dims` (any depth: a scalar, `array<R, n>(…)`,
/// arrays of those), its elements from `next` in row-major order.
fn construct(dims: &[usize], next: &mut dyn FnMut() -> String) -> String {
    match dims.split_first() {
        None => next(),
        Some((&n, rest)) => {
            let ty = rest.iter().rev().fold("R".to_string(), |t, m| format!("array<{t}, {m}>"));
            let parts: Vec<String> = (0..n).map(|_| construct(rest, next)).collect();
            format!("array<{ty}, {n}>({})", parts.join(", "))
        }
    }
}

/// `load_nominal()`: the `Nominal` from the `nominal` uniform, element e of the packed layout
/// at `nominal.v[e / 4]`, component e % 4 (constant indices only).
fn load_nominal_fn() -> String {
    let el = |e: usize| format!("nominal.v[{}].{}", e / 4, ["x", "y", "z", "w"][e % 4]);
    let mut e = 0;
    let mut args = Vec::new();
    for f in NOMINAL_LAYOUT {
        let mut one = || {
            e += 1;
            el(e - 1)
        };
        args.push(construct(f.dims, &mut one));
    }
    format!("fn load_nominal() -> Nominal {{\n    return Nominal({});\n}}", args.join(", "))
}

/// The complete WGSL module for precision `p`: generated declarations, the exponent split for
/// `p`, `real.wgsl`, `lanes.wgsl`, the generated bodies and entry points (`bodies`).
pub fn shader_source(p: Precision) -> String {
    let split = match p {
        Precision::F64 => SPLIT_F64_WGSL,
        Precision::F32 => SPLIT_F32_WGSL,
    };
    format!("{}\n{split}\n{REAL_WGSL}\n{LANES_WGSL}\n{}", prelude(p), super::bodies::generated())
}

/// Bytes of one `R`.
pub fn real_size(p: Precision) -> usize {
    match p {
        Precision::F64 => 8,
        Precision::F32 => 4,
    }
}
