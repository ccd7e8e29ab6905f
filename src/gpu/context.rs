//! The GPU context, built once per run: device, queue, the compiled kernel and its bind group
//! layout, and the error sinks that turn device errors into `GpuError`s. `Context::run` splits
//! the lanes into chunks that fit the adapter's binding limits and the steps into dispatches of a
//! measured duration; each chunk goes upload → dispatches → copy → map → read.

use super::adapter::AdapterSummary;
use super::layout::{
    self, ACC_ROWS, Access, BINDINGS, Dispatch, LANE_STATE_ROWS, PLANT_FIELDS, STATUS_ROW,
    WORKGROUP_SIZE,
};
use crate::engine::{ALIVE, LaneOutcome, Precision, Schedule, initial_state, nominal, plant_values};
use crate::error::GpuError;
use crate::kernel::{ACC_FIELDS, Acc, STATE_FIELDS, State};
use crate::real::Real;
use crate::sampling::LaneSpec;
use crate::trial::{Cohort, Trial};
use std::sync::{Arc, Mutex};
use std::time::Instant;

/// How lanes and steps are split. `None` = chosen from the adapter's limits and measured
/// dispatch times; the tests force small values to show that splitting changes nothing.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Chunking {
    /// At most this many lanes per chunk (rounded down to a multiple of the workgroup size).
    pub max_lanes_per_chunk: Option<usize>,
    /// At most this many steps per dispatch.
    pub max_steps_per_dispatch: Option<usize>,
    /// Aim for dispatches of about this long (ms) [default: 100 on hardware GPUs, whose drivers
    /// stop long dispatches; 2000 on software adapters, where each extra dispatch costs ~1 %].
    pub target_dispatch_ms: Option<f64>,
}

/// What a run on the GPU did, for the user and the benchmark.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct GpuStats {
    pub chunks: usize,
    pub dispatches: usize,
    pub lanes_per_chunk: usize,
}

/// Errors the device reported through its callbacks, collected until checked.
#[derive(Default)]
struct Sink {
    errors: Vec<wgpu::Error>,
    lost: Option<String>,
}

/// An open device with the kernel compiled for one precision.
pub struct Context {
    pub adapter: AdapterSummary,
    pub precision: Precision,
    device: wgpu::Device,
    queue: wgpu::Queue,
    pipeline: wgpu::ComputePipeline,
    bind_layout: wgpu::BindGroupLayout,
    limits: wgpu::Limits,
    sink: Arc<Mutex<Sink>>,
}

/// Steps in the first dispatch, before any timing is known.
const FIRST_DISPATCH_STEPS: usize = 16;
/// A dispatch may grow at most this factor over the previous one.
const MAX_GROWTH: usize = 8;

impl Context {
    /// Opens `adapter` and compiles the kernel for `precision`.
    pub fn new(adapter: &wgpu::Adapter, precision: Precision) -> Result<Self, GpuError> {
        let summary = AdapterSummary::of(adapter);
        let label = summary.label();
        if precision == Precision::F64 && !summary.shader_f64 {
            return Err(GpuError::NoF64 { adapter: label });
        }
        let features = match precision {
            Precision::F64 => wgpu::Features::SHADER_F64,
            Precision::F32 => wgpu::Features::empty(),
        };
        let limits = adapter.limits();
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("aptrial"),
            required_features: features,
            required_limits: limits.clone(),
            ..Default::default()
        }))
        .map_err(|e| GpuError::RequestDevice { adapter: label.clone(), message: e.to_string() })?;
        let sink = Arc::new(Mutex::new(Sink::default()));
        let s = sink.clone();
        device.on_uncaptured_error(Arc::new(move |e| {
            if let Ok(mut g) = s.lock() {
                g.errors.push(e);
            }
        }));
        let s = sink.clone();
        device.set_device_lost_callback(move |reason, msg| {
            if let Ok(mut g) = s.lock() {
                g.lost = Some(format!("{reason:?}: {msg}"));
            }
        });
        let source = layout::shader_source(precision);
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("lanes.wgsl"),
            source: wgpu::ShaderSource::Wgsl(source.into()),
        });
        let entries: Vec<wgpu::BindGroupLayoutEntry> = BINDINGS
            .iter()
            .enumerate()
            .map(|(i, (_, access, _))| wgpu::BindGroupLayoutEntry {
                binding: i as u32,
                visibility: wgpu::ShaderStages::COMPUTE,
                ty: wgpu::BindingType::Buffer {
                    ty: match access {
                        Access::Uniform => wgpu::BufferBindingType::Uniform,
                        Access::Read => wgpu::BufferBindingType::Storage { read_only: true },
                        Access::ReadWrite => wgpu::BufferBindingType::Storage { read_only: false },
                    },
                    has_dynamic_offset: false,
                    min_binding_size: None,
                },
                count: None,
            })
            .collect();
        let bind_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("lanes bindings"),
            entries: &entries,
        });
        let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("lanes pipeline layout"),
            bind_group_layouts: &[Some(&bind_layout)],
            immediate_size: 0,
        });
        let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some("lanes pipeline"),
            layout: Some(&pipeline_layout),
            module: &module,
            entry_point: Some(layout::ENTRY_POINT),
            compilation_options: Default::default(),
            cache: None,
        });
        let ctx = Context { adapter: summary, precision, device, queue, pipeline, bind_layout, limits, sink };
        ctx.check("compiling the kernel")?;
        Ok(ctx)
    }

    /// Turns anything the device reported since the last check into an error.
    fn check(&self, what: &str) -> Result<(), GpuError> {
        let Ok(mut g) = self.sink.lock() else {
            return Err(self.internal(what, "the error sink was poisoned".into()));
        };
        let adapter = self.adapter.label();
        let what = what.to_string();
        if let Some(message) = g.lost.take() {
            return Err(GpuError::DeviceLost { adapter, what, message });
        }
        match g.errors.drain(..).next() {
            None => Ok(()),
            Some(wgpu::Error::OutOfMemory { source }) => {
                Err(GpuError::OutOfMemory { adapter, what, message: source.to_string() })
            }
            Some(wgpu::Error::Validation { description, .. }) => {
                Err(GpuError::Validation { adapter, what, message: description })
            }
            Some(wgpu::Error::Internal { description, .. }) => {
                Err(GpuError::Internal { adapter, what, message: description })
            }
        }
    }

    fn internal(&self, what: &str, message: String) -> GpuError {
        GpuError::Internal { adapter: self.adapter.label(), what: what.to_string(), message }
    }

    /// Blocks until the queue is idle.
    fn wait(&self, what: &str) -> Result<(), GpuError> {
        if let Err(e) = self.device.poll(wgpu::PollType::wait_indefinitely()) {
            self.check(what)?;
            return Err(GpuError::DeviceLost {
                adapter: self.adapter.label(),
                what: what.to_string(),
                message: e.to_string(),
            });
        }
        self.check(what)
    }

    /// The most lanes one chunk may hold: every per-lane buffer within the binding and buffer
    /// size limits, one dispatch within the workgroup-count limit; a multiple of the workgroup
    /// size.
    pub fn max_chunk_lanes(&self) -> usize {
        let bytes = self.limits.max_storage_buffer_binding_size.min(self.limits.max_buffer_size);
        let per_lane = (LANE_STATE_ROWS.max(ACC_ROWS).max(PLANT_FIELDS) * layout::real_size(self.precision)) as u64;
        let by_memory = (bytes / per_lane) as usize;
        let by_groups = self.limits.max_compute_workgroups_per_dimension as usize * WORKGROUP_SIZE as usize;
        let wg = WORKGROUP_SIZE as usize;
        by_memory.min(by_groups) / wg * wg
    }

    /// Runs every lane of the given cohorts (each with its specs in lane order) and returns each
    /// cohort's outcomes in lane order.
    pub fn run(
        &self,
        trial: &Trial,
        cohorts: &[(&Cohort, &[LaneSpec])],
        chunking: &Chunking,
    ) -> Result<(Vec<Vec<LaneOutcome>>, GpuStats), GpuError> {
        match self.precision {
            Precision::F64 => self.run_typed::<f64>(trial, cohorts, chunking),
            Precision::F32 => self.run_typed::<f32>(trial, cohorts, chunking),
        }
    }

    fn buffer(&self, label: &str, bytes: usize, usage: wgpu::BufferUsages) -> wgpu::Buffer {
        self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            // a binding may not be empty
            size: bytes.max(16) as u64,
            usage,
            mapped_at_creation: false,
        })
    }

    fn run_typed<T: Real + bytemuck::Pod>(
        &self,
        trial: &Trial,
        cohorts: &[(&Cohort, &[LaneSpec])],
        chunking: &Chunking,
    ) -> Result<(Vec<Vec<LaneOutcome>>, GpuStats), GpuError> {
        use wgpu::BufferUsages as U;
        let size = std::mem::size_of::<T>();
        let total: usize = cohorts.iter().map(|(_, s)| s.len()).sum();
        let mut out: Vec<Vec<LaneOutcome>> = cohorts.iter().map(|(_, s)| Vec::with_capacity(s.len())).collect();
        if total == 0 {
            return Ok((out, GpuStats::default()));
        }
        let wg = WORKGROUP_SIZE as usize;
        let mut cap = self.max_chunk_lanes();
        if let Some(m) = chunking.max_lanes_per_chunk {
            cap = cap.min(m.max(wg) / wg * wg);
        }
        cap = cap.min(total.div_ceil(wg) * wg);
        if cap == 0 {
            return Err(GpuError::TooSmall {
                adapter: self.adapter.label(),
                message: format!(
                    "a storage binding of {} bytes can't hold one workgroup of lanes",
                    self.limits.max_storage_buffer_binding_size
                ),
            });
        }

        // trial-wide inputs
        let sched = Schedule::new(trial);
        let nominals: Vec<T> = cohorts.iter().flat_map(|(c, _)| layout::pack_nominal(&nominal::<T>(trial, c))).collect();
        let mut meal_step: Vec<u32> = sched.meals.iter().map(|&(s, _)| s as u32).collect();
        let mut meal_grams: Vec<T> = sched.meals.iter().map(|&(_, g)| T::c(g)).collect();
        meal_step.push(u32::MAX);
        meal_grams.push(T::ZERO);

        let b_dispatch = self.buffer("dispatch", std::mem::size_of::<Dispatch>(), U::UNIFORM | U::COPY_DST);
        let b_nominals = self.buffer("nominals", nominals.len() * size, U::STORAGE | U::COPY_DST);
        let b_meal_step = self.buffer("meal_step", meal_step.len() * 4, U::STORAGE | U::COPY_DST);
        let b_meal_grams = self.buffer("meal_grams", meal_grams.len() * size, U::STORAGE | U::COPY_DST);
        let b_cohort = self.buffer("cohort_of", cap * 4, U::STORAGE | U::COPY_DST);
        let b_plant = self.buffer("plant", PLANT_FIELDS * cap * size, U::STORAGE | U::COPY_DST);
        let state_bytes = LANE_STATE_ROWS * cap * size;
        let acc_bytes = ACC_ROWS * cap * size;
        let b_state = self.buffer("lane_state", state_bytes, U::STORAGE | U::COPY_DST | U::COPY_SRC);
        let b_acc = self.buffer("acc", acc_bytes, U::STORAGE | U::COPY_DST | U::COPY_SRC);
        let b_read_state = self.buffer("lane_state readback", state_bytes, U::MAP_READ | U::COPY_DST);
        let b_read_acc = self.buffer("acc readback", acc_bytes, U::MAP_READ | U::COPY_DST);
        self.check("allocating buffers")?;
        self.queue.write_buffer(&b_nominals, 0, bytemuck::cast_slice(&nominals));
        self.queue.write_buffer(&b_meal_step, 0, bytemuck::cast_slice(&meal_step));
        self.queue.write_buffer(&b_meal_grams, 0, bytemuck::cast_slice(&meal_grams));
        let buffers = [
            ("dispatch", &b_dispatch),
            ("nominals", &b_nominals),
            ("meal_step", &b_meal_step),
            ("meal_grams", &b_meal_grams),
            ("cohort_of", &b_cohort),
            ("plant", &b_plant),
            ("lane_state", &b_state),
            ("acc", &b_acc),
        ];
        let entries: Vec<wgpu::BindGroupEntry> = buffers
            .iter()
            .map(|(name, b)| wgpu::BindGroupEntry { binding: layout::binding(name), resource: b.as_entire_binding() })
            .collect();
        let bind_group = self.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("lanes bind group"),
            layout: &self.bind_layout,
            entries: &entries,
        });
        self.check("binding buffers")?;

        // lanes in trial order: (cohort position, lane index)
        let lanes: Vec<(usize, usize)> =
            cohorts.iter().enumerate().flat_map(|(ci, (_, s))| (0..s.len()).map(move |k| (ci, k))).collect();
        let target_ms = chunking
            .target_dispatch_ms
            .unwrap_or(if self.adapter.is_hardware() { 100.0 } else { 2000.0 });
        let max_steps = chunking.max_steps_per_dispatch.unwrap_or(usize::MAX).max(1);
        let mut steps_per_dispatch = FIRST_DISPATCH_STEPS.min(max_steps);
        let mut stats = GpuStats { chunks: 0, dispatches: 0, lanes_per_chunk: cap };
        let empty_acc = Acc::<T>::empty().to_array();

        for chunk in lanes.chunks(cap) {
            let n = chunk.len();
            // upload: struct of arrays, element (row, lane) at row * cap + lane
            let mut cohort_of = vec![0u32; cap];
            let mut plant = vec![T::ZERO; PLANT_FIELDS * cap];
            let mut state = vec![T::ZERO; LANE_STATE_ROWS * cap];
            let mut acc = vec![T::ZERO; ACC_ROWS * cap];
            for (i, &(ci, k)) in chunk.iter().enumerate() {
                let (c, specs) = cohorts[ci];
                cohort_of[i] = ci as u32;
                for (j, v) in plant_values(trial, &specs[k]).iter().enumerate() {
                    plant[j * cap + i] = T::c(*v);
                }
                for (j, v) in initial_state(c, &specs[k]).to_array().iter().enumerate() {
                    state[j * cap + i] = T::c(*v);
                }
                state[STATUS_ROW * cap + i] = T::c(ALIVE);
                for (j, v) in empty_acc.iter().enumerate() {
                    acc[j * cap + i] = *v;
                }
            }
            self.queue.write_buffer(&b_cohort, 0, bytemuck::cast_slice(&cohort_of));
            self.queue.write_buffer(&b_plant, 0, bytemuck::cast_slice(&plant));
            self.queue.write_buffer(&b_state, 0, bytemuck::cast_slice(&state));
            self.queue.write_buffer(&b_acc, 0, bytemuck::cast_slice(&acc));
            drop((cohort_of, plant, state, acc));

            // the time grid, in dispatches of about target_ms
            let mut step = 0usize;
            while step < sched.steps {
                let end = (step + steps_per_dispatch).min(sched.steps);
                let meal_at = |s: usize| sched.meals.partition_point(|&(m, _)| m < s) as u32;
                let d = Dispatch {
                    lane_count: n as u32,
                    stride: cap as u32,
                    step_begin: step as u32,
                    step_end: end as u32,
                    meal_begin: meal_at(step),
                    meal_end: meal_at(end),
                    control_every: sched.control_every as u32,
                    sample_every: sched.sample_every as u32,
                };
                let t0 = Instant::now();
                self.queue.write_buffer(&b_dispatch, 0, bytemuck::bytes_of(&d));
                let mut enc = self.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("lanes steps") });
                {
                    let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                        label: Some("lanes pass"),
                        timestamp_writes: None,
                    });
                    pass.set_pipeline(&self.pipeline);
                    pass.set_bind_group(0, &bind_group, &[]);
                    pass.dispatch_workgroups(n.div_ceil(wg) as u32, 1, 1);
                }
                self.queue.submit([enc.finish()]);
                self.wait("running the kernel")?;
                stats.dispatches += 1;
                let ms = t0.elapsed().as_secs_f64() * 1e3;
                let done = end - step;
                step = end;
                // next dispatch: scaled to the target, growing at most MAX_GROWTH-fold
                let scaled = (done as f64 * target_ms / ms.max(1e-3)).floor() as usize;
                steps_per_dispatch = scaled.clamp(1, done * MAX_GROWTH).min(max_steps);
            }

            // download
            let mut enc = self.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("lanes readback") });
            enc.copy_buffer_to_buffer(&b_state, 0, &b_read_state, 0, state_bytes as u64);
            enc.copy_buffer_to_buffer(&b_acc, 0, &b_read_acc, 0, acc_bytes as u64);
            self.queue.submit([enc.finish()]);
            let state_slice = b_read_state.slice(..state_bytes as u64);
            let acc_slice = b_read_acc.slice(..acc_bytes as u64);
            let (tx, rx) = std::sync::mpsc::channel();
            for slice in [&state_slice, &acc_slice] {
                let tx = tx.clone();
                slice.map_async(wgpu::MapMode::Read, move |r| {
                    let _ = tx.send(r);
                });
            }
            self.wait("reading results back")?;
            for _ in 0..2 {
                match rx.try_recv() {
                    Ok(Ok(())) => {}
                    Ok(Err(e)) => return Err(self.internal("mapping the results", e.to_string())),
                    Err(e) => return Err(self.internal("mapping the results", e.to_string())),
                }
            }
            {
                let map_err = |e: wgpu::MapRangeError| self.internal("mapping the results", e.to_string());
                let state_view = state_slice.get_mapped_range().map_err(map_err)?;
                let acc_view = acc_slice.get_mapped_range().map_err(map_err)?;
                let state: &[T] = bytemuck::cast_slice(&state_view);
                let acc: &[T] = bytemuck::cast_slice(&acc_view);
                for (i, &(ci, _)) in chunk.iter().enumerate() {
                    let st = State::from_array(std::array::from_fn::<T, STATE_FIELDS, _>(|j| state[j * cap + i]));
                    let a = Acc::from_array(std::array::from_fn::<T, ACC_FIELDS, _>(|j| acc[j * cap + i]));
                    out[ci].push(LaneOutcome::from_lane(&a, &st, state[STATUS_ROW * cap + i], trial.dt_min));
                }
            }
            b_read_state.unmap();
            b_read_acc.unmap();
            stats.chunks += 1;
        }
        Ok((out, stats))
    }
}
