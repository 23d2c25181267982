//! Instance, physical device choice, logical device, queue, memory allocator
//! and the validation-layer message sink. Everything else holds an
//! `Arc<Context>`, so the device outlives every object made from it.

use crate::error::{Error, Result, VkContext};
use ash::{ext, khr, vk};
use gpu_allocator::vulkan::{Allocator, AllocatorCreateDesc};
use std::ffi::{c_void, CStr};
use std::mem::ManuallyDrop;
use std::sync::{Arc, Mutex};

use super::device::{create_device, pick_physical_device, query_info, required_extensions};

const VALIDATION_LAYER: &CStr = c"VK_LAYER_KHRONOS_validation";

/// How to create a [`Context`].
#[derive(Debug, Clone, Default)]
pub struct ContextOptions {
    /// Enable the Khronos validation layer when it is installed. `None` reads
    /// `MULTIHIT_VALIDATION` (`1` enables it); tests turn it on.
    pub validation: Option<bool>,
    /// Device index or name substring; `None` reads `MULTIHIT_DEVICE`, then
    /// prefers a discrete GPU, then any device with ray tracing pipelines.
    pub device: Option<String>,
    /// With validation: also the layer's synchronization validation (hazards
    /// between passes: missing barriers, read-after-write). Slower.
    pub sync_validation: bool,
}

/// What the chosen device is and the limits that matter for multi-hit.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct DeviceInfo {
    pub name: String,
    pub device_type: String,
    pub driver_name: String,
    pub driver_info: String,
    pub api_version: String,
    pub ray_query: bool,
    pub max_storage_buffer_range: u32,
    /// `maxBufferSize` (Vulkan 1.3 / maintenance4), when the device reports it.
    pub max_buffer_size: Option<u64>,
    pub max_memory_allocation_size: u64,
    pub subgroup_size: u32,
    /// Subgroup ballots in compute shaders: the ray-query gather and the
    /// post-pass sort measure their sort's SIMD utilisation, and compute
    /// kernels on a CPU device share out their tiles.
    pub ballot_compute: bool,
    /// Subgroup votes in compute shaders (with ballots: packet traversal).
    pub vote_compute: bool,
    /// Subgroup arithmetic and shuffles in compute shaders (with votes,
    /// ballots and 8 lanes or more: wide traversal).
    #[serde(default)]
    pub arithmetic_shuffle_compute: bool,
    /// Subgroup ballots in any-hit shaders (not on lavapipe): the
    /// pipeline's progressive sort measures its SIMD utilisation.
    pub ballot_any_hit: bool,
    pub shader_group_handle_size: u32,
    pub shader_group_handle_alignment: u32,
    pub shader_group_base_alignment: u32,
    pub max_ray_dispatch_invocation_count: u32,
    pub max_ray_recursion_depth: u32,
    pub min_scratch_offset_alignment: u32,
    /// Per BLAS and TLAS (VkPhysicalDeviceAccelerationStructurePropertiesKHR).
    #[serde(default)]
    pub max_geometry_count: u64,
    #[serde(default)]
    pub max_primitive_count: u64,
    #[serde(default)]
    pub max_instance_count: u64,
    pub max_compute_work_group_count: [u32; 3],
    pub timestamp_period_ns: f32,
    pub timestamps: bool,
    pub validation: bool,
}

type MessageSink = Arc<Mutex<Vec<String>>>;

/// The Vulkan device the library runs on.
pub struct Context {
    _entry: ash::Entry,
    pub(crate) instance: ash::Instance,
    debug: Option<(ext::debug_utils::Instance, vk::DebugUtilsMessengerEXT)>,
    // Keeps the sink alive for the messenger's user-data pointer.
    messages: Option<Box<MessageSink>>,
    pub(crate) physical: vk::PhysicalDevice,
    pub(crate) device: ash::Device,
    pub(crate) queue: Mutex<vk::Queue>,
    pub(crate) queue_family: u32,
    pub(crate) allocator: ManuallyDrop<Mutex<Allocator>>,
    pub(crate) accel: khr::acceleration_structure::Device,
    pub(crate) rt: khr::ray_tracing_pipeline::Device,
    pub(crate) command_pool: Mutex<vk::CommandPool>,
    info: DeviceInfo,
    /// Every pipeline is created through it (`vk::pipeline_cache`).
    pub(crate) pipeline_cache: super::pipeline_cache::PipelineCache,
    /// False for an application's device ([`Context::from_raw`]): then the
    /// device and instance are never destroyed here.
    owned: bool,
}

/// What [`Context::assemble`] builds on.
struct Parts {
    entry: ash::Entry,
    instance: ash::Instance,
    debug: Option<(ext::debug_utils::Instance, vk::DebugUtilsMessengerEXT)>,
    messages: Option<Box<MessageSink>>,
    physical: vk::PhysicalDevice,
    device: ash::Device,
    queue_family: u32,
    info: DeviceInfo,
}

/// An application's own Vulkan objects, handed to [`Context::from_raw`].
/// The application keeps ownership: it must keep the instance and device
/// alive until the `Context` (and every `Tracer`, `GpuRays`, `GpuHits`
/// made from it) is dropped.
pub struct RawDevice {
    pub entry: ash::Entry,
    pub instance: ash::Instance,
    pub physical_device: vk::PhysicalDevice,
    pub device: ash::Device,
    /// A queue family with compute support; the library uses its queue 0
    /// for uploads, builds and `trace()` submissions (behind its own lock:
    /// the application must not submit to that queue from another thread
    /// while a library call runs).
    pub queue_family: u32,
    /// Device extensions the device was created with.
    pub enabled_extensions: Vec<std::ffi::CString>,
    /// Features the device was created with.
    pub enabled_features: EnabledFeatures,
}

/// The device features multihit uses, as the application enabled them.
/// Required: all but `ray_query` and `host_query_reset` (see
/// [`EnabledFeatures::REQUIRED`]); `ray_query` (with `VK_KHR_ray_query`)
/// enables the ray-query and WGSL backends.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct EnabledFeatures {
    /// `VkPhysicalDeviceFeatures::shaderInt64`.
    pub shader_int64: bool,
    /// Vulkan 1.2 `bufferDeviceAddress`.
    pub buffer_device_address: bool,
    /// Vulkan 1.2 `scalarBlockLayout`.
    pub scalar_block_layout: bool,
    /// Vulkan 1.2 `hostQueryReset` (optional).
    pub host_query_reset: bool,
    /// `VkPhysicalDeviceAccelerationStructureFeaturesKHR::accelerationStructure`.
    pub acceleration_structure: bool,
    /// `VkPhysicalDeviceRayTracingPipelineFeaturesKHR::rayTracingPipeline`.
    pub ray_tracing_pipeline: bool,
    /// `VkPhysicalDeviceRayQueryFeaturesKHR::rayQuery` (optional).
    pub ray_query: bool,
}

impl EnabledFeatures {
    /// What a device must have enabled for [`Context::from_raw`].
    pub const REQUIRED: Self = Self {
        shader_int64: true,
        buffer_device_address: true,
        scalar_block_layout: true,
        host_query_reset: false,
        acceleration_structure: true,
        ray_tracing_pipeline: true,
        ray_query: false,
    };
}

unsafe extern "system" fn debug_callback(
    severity: vk::DebugUtilsMessageSeverityFlagsEXT,
    _ty: vk::DebugUtilsMessageTypeFlagsEXT,
    data: *const vk::DebugUtilsMessengerCallbackDataEXT<'_>,
    user: *mut c_void,
) -> vk::Bool32 {
    // SAFETY: the layer passes valid callback data for the duration of the
    // call; `user` is the boxed sink owned by the Context, which outlives the
    // messenger.
    let text = unsafe {
        data.as_ref()
            .and_then(|d| d.message_as_c_str())
            .map(|m| m.to_string_lossy().into_owned())
            .unwrap_or_default()
    };
    let sink = unsafe { &*(user as *const MessageSink) };
    if let Ok(mut v) = sink.lock() {
        v.push(format!("{severity:?}: {text}"));
    }
    vk::FALSE
}

pub(super) const CPU_DEVICE: &str = "CPU (software)";

impl DeviceInfo {
    /// A software device (lavapipe): invocations are SIMD lanes of CPU cores.
    pub fn is_cpu(&self) -> bool {
        self.device_type == CPU_DEVICE
    }

    /// Whether compute traversal kernels take their tiles from a shared
    /// counter (shaders/include/tiles.glsl): on CPU devices, whose thread
    /// pools split a dispatch into fixed contiguous shares.
    pub fn shares_tiles(&self) -> bool {
        self.is_cpu() && self.ballot_compute
    }
}

impl Context {
    /// Creates an instance and device of its own, as described in `options`.
    pub fn new(options: &ContextOptions) -> Result<Arc<Self>> {
        // SAFETY: loading the system Vulkan loader; no other invariants.
        let entry = unsafe { ash::Entry::load() }.map_err(|e| Error::Loader(e.to_string()))?;
        let want_validation = options.validation.unwrap_or_else(|| {
            std::env::var("MULTIHIT_VALIDATION").is_ok_and(|v| v == "1" || v == "true")
        });
        // SAFETY: plain queries on a loaded entry.
        let layers = unsafe { entry.enumerate_instance_layer_properties() }
            .vk("enumerating instance layers")?;
        let has_layer = layers
            .iter()
            .any(|l| l.layer_name_as_c_str() == Ok(VALIDATION_LAYER));
        let validation = want_validation && has_layer;
        let exts = unsafe { entry.enumerate_instance_extension_properties(None) }
            .vk("enumerating instance extensions")?;
        let has_debug_utils = exts
            .iter()
            .any(|e| e.extension_name_as_c_str() == Ok(ext::debug_utils::NAME));

        let app = vk::ApplicationInfo::default()
            .application_name(c"multihit")
            .engine_name(c"multihit")
            .api_version(vk::API_VERSION_1_2);
        let layer_ptrs: Vec<_> = if validation {
            vec![VALIDATION_LAYER.as_ptr()]
        } else {
            vec![]
        };
        let mut ext_ptrs = vec![];
        if validation && has_debug_utils {
            ext_ptrs.push(ext::debug_utils::NAME.as_ptr());
        }
        if validation && options.sync_validation {
            // Provided by the validation layer itself.
            // SAFETY: plain query on a loaded entry.
            let layer_exts =
                unsafe { entry.enumerate_instance_extension_properties(Some(VALIDATION_LAYER)) }
                    .vk("enumerating the validation layer's extensions")?;
            if layer_exts
                .iter()
                .any(|e| e.extension_name_as_c_str() == Ok(ext::validation_features::NAME))
            {
                ext_ptrs.push(ext::validation_features::NAME.as_ptr());
            }
        }
        let sync = [vk::ValidationFeatureEnableEXT::SYNCHRONIZATION_VALIDATION];
        let mut features = vk::ValidationFeaturesEXT::default().enabled_validation_features(&sync);
        let mut ci = vk::InstanceCreateInfo::default()
            .application_info(&app)
            .enabled_layer_names(&layer_ptrs)
            .enabled_extension_names(&ext_ptrs);
        if validation && options.sync_validation {
            ci = ci.push_next(&mut features);
        }
        // SAFETY: create info and the arrays it points to live across the call.
        let instance = unsafe { entry.create_instance(&ci, None) }.vk("creating the instance")?;

        let (debug, messages) = if validation && has_debug_utils {
            let sink: Box<MessageSink> = Box::new(Arc::new(Mutex::new(Vec::new())));
            let du = ext::debug_utils::Instance::new(&entry, &instance);
            let mci = vk::DebugUtilsMessengerCreateInfoEXT::default()
                .message_severity(
                    vk::DebugUtilsMessageSeverityFlagsEXT::WARNING
                        | vk::DebugUtilsMessageSeverityFlagsEXT::ERROR,
                )
                .message_type(
                    vk::DebugUtilsMessageTypeFlagsEXT::VALIDATION
                        | vk::DebugUtilsMessageTypeFlagsEXT::GENERAL,
                )
                .pfn_user_callback(Some(debug_callback))
                .user_data(&*sink as *const MessageSink as *mut c_void);
            // SAFETY: the sink is boxed and owned by the Context, destroyed after the messenger.
            let m = unsafe { du.create_debug_utils_messenger(&mci, None) }
                .vk("creating the debug messenger")?;
            (Some((du, m)), Some(sink))
        } else {
            (None, None)
        };

        match Self::with_instance(entry, instance, debug, messages, options, validation) {
            Ok(c) => Ok(c),
            Err(e) => Err(e),
        }
    }

    fn with_instance(
        entry: ash::Entry,
        instance: ash::Instance,
        debug: Option<(ext::debug_utils::Instance, vk::DebugUtilsMessengerEXT)>,
        messages: Option<Box<MessageSink>>,
        options: &ContextOptions,
        validation: bool,
    ) -> Result<Arc<Self>> {
        let cleanup =
            |instance: &ash::Instance,
             debug: &Option<(ext::debug_utils::Instance, vk::DebugUtilsMessengerEXT)>| {
                // SAFETY: nothing else was created from the instance yet.
                unsafe {
                    if let Some((du, m)) = debug {
                        du.destroy_debug_utils_messenger(*m, None);
                    }
                    instance.destroy_instance(None);
                }
            };
        let selected = match pick_physical_device(&instance, options) {
            Ok(p) => p,
            Err(e) => {
                cleanup(&instance, &debug);
                return Err(e);
            }
        };
        let (physical, queue_family, ray_query) = selected;
        match create_device(&instance, physical, queue_family, ray_query) {
            Ok(device) => {
                let info = query_info(&instance, physical, ray_query, validation);
                Self::assemble(
                    Parts {
                        entry,
                        instance,
                        debug,
                        messages,
                        physical,
                        device,
                        queue_family,
                        info,
                    },
                    true,
                )
            }
            Err(e) => {
                cleanup(&instance, &debug);
                Err(e)
            }
        }
    }

    /// The device extensions a device must enable for [`Context::from_raw`]
    /// (plus `VK_KHR_ray_query` for the ray-query and WGSL backends).
    pub fn required_device_extensions() -> Vec<&'static CStr> {
        required_extensions().to_vec()
    }

    /// Runs on an application's own instance and device, which it keeps
    /// owning (they are never destroyed here). Checks that the extensions
    /// and features multihit needs were enabled and says which are missing.
    /// The library creates its own allocator and command pool on the device
    /// and frees them on drop, after waiting for its queue to go idle.
    pub fn from_raw(raw: RawDevice) -> Result<Arc<Self>> {
        let has = |n: &CStr| raw.enabled_extensions.iter().any(|e| e.as_c_str() == n);
        let mut missing: Vec<String> = required_extensions()
            .iter()
            .filter(|n| !has(n))
            .map(|n| n.to_string_lossy().into_owned())
            .collect();
        let f = raw.enabled_features;
        for (ok, name) in [
            (f.shader_int64, "shaderInt64"),
            (f.buffer_device_address, "bufferDeviceAddress"),
            (f.scalar_block_layout, "scalarBlockLayout"),
            (f.acceleration_structure, "accelerationStructure"),
            (f.ray_tracing_pipeline, "rayTracingPipeline"),
        ] {
            if !ok {
                missing.push(format!("the {name} feature"));
            }
        }
        if !missing.is_empty() {
            return Err(Error::MissingFeature(format!(
                "the application's device to be created with {}",
                missing.join(", ")
            )));
        }
        let ray_query = f.ray_query && has(khr::ray_query::NAME);
        let families = unsafe {
            raw.instance
                .get_physical_device_queue_family_properties(raw.physical_device)
        };
        if families
            .get(raw.queue_family as usize)
            .map_or(true, |q| !q.queue_flags.contains(vk::QueueFlags::COMPUTE))
        {
            return Err(Error::MissingFeature(format!(
                "queue family {} with compute support",
                raw.queue_family
            )));
        }
        let info = query_info(&raw.instance, raw.physical_device, ray_query, false);
        Self::assemble(
            Parts {
                entry: raw.entry,
                instance: raw.instance,
                debug: None,
                messages: None,
                physical: raw.physical_device,
                device: raw.device,
                queue_family: raw.queue_family,
                info,
            },
            false,
        )
    }

    /// The library's own objects on a device: allocator, queue, command
    /// pool, extension tables.
    fn assemble(p: Parts, owned: bool) -> Result<Arc<Self>> {
        let allocator = Allocator::new(&AllocatorCreateDesc {
            instance: p.instance.clone(),
            device: p.device.clone(),
            physical_device: p.physical,
            debug_settings: Default::default(),
            buffer_device_address: true,
            allocation_sizes: Default::default(),
        })
        .map_err(|source| Error::Alloc {
            what: "the allocator".into(),
            source,
        })?;
        // SAFETY: the device was created with this queue family.
        let queue = unsafe { p.device.get_device_queue(p.queue_family, 0) };
        let pci = vk::CommandPoolCreateInfo::default()
            .queue_family_index(p.queue_family)
            .flags(vk::CommandPoolCreateFlags::RESET_COMMAND_BUFFER);
        let command_pool =
            unsafe { p.device.create_command_pool(&pci, None) }.vk("creating the command pool")?;
        let accel = khr::acceleration_structure::Device::new(&p.instance, &p.device);
        let rt = khr::ray_tracing_pipeline::Device::new(&p.instance, &p.device);
        let pipeline_cache = super::pipeline_cache::PipelineCache::open(
            &p.instance,
            &p.device,
            p.physical,
            &p.info.driver_name,
        );
        Ok(Arc::new(Self {
            _entry: p.entry,
            instance: p.instance,
            debug: p.debug,
            messages: p.messages,
            physical: p.physical,
            device: p.device,
            queue: Mutex::new(queue),
            queue_family: p.queue_family,
            allocator: ManuallyDrop::new(Mutex::new(allocator)),
            accel,
            rt,
            command_pool: Mutex::new(command_pool),
            info: p.info,
            pipeline_cache,
            owned,
        }))
    }

    /// The pipeline cache to create pipelines with (marked used).
    pub(crate) fn pipeline_cache(&self) -> vk::PipelineCache {
        self.pipeline_cache
            .used
            .store(true, std::sync::atomic::Ordering::Relaxed);
        self.pipeline_cache.raw
    }

    /// The device and its limits.
    pub fn info(&self) -> &DeviceInfo {
        &self.info
    }

    /// Validation-layer messages (warnings and errors) so far, drained.
    /// Empty when validation is off.
    pub fn take_validation_messages(&self) -> Vec<String> {
        match &self.messages {
            Some(sink) => sink
                .lock()
                .map(|mut v| std::mem::take(&mut *v))
                .unwrap_or_default(),
            None => Vec::new(),
        }
    }

    /// The physical device in use.
    pub fn physical_device(&self) -> vk::PhysicalDevice {
        self.physical
    }

    /// The queue family the library submits to.
    pub fn queue_family(&self) -> u32 {
        self.queue_family
    }

    /// The raw `ash::Device`, for applications that record their own work.
    pub fn raw_device(&self) -> &ash::Device {
        &self.device
    }

    /// Records `f` into a one-time command buffer, submits it and waits.
    pub(crate) fn submit_and_wait<R>(
        &self,
        what: &'static str,
        f: impl FnOnce(vk::CommandBuffer) -> Result<R>,
    ) -> Result<R> {
        let (r, submitted) = self.submit(what, f)?;
        submitted.wait()?;
        Ok(r)
    }

    /// Records `f` into a one-time command buffer and submits it without
    /// waiting: the host can read back one launch while the next runs.
    pub(crate) fn submit<R>(
        &self,
        what: &'static str,
        f: impl FnOnce(vk::CommandBuffer) -> Result<R>,
    ) -> Result<(R, Submitted<'_>)> {
        let pool = self
            .command_pool
            .lock()
            .expect("command pool lock poisoned");
        let ai = vk::CommandBufferAllocateInfo::default()
            .command_pool(*pool)
            .level(vk::CommandBufferLevel::PRIMARY)
            .command_buffer_count(1);
        // SAFETY: the pool is locked for the whole recording and submission.
        let cmd = unsafe { self.device.allocate_command_buffers(&ai) }.vk(what)?[0];
        let result = (|| {
            let bi = vk::CommandBufferBeginInfo::default()
                .flags(vk::CommandBufferUsageFlags::ONE_TIME_SUBMIT);
            unsafe { self.device.begin_command_buffer(cmd, &bi) }.vk(what)?;
            let r = f(cmd)?;
            unsafe { self.device.end_command_buffer(cmd) }.vk(what)?;
            let fence = unsafe {
                self.device
                    .create_fence(&vk::FenceCreateInfo::default(), None)
            }
            .vk(what)?;
            let cmds = [cmd];
            let si = vk::SubmitInfo::default().command_buffers(&cmds);
            let submitted = {
                let queue = self.queue.lock().expect("queue lock poisoned");
                unsafe { self.device.queue_submit(*queue, &[si], fence) }.vk(what)
            };
            match submitted {
                Ok(()) => Ok((r, fence)),
                Err(e) => {
                    unsafe { self.device.destroy_fence(fence, None) };
                    Err(e)
                }
            }
        })();
        match result {
            Ok((r, fence)) => Ok((
                r,
                Submitted {
                    ctx: self,
                    what,
                    cmd,
                    fence,
                    waited: false,
                },
            )),
            Err(e) => {
                // SAFETY: nothing was submitted.
                unsafe { self.device.free_command_buffers(*pool, &[cmd]) };
                Err(e)
            }
        }
    }
}

/// Work submitted by [`Context::submit`]: `wait` for it; dropped unwaited
/// (an error path), it still waits before freeing its command buffer.
pub(crate) struct Submitted<'a> {
    ctx: &'a Context,
    what: &'static str,
    cmd: vk::CommandBuffer,
    fence: vk::Fence,
    waited: bool,
}

impl Submitted<'_> {
    pub(crate) fn wait(mut self) -> Result<()> {
        self.waited = true;
        // SAFETY: the fence is this submission's, destroyed only in Drop.
        unsafe {
            self.ctx
                .device
                .wait_for_fences(&[self.fence], true, u64::MAX)
        }
        .vk(self.what)
    }
}

impl Drop for Submitted<'_> {
    fn drop(&mut self) {
        let device = &self.ctx.device;
        // SAFETY: once the fence has signalled (or the wait failed: a lost
        // device runs nothing more), the command buffer is no longer in use.
        unsafe {
            if !self.waited {
                let _ = device.wait_for_fences(&[self.fence], true, u64::MAX);
            }
            device.destroy_fence(self.fence, None);
            let pool = self
                .ctx
                .command_pool
                .lock()
                .expect("command pool lock poisoned");
            device.free_command_buffers(*pool, &[self.cmd]);
        }
    }
}

impl Drop for Context {
    fn drop(&mut self) {
        // SAFETY: every object holding an Arc<Context> is gone; wait for the
        // device to go idle, then destroy in reverse creation order.
        unsafe {
            if self.owned {
                let _ = self.device.device_wait_idle();
            } else {
                // An application's device: wait for our queue only.
                let _ = self.device.queue_wait_idle(*self.queue.get_mut().unwrap());
            }
            self.device
                .destroy_command_pool(*self.command_pool.get_mut().unwrap(), None);
            self.pipeline_cache.save(&self.device);
            self.pipeline_cache.destroy(&self.device);
            ManuallyDrop::drop(&mut self.allocator);
            if !self.owned {
                return;
            }
            self.device.destroy_device(None);
            if let Some((du, m)) = self.debug.take() {
                du.destroy_debug_utils_messenger(m, None);
            }
            self.instance.destroy_instance(None);
        }
    }
}
