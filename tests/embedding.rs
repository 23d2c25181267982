//! An application's own Vulkan device: it creates the instance and device,
//! hands them to the library, records the trace into its own command
//! buffer, submits on its own queue, waits on its own fence, and the hits
//! match the CPU reference. The validation layer (with synchronization
//! validation) watches the application's instance.

use ash::{ext, khr, vk};
use multihit::reference::{compare, CompareOptions, Reference};
use multihit::{
    Context, EnabledFeatures, Error, GpuHits, GpuRays, Query, RawDevice, Rays, Scene, SortMode,
    Tracer,
};
use std::ffi::{c_void, CString};
use std::sync::Mutex;

static MESSAGES: Mutex<Vec<String>> = Mutex::new(Vec::new());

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
struct App {
    entry: ash::Entry,
    instance: ash::Instance,
    debug: Option<(ext::debug_utils::Instance, vk::DebugUtilsMessengerEXT)>,
    physical: vk::PhysicalDevice,
    device: ash::Device,
    family: u32,
    extensions: Vec<CString>,
    features: EnabledFeatures,
}

impl App {
    fn new() -> App {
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

    fn raw(&self) -> RawDevice {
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

#[test]
fn an_application_device_records_and_submits_its_own_trace() {
    let app = App::new();
    {
        let ctx = Context::from_raw(app.raw()).expect("the library accepts the app's device");
        let scene = Scene::load("builtin:m35").unwrap();
        let tracer = Tracer::new(&ctx, &scene).unwrap();
        let rays = Rays::camera(&scene.camera, 32, 24).unwrap();
        let reference = Reference::new(&scene).trace(&rays);
        let gpu_rays = GpuRays::upload(&ctx, &rays).unwrap();
        for q in [
            Query::default(),
            Query {
                sort: SortMode::PostPass,
                ..Query::default()
            },
            Query {
                method: multihit::Method::Cull,
                max_hits: multihit::MaxHits::N(2),
                ..Query::default()
            },
        ] {
            let out = GpuHits::new(&tracer, &gpu_rays, &q).unwrap();
            // The application's command buffer, queue and fence.
            let d = &app.device;
            unsafe {
                let pool = d
                    .create_command_pool(
                        &vk::CommandPoolCreateInfo::default().queue_family_index(app.family),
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
                tracer.record(cmd, &gpu_rays, &out, &q).unwrap();
                d.end_command_buffer(cmd).unwrap();
                let fence = d
                    .create_fence(&vk::FenceCreateInfo::default(), None)
                    .unwrap();
                let queue = d.get_device_queue(app.family, 0);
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
            let hits = out.read().unwrap();
            let c = compare(
                &hits,
                &reference,
                CompareOptions {
                    merge: true,
                    sorted: true,
                },
            );
            assert!(
                c.exact(),
                "{}: {:.2}% exact\n{}",
                q.label(),
                c.exact_percent(),
                c.examples.join("\n")
            );
            assert!(hits.hits.len() > 100);
        }
        // The library dropped its objects; the device is still the app's.
    }
    unsafe { app.device.device_wait_idle() }.expect("the app's device is alive");
    let msgs = MESSAGES.lock().unwrap();
    assert!(msgs.is_empty(), "validation messages:\n{}", msgs.join("\n"));
}

#[test]
fn a_device_without_what_multihit_needs_is_refused_by_name() {
    let app = App::new();
    let mut raw = app.raw();
    raw.enabled_extensions
        .retain(|e| e.as_c_str() != khr::ray_tracing_pipeline::NAME);
    raw.enabled_features.buffer_device_address = false;
    let e = Context::from_raw(raw).err().expect("refused");
    let text = e.to_string();
    assert!(matches!(e, Error::MissingFeature(_)), "{text}");
    assert!(
        text.contains("VK_KHR_ray_tracing_pipeline") && text.contains("bufferDeviceAddress"),
        "{text}"
    );
}
