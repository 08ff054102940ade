//! The GPU context: adapter choice, device limits, error scopes, device loss, and the buffer
//! helpers every kernel host uses (upload, dispatch over more than 65,535 workgroups, readback).
//!
//! Lavapipe caps one storage binding at 128 MiB; kernel hosts split their work into bands whose
//! largest binding fits [`GpuContext::max_binding_bytes`].

use std::sync::{Arc, Mutex};

use crate::error::{Error, Result};
use crate::shaders::Kernel;

/// Where to run: `auto` picks the fastest path: a hardware GPU, else the CPU twins (also when
/// the only adapter is a software one such as lavapipe, on which the twins are faster at every
/// stage); `gpu` requires an adapter, software ones included; `cpu` never opens one. With
/// `GCLS_REQUIRE_GPU=1`, `auto` takes any adapter, software included, and fails without one.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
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
    pool: Mutex<std::collections::HashMap<String, wgpu::Buffer>>,
    texture_pool: Mutex<std::collections::HashMap<String, wgpu::Texture>>,
    binding_cap: Option<u64>,
    work: Mutex<()>,
}

/// A 2-D `format` texture (array) of `width × height` texels and `layers` layers that kernels
/// fetch from and copies fill. Kernels bind it as a read-only storage texture
/// (`texture_storage_2d<format, read>`), not a sampled one: lavapipe's sampled `textureLoad`
/// computes the mip level's size, row stride and offset lane by lane, even at level 0, and a
/// storage texture has one level and none of that (the geometry pass takes 23 % less time, the
/// fused shading and sensor pass is 1.75× faster, decode 1.45×). Every format used is a core
/// storage format.
pub(crate) fn fetch_texture_desc(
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
            pool: Default::default(),
            texture_pool: Default::default(),
            binding_cap: None,
            work: Mutex::new(()),
        })
    }

    /// Serialises work on this context: kernel hosts hold the guard while they use pooled
    /// buffers, so threads sharing one context never map or overwrite each other's buffers.
    pub fn exclusive(&self) -> std::sync::MutexGuard<'_, ()> {
        self.work.lock().unwrap_or_else(|e| e.into_inner())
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

    /// A storage buffer of at least `size` bytes kept in the context's pool under `label`, so
    /// repeated work of the same size reuses memory the driver has already mapped and zeroed
    /// (first-touch page faults cost more than the kernels on lavapipe).
    pub fn pooled_storage(&self, label: &str, size: u64) -> wgpu::Buffer {
        self.pooled(
            label,
            size,
            wgpu::BufferUsages::STORAGE
                | wgpu::BufferUsages::COPY_DST
                | wgpu::BufferUsages::COPY_SRC,
        )
    }

    fn pooled(&self, label: &str, size: u64, usage: wgpu::BufferUsages) -> wgpu::Buffer {
        let size = size.max(4).next_multiple_of(4);
        let mut pool = self.pool.lock().unwrap();
        if let Some(b) = pool.get(label) {
            if b.size() >= size {
                return b.clone();
            }
        }
        let b = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size,
            usage,
            mapped_at_creation: false,
        });
        pool.insert(label.to_string(), b.clone());
        b
    }

    /// A buffer of at least `size` bytes taken out of the pool under `label` (or a new one),
    /// for the caller alone until it is handed back with [`Self::put_back`]: threads sharing
    /// the context never get the same buffer.
    fn take_pooled(&self, label: &str, size: u64, usage: wgpu::BufferUsages) -> wgpu::Buffer {
        let size = size.max(4).next_multiple_of(4);
        let mut pool = self.pool.lock().unwrap();
        if let Some(b) = pool.remove(label) {
            if b.size() >= size && b.usage() == usage {
                return b;
            }
        }
        drop(pool);
        self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size,
            usage,
            mapped_at_creation: false,
        })
    }

    /// Returns a buffer from [`Self::take_pooled`] to the pool (the larger one stays when
    /// another thread returned one under the same label meanwhile).
    fn put_back(&self, label: &str, buffer: wgpu::Buffer) {
        let mut pool = self.pool.lock().unwrap();
        match pool.get(label) {
            Some(b) if b.size() >= buffer.size() => {}
            _ => {
                pool.insert(label.to_string(), buffer);
            }
        }
    }

    /// A texture matching `desc` kept in the context's pool under its label (as
    /// [`Self::pooled_storage`]): reused while size, format and usage stay the same.
    pub fn pooled_texture(&self, desc: &wgpu::TextureDescriptor) -> wgpu::Texture {
        let label = desc.label.unwrap_or("gcls.texture");
        let mut pool = self.texture_pool.lock().unwrap();
        if let Some(t) = pool.get(label) {
            if t.size() == desc.size
                && t.format() == desc.format
                && t.usage() == desc.usage
                && t.dimension() == desc.dimension
                && t.mip_level_count() == desc.mip_level_count
            {
                return t.clone();
            }
        }
        let t = self.device.create_texture(desc);
        pool.insert(label.to_string(), t.clone());
        t
    }

    /// Drops every pooled buffer and texture (their memory returns to the driver).
    pub fn release_pool(&self) {
        self.pool.lock().unwrap().clear();
        self.texture_pool.lock().unwrap().clear();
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
    ) -> Result<wgpu::Texture> {
        let rows = texels.div_ceil(TEX_WIDTH as u64).max(1);
        let max_dim = self.limits.max_texture_dimension_2d;
        if rows > max_dim as u64 {
            return Err(Error::param(
                what,
                format!("{texels} values in one band need {rows} texture rows, more than this adapter's {max_dim}"),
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
        mut take: impl FnMut(usize, &[u8]),
    ) -> Result<()> {
        let mut encoder = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("gcls.readback"),
            });
        let staging: Vec<wgpu::Buffer> = sources
            .iter()
            .enumerate()
            .map(|(k, &(src, size))| {
                let size = size.next_multiple_of(4);
                let dst = self.take_pooled(
                    &format!("gcls.readback.{k}"),
                    size,
                    wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                );
                encoder.copy_buffer_to_buffer(src, 0, &dst, 0, size);
                dst
            })
            .collect();
        self.queue.submit([encoder.finish()]);
        let failures = Arc::new(Mutex::new(Vec::new()));
        for buf in &staging {
            let failures = failures.clone();
            buf.slice(..).map_async(wgpu::MapMode::Read, move |r| {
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
        for (k, buf) in staging.into_iter().enumerate() {
            self.put_back(&format!("gcls.readback.{k}"), buf);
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
/// into, both pooled under `label`: one kernel writes the buffer, later kernels fetch from the
/// texture (lavapipe gathers texels in vector loads, where storage loads at per-lane indices
/// go lane by lane).
pub struct RowTexture {
    /// The buffer a kernel writes (`rows × TEX_WIDTH` texels).
    pub buffer: wgpu::Buffer,
    texture: wgpu::Texture,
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
