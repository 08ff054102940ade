//! The GPU context: adapter choice, device limits, error scopes, device loss, and the buffer
//! helpers every kernel host uses (upload, dispatch over more than 65,535 workgroups, readback).
//!
//! Lavapipe caps one storage binding at 128 MiB; kernel hosts split their work into bands whose
//! largest binding fits [`GpuContext::max_binding_bytes`].
//!
//! # Pools
//!
//! Kernel hosts take their band buffers, read-back staging buffers and textures from the
//! context's pools, so that repeated work reuses memory the driver has already mapped and
//! zeroed (first-touch page faults cost more than the kernels on lavapipe):
//!
//! - A buffer is keyed by a [`BufferKey`]: its label, its usage flags and its size class, the
//!   requested size rounded up to 1/8 octave ([`size_class`]: at most 12.5 % more, so a band a
//!   little smaller than the last reuses its buffer). A texture is keyed by a [`TextureKey`],
//!   the fields of its descriptor (label, size, format, usage, dimension, mip levels, samples).
//!   Different keys never share a resource.
//! - [`GpuContext::pooled_storage`], [`GpuContext::pooled_buffer`] and
//!   [`GpuContext::pooled_texture`] take an idle resource of that key out of the pool (the one
//!   returned last), or create one, and hand it over in a [`Pooled`] handle that derefs to it.
//!   While the handle lives nobody else gets that resource; dropping the handle puts it back
//!   idle. So threads sharing one context (two decodes, renders or plans at once) each work in
//!   their own buffers, and the context has no lock around a kernel host's work. A handle
//!   dropped while its thread panics, or a staging buffer whose mapping failed, is discarded
//!   rather than put back.
//! - The pools are bounded: at most [`POOL_IDLE_CAP_BYTES`] (1 GiB) of idle buffers and as many
//!   of idle textures; putting a resource back past the cap drops the idle resources returned
//!   longest ago first, and a resource larger than the cap alone is dropped instead of put back
//!   ([`GpuContext::set_pool_cap_bytes`] changes the cap). Resources in use do not count.
//!   [`GpuContext::release_pool`] drops every idle resource.
//! - Resources that no kernel writes (placeholders bound where a kernel variant reads nothing)
//!   are not pooled but shared: [`GpuContext::placeholder_texture`],
//!   [`GpuContext::placeholder_storage`].
//!
//! Work on a pooled resource is ordered on the context's one queue: the next holder's commands
//! run after the last holder's (wgpu orders them with barriers), and a host reads its results
//! back before it drops its handles.

use std::sync::{Arc, Mutex};

use crate::error::{Error, Result};
use crate::shaders::Kernel;

/// Where to run: `auto` picks the fastest path: a hardware GPU, else the CPU twins (also when
/// the only adapter is a software one such as lavapipe, on which the twins are faster at every
/// stage); `gpu` requires an adapter, software ones included; `cpu` never opens one. With
/// `GCLS_REQUIRE_GPU=1`, `auto` takes any adapter, software included, and fails without one.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum DeviceChoice {
    /// A hardware GPU, else the CPU path with a one-line notice saying why.
    Auto,
    /// A GPU adapter (hardware or software) or an error.
    Gpu,
    /// The multi-threaded CPU path only.
    Cpu,
}

impl DeviceChoice {
    /// Reads `GCLS_DEVICE` (auto, gpu or cpu); `auto` when unset.
    pub fn from_env() -> Result<Self> {
        match std::env::var("GCLS_DEVICE").ok().as_deref() {
            None | Some("") | Some("auto") => Ok(DeviceChoice::Auto),
            Some("gpu") => Ok(DeviceChoice::Gpu),
            Some("cpu") => Ok(DeviceChoice::Cpu),
            Some(other) => Err(Error::param(
                "GCLS_DEVICE",
                format!("'{other}' is not one of auto, gpu, cpu"),
            )),
        }
    }
}

/// True when `GCLS_REQUIRE_GPU=1`: a missing adapter is then an error even under `auto`.
/// Unset, empty or `0` is false; any other value is refused by [`check_gpu_required_env`].
pub fn gpu_required() -> bool {
    std::env::var("GCLS_REQUIRE_GPU")
        .map(|v| v == "1")
        .unwrap_or(false)
}

/// Refuses a `GCLS_REQUIRE_GPU` other than unset, empty, `0` or `1` (a `yes` would otherwise
/// be read as "not required" without a word).
pub fn check_gpu_required_env() -> Result<()> {
    match std::env::var_os("GCLS_REQUIRE_GPU") {
        None => Ok(()),
        Some(v) => match v.to_str() {
            Some("" | "0" | "1") => Ok(()),
            _ => Err(Error::param(
                "GCLS_REQUIRE_GPU",
                format!("{v:?} is not 0, 1 or empty"),
            )),
        },
    }
}

/// What tells two cached compute pipelines apart: the kernel's stem, its variant and its
/// override constants. Variants of one stem (`DECODE`, `DECODE_16`) differ in their WGSL
/// source, so the variant is a hash of the source text (not its address, which the compiler
/// may share or split between constants).
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
struct PipelineKey {
    kernel: &'static str,
    variant: u64,
    /// (name, value bits): f64 has no `Eq`; equal bits are the same constant.
    constants: Vec<(String, u64)>,
}

impl PipelineKey {
    fn new(kernel: &Kernel, constants: &[(&str, f64)]) -> Self {
        use std::hash::{Hash, Hasher};
        let mut h = std::collections::hash_map::DefaultHasher::new();
        kernel.source.hash(&mut h);
        PipelineKey {
            kernel: kernel.name,
            variant: h.finish(),
            constants: constants
                .iter()
                .map(|&(n, v)| (n.to_string(), v.to_bits()))
                .collect(),
        }
    }
}

/// An open device with the limits gcls asked for.
pub struct GpuContext {
    /// The adapter's description (name, backend, driver).
    pub info: wgpu::AdapterInfo,
    /// The device.
    pub device: wgpu::Device,
    /// Its queue.
    pub queue: wgpu::Queue,
    /// The limits granted.
    pub limits: wgpu::Limits,
    lost: Arc<Mutex<Option<String>>>,
    pipelines: Mutex<std::collections::HashMap<PipelineKey, wgpu::ComputePipeline>>,
    buffer_pool: Arc<Pool<wgpu::Buffer>>,
    texture_pool: Arc<Pool<wgpu::Texture>>,
    placeholders: Mutex<Placeholders>,
    binding_cap: Option<u64>,
}

/// The shared, never-written resources of [`GpuContext::placeholder_texture`] and
/// [`GpuContext::placeholder_storage`].
#[derive(Default)]
struct Placeholders {
    textures: std::collections::HashMap<wgpu::TextureFormat, wgpu::Texture>,
    storage: Option<wgpu::Buffer>,
}

/// Bytes of idle buffers each context's buffer pool keeps at most, and of idle textures its
/// texture pool (1 GiB each: the band buffers of a decode, a render and their read-backs at
/// lavapipe's 128 MiB binding limit stay pooled together).
pub const POOL_IDLE_CAP_BYTES: u64 = 1 << 30;

/// Bytes of the buffer [`GpuContext::placeholder_storage`] returns.
pub const PLACEHOLDER_STORAGE_BYTES: u64 = 64;

/// The size class of a buffer of `bytes` bytes: `bytes` (at least 4) rounded up to a multiple
/// of 1/8 of the power of two at or below it (and of 4), so a class is at most 12.5 % above the
/// request: 1000 → 1024, 1025 → 1152, 2^27 → 2^27, 2^27 + 1 → 2^27 + 2^24.
pub fn size_class(bytes: u64) -> u64 {
    let b = bytes.max(4);
    let octave = 1u64 << (63 - b.leading_zeros());
    b.next_multiple_of((octave >> 3).max(4))
}

/// What tells two pooled buffers apart: no buffer serves two keys.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub struct BufferKey {
    /// The buffer's label (`"gcls.decode.planes"`).
    pub label: String,
    /// Its usage flags.
    pub usage: wgpu::BufferUsages,
    /// Its size (bytes), the [`size_class`] of the request.
    pub size_class_bytes: u64,
}

/// What tells two pooled textures apart: the fields of their descriptors.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub struct TextureKey {
    /// The texture's label.
    pub label: String,
    /// Width, height (texels) and depth or layers.
    pub size: wgpu::Extent3d,
    /// Mip levels.
    pub mip_level_count: u32,
    /// Samples per texel.
    pub sample_count: u32,
    /// 1-D, 2-D or 3-D.
    pub dimension: wgpu::TextureDimension,
    /// Texel format.
    pub format: wgpu::TextureFormat,
    /// Usage flags.
    pub usage: wgpu::TextureUsages,
    /// Formats its views may take.
    pub view_formats: Vec<wgpu::TextureFormat>,
}

impl TextureKey {
    /// The key of a texture created from `desc`.
    pub fn of(desc: &wgpu::TextureDescriptor) -> TextureKey {
        TextureKey {
            label: desc.label.unwrap_or("gcls.texture").to_string(),
            size: desc.size,
            mip_level_count: desc.mip_level_count,
            sample_count: desc.sample_count,
            dimension: desc.dimension,
            format: desc.format,
            usage: desc.usage,
            view_formats: desc.view_formats.to_vec(),
        }
    }

    /// Bytes of every level and layer (the format's texel size times the texels; 4 bytes a
    /// texel where the format has no single texel size).
    pub fn bytes(&self) -> u64 {
        let texel = u64::from(self.format.block_copy_size(None).unwrap_or(4));
        let (bw, bh) = self.format.block_dimensions();
        let layers = u64::from(self.size.depth_or_array_layers);
        (0..self.mip_level_count)
            .map(|level| {
                let w = (u64::from(self.size.width) >> level).max(1);
                let h = (u64::from(self.size.height) >> level).max(1);
                w.div_ceil(u64::from(bw)) * h.div_ceil(u64::from(bh)) * texel * layers
            })
            .sum()
    }
}

/// A resource a [`Pool`] can hold, and the key it is pooled under.
pub trait Poolable: Send + 'static {
    /// What tells two pooled resources apart.
    type Key: Clone + PartialEq + std::fmt::Debug + Send;
}

impl Poolable for wgpu::Buffer {
    type Key = BufferKey;
}

impl Poolable for wgpu::Texture {
    type Key = TextureKey;
}

/// Idle resources by key, with a cap on the bytes they hold (see the module docs). Taken
/// resources are out of the pool until their [`Pooled`] handle drops.
pub struct Pool<T: Poolable> {
    state: Mutex<PoolState<T>>,
}

struct PoolState<T: Poolable> {
    /// Idle resources, the one returned longest ago first.
    idle: Vec<Idle<T>>,
    idle_bytes: u64,
    cap_bytes: u64,
}

struct Idle<T: Poolable> {
    key: T::Key,
    bytes: u64,
    item: T,
}

impl<T: Poolable> PoolState<T> {
    /// Drops the idle resources returned longest ago until at most `cap_bytes` stay; returns
    /// them, for the caller to drop outside the lock.
    fn evict(&mut self) -> Vec<Idle<T>> {
        let mut out = Vec::new();
        let mut n = 0;
        while self.idle_bytes > self.cap_bytes && n < self.idle.len() {
            self.idle_bytes -= self.idle[n].bytes;
            n += 1;
        }
        out.extend(self.idle.drain(..n));
        out
    }
}

impl<T: Poolable> Pool<T> {
    /// An empty pool keeping at most `cap_bytes` of idle resources.
    pub fn new(cap_bytes: u64) -> Arc<Pool<T>> {
        Arc::new(Pool {
            state: Mutex::new(PoolState {
                idle: Vec::new(),
                idle_bytes: 0,
                cap_bytes,
            }),
        })
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, PoolState<T>> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// The idle resource of `key` returned last, or `make()` (a resource of `bytes` bytes), for
    /// the caller alone while the handle lives.
    pub fn take(self: &Arc<Self>, key: T::Key, bytes: u64, make: impl FnOnce() -> T) -> Pooled<T> {
        let found = {
            let mut state = self.lock();
            let at = state.idle.iter().rposition(|i| i.key == key);
            at.map(|at| {
                let idle = state.idle.remove(at);
                state.idle_bytes -= idle.bytes;
                idle
            })
        };
        let (item, bytes) = match found {
            Some(idle) => (idle.item, idle.bytes),
            None => (make(), bytes),
        };
        Pooled {
            item: Some(item),
            key,
            bytes,
            pool: self.clone(),
        }
    }

    fn put_back(&self, key: T::Key, bytes: u64, item: T) {
        let evicted = {
            let mut state = self.lock();
            if bytes > state.cap_bytes {
                // Alone above the cap: dropped, the idle ones stay.
                drop(state);
                drop(item);
                return;
            }
            state.idle.push(Idle { key, bytes, item });
            state.idle_bytes += bytes;
            state.evict()
        };
        drop(evicted);
    }

    /// Bytes of the idle resources.
    pub fn idle_bytes(&self) -> u64 {
        self.lock().idle_bytes
    }

    /// Number of idle resources.
    pub fn idle_count(&self) -> usize {
        self.lock().idle.len()
    }

    /// The cap on idle bytes.
    pub fn cap_bytes(&self) -> u64 {
        self.lock().cap_bytes
    }

    /// Sets the cap on idle bytes, dropping idle resources (longest idle first) above it.
    pub fn set_cap_bytes(&self, cap_bytes: u64) {
        let evicted = {
            let mut state = self.lock();
            state.cap_bytes = cap_bytes;
            state.evict()
        };
        drop(evicted);
    }

    /// Drops every idle resource.
    pub fn clear(&self) {
        let idle = {
            let mut state = self.lock();
            state.idle_bytes = 0;
            std::mem::take(&mut state.idle)
        };
        drop(idle);
    }
}

/// A resource taken out of a [`Pool`]: derefs to it, and puts it back idle when dropped
/// (not when dropped during a panic, nor after [`Pooled::discard`]).
pub struct Pooled<T: Poolable> {
    item: Option<T>,
    key: T::Key,
    bytes: u64,
    pool: Arc<Pool<T>>,
}

impl<T: Poolable> Pooled<T> {
    /// The key it is pooled under.
    pub fn key(&self) -> &T::Key {
        &self.key
    }

    /// Its size in the pool's accounting (bytes).
    pub fn bytes(&self) -> u64 {
        self.bytes
    }

    /// Drops the resource instead of putting it back (e.g. a staging buffer left mapped).
    pub fn discard(mut self) {
        self.item = None;
    }
}

impl<T: Poolable> std::ops::Deref for Pooled<T> {
    type Target = T;
    fn deref(&self) -> &T {
        self.item
            .as_ref()
            .expect("a pooled resource is present until dropped")
    }
}

impl<T: Poolable> Drop for Pooled<T> {
    fn drop(&mut self) {
        if let Some(item) = self.item.take() {
            if !std::thread::panicking() {
                self.pool.put_back(self.key.clone(), self.bytes, item);
            }
        }
    }
}

impl<T: Poolable + std::fmt::Debug> std::fmt::Debug for Pooled<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Pooled")
            .field("key", &self.key)
            .field("bytes", &self.bytes)
            .field("item", &self.item)
            .finish()
    }
}

/// A 2-D `format` texture (array) of `width × height` texels and `layers` layers that kernels
/// fetch from and copies fill. Kernels bind it as a read-only storage texture
/// (`texture_storage_2d<format, read>`), not a sampled one: lavapipe's sampled `textureLoad`
/// computes the mip level's size, row stride and offset lane by lane, even at level 0, and a
/// storage texture has one level and none of that (the kernels' times either way:
/// docs/benchmarks.md, "Design measurements"). Every format used is a core storage format.
pub fn fetch_texture_desc(
    label: &str,
    format: wgpu::TextureFormat,
    width: u32,
    height: u32,
    layers: u32,
) -> wgpu::TextureDescriptor<'_> {
    wgpu::TextureDescriptor {
        label: Some(label),
        size: wgpu::Extent3d {
            width,
            height,
            depth_or_array_layers: layers,
        },
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format,
        usage: wgpu::TextureUsages::STORAGE_BINDING | wgpu::TextureUsages::COPY_DST,
        view_formats: &[],
    }
}

fn adapter_rank(info: &wgpu::AdapterInfo) -> (u8, u8) {
    let kind = match info.device_type {
        wgpu::DeviceType::DiscreteGpu => 4,
        wgpu::DeviceType::IntegratedGpu => 3,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Other => 1,
        wgpu::DeviceType::Cpu => 0,
    };
    let backend = match info.backend {
        wgpu::Backend::Vulkan | wgpu::Backend::Metal | wgpu::Backend::Dx12 => 1,
        _ => 0,
    };
    (kind, backend)
}

/// The environment variable that turns off Mesa's implicit Vulkan layer
/// `VK_LAYER_MESA_device_select` (its manifest's `disable_environment`).
pub const NO_DEVICE_SELECT_ENV: &str = "NODEVICE_SELECT";

/// Keeps a compute-only process from printing the window system's complaints.
///
/// Mesa's implicit layer `VK_LAYER_MESA_device_select` looks for the default GPU of the Wayland
/// compositor while the adapters are enumerated, because wgpu enables `VK_KHR_wayland_surface`
/// on every Linux instance. With `XDG_RUNTIME_DIR` unset (or not an absolute path: a fresh
/// container, a remote shell, CI), libwayland then prints `error: XDG_RUNTIME_DIR is invalid or
/// not set in the environment.` once per enumeration, though nothing failed. No compositor can
/// be reached without that directory, so the layer has nothing to select by: in that case only,
/// and unless the user set it already, `NODEVICE_SELECT=1` turns the layer off for this process.
/// Called once, before the first Vulkan instance; the CLI calls it first thing in `main`, while
/// it has one thread.
pub fn quiet_window_system_probe() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let runtime_dir_usable = std::env::var_os("XDG_RUNTIME_DIR")
            .is_some_and(|d| std::path::Path::new(&d).is_absolute());
        if !runtime_dir_usable && std::env::var_os(NO_DEVICE_SELECT_ENV).is_none() {
            std::env::set_var(NO_DEVICE_SELECT_ENV, "1");
        }
    });
}

impl GpuContext {
    /// Opens the device `choice` asks for. `Ok(None)` means "run the CPU path": for `cpu`, and
    /// for `auto` when there is no adapter or only a software one (adapter type `Cpu`:
    /// lavapipe/llvmpipe, SwiftShader, WARP), each with a one-line notice. Fails under `gpu`,
    /// or under `auto` with `GCLS_REQUIRE_GPU=1`, when no adapter can be opened; with
    /// `GCLS_REQUIRE_GPU=1`, `auto` runs on a software adapter too, so that the test command
    /// exercises every kernel on lavapipe.
    pub fn open(choice: DeviceChoice) -> Result<Option<GpuContext>> {
        if choice == DeviceChoice::Cpu {
            return Ok(None);
        }
        let skip_software = choice == DeviceChoice::Auto && !gpu_required();
        match pollster::block_on(Self::open_best_with(skip_software)) {
            Ok(ctx) => Ok(Some(ctx)),
            Err(Error::NoAdapter(why)) if skip_software => {
                eprintln!("gcls: {why}; running the CPU path");
                Ok(None)
            }
            Err(e) => Err(e),
        }
    }

    /// Opens the best adapter or fails; for tests and `--device gpu`.
    pub fn open_required() -> Result<GpuContext> {
        pollster::block_on(Self::open_best())
    }

    async fn open_best() -> Result<GpuContext> {
        Self::open_best_with(false).await
    }

    /// Opens the best-ranked adapter. With `skip_software`, a software adapter (device type
    /// `Cpu`) is not opened: [`Error::NoAdapter`] then says that the CPU twins are the faster
    /// path (lavapipe runs every gcls kernel slower than the multi-threaded twins).
    async fn open_best_with(skip_software: bool) -> Result<GpuContext> {
        quiet_window_system_probe();
        let mut desc = wgpu::InstanceDescriptor::new_without_display_handle_from_env();
        let backends_from_env = wgpu::Backends::from_env().is_some();
        if !backends_from_env {
            // Vulkan first: GL compiles workgroup-array shaders very slowly on lavapipe.
            desc.backends = wgpu::Backends::VULKAN | wgpu::Backends::METAL | wgpu::Backends::DX12;
        }
        let instance = wgpu::Instance::new(desc);
        let mut adapters = instance.enumerate_adapters(wgpu::Backends::all()).await;
        if adapters.is_empty() && !backends_from_env {
            let gl = wgpu::Instance::new(wgpu::InstanceDescriptor {
                backends: wgpu::Backends::GL,
                ..wgpu::InstanceDescriptor::new_without_display_handle()
            });
            adapters = gl.enumerate_adapters(wgpu::Backends::GL).await;
        }
        adapters.sort_by_key(|a| std::cmp::Reverse(adapter_rank(&a.get_info())));
        let adapter = adapters
            .into_iter()
            .next()
            .ok_or_else(|| Error::NoAdapter("no Vulkan, Metal, DX12 or GL adapter found (install mesa-vulkan-drivers for lavapipe)".into()))?;
        let info = adapter.get_info();
        if skip_software && info.device_type == wgpu::DeviceType::Cpu {
            return Err(Error::NoAdapter(format!(
                "the only GPU adapter is a software one ({}, {:?}), slower here than the CPU twins; use --device gpu to run on it",
                info.name, info.backend
            )));
        }
        let have = adapter.limits();
        let mut limits = wgpu::Limits::default();
        limits.max_buffer_size = limits.max_buffer_size.max(have.max_buffer_size);
        limits.max_storage_buffer_binding_size = limits
            .max_storage_buffer_binding_size
            .max(have.max_storage_buffer_binding_size);
        limits.max_storage_buffers_per_shader_stage = limits
            .max_storage_buffers_per_shader_stage
            .max(have.max_storage_buffers_per_shader_stage);
        limits.max_compute_workgroup_storage_size = limits
            .max_compute_workgroup_storage_size
            .max(have.max_compute_workgroup_storage_size);
        limits.max_compute_invocations_per_workgroup = limits
            .max_compute_invocations_per_workgroup
            .max(have.max_compute_invocations_per_workgroup);
        let (device, queue) = adapter
            .request_device(&wgpu::DeviceDescriptor {
                label: Some("gcls.device"),
                required_features: wgpu::Features::empty(),
                required_limits: limits.clone(),
                experimental_features: wgpu::ExperimentalFeatures::disabled(),
                memory_hints: wgpu::MemoryHints::Performance,
                trace: wgpu::Trace::Off,
            })
            .await
            .map_err(|e| Error::NoAdapter(format!("{} ({:?}): {e}", info.name, info.backend)))?;
        let lost = Arc::new(Mutex::new(None));
        let lost_cb = lost.clone();
        device.set_device_lost_callback(move |reason, msg| {
            *lost_cb.lock().unwrap() = Some(format!("{reason:?}: {msg}"));
        });
        let lost_err = lost.clone();
        device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
            let mut slot = lost_err.lock().unwrap();
            if slot.is_none() {
                *slot = Some(format!("uncaptured GPU error: {e}"));
            }
        }));
        Ok(GpuContext {
            info,
            device,
            queue,
            limits,
            lost,
            pipelines: Default::default(),
            buffer_pool: Pool::new(POOL_IDLE_CAP_BYTES),
            texture_pool: Pool::new(POOL_IDLE_CAP_BYTES),
            placeholders: Default::default(),
            binding_cap: None,
        })
    }

    /// A one-line description: name, backend, device type.
    pub fn describe(&self) -> String {
        format!(
            "{} ({:?}, {:?}, driver {} {})",
            self.info.name,
            self.info.backend,
            self.info.device_type,
            self.info.driver,
            self.info.driver_info
        )
    }

    /// The largest storage binding (bytes) a kernel may use: kernel hosts band their data by it.
    pub fn max_binding_bytes(&self) -> u64 {
        let limit = self
            .limits
            .max_storage_buffer_binding_size
            .min(self.limits.max_buffer_size);
        self.binding_cap.map_or(limit, |cap| cap.min(limit))
    }

    /// Caps the binding size kernel hosts plan for (bytes), e.g. to exercise banding on small
    /// data in tests; it never raises the device limit.
    pub fn cap_binding_bytes(&mut self, bytes: u64) {
        self.binding_cap = Some(bytes.max(256));
    }

    /// Fails with [`Error::DeviceLost`] if the device was lost or raised an uncaptured error.
    pub fn check(&self, during: &str) -> Result<()> {
        match self.lost.lock().unwrap().clone() {
            Some(message) => Err(Error::DeviceLost {
                during: during.to_string(),
                message,
            }),
            None => Ok(()),
        }
    }

    /// The compute pipeline of `kernel`, built once per context (drivers such as lavapipe
    /// compile at the first dispatch, so rebuilding would pay the compile on every call).
    pub fn pipeline(&self, kernel: &Kernel) -> Result<wgpu::ComputePipeline> {
        self.pipeline_with(kernel, &[])
    }

    /// The compute pipeline of `kernel` with its pipeline-overridable constants set to
    /// `constants` (name, value), built once per distinct set and cached.
    pub fn pipeline_with(
        &self,
        kernel: &Kernel,
        constants: &[(&str, f64)],
    ) -> Result<wgpu::ComputePipeline> {
        let key = PipelineKey::new(kernel, constants);
        if let Some(p) = self.pipelines.lock().unwrap().get(&key) {
            return Ok(p.clone());
        }
        let p = self.build_pipeline_with(kernel, constants)?;
        self.pipelines.lock().unwrap().insert(key, p.clone());
        Ok(p)
    }

    /// Builds the compute pipeline of `kernel` inside a validation error scope; the error
    /// names the kernel.
    pub fn build_pipeline(&self, kernel: &Kernel) -> Result<wgpu::ComputePipeline> {
        self.build_pipeline_with(kernel, &[])
    }

    /// [`Self::build_pipeline`] with pipeline-overridable constants.
    pub fn build_pipeline_with(
        &self,
        kernel: &Kernel,
        constants: &[(&str, f64)],
    ) -> Result<wgpu::ComputePipeline> {
        let scope = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let module = self
            .device
            .create_shader_module(wgpu::ShaderModuleDescriptor {
                label: Some(kernel.name),
                source: wgpu::ShaderSource::Wgsl(kernel.source.into()),
            });
        let pipeline = self
            .device
            .create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(kernel.name),
                layout: None,
                module: &module,
                entry_point: Some("main"),
                compilation_options: wgpu::PipelineCompilationOptions {
                    constants,
                    ..Default::default()
                },
                cache: None,
            });
        if let Some(err) = pollster::block_on(scope.pop()) {
            return Err(Error::Kernel {
                kernel: kernel.name.to_string(),
                message: err.to_string(),
            });
        }
        Ok(pipeline)
    }

    /// A new storage buffer (usage STORAGE, COPY_DST, COPY_SRC) of `size` bytes (at least 4, a
    /// multiple of 4), not pooled: for data uploaded once per call (meshes, job lists).
    pub fn storage(&self, label: &str, size: u64) -> wgpu::Buffer {
        self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: size.max(4).next_multiple_of(4),
            usage: wgpu::BufferUsages::STORAGE
                | wgpu::BufferUsages::COPY_DST
                | wgpu::BufferUsages::COPY_SRC,
            mapped_at_creation: false,
        })
    }

    /// A storage buffer (usage STORAGE, COPY_DST, COPY_SRC) of at least `size` bytes, taken
    /// out of the context's pool (see the module docs) until the handle drops.
    pub fn pooled_storage(&self, label: &str, size: u64) -> Pooled<wgpu::Buffer> {
        self.pooled_buffer(
            label,
            size,
            wgpu::BufferUsages::STORAGE
                | wgpu::BufferUsages::COPY_DST
                | wgpu::BufferUsages::COPY_SRC,
        )
    }

    /// A `usage` buffer of at least `size` bytes, of `size`'s [`size_class`] (within the
    /// device's buffer and, for storage, binding limits), taken out of the context's pool until
    /// the handle drops.
    pub fn pooled_buffer(
        &self,
        label: &str,
        size: u64,
        usage: wgpu::BufferUsages,
    ) -> Pooled<wgpu::Buffer> {
        let want = size.max(4).next_multiple_of(4);
        let mut limit = self.limits.max_buffer_size;
        if usage.contains(wgpu::BufferUsages::STORAGE) {
            limit = limit.min(self.limits.max_storage_buffer_binding_size);
        }
        let class = size_class(want).min(limit.max(want));
        let key = BufferKey {
            label: label.to_string(),
            usage,
            size_class_bytes: class,
        };
        self.buffer_pool.take(key, class, || {
            self.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size: class,
                usage,
                mapped_at_creation: false,
            })
        })
    }

    /// A texture created from `desc`, taken out of the context's pool until the handle drops:
    /// reused by later calls with an equal descriptor ([`TextureKey`]).
    pub fn pooled_texture(&self, desc: &wgpu::TextureDescriptor) -> Pooled<wgpu::Texture> {
        let key = TextureKey::of(desc);
        let bytes = key.bytes();
        self.texture_pool
            .take(key, bytes, || self.device.create_texture(desc))
    }

    /// A 1×1 `format` texture (as [`fetch_texture_desc`]) shared by every caller: bound where a
    /// kernel variant reads nothing from it, never written.
    pub fn placeholder_texture(&self, format: wgpu::TextureFormat) -> wgpu::Texture {
        let mut p = self.placeholders.lock().unwrap_or_else(|e| e.into_inner());
        p.textures
            .entry(format)
            .or_insert_with(|| {
                let label = format!("gcls.unused.{format:?}");
                self.device
                    .create_texture(&fetch_texture_desc(&label, format, 1, 1, 1))
            })
            .clone()
    }

    /// A storage buffer of [`PLACEHOLDER_STORAGE_BYTES`] shared by every caller: bound where a
    /// kernel variant neither reads nor writes it.
    pub fn placeholder_storage(&self) -> wgpu::Buffer {
        let mut p = self.placeholders.lock().unwrap_or_else(|e| e.into_inner());
        p.storage
            .get_or_insert_with(|| self.storage("gcls.unused.storage", PLACEHOLDER_STORAGE_BYTES))
            .clone()
    }

    /// Bytes held by idle pooled (buffers, textures).
    pub fn pool_idle_bytes(&self) -> (u64, u64) {
        (
            self.buffer_pool.idle_bytes(),
            self.texture_pool.idle_bytes(),
        )
    }

    /// Sets the cap on idle bytes of the buffer pool and, separately, of the texture pool
    /// (default [`POOL_IDLE_CAP_BYTES`] each), dropping idle resources above it.
    pub fn set_pool_cap_bytes(&self, bytes: u64) {
        self.buffer_pool.set_cap_bytes(bytes);
        self.texture_pool.set_cap_bytes(bytes);
    }

    /// Drops every idle pooled buffer and texture (their memory returns to the driver);
    /// resources in use stay with their holders and return to the pool when dropped.
    pub fn release_pool(&self) {
        self.buffer_pool.clear();
        self.texture_pool.clear();
    }

    /// A `format` texture of `width × height` texels (`texel_bytes` each) holding `bytes`,
    /// for kernels to fetch from.
    pub fn texture_with_data(
        &self,
        label: &str,
        format: wgpu::TextureFormat,
        (width, height, texel_bytes): (u32, u32, u32),
        bytes: &[u8],
    ) -> wgpu::TextureView {
        let desc = fetch_texture_desc(label, format, width, height, 1);
        let size = desc.size;
        let texture = self.device.create_texture(&desc);
        self.queue.write_texture(
            wgpu::TexelCopyTextureInfo {
                texture: &texture,
                mip_level: 0,
                origin: wgpu::Origin3d::ZERO,
                aspect: wgpu::TextureAspect::All,
            },
            bytes,
            wgpu::TexelCopyBufferLayout {
                offset: 0,
                bytes_per_row: Some(width * texel_bytes),
                rows_per_image: Some(height),
            },
            size,
        );
        texture.create_view(&Default::default())
    }

    /// The most values one [`Self::pooled_row_texture`] layer holds: [`TEX_WIDTH`] texels a row,
    /// as many rows as the adapter's largest 2-D texture.
    pub fn max_row_texels(&self) -> u64 {
        TEX_WIDTH as u64 * self.limits.max_texture_dimension_2d as u64
    }

    /// A pooled `format` texture (array of `layers` layers) of rows of [`TEX_WIDTH`] texels with
    /// room for `texels` values a layer (value i at texel `(i % TEX_WIDTH, i / TEX_WIDTH)`),
    /// which [`Self::write_rows`] fills; an error naming `what` when it needs more rows than the
    /// adapter's largest 2-D texture.
    pub fn pooled_row_texture(
        &self,
        label: &str,
        what: &str,
        format: wgpu::TextureFormat,
        texels: u64,
        layers: u32,
    ) -> Result<Pooled<wgpu::Texture>> {
        let rows = texels.div_ceil(TEX_WIDTH as u64).max(1);
        let max_dim = self.limits.max_texture_dimension_2d;
        if rows > max_dim as u64 {
            return Err(Error::limits(
                what,
                format!("{texels} values in one band need {rows} texture rows"),
                format!("this adapter's {max_dim}"),
            ));
        }
        Ok(self.pooled_texture(&fetch_texture_desc(
            label,
            format,
            TEX_WIDTH,
            rows as u32,
            layers,
        )))
    }

    /// Queues the write of `bytes`, consecutive values of `texel_bytes` each, into layer `layer`
    /// of `texture` from value 0, in rows of [`TEX_WIDTH`] texels (the last row partly).
    pub fn write_rows(&self, texture: &wgpu::Texture, layer: u32, texel_bytes: u32, bytes: &[u8]) {
        let row_bytes = (TEX_WIDTH * texel_bytes) as usize;
        let full = bytes.len() / row_bytes;
        let rest = bytes.len() % row_bytes;
        let write = |y: usize, width: u32, height: u32, data: &[u8]| {
            self.queue.write_texture(
                wgpu::TexelCopyTextureInfo {
                    texture,
                    mip_level: 0,
                    origin: wgpu::Origin3d {
                        x: 0,
                        y: y as u32,
                        z: layer,
                    },
                    aspect: wgpu::TextureAspect::All,
                },
                data,
                wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(width * texel_bytes),
                    rows_per_image: Some(height),
                },
                wgpu::Extent3d {
                    width,
                    height,
                    depth_or_array_layers: 1,
                },
            );
        };
        if full > 0 {
            write(0, TEX_WIDTH, full as u32, &bytes[..full * row_bytes]);
        }
        if rest > 0 {
            let width = (rest / texel_bytes as usize) as u32;
            write(full, width, 1, &bytes[full * row_bytes..]);
        }
    }

    /// A uniform buffer holding `data`.
    pub fn uniform<T: bytemuck::Pod>(&self, label: &str, data: &T) -> wgpu::Buffer {
        let buf = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: std::mem::size_of::<T>() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        self.queue.write_buffer(&buf, 0, bytemuck::bytes_of(data));
        buf
    }

    /// Binds `buffers` in order to bindings 0.. of group 0 of `pipeline`.
    pub fn bind(
        &self,
        label: &str,
        pipeline: &wgpu::ComputePipeline,
        buffers: &[&wgpu::Buffer],
    ) -> wgpu::BindGroup {
        let resources: Vec<wgpu::BindingResource> =
            buffers.iter().map(|b| b.as_entire_binding()).collect();
        self.bind_resources(label, pipeline, &resources)
    }

    /// Binds `resources` (buffers, texture views) in order to bindings 0.. of group 0 of
    /// `pipeline`.
    pub fn bind_resources(
        &self,
        label: &str,
        pipeline: &wgpu::ComputePipeline,
        resources: &[wgpu::BindingResource],
    ) -> wgpu::BindGroup {
        let layout = pipeline.get_bind_group_layout(0);
        let entries: Vec<wgpu::BindGroupEntry> = resources
            .iter()
            .enumerate()
            .map(|(i, r)| wgpu::BindGroupEntry {
                binding: i as u32,
                resource: r.clone(),
            })
            .collect();
        self.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some(label),
            layout: &layout,
            entries: &entries,
        })
    }

    /// Waits for all submitted work; a lost device is an error, not a hang.
    pub fn wait(&self, during: &str) -> Result<()> {
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| Error::DeviceLost {
                during: during.to_string(),
                message: e.to_string(),
            })?;
        self.check(during)
    }

    /// Copies `size` bytes from each `(buffer, size)` to the host, in one submission.
    pub fn read_back(
        &self,
        during: &str,
        sources: &[(&wgpu::Buffer, u64)],
    ) -> Result<Vec<Vec<u8>>> {
        let mut out = Vec::with_capacity(sources.len());
        self.read_back_with(during, sources, |_, bytes| out.push(bytes.to_vec()))?;
        Ok(out)
    }

    /// [`Self::read_back`] without the intermediate copies: `take(k, bytes)` sees the mapped
    /// bytes of source `k`, in order.
    pub fn read_back_with(
        &self,
        during: &str,
        sources: &[(&wgpu::Buffer, u64)],
        take: impl FnMut(usize, &[u8]),
    ) -> Result<()> {
        let mut encoder = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("gcls.readback"),
            });
        let staging: Vec<Pooled<wgpu::Buffer>> = sources
            .iter()
            .enumerate()
            .map(|(k, &(src, size))| {
                let size = size.next_multiple_of(4);
                let dst = self.pooled_buffer(
                    &format!("gcls.readback.{k}"),
                    size,
                    wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                );
                encoder.copy_buffer_to_buffer(src, 0, &dst, 0, size);
                dst
            })
            .collect();
        self.queue.submit([encoder.finish()]);
        let result = self.map_and_take(during, &staging, sources, take);
        if result.is_err() {
            // A buffer whose mapping failed or is still pending must not serve the next caller.
            staging.into_iter().for_each(Pooled::discard);
        }
        result
    }

    /// Maps the `staging` copies of `sources`, shows each to `take`, and unmaps it.
    fn map_and_take(
        &self,
        during: &str,
        staging: &[Pooled<wgpu::Buffer>],
        sources: &[(&wgpu::Buffer, u64)],
        mut take: impl FnMut(usize, &[u8]),
    ) -> Result<()> {
        let failures = Arc::new(Mutex::new(Vec::new()));
        for (buf, &(_, size)) in staging.iter().zip(sources) {
            let failures = failures.clone();
            buf.slice(..size.next_multiple_of(4))
                .map_async(wgpu::MapMode::Read, move |r| {
                    if let Err(e) = r {
                        failures.lock().unwrap().push(e.to_string());
                    }
                });
        }
        self.wait(during)?;
        if let Some(message) = failures.lock().unwrap().first().cloned() {
            return Err(Error::DeviceLost {
                during: during.to_string(),
                message,
            });
        }
        for (k, (buf, &(_, size))) in staging.iter().zip(sources).enumerate() {
            let view = buf
                .get_mapped_range(..size.next_multiple_of(4))
                .map_err(|e| Error::DeviceLost {
                    during: during.to_string(),
                    message: e.to_string(),
                })?;
            take(k, &view[..size as usize]);
            drop(view);
            buf.unmap();
        }
        Ok(())
    }
}

/// Workgroup counts `(x, y)` covering `invocations` with `workgroup_size`-wide groups while
/// keeping `x` within the 65,535 limit. Shaders rebuild the linear index as
/// Texels per row of gcls's linearly indexed textures: value i at texel
/// `(i % TEX_WIDTH, i / TEX_WIDTH)`. A power of two, so the kernels split i with shifts.
pub const TEX_WIDTH: u32 = 4096;

/// A storage buffer padded to whole rows of [`TEX_WIDTH`] texels and the texture it is copied
/// into, both taken from the context's pools under `label` (the texture under `{label}_tex`)
/// until dropped: one kernel writes the buffer, later kernels fetch from the texture (lavapipe
/// gathers texels in vector loads, where storage loads at per-lane indices go lane by lane).
pub struct RowTexture {
    /// The buffer a kernel writes (at least `rows × TEX_WIDTH` texels).
    pub buffer: Pooled<wgpu::Buffer>,
    texture: Pooled<wgpu::Texture>,
    texel_bytes: u32,
    /// The texture's view, for the kernels that read it.
    pub view: wgpu::TextureView,
}

impl RowTexture {
    /// Room for `texels` texels of `format` (`texel_bytes` each); an error when they need more
    /// rows than the adapter's largest 2-D texture.
    pub fn new(
        ctx: &GpuContext,
        label: &str,
        format: wgpu::TextureFormat,
        texel_bytes: u32,
        texels: u64,
    ) -> Result<RowTexture> {
        let texture =
            ctx.pooled_row_texture(&format!("{label}_tex"), "camera", format, texels, 1)?;
        let rows = texture.height() as u64;
        let buffer = ctx.pooled_storage(label, rows * (TEX_WIDTH * texel_bytes) as u64);
        let view = texture.create_view(&Default::default());
        Ok(RowTexture {
            buffer,
            texture,
            texel_bytes,
            view,
        })
    }

    /// Encodes the copy of the buffer into the texture.
    pub fn copy(&self, encoder: &mut wgpu::CommandEncoder) {
        let size = self.texture.size();
        encoder.copy_buffer_to_texture(
            wgpu::TexelCopyBufferInfo {
                buffer: &self.buffer,
                layout: wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(TEX_WIDTH * self.texel_bytes),
                    rows_per_image: Some(size.height),
                },
            },
            wgpu::TexelCopyTextureInfo {
                texture: &self.texture,
                mip_level: 0,
                origin: wgpu::Origin3d::ZERO,
                aspect: wgpu::TextureAspect::All,
            },
            size,
        );
    }
}

/// `gid.x + gid.y * x * workgroup_size`.
pub fn dispatch_grid(invocations: u32, workgroup_size: u32) -> (u32, u32) {
    let groups = invocations.div_ceil(workgroup_size).max(1);
    if groups <= 65_535 {
        (groups, 1)
    } else {
        let y = groups.div_ceil(65_535);
        (groups.div_ceil(y), y)
    }
}
