//! The GPU runtime: adapter choice (`WGPU_BACKEND`, `WGPU_ADAPTER_NAME`), the device with
//! the limits the kernels need, error and device-loss capture, buffers and read-back.

use super::pipelines::PipelineCache;
use anyhow::{bail, Context, Result};
use std::sync::{Arc, Mutex};

/// What the kernels need from a device. `linear.wgsl` is the largest user: 16 x 16
/// invocations, 8 KiB of workgroup memory, 6 storage buffers, a second bind group with a
/// dynamic uniform offset.
pub struct KernelNeeds {
    pub invocations_per_workgroup: u32,
    pub workgroup_size_x: u32,
    pub workgroup_size_y: u32,
    pub workgroup_storage_bytes: u32,
    pub storage_buffers_per_stage: u32,
    pub bind_groups: u32,
    pub dynamic_uniform_buffers: u32,
    /// Smallest storage binding accepted at start; larger batches are checked when their
    /// buffers are made.
    pub storage_binding_bytes: u64,
}

pub const NEEDS: KernelNeeds = KernelNeeds {
    invocations_per_workgroup: 256,
    workgroup_size_x: 64,
    workgroup_size_y: 16,
    workgroup_storage_bytes: 8192,
    storage_buffers_per_stage: 6,
    bind_groups: 2,
    dynamic_uniform_buffers: 1,
    storage_binding_bytes: 64 << 20,
};

/// Which adapter to take: backends and an optional name substring (case-insensitive).
#[derive(Debug, Clone)]
pub struct AdapterChoice {
    pub backends: wgpu::Backends,
    pub name: Option<String>,
}

impl AdapterChoice {
    /// From `WGPU_BACKEND` (vulkan|metal|dx12|gl, comma-separated; unset: all) and
    /// `WGPU_ADAPTER_NAME` (unset: any).
    pub fn from_env() -> Result<AdapterChoice> {
        let backends = match std::env::var("WGPU_BACKEND") {
            Ok(s) if !s.trim().is_empty() => parse_backends(&s)?,
            _ => wgpu::Backends::all(),
        };
        let name = std::env::var("WGPU_ADAPTER_NAME").ok().filter(|s| !s.trim().is_empty());
        Ok(AdapterChoice { backends, name })
    }
}

/// `vulkan`, `metal`, `dx12`, `gl` (and wgpu's aliases vk, mtl, d3d12, gles, opengl),
/// comma-separated.
pub fn parse_backends(s: &str) -> Result<wgpu::Backends> {
    let mut b = wgpu::Backends::empty();
    for part in s.split(',') {
        b |= match part.trim().to_ascii_lowercase().as_str() {
            "vulkan" | "vk" => wgpu::Backends::VULKAN,
            "metal" | "mtl" => wgpu::Backends::METAL,
            "dx12" | "d3d12" => wgpu::Backends::DX12,
            "gl" | "gles" | "opengl" => wgpu::Backends::GL,
            other => bail!("WGPU_BACKEND: {other:?} is not a backend; expected vulkan, metal, dx12 or gl (comma-separated)"),
        };
    }
    Ok(b)
}

fn describe(info: &wgpu::AdapterInfo) -> String {
    format!("{} ({:?}, {:?}, driver {:?} {:?})", info.name, info.backend, info.device_type, info.driver, info.driver_info)
}

/// Why an adapter cannot run the kernels (None: it can).
fn unfit(adapter: &wgpu::Adapter) -> Option<String> {
    let l = adapter.limits();
    let n = &NEEDS;
    if !adapter.get_downlevel_capabilities().flags.contains(wgpu::DownlevelFlags::COMPUTE_SHADERS) {
        return Some("no compute shaders".into());
    }
    // The renderer writes camera depth to an R32Float target; GL drivers (wgpu's fallback
    // where no Vulkan driver is installed) cannot, and would fail later at pipeline creation.
    let zcam = adapter.get_texture_format_features(wgpu::TextureFormat::R32Float);
    if !zcam.allowed_usages.contains(wgpu::TextureUsages::RENDER_ATTACHMENT) {
        return Some("cannot render to R32Float (the renderer's depth target)".into());
    }
    let checks: [(&str, u64, u64); 8] = [
        ("max_compute_invocations_per_workgroup", l.max_compute_invocations_per_workgroup as u64, n.invocations_per_workgroup as u64),
        ("max_compute_workgroup_size_x", l.max_compute_workgroup_size_x as u64, n.workgroup_size_x as u64),
        ("max_compute_workgroup_size_y", l.max_compute_workgroup_size_y as u64, n.workgroup_size_y as u64),
        ("max_compute_workgroup_storage_size", l.max_compute_workgroup_storage_size as u64, n.workgroup_storage_bytes as u64),
        ("max_storage_buffers_per_shader_stage", l.max_storage_buffers_per_shader_stage as u64, n.storage_buffers_per_stage as u64),
        ("max_bind_groups", l.max_bind_groups as u64, n.bind_groups as u64),
        ("max_dynamic_uniform_buffers_per_pipeline_layout", l.max_dynamic_uniform_buffers_per_pipeline_layout as u64, n.dynamic_uniform_buffers as u64),
        ("max_storage_buffer_binding_size", l.max_storage_buffer_binding_size, n.storage_binding_bytes),
    ];
    let short: Vec<String> = checks.iter().filter(|c| c.1 < c.2).map(|c| format!("{} = {} < {}", c.0, c.1, c.2)).collect();
    if short.is_empty() {
        None
    } else {
        Some(short.join(", "))
    }
}

fn rank(t: wgpu::DeviceType) -> u32 {
    match t {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Cpu => 3,
        wgpu::DeviceType::Other => 4,
    }
}

/// Which matmul kernel of linear.wgsl a device runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MatmulKernel {
    /// 64 x 64 tiles staged in workgroup memory, 4 x 4 per invocation (GPUs).
    Tiled,
    /// No workgroup memory, 8 x 8 per invocation in registers (CPU adapters where
    /// K % 4 != 0).
    Regs,
    /// x and W read as vec4 along K, 32 x 16 per invocation (CPU adapters); layers with
    /// K % 4 != 0 run [`MatmulKernel::Regs`] instead.
    Vec4,
}

impl MatmulKernel {
    /// Every kernel, in the order `ROBOKEYGEN_MATMUL` lists them.
    pub const ALL: [MatmulKernel; 3] = [MatmulKernel::Tiled, MatmulKernel::Regs, MatmulKernel::Vec4];

    pub fn entry(self) -> &'static str {
        match self {
            MatmulKernel::Tiled => "linear",
            MatmulKernel::Regs => "linear_regs",
            MatmulKernel::Vec4 => "linear_vec4",
        }
    }

    /// The block of y one workgroup computes: (rows, columns).
    pub fn tile(self) -> (usize, usize) {
        match self {
            MatmulKernel::Tiled | MatmulKernel::Regs => (64, 64),
            MatmulKernel::Vec4 => (32, 128),
        }
    }

    /// The kernel that runs a product with inner dimension `k` (Vec4 needs K % 4 == 0).
    pub fn for_k(self, k: usize) -> MatmulKernel {
        if self == MatmulKernel::Vec4 && k % 4 != 0 {
            MatmulKernel::Regs
        } else {
            self
        }
    }

    /// The name `ROBOKEYGEN_MATMUL` takes.
    pub fn name(self) -> &'static str {
        match self {
            MatmulKernel::Tiled => "tiled",
            MatmulKernel::Regs => "regs",
            MatmulKernel::Vec4 => "vec4",
        }
    }

    /// `ROBOKEYGEN_MATMUL=tiled|regs|vec4`, else by adapter type (CPU adapters: vec4,
    /// about 3x regs on lavapipe: tests/gpu_matmul_speed.rs).
    fn choose(info: &wgpu::AdapterInfo) -> Result<MatmulKernel> {
        match std::env::var("ROBOKEYGEN_MATMUL").as_deref() {
            Ok(s) if !s.trim().is_empty() => match Self::ALL.iter().find(|k| k.name() == s.trim().to_ascii_lowercase()) {
                Some(&k) => Ok(k),
                None => bail!("ROBOKEYGEN_MATMUL: {s:?}; expected one of {:?}", Self::ALL.map(|k| k.name())),
            },
            _ => Ok(if info.device_type == wgpu::DeviceType::Cpu { MatmulKernel::Vec4 } else { MatmulKernel::Tiled }),
        }
    }
}

/// A device, its queue and the compiled kernels. Errors the device reports (validation,
/// out of memory, device loss) are captured and returned by the next [`GpuContext::check`]
/// instead of panicking; after a device loss make a new context.
pub struct GpuContext {
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub info: wgpu::AdapterInfo,
    pub limits: wgpu::Limits,
    /// The matmul every linear layer uses on this device.
    pub matmul: MatmulKernel,
    pub(crate) pipelines: PipelineCache,
    /// A 16-byte buffer bound where a kernel's optional input is absent.
    pub(crate) dummy: wgpu::Buffer,
    lost: Arc<Mutex<Option<String>>>,
    errors: Arc<Mutex<Vec<String>>>,
}

impl GpuContext {
    /// The best adapter allowed by `WGPU_BACKEND` / `WGPU_ADAPTER_NAME` (discrete, then
    /// integrated, virtual, CPU).
    pub fn new() -> Result<GpuContext> {
        Self::with_choice(&AdapterChoice::from_env()?)
    }

    pub fn with_choice(choice: &AdapterChoice) -> Result<GpuContext> {
        let instance = wgpu::Instance::new(wgpu::InstanceDescriptor { backends: choice.backends, ..wgpu::InstanceDescriptor::new_without_display_handle() });
        let adapters = pollster::block_on(instance.enumerate_adapters(choice.backends));
        let mut seen = Vec::new();
        let mut fit = Vec::new();
        for a in adapters {
            let info = a.get_info();
            let name_ok = choice.name.as_ref().is_none_or(|n| info.name.to_lowercase().contains(&n.to_lowercase()));
            let why = if !name_ok { Some("name does not match".to_string()) } else { unfit(&a) };
            match why {
                Some(w) => seen.push(format!("{} [skipped: {w}]", describe(&info))),
                None => {
                    seen.push(describe(&info));
                    fit.push(a);
                }
            }
        }
        fit.sort_by_key(|a| rank(a.get_info().device_type));
        let Some(adapter) = fit.into_iter().next() else {
            bail!(
                "no GPU adapter fits (WGPU_BACKEND={:?}, WGPU_ADAPTER_NAME={:?}); adapters seen: {}",
                std::env::var("WGPU_BACKEND").unwrap_or_default(),
                choice.name.clone().unwrap_or_default(),
                if seen.is_empty() { "none".to_string() } else { seen.join("; ") }
            );
        };
        Self::from_adapter(adapter)
    }

    fn from_adapter(adapter: wgpu::Adapter) -> Result<GpuContext> {
        let info = adapter.get_info();
        let matmul = MatmulKernel::choose(&info)?;
        let al = adapter.limits();
        // Everything the adapter offers: large batches need its full buffer sizes, and the
        // kernels' own needs were checked in `unfit`.
        let required_limits = al;
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("robokeygen"),
            required_limits,
            ..Default::default()
        }))
        .with_context(|| format!("{}: cannot open the device", describe(&info)))?;
        let lost = Arc::new(Mutex::new(None));
        let l2 = lost.clone();
        device.set_device_lost_callback(move |reason, msg| {
            *l2.lock().unwrap_or_else(|e| e.into_inner()) = Some(format!("{reason:?}: {msg}"));
        });
        let errors = Arc::new(Mutex::new(Vec::new()));
        let e2 = errors.clone();
        device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
            e2.lock().unwrap_or_else(|p| p.into_inner()).push(e.to_string());
        }));
        let limits = device.limits();
        let pipelines = PipelineCache::new(&device);
        let dummy = device.create_buffer(&wgpu::BufferDescriptor { label: Some("dummy"), size: 16, usage: wgpu::BufferUsages::STORAGE, mapped_at_creation: false });
        let ctx = GpuContext { device, queue, info, limits, matmul, pipelines, dummy, lost, errors };
        ctx.check("opening the device")?;
        Ok(ctx)
    }

    /// One line naming the device.
    pub fn describe(&self) -> String {
        format!("{}, matmul {:?}", describe(&self.info), self.matmul)
    }

    /// Returns the first error the device reported since the last check, or device loss.
    pub fn check(&self, doing: &str) -> Result<()> {
        let errors_seen = !self.errors.lock().unwrap_or_else(|e| e.into_inner()).is_empty();
        if errors_seen {
            // lets a pending device-lost callback run, so that loss is reported as such
            let _ = self.device.poll(wgpu::PollType::Poll);
        }
        if let Some(l) = self.lost.lock().unwrap_or_else(|e| e.into_inner()).clone() {
            bail!("{DEVICE_LOST}: {} was lost while {doing} ({l}); make a new GpuContext (a new Estimator) to go on", self.info.name);
        }
        let mut errs = self.errors.lock().unwrap_or_else(|e| e.into_inner());
        if !errs.is_empty() {
            let all = errs.join("; ");
            errs.clear();
            bail!("GPU error while {doing} on {}: {all}", self.info.name);
        }
        Ok(())
    }

    /// The error for a failed wait or mapping: device loss when the device is gone (a
    /// pending loss callback gets its chance first), else `what`.
    fn failure(&self, doing: &str, what: String) -> anyhow::Error {
        let _ = self.device.poll(wgpu::PollType::Poll);
        match self.check(doing) {
            Err(e) if self.is_lost() => e,
            _ => anyhow::anyhow!("{what}"),
        }
    }

    /// Whether the device was lost (every later call fails).
    pub fn is_lost(&self) -> bool {
        self.lost.lock().unwrap_or_else(|e| e.into_inner()).is_some()
    }

    fn check_size(&self, bytes: u64, label: &str) -> Result<()> {
        if bytes > self.limits.max_storage_buffer_binding_size || bytes > self.limits.max_buffer_size {
            bail!(
                "GPU buffer {label:?}: {bytes} bytes exceeds the device's limit ({} bytes per storage binding, {} per buffer on {}); use a smaller batch",
                self.limits.max_storage_buffer_binding_size,
                self.limits.max_buffer_size,
                self.info.name
            );
        }
        Ok(())
    }

    /// A storage buffer of `len` f32 (or u32), at least 16 bytes.
    pub fn storage(&self, len: usize, label: &str) -> Result<wgpu::Buffer> {
        if self.is_lost() {
            self.check(&format!("making buffer {label:?}"))?;
        }
        let bytes = ((len * 4) as u64).max(16);
        self.check_size(bytes, label)?;
        Ok(self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: bytes.div_ceil(4) * 4,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::COPY_SRC,
            mapped_at_creation: false,
        }))
    }

    /// A storage buffer holding `data` (f32, u32: anything Pod).
    pub fn upload<T: bytemuck::Pod>(&self, data: &[T], label: &str) -> Result<wgpu::Buffer> {
        let bytes: &[u8] = bytemuck::cast_slice(data);
        let b = self.storage(bytes.len().div_ceil(4), label)?;
        // create + write rather than create_buffer_init: that one panics on a lost device
        if !bytes.is_empty() {
            self.queue.write_buffer(&b, 0, bytes);
        }
        Ok(b)
    }

    /// A uniform buffer holding `value`.
    pub fn uniform<T: bytemuck::Pod>(&self, value: &T, label: &str) -> wgpu::Buffer {
        let bytes = bytemuck::bytes_of(value);
        let b = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: (bytes.len() as u64).div_ceil(16) * 16,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        self.queue.write_buffer(&b, 0, bytes);
        b
    }

    /// Overwrites the start of `buf` with `data`.
    pub fn write<T: bytemuck::Pod>(&self, buf: &wgpu::Buffer, data: &[T]) {
        let bytes: &[u8] = bytemuck::cast_slice(data);
        if !bytes.is_empty() {
            self.queue.write_buffer(buf, 0, bytes);
        }
    }

    /// Submits `encoder` and waits for the device to finish it.
    pub fn submit_wait(&self, encoder: wgpu::CommandEncoder, doing: &str) -> Result<()> {
        self.check(doing)?;
        self.queue.submit([encoder.finish()]);
        self.device.poll(wgpu::PollType::wait_indefinitely()).map_err(|e| self.failure(doing, format!("GPU wait failed while {doing}: {e:?}")))?;
        self.check(doing)
    }
}

/// A mappable copy of the first `len` words of a storage buffer, recorded into a command
/// buffer and read after it ran.
pub struct Readback {
    staging: wgpu::Buffer,
    len: usize,
}

impl Readback {
    pub fn new(ctx: &GpuContext, len: usize, label: &str) -> Readback {
        let staging = ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: ((len * 4) as u64).max(16),
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        Readback { staging, len }
    }

    pub fn record(&self, encoder: &mut wgpu::CommandEncoder, src: &wgpu::Buffer) {
        if self.len > 0 {
            encoder.copy_buffer_to_buffer(src, 0, &self.staging, 0, (self.len * 4) as u64);
        }
    }

    /// After the command buffer ran: the copied words.
    pub fn read<T: bytemuck::Pod>(&self, ctx: &GpuContext) -> Result<Vec<T>> {
        if self.len == 0 {
            return Ok(Vec::new());
        }
        let bytes = (self.len * 4) as u64;
        let slice = self.staging.slice(0..bytes);
        let done = Arc::new(Mutex::new(None));
        let d2 = done.clone();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            *d2.lock().unwrap_or_else(|e| e.into_inner()) = Some(r);
        });
        // One wait usually fires the mapping callback, but not always (seen on a loaded
        // lavapipe): poll again until it has fired, within a deadline.
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(120);
        let result = loop {
            ctx.device.poll(wgpu::PollType::wait_indefinitely()).map_err(|e| ctx.failure("reading results back", format!("GPU wait failed while reading back: {e:?}")))?;
            ctx.check("reading results back")?;
            if let Some(r) = done.lock().unwrap_or_else(|e| e.into_inner()).take() {
                break r;
            }
            if std::time::Instant::now() > deadline {
                bail!("GPU read-back did not complete within 120 s");
            }
            std::thread::sleep(std::time::Duration::from_millis(1));
        };
        if let Err(e) = result {
            return Err(ctx.failure("reading results back", format!("GPU read-back failed: {e}")));
        }
        let out = {
            let view = slice.get_mapped_range().map_err(|e| anyhow::anyhow!("GPU read-back: cannot map: {e:?}"))?;
            bytemuck::cast_slice::<u8, T>(&view).to_vec()
        };
        self.staging.unmap();
        Ok(out)
    }
}

/// Words every device-loss error carries, so that a batch run can tell loss (stop, keep
/// the lines written, resume on a working device) from one frame's failure (record it, go
/// on), whatever context was wrapped around the error on its way up.
pub const DEVICE_LOST: &str = "GPU device lost";

/// Whether `e` (or an error it wraps) is device loss.
pub fn is_device_lost(e: &anyhow::Error) -> bool {
    e.chain().any(|c| c.to_string().contains(DEVICE_LOST))
}

/// A batch run stops on device loss (every later frame would fail too, and failed lines
/// would be skipped on resume): the error says where the lines written so far are.
pub fn stop_on_device_loss<T>(r: &Result<T>, out: &std::path::Path) -> Result<()> {
    match r {
        Err(e) if is_device_lost(e) => {
            Err(anyhow::anyhow!("{e:#}").context(format!("the run stopped; the lines written so far are kept in {}: rerun with --resume on a working device", crate::data::resume::partial_path(out).display())))
        }
        _ => Ok(()),
    }
}

/// For tests and benches: a context, or None with a printed reason when no adapter fits;
/// with `ROBOKEYGEN_REQUIRE_GPU=1` (CI) a missing adapter is an error instead.
pub fn context_or_skip(what: &str) -> Result<Option<GpuContext>> {
    match GpuContext::new() {
        Ok(c) => Ok(Some(c)),
        Err(e) if std::env::var("ROBOKEYGEN_REQUIRE_GPU").is_ok_and(|v| v == "1") => Err(e.context(format!("{what}: ROBOKEYGEN_REQUIRE_GPU=1 but no GPU adapter"))),
        Err(e) => {
            // straight to the stderr handle: the test harness captures eprintln!
            use std::io::Write;
            let _ = writeln!(std::io::stderr(), "{what}: skipped, no GPU adapter (set ROBOKEYGEN_REQUIRE_GPU=1 to fail instead): {e:#}");
            Ok(None)
        }
    }
}

/// Keeps a headless run's output clean of the Vulkan loader's complaint. Mesa's Vulkan
/// drivers (lavapipe included) load their Wayland support at instance creation, and
/// libwayland prints `error: XDG_RUNTIME_DIR is invalid or not set in the environment.`
/// when there is no session folder, as on a server or in a container. Where the variable
/// is unset or names no folder, it is pointed at a private one (mode 0700) under the temp
/// folder; a set, valid value is left alone. Call it first in `main`, before other threads
/// start (it sets an environment variable); the `robokeygen` binary does.
pub fn quiet_headless_loader() {
    let valid = std::env::var_os("XDG_RUNTIME_DIR").is_some_and(|d| std::path::Path::new(&d).is_dir());
    if valid {
        return;
    }
    #[cfg(unix)]
    let owner = {
        use std::os::unix::fs::MetadataExt;
        std::fs::metadata("/proc/self").map(|m| m.uid().to_string()).unwrap_or_else(|_| "user".into())
    };
    #[cfg(not(unix))]
    let owner = "user".to_string();
    let dir = std::env::temp_dir().join(format!("robokeygen-runtime-{owner}"));
    if std::fs::create_dir_all(&dir).is_err() {
        return; // then the driver complains, as it did before
    }
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let _ = std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o700));
    }
    std::env::set_var("XDG_RUNTIME_DIR", &dir);
}
