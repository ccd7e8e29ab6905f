//! Finding GPU adapters, describing them (`aptrial adapters`, summary.json) and choosing one for
//! `--backend gpu` or `--backend auto`.

use crate::error::GpuError;
use crate::sim::Precision;
use serde::Serialize;

/// What a user needs to know about an adapter, and what summary.json records.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, serde::Deserialize)]
pub struct AdapterSummary {
    pub name: String,
    /// Vulkan, Metal, Dx12, Gl.
    pub backend: String,
    /// DiscreteGpu, IntegratedGpu, VirtualGpu, Cpu (a software rasterizer such as lavapipe), Other.
    pub device_type: String,
    pub driver: String,
    pub driver_info: String,
    /// Whether the adapter runs f64 shaders (`--precision f64`).
    pub shader_f64: bool,
    pub max_storage_buffer_binding_size: u64,
    pub max_buffer_size: u64,
    pub max_compute_workgroups_per_dimension: u32,
    pub max_compute_invocations_per_workgroup: u32,
    pub max_storage_buffers_per_shader_stage: u32,
}

impl AdapterSummary {
    pub fn of(adapter: &wgpu::Adapter) -> Self {
        let info = adapter.get_info();
        let limits = adapter.limits();
        AdapterSummary {
            name: info.name,
            backend: format!("{:?}", info.backend),
            device_type: format!("{:?}", info.device_type),
            driver: info.driver,
            driver_info: info.driver_info,
            shader_f64: adapter.features().contains(wgpu::Features::SHADER_F64),
            max_storage_buffer_binding_size: limits.max_storage_buffer_binding_size,
            max_buffer_size: limits.max_buffer_size,
            max_compute_workgroups_per_dimension: limits.max_compute_workgroups_per_dimension,
            max_compute_invocations_per_workgroup: limits.max_compute_invocations_per_workgroup,
            max_storage_buffers_per_shader_stage: limits.max_storage_buffers_per_shader_stage,
        }
    }

    /// "name (backend, device type)".
    pub fn label(&self) -> String {
        format!("{} ({}, {})", self.name, self.backend, self.device_type)
    }

    /// A hardware GPU (discrete, integrated or virtual), not a software rasterizer.
    pub fn is_hardware(&self) -> bool {
        matches!(self.device_type.as_str(), "DiscreteGpu" | "IntegratedGpu" | "VirtualGpu")
    }

    /// Preference order: hardware before software, discrete before integrated before virtual,
    /// Vulkan and Metal before DirectX 12 before OpenGL (GL has no f64 and no timeouts control).
    fn rank(&self) -> (u8, u8) {
        let ty = match self.device_type.as_str() {
            "DiscreteGpu" => 0,
            "IntegratedGpu" => 1,
            "VirtualGpu" => 2,
            "Cpu" => 3,
            _ => 4,
        };
        let be = match self.backend.as_str() {
            "Vulkan" | "Metal" => 0,
            "Dx12" => 1,
            _ => 2,
        };
        (ty, be)
    }
}

/// The wgpu instance (backends from `WGPU_BACKEND` if set, else all that are compiled in).
pub fn instance() -> wgpu::Instance {
    let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
    desc.flags = wgpu::InstanceFlags::empty();
    wgpu::Instance::new(desc.with_env())
}

/// Every adapter the instance finds, best first.
pub fn enumerate(instance: &wgpu::Instance) -> Vec<(wgpu::Adapter, AdapterSummary)> {
    let mut all: Vec<(wgpu::Adapter, AdapterSummary)> =
        pollster::block_on(instance.enumerate_adapters(wgpu::Backends::all()))
            .into_iter()
            .map(|a| {
                let s = AdapterSummary::of(&a);
                (a, s)
            })
            .collect();
    all.sort_by_key(|(_, s)| s.rank());
    all
}

/// How to get an adapter, for the error when there is none.
pub const NO_ADAPTER_HINT: &str = "install a Vulkan driver: for Mesa's software adapter (lavapipe), \
     `apt-get install mesa-vulkan-drivers libvulkan1` on Debian or Ubuntu; or run on the CPU with \
     --backend cpu";

/// What `--backend auto` decided.
pub enum AutoChoice {
    Gpu(wgpu::Adapter, AdapterSummary),
    /// No suitable hardware adapter; the reason, for the user.
    Cpu(String),
}

/// The adapter for `--backend gpu`: the best one, software adapters included, that runs the
/// precision.
pub fn choose_gpu(
    adapters: Vec<(wgpu::Adapter, AdapterSummary)>,
    precision: Precision,
) -> Result<(wgpu::Adapter, AdapterSummary), GpuError> {
    let best_name = match adapters.first() {
        None => return Err(GpuError::NoAdapter { hint: NO_ADAPTER_HINT.to_string() }),
        Some((_, s)) => s.label(),
    };
    adapters
        .into_iter()
        .find(|(_, s)| precision == Precision::F32 || s.shader_f64)
        .ok_or(GpuError::NoF64 { adapter: best_name })
}

/// The choice for `--backend auto`: a hardware adapter that runs the precision, else the CPU.
pub fn choose_auto(adapters: Vec<(wgpu::Adapter, AdapterSummary)>, precision: Precision) -> AutoChoice {
    let hardware: Vec<_> = adapters.into_iter().filter(|(_, s)| s.is_hardware()).collect();
    if hardware.is_empty() {
        return AutoChoice::Cpu("no hardware GPU adapter".to_string());
    }
    let names: Vec<String> = hardware.iter().map(|(_, s)| s.label()).collect();
    match hardware.into_iter().find(|(_, s)| precision == Precision::F32 || s.shader_f64) {
        Some((a, s)) => AutoChoice::Gpu(a, s),
        None => AutoChoice::Cpu(format!("{} has no f64 shaders (SHADER_F64)", names.join(", "))),
    }
}
