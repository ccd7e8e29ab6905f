//! The GPU kernel against a bare RK4 shader of the same closed loop (`benches/bare_rk4.wgsl`: no
//! metrics, no box check, no meals or samples), on the adapter wgpu picks, f32, in one process
//! so the ratio is of the same run. Prints lane-steps/s of: the bare shader (upload, one
//! dispatch per chunk of steps, readback), aptrial's kernel alone (`gpu::Context::run`, with and
//! without histograms), and whole runs (`run_on`: sampling, kernel, metrics), each the best of
//! `APTRIAL_BARE_REPEAT` (3) rounds (each runs every row once, in turn; a round's ratios compare
//! runs made close together, and the median over rounds is printed beside the ratio of the
//! bests), at `APTRIAL_BARE_LANES` (10^6) lanes of scenario 2C, subject 1.
//!
//! `cargo bench --bench bare`

use aptrial::backend::gpu::{self, Chunking};
use aptrial::parts::model::ivp::Ivp;
use aptrial::parts::{Controller, Model};
use aptrial::run::{Backend, Engine, RunOptions, run_on};
use aptrial::sim::sampling;
use aptrial::sim::{EngineNominal, Precision, Recording};
use aptrial::trial::{Overrides, Trial};
use std::path::Path;
use std::time::Instant;
use wgpu::util::DeviceExt;

const TRIAL: &str = include_str!("../trials/scenario2c.toml");
const SHADER: &str = include_str!("bare_rk4.wgsl");

fn env(name: &str, default: usize) -> usize {
    std::env::var(name).ok().and_then(|v| v.parse().ok()).unwrap_or(default)
}

fn main() {
    // `cargo bench` passes --bench; nothing else is read
    let lanes = env("APTRIAL_BARE_LANES", 1_000_000);
    let repeat = env("APTRIAL_BARE_REPEAT", 3).max(1);
    let ov = Overrides { lanes: Some(lanes), seed: None };
    let mut trial = match Trial::from_toml(Path::new("trials/scenario2c.toml"), TRIAL, &ov) {
        Ok(t) => t,
        Err(e) => panic!("{e}"),
    };
    trial.cohorts.truncate(1);
    let instance = gpu::adapter::instance();
    let (adapter, summary) = match gpu::adapter::choose_gpu(gpu::adapter::enumerate(&instance), Precision::F32) {
        Ok(a) => a,
        Err(e) => {
            eprintln!("skipping: {e}");
            return;
        }
    };
    println!("adapter: {}; {lanes} lanes x {} steps, {repeat} rounds", summary.label(), trial.steps);
    let lane_steps = (lanes * trial.steps) as f64;
    let bare = Bare::new(&adapter, &trial);
    let ctx = match gpu::Context::new(&adapter, Precision::F32) {
        Ok(c) => c,
        Err(e) => panic!("{e}"),
    };
    let specs = sampling::cohort(&trial, &trial.cohorts[0]);
    let input = [(&trial.cohorts[0], specs.as_slice())];
    let engine = Engine::Gpu(Box::new(ctx));
    let Engine::Gpu(ctx) = &engine else { unreachable!() };
    let kernel = |bands: bool| {
        let rec = Recording { bands, traces: 0 };
        let _ = ctx.run(&trial, &input, &Chunking::default(), &rec, &|_| {});
    };
    let whole = |bands: bool| {
        let mut opts = RunOptions::new(Backend::Gpu, Precision::F32);
        opts.recording.bands = bands;
        let _ = run_on(&trial, &engine, &opts);
    };
    let mut rows: Vec<(&str, Row<'_>)> = vec![
        ("bare RK4 shader", Box::new(|| bare.run())),
        ("kernel, no histograms", Box::new(|| kernel(false))),
        ("kernel, histograms", Box::new(|| kernel(true))),
        ("whole run, --no-plots", Box::new(|| whole(false))),
        ("whole run (default)", Box::new(|| whole(true))),
    ];
    // rounds of every row in turn: on a shared machine whose speed drifts over seconds, each
    // round's ratios compare runs made close together
    let mut times = vec![Vec::with_capacity(repeat); rows.len()];
    for _ in 0..repeat {
        for ((_, f), t) in rows.iter_mut().zip(&mut times) {
            let t0 = Instant::now();
            f();
            t.push(t0.elapsed().as_secs_f64());
        }
    }
    let best = |t: &[f64]| t.iter().copied().fold(f64::INFINITY, f64::min);
    // the median over rounds of a's time over b's
    let median_ratio = |a: &[f64], b: &[f64]| {
        let mut r: Vec<f64> = a.iter().zip(b).map(|(x, y)| x / y).collect();
        r.sort_by(f64::total_cmp);
        (r[(r.len() - 1) / 2] + r[r.len() / 2]) / 2.0
    };
    println!("{:<26}{:>10}{:>16}{:>16}{:>18}", "", "best s", "lane-steps/s", "of bare", "of bare (rounds)");
    for ((name, _), t) in rows.iter().zip(&times) {
        let s = best(t);
        println!(
            "{name:<26}{s:>10.3}{:>16.3e}{:>16.2}{:>18.2}",
            lane_steps / s,
            best(&times[0]) / s,
            median_ratio(&times[0], t)
        );
    }
    // what the histograms cost, run against run in each round
    println!(
        "histograms' cost (median over rounds): kernel x{:.3}, whole run x{:.3}",
        median_ratio(&times[2], &times[1]),
        median_ratio(&times[4], &times[3])
    );
}

/// One row's run.
type Row<'a> = Box<dyn Fn() + 'a>;

/// The bare shader's device, pipeline and buffers, built once.
struct Bare {
    device: wgpu::Device,
    queue: wgpu::Queue,
    pipeline: wgpu::ComputePipeline,
    bind: wgpu::BindGroup,
    plant: Vec<f32>,
    state: Vec<f32>,
    b_plant: wgpu::Buffer,
    b_state: wgpu::Buffer,
    b_read: wgpu::Buffer,
    groups: u32,
}

impl Bare {
    fn new(adapter: &wgpu::Adapter, trial: &Trial) -> Bare {
        let (device, queue) = match pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("bare"),
            required_limits: adapter.limits(),
            ..Default::default()
        })) {
            Ok(d) => d,
            Err(e) => panic!("{e}"),
        };
        let nom = nominal_uniform(trial);
        let (plant, state, n, cap) = lanes(trial);
        let wg = 64;
        use wgpu::BufferUsages as U;
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("bare_rk4.wgsl"),
            source: wgpu::ShaderSource::Wgsl(SHADER.into()),
        });
        let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some("bare"),
            layout: None,
            module: &module,
            entry_point: Some("bare_main"),
            compilation_options: Default::default(),
            cache: None,
        });
        let b_nom = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("nom"),
            contents: bytemuck::cast_slice(&nom),
            usage: U::UNIFORM,
        });
        let run = [n as u32, trial.steps as u32, cap as u32, 0];
        let b_run = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("run"),
            contents: bytemuck::cast_slice(&run),
            usage: U::UNIFORM,
        });
        let b_plant = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("plant"),
            size: (plant.len() * 4) as u64,
            usage: U::STORAGE | U::COPY_DST,
            mapped_at_creation: false,
        });
        let state_bytes = (state.len() * 4) as u64;
        let b_state = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("state"),
            size: state_bytes,
            usage: U::STORAGE | U::COPY_DST | U::COPY_SRC,
            mapped_at_creation: false,
        });
        let b_read = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("read"),
            size: state_bytes,
            usage: U::MAP_READ | U::COPY_DST,
            mapped_at_creation: false,
        });
        let layout = pipeline.get_bind_group_layout(0);
        let bind = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("bare"),
            layout: &layout,
            entries: &[
                wgpu::BindGroupEntry { binding: 0, resource: b_nom.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 1, resource: b_run.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 2, resource: b_plant.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 3, resource: b_state.as_entire_binding() },
            ],
        });
        Bare { device, queue, pipeline, bind, plant, state, b_plant, b_state, b_read, groups: (cap / wg) as u32 }
    }

    /// One run of the bare shader: upload, one dispatch, readback.
    fn run(&self) {
        let state_bytes = (self.state.len() * 4) as u64;
        self.queue.write_buffer(&self.b_plant, 0, bytemuck::cast_slice(&self.plant));
        self.queue.write_buffer(&self.b_state, 0, bytemuck::cast_slice(&self.state));
        let mut enc = self.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("bare") });
        {
            let mut pass =
                enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("bare"), timestamp_writes: None });
            pass.set_pipeline(&self.pipeline);
            pass.set_bind_group(0, &self.bind, &[]);
            pass.dispatch_workgroups(self.groups, 1, 1);
        }
        enc.copy_buffer_to_buffer(&self.b_state, 0, &self.b_read, 0, state_bytes);
        self.queue.submit([enc.finish()]);
        let slice = self.b_read.slice(..);
        slice.map_async(wgpu::MapMode::Read, |_| {});
        let _ = self.device.poll(wgpu::PollType::wait_indefinitely());
        let mut check = f32::NAN;
        if let Ok(view) = slice.get_mapped_range() {
            let out: &[f32] = bytemuck::cast_slice(&view);
            check = out[0];
        }
        self.b_read.unmap();
        // lane 0's glucose after the day: finite, physiological (the shader ran)
        assert!(check.is_finite() && check > 20.0 && check < 600.0, "bare shader glucose {check}");
    }
}

/// The bare shader's uniform: the paper's loop's nominal values in its order.
fn nominal_uniform(trial: &Trial) -> [f32; 36] {
    let c = &trial.cohorts[0];
    let Some(n) = aptrial::analysis::stability::paper_nominals(trial, c) else { unreachable!() };
    let n = n.cast::<f32>();
    let e = EngineNominal::new(trial, c).cast::<f32>();
    let (m, k, u_max) = (&n.model, &n.controller, n.pump.u_max);
    let nom: [f32; 36] = [
        k.p1,
        k.p2,
        k.p3,
        k.p4,
        k.p5,
        k.egp,
        k.p6,
        m.inv_tmax,
        k.l[0],
        k.l[1],
        k.l[2],
        k.l[3],
        k.k[0],
        k.k[1],
        k.k[2],
        k.k[3],
        k.xs[0],
        k.xs[1],
        k.xs[2],
        k.xs[3],
        k.u_b,
        u_max,
        e.grid.half_dt,
        e.grid.dt,
        m.gut_ra[2],
        m.gut_ra[3],
        m.gut_ra[4],
        m.gut_ra[5],
        m.gut_ra[6],
        m.gut_ra[7],
        e.grid.dt_6,
        0.0,
        m.gut_d1,
        m.gut_d2[0],
        m.gut_d2[1],
        0.0,
    ];
    nom
}

/// Every lane's plant and state values, lane-minor in 64-lane workgroups: (plant, state, lanes,
/// lanes rounded up to a workgroup).
fn lanes(trial: &Trial) -> (Vec<f32>, Vec<f32>, usize, usize) {
    let c = &trial.cohorts[0];
    let Some(of) = c.parts.observer_feedback() else { panic!("scenario 2C runs the paper's controller") };
    let aptrial::parts::registry::ModelSpec::Ivp(ivp) = &c.parts.model else { panic!("scenario 2C's plant is ivp") };
    let env = trial.env(c);
    let specs = sampling::cohort(trial, c);
    let n = specs.len();
    let wg = 64;
    let cap = n.div_ceil(wg) * wg;
    let mut plant = vec![0f32; 7 * cap];
    let mut state = vec![0f32; 10 * cap];
    for (i, s) in specs.iter().enumerate() {
        let p = Ivp::lane(&env, ivp, s);
        for (j, v) in [p.p1, p.p2, p.p3, p.p4, p.p5, p.egp, p.p6].iter().enumerate() {
            plant[j * cap + i] = *v as f32;
        }
        let x = Ivp::initial(&env, ivp, s);
        let h =
            <aptrial::parts::controller::observer_feedback::ObserverFeedback as Controller>::initial(&env, of, s, x.x1);
        for (j, v) in [x.x1, x.x2, x.x3, x.x4, x.d1, x.d2, h.h1, h.h2, h.h3, h.h4].iter().enumerate() {
            state[j * cap + i] = *v as f32;
        }
    }
    (plant, state, n, cap)
}
