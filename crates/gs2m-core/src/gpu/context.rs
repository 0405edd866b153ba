//! The wgpu instance, adapter choice and device: one [`GpuContext`] per process and adapter.
//!
//! Adapter choice: `auto` (a real GPU if there is one, else the CPU adapter), `cpu` (Mesa lavapipe
//! or any other software adapter), `gpu:N` (the N-th hardware GPU in PCI bus order) or a
//! case-insensitive part of an adapter's name. Only the native backends are compiled in (Vulkan,
//! Metal, DX12), so the GL llvmpipe adapter is never picked.

use std::collections::HashMap;
use std::sync::{Arc, Mutex, OnceLock};

use crate::error::{Error, Result};

/// Storage buffers one kernel may bind: WebGPU's default 8, plus its parameter block (kernels read
/// parameters from storage, see `kernel`) and one to spare. Native adapters allow more (Vulkan
/// desktop and lavapipe: thousands; Metal: 29 shared with the other buffer bindings).
pub const STORAGE_BUFFERS_PER_STAGE: u32 = 10;

/// Environment variable that selects the adapter when the caller gives none.
pub const ADAPTER_ENV: &str = "GS2M_ADAPTER";

/// The native backends gs2m uses: Vulkan (Linux, Windows, Android), Metal (Apple), DX12 (Windows).
const BACKENDS: wgpu::Backends = wgpu::Backends::VULKAN.union(wgpu::Backends::METAL).union(wgpu::Backends::DX12);

/// Environment variable that keeps every device on the portable path (`GS2M_PORTABLE=1`): no
/// optional feature, core WGSL only, as on an adapter without them.
pub const PORTABLE_ENV: &str = "GS2M_PORTABLE";

/// The smallest subgroup the subgroup kernels serve (their workgroup memory holds one sum per
/// subgroup of a 64-invocation workgroup); adapters with smaller ones (WARP: 4) stay portable.
pub const MIN_SUBGROUP_SIZE: u32 = 8;

/// Optional features gs2m can detect. It uses `subgroup` where the adapter has it (the
/// rasterizer backward's per-Gaussian sums) and `timestamp-query` when profiling; the portable
/// path ([`GpuContext::portable`], `GS2M_PORTABLE=1`) uses none.
const OPTIONAL_FEATURES: [(wgpu::Features, &str); 4] = [
    (wgpu::Features::SUBGROUP, "subgroup"),
    (wgpu::Features::SHADER_FLOAT32_ATOMIC, "shader-float32-atomic"),
    (wgpu::Features::TIMESTAMP_QUERY, "timestamp-query"),
    (wgpu::Features::SHADER_F16, "shader-f16"),
];

/// Which adapter to use.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub enum AdapterChoice {
    /// A real GPU if present (discrete first), else the CPU adapter.
    Auto,
    /// A software adapter (lavapipe, SwiftShader, WARP).
    Cpu,
    /// The N-th hardware GPU (`gpu:N`, from 0) in PCI bus order: the order of `nvidia-smi` and of
    /// CUDA under `CUDA_DEVICE_ORDER=PCI_BUS_ID`, so a scheduler's GPU index (Ray's
    /// `CUDA_VISIBLE_DEVICES`, which Vulkan ignores) names one device. See [`gpus_in_bus_order`].
    Gpu(usize),
    /// The first adapter whose name contains this text (case-insensitive).
    Name(String),
}

impl AdapterChoice {
    /// Parses `auto`, `cpu`, `gpu:N` or a name fragment.
    pub fn parse(text: &str) -> Self {
        let lower = text.trim().to_ascii_lowercase();
        if let Some(n) = lower.strip_prefix("gpu:").and_then(|n| n.parse().ok()) {
            return Self::Gpu(n);
        }
        match lower.as_str() {
            "" | "auto" => Self::Auto,
            "cpu" => Self::Cpu,
            _ => Self::Name(text.trim().to_string()),
        }
    }

    /// The explicit choice if given, else `GS2M_ADAPTER`, else `auto`.
    pub fn resolve(explicit: Option<&str>) -> Self {
        match explicit {
            Some(text) => Self::parse(text),
            None => std::env::var(ADAPTER_ENV).map(|v| Self::parse(&v)).unwrap_or(Self::Auto),
        }
    }
}

/// What an adapter is and can do, for reports and error messages.
#[derive(Clone, Debug)]
pub struct AdapterReport {
    /// Adapter name, e.g. "llvmpipe (LLVM 15.0.6, 256 bits)".
    pub name: String,
    /// "Vulkan", "Metal" or "Dx12".
    pub backend: String,
    /// "DiscreteGpu", "IntegratedGpu", "VirtualGpu", "Cpu" or "Other".
    pub device_type: String,
    /// Driver name and version.
    pub driver: String,
    /// Optional features the adapter offers.
    pub features_available: Vec<String>,
    /// Optional features the device was opened with (empty for the portable path).
    pub features_enabled: Vec<String>,
    /// Key limits of the opened device (or of the adapter in a listing).
    pub limits: Vec<(String, u64)>,
}

fn report(adapter: &wgpu::Adapter, enabled: wgpu::Features, limits: &wgpu::Limits) -> AdapterReport {
    let info = adapter.get_info();
    let names = |features: wgpu::Features| {
        OPTIONAL_FEATURES.iter().filter(|(f, _)| features.contains(*f)).map(|(_, n)| n.to_string()).collect()
    };
    AdapterReport {
        name: info.name.clone(),
        backend: format!("{:?}", info.backend),
        device_type: format!("{:?}", info.device_type),
        driver: format!("{} {}", info.driver, info.driver_info).trim().to_string(),
        features_available: names(adapter.features()),
        features_enabled: names(enabled),
        limits: vec![
            ("max_buffer_size".into(), limits.max_buffer_size),
            ("max_storage_buffer_binding_size".into(), limits.max_storage_buffer_binding_size),
            ("max_storage_buffers_per_shader_stage".into(), limits.max_storage_buffers_per_shader_stage.into()),
            ("max_compute_workgroup_storage_size".into(), limits.max_compute_workgroup_storage_size.into()),
            ("max_compute_invocations_per_workgroup".into(), limits.max_compute_invocations_per_workgroup.into()),
            ("max_compute_workgroups_per_dimension".into(), limits.max_compute_workgroups_per_dimension.into()),
        ],
    }
}

/// Mesa's Vulkan drivers (lavapipe included) probe for a Wayland display while the instance is
/// created, and libwayland prints `error: XDG_RUNTIME_DIR is invalid or not set` when the variable
/// is missing (headless machines, containers, CI). gs2m draws nothing on screen, so an absolute
/// path that holds no display socket answers the probe without the false "error".
fn quiet_display_probe() {
    #[cfg(target_os = "linux")]
    {
        static ONCE: std::sync::Once = std::sync::Once::new();
        ONCE.call_once(|| {
            let valid = std::env::var_os("XDG_RUNTIME_DIR").is_some_and(|d| std::path::Path::new(&d).is_absolute());
            if !valid {
                std::env::set_var("XDG_RUNTIME_DIR", std::env::temp_dir());
            }
        });
    }
}

fn instance() -> wgpu::Instance {
    quiet_display_probe();
    let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
    desc.backends = BACKENDS;
    wgpu::Instance::new(desc)
}

/// Every adapter wgpu finds on the native backends, as reports (`gs2m devices`).
pub fn list_adapters() -> Vec<AdapterReport> {
    let adapters = pollster::block_on(instance().enumerate_adapters(BACKENDS));
    adapters.iter().map(|a| report(a, wgpu::Features::empty(), &a.limits())).collect()
}

pub(crate) fn portable_env() -> bool {
    std::env::var(PORTABLE_ENV).is_ok_and(|v| !matches!(v.trim(), "" | "0"))
}

fn is_software(info: &wgpu::AdapterInfo) -> bool {
    let name = info.name.to_ascii_lowercase();
    info.device_type == wgpu::DeviceType::Cpu
        || ["llvmpipe", "lavapipe", "swiftshader", "warp"].iter().any(|s| name.contains(s))
}

fn rank(info: &wgpu::AdapterInfo) -> u32 {
    match info.device_type {
        _ if is_software(info) => 3,
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        _ => 4,
    }
}

/// Indices of the hardware adapters, in PCI bus order (those without a bus id last, as enumerated).
/// A GPU that two backends expose (Vulkan and DX12 on Windows) counts once: only Vulkan's are
/// kept when Vulkan sees any. Vulkan's own order is the driver's, not the bus's, hence the sort.
fn gpus_in_bus_order(infos: &[wgpu::AdapterInfo]) -> Vec<usize> {
    let mut gpus: Vec<usize> = (0..infos.len()).filter(|&i| !is_software(&infos[i])).collect();
    if gpus.iter().any(|&i| infos[i].backend == wgpu::Backend::Vulkan) {
        gpus.retain(|&i| infos[i].backend == wgpu::Backend::Vulkan);
    }
    // The bus id is zero-padded hex (`0000:41:00.0`), so text order is bus order.
    gpus.sort_by_key(|&i| (infos[i].device_pci_bus_id.is_empty(), infos[i].device_pci_bus_id.clone()));
    gpus
}

fn pick(adapters: Vec<wgpu::Adapter>, choice: &AdapterChoice) -> Result<wgpu::Adapter> {
    if adapters.is_empty() {
        let tried = ["Vulkan", "Metal", "DX12"]
            .iter()
            .zip([wgpu::Backends::VULKAN, wgpu::Backends::METAL, wgpu::Backends::DX12])
            .filter(|(_, b)| wgpu::Instance::enabled_backend_features().contains(*b))
            .map(|(n, _)| format!("{n}: none"))
            .collect::<Vec<_>>()
            .join(", ");
        return Err(Error::NoAdapter { tried });
    }
    let available = || adapters.iter().map(|a| a.get_info().name).collect::<Vec<_>>().join("; ");
    let found = match choice {
        AdapterChoice::Auto => adapters.iter().min_by_key(|a| rank(&a.get_info())),
        AdapterChoice::Cpu => adapters.iter().find(|a| is_software(&a.get_info())),
        AdapterChoice::Gpu(n) => {
            let infos: Vec<_> = adapters.iter().map(|a| a.get_info()).collect();
            gpus_in_bus_order(&infos).get(*n).map(|&i| &adapters[i])
        }
        AdapterChoice::Name(part) => {
            let part = part.to_ascii_lowercase();
            adapters.iter().find(|a| a.get_info().name.to_ascii_lowercase().contains(&part))
        }
    };
    match found {
        Some(adapter) => Ok(adapter.clone()),
        None => Err(Error::AdapterNotFound {
            wanted: match choice {
                AdapterChoice::Auto => "auto".into(),
                AdapterChoice::Cpu => "cpu (a software adapter such as lavapipe)".into(),
                AdapterChoice::Gpu(n) => format!("gpu:{n} (hardware GPUs count from 0 in PCI bus order)"),
                AdapterChoice::Name(n) => n.clone(),
            },
            available: available(),
        }),
    }
}

/// The device gs2m computes on, with its queue, capabilities and captured errors.
pub struct GpuContext {
    /// The wgpu device.
    pub device: wgpu::Device,
    /// Its queue.
    pub queue: wgpu::Queue,
    /// What the adapter is and which features are on.
    pub report: AdapterReport,
    /// The limits the device was opened with.
    pub limits: wgpu::Limits,
    /// The adapter's smallest subgroup when the device was opened with the `subgroup` feature
    /// (kernels then use subgroup sums, compiled for it); `None` on the portable path.
    pub subgroup_min_size: Option<u32>,
    errors: Arc<Mutex<Vec<String>>>,
    lost: Arc<Mutex<Option<String>>>,
    pub(crate) kernels: super::kernel::KernelCache,
    /// Read-only buffers made once per device (see [`GpuContext::cached_buffer`]).
    pub(crate) constants: Mutex<HashMap<&'static str, wgpu::Buffer>>,
    pub(crate) profiler: Option<super::profile::Profiler>,
}

impl GpuContext {
    /// Opens a device on the chosen adapter with the optional features gs2m uses that it has
    /// (`subgroup`), unless `GS2M_PORTABLE=1`.
    pub fn new(choice: &AdapterChoice) -> Result<Self> {
        Self::open(choice, false, !portable_env())
    }

    /// Opens a device on the chosen adapter with no optional feature: the core-WGSL path every
    /// adapter runs.
    pub fn portable(choice: &AdapterChoice) -> Result<Self> {
        Self::open(choice, false, false)
    }

    pub(crate) fn open(choice: &AdapterChoice, profiled: bool, optional: bool) -> Result<Self> {
        let adapters = pollster::block_on(instance().enumerate_adapters(BACKENDS));
        let adapter = pick(adapters, choice)?;
        let supported = adapter.limits();
        if supported.max_storage_buffers_per_shader_stage < STORAGE_BUFFERS_PER_STAGE {
            return Err(Error::RequestDevice {
                adapter: adapter.get_info().name,
                why: format!(
                    "it binds {} storage buffers per shader stage, gs2m's kernels need {STORAGE_BUFFERS_PER_STAGE}; \
                     choose another adapter (GS2M_ADAPTER, or `cpu` for lavapipe)",
                    supported.max_storage_buffers_per_shader_stage
                ),
            });
        }
        // WebGPU defaults everywhere, except buffer sizes (scenes need more than 256 MiB buffers)
        // and the storage buffers a kernel binds.
        let limits = wgpu::Limits {
            max_buffer_size: supported.max_buffer_size,
            max_storage_buffer_binding_size: supported.max_storage_buffer_binding_size,
            max_storage_buffers_per_shader_stage: STORAGE_BUFFERS_PER_STAGE,
            ..wgpu::Limits::default()
        };
        let info = adapter.get_info();
        let subgroups = optional
            && adapter.features().contains(wgpu::Features::SUBGROUP)
            && info.subgroup_min_size >= MIN_SUBGROUP_SIZE;
        let mut features = if profiled { wgpu::Features::TIMESTAMP_QUERY } else { wgpu::Features::empty() };
        if subgroups {
            features |= wgpu::Features::SUBGROUP;
        }
        if !adapter.features().contains(features) {
            return Err(Error::RequestDevice {
                adapter: adapter.get_info().name,
                why: "profiling needs the timestamp-query feature".into(),
            });
        }
        let desc = wgpu::DeviceDescriptor {
            label: Some("gs2m"),
            required_features: features,
            required_limits: limits.clone(),
            ..Default::default()
        };
        let (device, queue) = pollster::block_on(adapter.request_device(&desc))
            .map_err(|e| Error::RequestDevice { adapter: adapter.get_info().name, why: e.to_string() })?;
        let errors = Arc::new(Mutex::new(Vec::new()));
        let sink = errors.clone();
        device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
            if let Ok(mut list) = sink.lock() {
                list.push(e.to_string());
            }
        }));
        let lost = Arc::new(Mutex::new(None));
        let flag = lost.clone();
        device.set_device_lost_callback(move |reason, message| {
            if let Ok(mut slot) = flag.lock() {
                *slot = Some(format!("{reason:?}: {message}"));
            }
        });
        let report = report(&adapter, features, &limits);
        let profiler = profiled.then(|| super::profile::Profiler::new(&device));
        Ok(Self {
            device,
            queue,
            report,
            limits,
            subgroup_min_size: subgroups.then_some(info.subgroup_min_size),
            errors,
            lost,
            kernels: Default::default(),
            constants: Default::default(),
            profiler,
        })
    }

    /// The process-wide context for a choice, created on first use and shared afterwards.
    pub fn shared(choice: &AdapterChoice) -> Result<Arc<Self>> {
        static CONTEXTS: OnceLock<Mutex<HashMap<AdapterChoice, Arc<GpuContext>>>> = OnceLock::new();
        let map = CONTEXTS.get_or_init(Default::default);
        let mut map = map.lock().map_err(|_| Error::DeviceLost("context registry poisoned".into()))?;
        if let Some(ctx) = map.get(choice) {
            return Ok(ctx.clone());
        }
        let ctx = Arc::new(Self::new(choice)?);
        map.insert(choice.clone(), ctx.clone());
        Ok(ctx)
    }

    /// Waits for all submitted work, then turns any captured device error into an [`Error`].
    pub fn finish(&self, what: &str) -> Result<()> {
        self.device.poll(wgpu::PollType::wait_indefinitely()).map_err(|e| Error::DeviceLost(e.to_string()))?;
        self.check(what)
    }

    /// Turns captured device errors into an [`Error`] without waiting.
    pub fn check(&self, what: &str) -> Result<()> {
        if let Some(reason) = self.lost.lock().ok().and_then(|l| l.clone()) {
            return Err(Error::DeviceLost(reason));
        }
        let first = self.errors.lock().ok().and_then(|mut list| {
            let first = list.first().cloned();
            list.clear();
            first
        });
        match first {
            None => Ok(()),
            Some(why) if why.to_ascii_lowercase().contains("out of memory") => Err(Error::OutOfMemory {
                what: what.to_string(),
                bytes: 0,
                limit: 0,
                adapter: self.report.name.clone(),
            }),
            Some(why) => Err(Error::Validation { kernel: what.to_string(), why }),
        }
    }

    /// True when the device runs on the CPU (lavapipe and friends).
    pub fn is_software(&self) -> bool {
        self.report.device_type == "Cpu"
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn info(name: &str, device_type: wgpu::DeviceType, backend: wgpu::Backend, bus: &str) -> wgpu::AdapterInfo {
        wgpu::AdapterInfo {
            name: name.into(),
            device_pci_bus_id: bus.into(),
            ..wgpu::AdapterInfo::new(device_type, backend)
        }
    }

    #[test]
    fn gpu_n_parses_to_an_index_and_anything_else_stays_a_name() {
        assert_eq!(AdapterChoice::parse("gpu:0"), AdapterChoice::Gpu(0));
        assert_eq!(AdapterChoice::parse(" GPU:12 "), AdapterChoice::Gpu(12));
        assert_eq!(AdapterChoice::parse("gpu:x"), AdapterChoice::Name("gpu:x".into()));
        assert_eq!(AdapterChoice::parse("GeForce"), AdapterChoice::Name("GeForce".into()));
        assert_eq!(AdapterChoice::parse("CPU"), AdapterChoice::Cpu);
    }

    #[test]
    fn gpus_count_in_bus_order_once_each_without_software_adapters() {
        use wgpu::{Backend::*, DeviceType::*};
        let infos = [
            info("llvmpipe", Cpu, Vulkan, ""),
            info("B", DiscreteGpu, Vulkan, "0000:c1:00.0"),
            info("A", DiscreteGpu, Vulkan, "0000:41:00.0"),
            info("A (DX12)", DiscreteGpu, Dx12, ""),
            info("no bus id", IntegratedGpu, Vulkan, ""),
        ];
        assert_eq!(gpus_in_bus_order(&infos), [2, 1, 4]);
        assert_eq!(gpus_in_bus_order(&infos[3..4]), [0]); // no Vulkan: the other backend's GPUs count
        assert!(gpus_in_bus_order(&infos[..1]).is_empty());
    }
}
