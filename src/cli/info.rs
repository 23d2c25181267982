//! `multihit info`.

use super::DeviceArgs;
use anyhow::Result;
use clap::Args;
use std::process::ExitCode;

#[derive(Args)]
pub struct InfoArgs {
    #[command(flatten)]
    device: DeviceArgs,
    /// Print JSON instead of text.
    #[arg(long)]
    json: bool,
}

pub fn run(a: InfoArgs) -> Result<ExitCode> {
    let ctx = a.device.context(false)?;
    let i = ctx.info();
    if a.json {
        println!("{}", serde_json::to_string_pretty(i)?);
        return Ok(ExitCode::SUCCESS);
    }
    let mib = |b: u64| format!("{b} bytes ({:.0} MiB)", b as f64 / (1u64 << 20) as f64);
    println!("device                 {} ({})", i.name, i.device_type);
    println!("driver                 {} {}", i.driver_name, i.driver_info);
    println!("Vulkan                 {}", i.api_version);
    println!(
        "ray tracing pipeline   yes (VK_KHR_ray_tracing_pipeline, VK_KHR_acceleration_structure)"
    );
    println!(
        "ray query              {}",
        if i.ray_query { "yes" } else { "no" }
    );
    println!(
        "maxStorageBufferRange  {}",
        mib(i.max_storage_buffer_range as u64)
    );
    match i.max_buffer_size {
        Some(b) => println!("maxBufferSize          {}", mib(b)),
        None => println!("maxBufferSize          not reported"),
    }
    println!(
        "maxMemoryAllocationSize {}",
        mib(i.max_memory_allocation_size)
    );
    println!("subgroup size          {}", i.subgroup_size);
    println!(
        "SBT                    handle {} B, handle alignment {} B, base alignment {} B",
        i.shader_group_handle_size, i.shader_group_handle_alignment, i.shader_group_base_alignment
    );
    println!(
        "maxRayDispatchInvocationCount {}",
        i.max_ray_dispatch_invocation_count
    );
    println!("maxRayRecursionDepth   {}", i.max_ray_recursion_depth);
    println!(
        "timestamps             {}",
        if i.timestamps {
            format!("yes, {} ns per tick", i.timestamp_period_ns)
        } else {
            "no".into()
        }
    );
    println!(
        "validation layer       {}",
        if i.validation { "on" } else { "off" }
    );
    Ok(ExitCode::SUCCESS)
}
