//! An application that hosts its own Vulkan device uses multihit as one
//! pass of its frame: it creates the instance and device, hands them to the
//! library, records the all-hit trace into its own command buffer, then its
//! own compute shader reads the hits where they are (on the device, through
//! `multihit::GLSL_HEADER`) and turns them into an X-ray thickness image:
//! the summed length of the ray inside the solids, (t1 - t0) + (t3 - t2) +
//! ... The hits never reach the host; only the finished image is read back
//! and written as a PNG.
//!
//! `cargo run --release --example xray -- [out.png] [builtin:SCENE]`

#[path = "../tests/common/app_device.rs"]
mod app_device;

use ash::vk;
use multihit::{Context, GpuHits, GpuRays, Query, Rays, Scene, Tracer};

const SHADER: &str = r#"
layout(local_size_x = 64) in;
layout(set = 0, binding = 0, scalar) buffer Image { float thickness[]; };

void main() {
    uint ray = gl_GlobalInvocationID.x;
    if (ray >= pc.ray_count) return;
    RayStats s = load_stats(ray);
    float sum = 0.0;
    for (uint k = 0u; k + 1u < s.count; k += 2u) {
        sum += load_hit(slot_of(ray, k + 1u)).t - load_hit(slot_of(ray, k)).t;
    }
    thickness[ray] = sum;
}
"#;

fn compile(source: &str) -> Vec<u32> {
    use glslang::{
        Compiler, CompilerOptions, ShaderInput, ShaderSource, ShaderStage, SourceLanguage,
        SpirvVersion, Target, VulkanVersion,
    };
    let compiler = Compiler::acquire().expect("glslang");
    let options = CompilerOptions {
        source_language: SourceLanguage::GLSL,
        target: Target::Vulkan {
            version: VulkanVersion::Vulkan1_2,
            spirv_version: SpirvVersion::SPIRV1_5,
        },
        ..Default::default()
    };
    let source = ShaderSource::from(source.to_string());
    let input = ShaderInput::new(&source, ShaderStage::Compute, &options, None, None).unwrap();
    compiler
        .create_shader(input)
        .and_then(|s| s.compile())
        .expect("the thickness shader compiles")
}

fn main() {
    let mut args = std::env::args().skip(1);
    let out = args.next().unwrap_or_else(|| "xray.png".into());
    let spec = args.next().unwrap_or_else(|| "builtin:m35".into());
    let (w, h) = (256u32, 192u32);

    // The application's device, handed to the library.
    let app = app_device::App::new();
    let ctx = Context::from_raw(app.raw()).expect("multihit accepts the device");
    let scene = Scene::load(&spec).expect("scene");
    let tracer = Tracer::new(&ctx, &scene).expect("upload");
    let host_rays = Rays::camera(&scene.camera, w, h).unwrap();
    let rays = GpuRays::upload(&ctx, &host_rays).unwrap();
    let query = Query::default(); // all hits, sorted, AoS
    let hits = GpuHits::new(&tracer, &rays, &query).expect("hit buffers");

    // The application's own resources: an image buffer it can map, and the
    // thickness pipeline (push constants: the library's 80-byte block).
    let d = &app.device;
    let n = (w * h) as u64;
    let mem_props = unsafe {
        app.instance
            .get_physical_device_memory_properties(app.physical)
    };
    unsafe {
        let image = d
            .create_buffer(
                &vk::BufferCreateInfo::default()
                    .size(4 * n)
                    .usage(vk::BufferUsageFlags::STORAGE_BUFFER),
                None,
            )
            .unwrap();
        let req = d.get_buffer_memory_requirements(image);
        let host = vk::MemoryPropertyFlags::HOST_VISIBLE | vk::MemoryPropertyFlags::HOST_COHERENT;
        let type_index = (0..mem_props.memory_type_count)
            .find(|&i| {
                req.memory_type_bits & (1 << i) != 0
                    && mem_props.memory_types[i as usize]
                        .property_flags
                        .contains(host)
            })
            .expect("host-visible memory");
        let memory = d
            .allocate_memory(
                &vk::MemoryAllocateInfo::default()
                    .allocation_size(req.size)
                    .memory_type_index(type_index),
                None,
            )
            .unwrap();
        d.bind_buffer_memory(image, memory, 0).unwrap();

        let source = format!(
            "#version 460\n#define LAYOUT_AOS 1\n#define BARY_OFF 1\n{}\n{SHADER}",
            multihit::GLSL_HEADER
        );
        let code = compile(&source);
        let module = d
            .create_shader_module(&vk::ShaderModuleCreateInfo::default().code(&code), None)
            .unwrap();
        let binding = [vk::DescriptorSetLayoutBinding::default()
            .binding(0)
            .descriptor_type(vk::DescriptorType::STORAGE_BUFFER)
            .descriptor_count(1)
            .stage_flags(vk::ShaderStageFlags::COMPUTE)];
        let set_layout = d
            .create_descriptor_set_layout(
                &vk::DescriptorSetLayoutCreateInfo::default().bindings(&binding),
                None,
            )
            .unwrap();
        let ranges = [vk::PushConstantRange::default()
            .stage_flags(vk::ShaderStageFlags::COMPUTE)
            .size(multihit::PUSH_CONSTANT_SIZE as u32)];
        let layouts = [set_layout];
        let layout = d
            .create_pipeline_layout(
                &vk::PipelineLayoutCreateInfo::default()
                    .set_layouts(&layouts)
                    .push_constant_ranges(&ranges),
                None,
            )
            .unwrap();
        let stage = vk::PipelineShaderStageCreateInfo::default()
            .stage(vk::ShaderStageFlags::COMPUTE)
            .module(module)
            .name(c"main");
        let pipeline = d
            .create_compute_pipelines(
                vk::PipelineCache::null(),
                &[vk::ComputePipelineCreateInfo::default()
                    .stage(stage)
                    .layout(layout)],
                None,
            )
            .unwrap()[0];
        let sizes = [vk::DescriptorPoolSize::default()
            .ty(vk::DescriptorType::STORAGE_BUFFER)
            .descriptor_count(1)];
        let pool = d
            .create_descriptor_pool(
                &vk::DescriptorPoolCreateInfo::default()
                    .max_sets(1)
                    .pool_sizes(&sizes),
                None,
            )
            .unwrap();
        let set = d
            .allocate_descriptor_sets(
                &vk::DescriptorSetAllocateInfo::default()
                    .descriptor_pool(pool)
                    .set_layouts(&layouts),
            )
            .unwrap()[0];
        let info = [vk::DescriptorBufferInfo::default()
            .buffer(image)
            .range(vk::WHOLE_SIZE)];
        d.update_descriptor_sets(
            &[vk::WriteDescriptorSet::default()
                .dst_set(set)
                .descriptor_type(vk::DescriptorType::STORAGE_BUFFER)
                .buffer_info(&info)],
            &[],
        );

        // One command buffer: multihit's trace, then the app's shading.
        app.submit(|cmd| {
            // record() ends with a barrier making the hits visible to shader reads.
            tracer.record(cmd, &rays, &hits).unwrap();
            d.cmd_bind_pipeline(cmd, vk::PipelineBindPoint::COMPUTE, pipeline);
            d.cmd_bind_descriptor_sets(cmd, vk::PipelineBindPoint::COMPUTE, layout, 0, &[set], &[]);
            d.cmd_push_constants(
                cmd,
                layout,
                vk::ShaderStageFlags::COMPUTE,
                0,
                &hits.push_constants(),
            );
            d.cmd_dispatch(cmd, (n as u32).div_ceil(64), 1, 1);
            let to_host = vk::MemoryBarrier::default()
                .src_access_mask(vk::AccessFlags::SHADER_WRITE)
                .dst_access_mask(vk::AccessFlags::HOST_READ);
            d.cmd_pipeline_barrier(
                cmd,
                vk::PipelineStageFlags::COMPUTE_SHADER,
                vk::PipelineStageFlags::HOST,
                vk::DependencyFlags::empty(),
                &[to_host],
                &[],
                &[],
            );
        });

        // Only the image comes back.
        let ptr = d
            .map_memory(memory, 0, 4 * n, vk::MemoryMapFlags::empty())
            .unwrap() as *const f32;
        let thickness: Vec<f32> = std::slice::from_raw_parts(ptr, n as usize).to_vec();
        d.unmap_memory(memory);
        let max = thickness.iter().copied().fold(0.0f32, f32::max);
        let pixels: Vec<u8> = thickness
            .iter()
            .map(|&t| {
                if max > 0.0 {
                    (255.0 * (t / max).sqrt()) as u8
                } else {
                    0
                }
            })
            .collect();
        if let Some(dir) = std::path::Path::new(&out).parent() {
            std::fs::create_dir_all(dir).ok();
        }
        image::save_buffer(&out, &pixels, w, h, image::ExtendedColorType::L8).expect("PNG");
        let covered = thickness.iter().filter(|&&t| t > 0.0).count();
        // The same thickness from the CPU reference, on every ray whose
        // crossings are all required (optional ones may go either way) and
        // not sliver chains (which the merge may return as two hits).
        let reference = multihit::reference::Reference::new(&scene).trace(&host_rays);
        let (mut checked, mut wrong) = (0, 0);
        for (i, crossings) in reference.iter().enumerate() {
            if crossings.iter().any(|c| !c.required || !c.clique) {
                continue;
            }
            checked += 1;
            let cpu: f64 = crossings.chunks_exact(2).map(|p| p[1].t - p[0].t).sum();
            let tol = crossings.iter().map(|c| c.tol).sum::<f64>() + 1e-6 * cpu.abs();
            if (thickness[i] as f64 - cpu).abs() > tol {
                wrong += 1;
                if wrong <= 3 {
                    eprintln!("ray {i}: GPU thickness {} vs reference {cpu}", thickness[i]);
                }
            }
        }
        println!("{checked} rays checked against the CPU reference's thickness: {wrong} differ");
        if wrong > 0 {
            std::process::exit(1);
        }
        println!(
            "{}: {w}x{h} X-ray thickness -> {out} ({covered} pixels with material, max {max:.3}; \
             hits stayed on the GPU: {} bytes)",
            scene.name,
            hits.hit_bytes()
        );

        d.destroy_descriptor_pool(pool, None);
        d.destroy_pipeline(pipeline, None);
        d.destroy_pipeline_layout(layout, None);
        d.destroy_descriptor_set_layout(set_layout, None);
        d.destroy_shader_module(module, None);
        d.destroy_buffer(image, None);
        d.free_memory(memory, None);
    }
    // A scene update: every instance moved, the TLAS rebuilt over the same
    // BLASes (hit buffers made before are then refused; make new ones).
    drop(hits);
    let mut tracer = tracer;
    let moved: Vec<glam::DAffine3> = scene
        .instances
        .iter()
        .map(|i| glam::DAffine3::from_translation(glam::DVec3::new(0.0, 0.1, 0.0)) * i.transform)
        .collect();
    let ms = tracer.update_transforms(&moved).expect("TLAS rebuild");
    println!(
        "moving all {} instances: TLAS rebuilt in {ms:.2} ms (BLASes kept)",
        scene.instances.len()
    );
    // The library's objects go before the app's device.
    drop(rays);
    drop(tracer);
    drop(ctx);
    let msgs = app_device::MESSAGES.lock().unwrap();
    if !msgs.is_empty() {
        eprintln!("validation:\n{}", msgs.join("\n"));
        std::process::exit(1);
    }
}
