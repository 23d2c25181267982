//! Choosing the physical device, creating the logical device with what
//! multi-hit needs, and reading what the device can do (`DeviceInfo`).

use super::context::{ContextOptions, DeviceInfo, CPU_DEVICE};
use crate::error::{Error, Result, VkContext};
use ash::{khr, vk};
use std::ffi::CStr;

fn device_type_name(t: vk::PhysicalDeviceType) -> &'static str {
    match t {
        vk::PhysicalDeviceType::DISCRETE_GPU => "discrete GPU",
        vk::PhysicalDeviceType::INTEGRATED_GPU => "integrated GPU",
        vk::PhysicalDeviceType::VIRTUAL_GPU => "virtual GPU",
        vk::PhysicalDeviceType::CPU => CPU_DEVICE,
        _ => "other",
    }
}

fn cstr_array(a: &[std::ffi::c_char]) -> String {
    // SAFETY: Vulkan fixed-size name arrays are NUL-terminated.
    unsafe { CStr::from_ptr(a.as_ptr()) }
        .to_string_lossy()
        .into_owned()
}

pub(super) fn required_extensions() -> [&'static CStr; 3] {
    [
        khr::acceleration_structure::NAME,
        khr::deferred_host_operations::NAME,
        khr::ray_tracing_pipeline::NAME,
    ]
}

pub(super) fn pick_physical_device(
    instance: &ash::Instance,
    options: &ContextOptions,
) -> Result<(vk::PhysicalDevice, u32, bool)> {
    // SAFETY: plain queries on a valid instance.
    let devices =
        unsafe { instance.enumerate_physical_devices() }.vk("enumerating physical devices")?;
    let selector = options
        .device
        .clone()
        .or_else(|| std::env::var("MULTIHIT_DEVICE").ok())
        .filter(|s| !s.is_empty());
    let mut candidates = Vec::new();
    let mut rejected = Vec::new();
    for (index, &pd) in devices.iter().enumerate() {
        let props = unsafe { instance.get_physical_device_properties(pd) };
        let name = cstr_array(&props.device_name);
        let exts = unsafe { instance.enumerate_device_extension_properties(pd) }
            .vk("enumerating device extensions")?;
        let has = |n: &CStr| exts.iter().any(|e| e.extension_name_as_c_str() == Ok(n));
        let missing: Vec<_> = required_extensions()
            .iter()
            .filter(|n| !has(n))
            .map(|n| n.to_string_lossy().into_owned())
            .collect();
        if vk::api_version_minor(props.api_version) < 2
            && vk::api_version_major(props.api_version) == 1
        {
            rejected.push(format!("{index}: {name} (Vulkan < 1.2)"));
            continue;
        }
        if !missing.is_empty() {
            rejected.push(format!("{index}: {name} (no {})", missing.join(", ")));
            continue;
        }
        let families = unsafe { instance.get_physical_device_queue_family_properties(pd) };
        let Some(family) = families
            .iter()
            .position(|f| f.queue_flags.contains(vk::QueueFlags::COMPUTE))
        else {
            rejected.push(format!("{index}: {name} (no compute queue)"));
            continue;
        };
        let rank = match props.device_type {
            vk::PhysicalDeviceType::DISCRETE_GPU => 0,
            vk::PhysicalDeviceType::INTEGRATED_GPU => 1,
            vk::PhysicalDeviceType::VIRTUAL_GPU => 2,
            _ => 3,
        };
        candidates.push((
            index,
            name,
            pd,
            family as u32,
            has(khr::ray_query::NAME),
            rank,
        ));
    }
    let chosen = match &selector {
        Some(sel) => {
            let lower = sel.to_lowercase();
            candidates.iter().find(|c| {
                sel.parse::<usize>().is_ok_and(|i| i == c.0) || c.1.to_lowercase().contains(&lower)
            })
        }
        None => candidates.iter().min_by_key(|c| (c.5, c.0)),
    };
    match chosen {
        Some(c) => Ok((c.2, c.3, c.4)),
        None => {
            let mut msg = String::new();
            if let Some(sel) = &selector {
                msg.push_str(&format!(" matching MULTIHIT_DEVICE={sel:?}"));
            }
            let all: Vec<String> = candidates
                .iter()
                .map(|c| format!("{}: {} (usable)", c.0, c.1))
                .chain(rejected)
                .collect();
            if all.is_empty() {
                msg.push_str(
                    "; no Vulkan devices at all (run scripts/setup.sh to install lavapipe)",
                );
            } else {
                msg.push_str(&format!("; devices: {}", all.join("; ")));
            }
            Err(Error::NoDevice(msg))
        }
    }
}

pub(super) fn create_device(
    instance: &ash::Instance,
    pd: vk::PhysicalDevice,
    family: u32,
    ray_query: bool,
) -> Result<ash::Device> {
    // Query what is supported, then enable what we need and check it.
    let mut f12 = vk::PhysicalDeviceVulkan12Features::default();
    let mut fas = vk::PhysicalDeviceAccelerationStructureFeaturesKHR::default();
    let mut frt = vk::PhysicalDeviceRayTracingPipelineFeaturesKHR::default();
    let mut frq = vk::PhysicalDeviceRayQueryFeaturesKHR::default();
    let mut f2 = vk::PhysicalDeviceFeatures2::default()
        .push_next(&mut f12)
        .push_next(&mut fas)
        .push_next(&mut frt);
    if ray_query {
        f2 = f2.push_next(&mut frq);
    }
    unsafe { instance.get_physical_device_features2(pd, &mut f2) };
    let int64 = f2.features.shader_int64 == vk::TRUE;
    let bda = f12.buffer_device_address == vk::TRUE;
    let scalar = f12.scalar_block_layout == vk::TRUE;
    let asf = fas.acceleration_structure == vk::TRUE;
    let rtp = frt.ray_tracing_pipeline == vk::TRUE;
    let rq = ray_query && frq.ray_query == vk::TRUE;
    for (ok, name) in [
        (int64, "shaderInt64"),
        (bda, "bufferDeviceAddress"),
        (scalar, "scalarBlockLayout"),
        (asf, "accelerationStructure"),
        (rtp, "rayTracingPipeline"),
    ] {
        if !ok {
            return Err(Error::MissingFeature(format!("the {name} feature")));
        }
    }
    let features = vk::PhysicalDeviceFeatures::default().shader_int64(true);
    let mut e12 = vk::PhysicalDeviceVulkan12Features::default()
        .buffer_device_address(true)
        .scalar_block_layout(true)
        .host_query_reset(f12.host_query_reset == vk::TRUE);
    let mut eas =
        vk::PhysicalDeviceAccelerationStructureFeaturesKHR::default().acceleration_structure(true);
    let mut ert =
        vk::PhysicalDeviceRayTracingPipelineFeaturesKHR::default().ray_tracing_pipeline(true);
    let mut erq = vk::PhysicalDeviceRayQueryFeaturesKHR::default().ray_query(true);
    let mut exts: Vec<_> = required_extensions().iter().map(|n| n.as_ptr()).collect();
    if rq {
        exts.push(khr::ray_query::NAME.as_ptr());
    }
    let prio = [1.0f32];
    let qci = [vk::DeviceQueueCreateInfo::default()
        .queue_family_index(family)
        .queue_priorities(&prio)];
    let mut ci = vk::DeviceCreateInfo::default()
        .queue_create_infos(&qci)
        .enabled_extension_names(&exts)
        .enabled_features(&features)
        .push_next(&mut e12)
        .push_next(&mut eas)
        .push_next(&mut ert);
    if rq {
        ci = ci.push_next(&mut erq);
    }
    // SAFETY: the create info and everything it points to live across the call.
    unsafe { instance.create_device(pd, &ci, None) }.vk("creating the logical device")
}

pub(super) fn query_info(
    instance: &ash::Instance,
    pd: vk::PhysicalDevice,
    ray_query: bool,
    validation: bool,
) -> DeviceInfo {
    let mut rt = vk::PhysicalDeviceRayTracingPipelinePropertiesKHR::default();
    let mut asp = vk::PhysicalDeviceAccelerationStructurePropertiesKHR::default();
    let mut sg = vk::PhysicalDeviceSubgroupProperties::default();
    let mut drv = vk::PhysicalDeviceDriverProperties::default();
    let base = unsafe { instance.get_physical_device_properties(pd) };
    let has13 = base.api_version >= vk::API_VERSION_1_3;
    let mut m4 = vk::PhysicalDeviceMaintenance4Properties::default();
    let mut p2 = vk::PhysicalDeviceProperties2::default()
        .push_next(&mut rt)
        .push_next(&mut asp)
        .push_next(&mut sg)
        .push_next(&mut drv);
    if has13 {
        p2 = p2.push_next(&mut m4);
    }
    // SAFETY: all chained structs live across the call.
    unsafe { instance.get_physical_device_properties2(pd, &mut p2) };
    let p = p2.properties;
    let mut m3 = vk::PhysicalDeviceMaintenance3Properties::default();
    let mut p2b = vk::PhysicalDeviceProperties2::default().push_next(&mut m3);
    unsafe { instance.get_physical_device_properties2(pd, &mut p2b) };
    let ballot = sg
        .supported_operations
        .contains(vk::SubgroupFeatureFlags::BALLOT);
    let families = unsafe { instance.get_physical_device_queue_family_properties(pd) };
    let ts_bits = families
        .iter()
        .find(|f| f.queue_flags.contains(vk::QueueFlags::COMPUTE))
        .map_or(0, |f| f.timestamp_valid_bits);
    DeviceInfo {
        name: cstr_array(&p.device_name),
        device_type: device_type_name(p.device_type).into(),
        driver_name: cstr_array(&drv.driver_name),
        driver_info: cstr_array(&drv.driver_info),
        api_version: format!(
            "{}.{}.{}",
            vk::api_version_major(p.api_version),
            vk::api_version_minor(p.api_version),
            vk::api_version_patch(p.api_version)
        ),
        ray_query,
        max_storage_buffer_range: p.limits.max_storage_buffer_range,
        max_buffer_size: has13.then_some(m4.max_buffer_size),
        max_memory_allocation_size: m3.max_memory_allocation_size,
        subgroup_size: sg.subgroup_size,
        ballot_compute: ballot && sg.supported_stages.contains(vk::ShaderStageFlags::COMPUTE),
        arithmetic_shuffle_compute: sg
            .supported_operations
            .contains(vk::SubgroupFeatureFlags::ARITHMETIC | vk::SubgroupFeatureFlags::SHUFFLE)
            && sg.supported_stages.contains(vk::ShaderStageFlags::COMPUTE),
        vote_compute: sg
            .supported_operations
            .contains(vk::SubgroupFeatureFlags::VOTE)
            && sg.supported_stages.contains(vk::ShaderStageFlags::COMPUTE),
        ballot_any_hit: ballot
            && sg
                .supported_stages
                .contains(vk::ShaderStageFlags::ANY_HIT_KHR),
        shader_group_handle_size: rt.shader_group_handle_size,
        shader_group_handle_alignment: rt.shader_group_handle_alignment,
        shader_group_base_alignment: rt.shader_group_base_alignment,
        max_ray_dispatch_invocation_count: rt.max_ray_dispatch_invocation_count,
        max_ray_recursion_depth: rt.max_ray_recursion_depth,
        min_scratch_offset_alignment: asp.min_acceleration_structure_scratch_offset_alignment,
        max_geometry_count: asp.max_geometry_count,
        max_primitive_count: asp.max_primitive_count,
        max_instance_count: asp.max_instance_count,
        max_compute_work_group_count: p.limits.max_compute_work_group_count,
        timestamp_period_ns: p.limits.timestamp_period,
        timestamps: ts_bits > 0 && p.limits.timestamp_compute_and_graphics == vk::TRUE,
        validation,
    }
}
