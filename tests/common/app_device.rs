//! An application's own Vulkan instance and device, as a program that
//! hosts Vulkan would create them: validation (with synchronization
//! validation) on its instance where the layer is installed, the first
//! device with ray tracing pipelines, and the extensions and features
//! multihit asks for. Shared by tests/embedding.rs and examples/xray.rs.

#![allow(dead_code)]

use ash::{ext, khr, vk};
use multihit::{Context, EnabledFeatures, RawDevice};
use std::ffi::{c_void, CString};
use std::sync::Mutex;

/// Validation messages on the application's instance.
pub static MESSAGES: Mutex<Vec<String>> = Mutex::new(Vec::new());

unsafe extern "system" fn on_message(
    _severity: vk::DebugUtilsMessageSeverityFlagsEXT,
    _ty: vk::DebugUtilsMessageTypeFlagsEXT,
    data: *const vk::DebugUtilsMessengerCallbackDataEXT<'_>,
    _user: *mut c_void,
) -> vk::Bool32 {
    let text = unsafe { data.as_ref() }
        .and_then(|d| unsafe { d.message_as_c_str() })
        .map(|m| m.to_string_lossy().into_owned())
        .unwrap_or_default();
    MESSAGES.lock().unwrap().push(text);
    vk::FALSE
}

/// The application's side: instance (validation on where installed),
/// the first device with ray tracing, its device with what multihit needs.
pub struct App {
    pub entry: ash::Entry,
    pub instance: ash::Instance,
    debug: Option<(ext::debug_utils::Instance, vk::DebugUtilsMessengerEXT)>,
    pub physical: vk::PhysicalDevice,
    pub device: ash::Device,
    pub family: u32,
    pub extensions: Vec<CString>,
    pub features: EnabledFeatures,
}

impl App {
    pub fn new() -> App {
        let entry = unsafe { ash::Entry::load() }.expect("Vulkan loader");
        let layer = c"VK_LAYER_KHRONOS_validation";
        let has_layer = unsafe { entry.enumerate_instance_layer_properties() }
            .unwrap()
            .iter()
            .any(|l| l.layer_name_as_c_str() == Ok(layer));
        let layers = if has_layer {
            vec![layer.as_ptr()]
        } else {
            vec![]
        };
        let exts = if has_layer {
            vec![ext::debug_utils::NAME.as_ptr()]
        } else {
            vec![]
        };
        let app = vk::ApplicationInfo::default().api_version(vk::API_VERSION_1_2);
        let sync = [vk::ValidationFeatureEnableEXT::SYNCHRONIZATION_VALIDATION];
        let mut features = vk::ValidationFeaturesEXT::default().enabled_validation_features(&sync);
        let mut ci = vk::InstanceCreateInfo::default()
            .application_info(&app)
            .enabled_layer_names(&layers)
            .enabled_extension_names(&exts);
        if has_layer {
            ci = ci.push_next(&mut features);
        }
        let instance = unsafe { entry.create_instance(&ci, None) }.expect("instance");
        let debug = has_layer.then(|| {
            let du = ext::debug_utils::Instance::new(&entry, &instance);
            let mci = vk::DebugUtilsMessengerCreateInfoEXT::default()
                .message_severity(
                    vk::DebugUtilsMessageSeverityFlagsEXT::WARNING
                        | vk::DebugUtilsMessageSeverityFlagsEXT::ERROR,
                )
                .message_type(vk::DebugUtilsMessageTypeFlagsEXT::VALIDATION)
                .pfn_user_callback(Some(on_message));
            let m = unsafe { du.create_debug_utils_messenger(&mci, None) }.unwrap();
            (du, m)
        });
        let physical = unsafe { instance.enumerate_physical_devices() }
            .unwrap()
            .into_iter()
            .find(|&pd| {
                unsafe { instance.enumerate_device_extension_properties(pd) }
                    .unwrap()
                    .iter()
                    .any(|e| e.extension_name_as_c_str() == Ok(khr::ray_tracing_pipeline::NAME))
            })
            .expect("a device with ray tracing pipelines (run scripts/setup.sh)");
        let family = unsafe { instance.get_physical_device_queue_family_properties(physical) }
            .iter()
            .position(|f| f.queue_flags.contains(vk::QueueFlags::COMPUTE))
            .unwrap() as u32;
        let mut extensions: Vec<CString> = Context::required_device_extensions()
            .iter()
            .map(|n| CString::from(*n))
            .collect();
        let has_rq = unsafe { instance.enumerate_device_extension_properties(physical) }
            .unwrap()
            .iter()
            .any(|e| e.extension_name_as_c_str() == Ok(khr::ray_query::NAME));
        if has_rq {
            extensions.push(khr::ray_query::NAME.into());
        }
        let ext_ptrs: Vec<_> = extensions.iter().map(|e| e.as_ptr()).collect();
        let base = vk::PhysicalDeviceFeatures::default().shader_int64(true);
        let mut f12 = vk::PhysicalDeviceVulkan12Features::default()
            .buffer_device_address(true)
            .scalar_block_layout(true);
        let mut fas = vk::PhysicalDeviceAccelerationStructureFeaturesKHR::default()
            .acceleration_structure(true);
        let mut frt =
            vk::PhysicalDeviceRayTracingPipelineFeaturesKHR::default().ray_tracing_pipeline(true);
        let mut frq = vk::PhysicalDeviceRayQueryFeaturesKHR::default().ray_query(true);
        let prio = [1.0f32];
        let qci = [vk::DeviceQueueCreateInfo::default()
            .queue_family_index(family)
            .queue_priorities(&prio)];
        let mut dci = vk::DeviceCreateInfo::default()
            .queue_create_infos(&qci)
            .enabled_extension_names(&ext_ptrs)
            .enabled_features(&base)
            .push_next(&mut f12)
            .push_next(&mut fas)
            .push_next(&mut frt);
        if has_rq {
            dci = dci.push_next(&mut frq);
        }
        let device = unsafe { instance.create_device(physical, &dci, None) }.expect("device");
        App {
            entry,
            instance,
            debug,
            physical,
            device,
            family,
            extensions,
            features: EnabledFeatures {
                ray_query: has_rq,
                ..EnabledFeatures::REQUIRED
            },
        }
    }

    /// What the library needs to know about the device.
    pub fn raw(&self) -> RawDevice {
        RawDevice {
            entry: self.entry.clone(),
            instance: self.instance.clone(),
            physical_device: self.physical,
            device: self.device.clone(),
            queue_family: self.family,
            enabled_extensions: self.extensions.clone(),
            enabled_features: self.features,
        }
    }
}

impl App {
    /// Records `f` into a command buffer of the application's own pool,
    /// submits it to its queue and waits on its fence.
    pub fn submit(&self, f: impl FnOnce(vk::CommandBuffer)) {
        let d = &self.device;
        // SAFETY: every object is created, used and destroyed here, and the
        // fence wait ends the command buffer's use before the pool goes.
        unsafe {
            let pool = d
                .create_command_pool(
                    &vk::CommandPoolCreateInfo::default().queue_family_index(self.family),
                    None,
                )
                .unwrap();
            let cmd = d
                .allocate_command_buffers(
                    &vk::CommandBufferAllocateInfo::default()
                        .command_pool(pool)
                        .command_buffer_count(1),
                )
                .unwrap()[0];
            d.begin_command_buffer(cmd, &vk::CommandBufferBeginInfo::default())
                .unwrap();
            f(cmd);
            d.end_command_buffer(cmd).unwrap();
            let fence = d
                .create_fence(&vk::FenceCreateInfo::default(), None)
                .unwrap();
            let queue = d.get_device_queue(self.family, 0);
            let cmds = [cmd];
            d.queue_submit(
                queue,
                &[vk::SubmitInfo::default().command_buffers(&cmds)],
                fence,
            )
            .unwrap();
            d.wait_for_fences(&[fence], true, u64::MAX).unwrap();
            d.destroy_fence(fence, None);
            d.destroy_command_pool(pool, None);
        }
    }
}

impl Drop for App {
    fn drop(&mut self) {
        unsafe {
            self.device.destroy_device(None);
            if let Some((du, m)) = self.debug.take() {
                du.destroy_debug_utils_messenger(m, None);
            }
            self.instance.destroy_instance(None);
        }
    }
}
