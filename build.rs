//! Compiles every GLSL variant listed in `src/passes/variants.rs` to SPIR-V
//! 1.5 / Vulkan 1.2 with the `glslang` crate, warnings as errors, and writes a
//! table of `(name, words)` for `include!` by the library.

#[path = "src/passes/variants.rs"]
#[allow(dead_code)]
mod variants;

#[path = "src/layout/record.rs"]
#[allow(dead_code)]
mod record;

#[path = "src/layout/shared.rs"]
#[allow(dead_code)]
mod shared;

#[path = "src/layout/generate.rs"]
mod generate;

use glslang::{
    Compiler, CompilerOptions, ShaderInput, ShaderSource, ShaderStage, SourceLanguage,
    SpirvVersion, Target, VulkanVersion,
};
use std::collections::HashSet;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Expands `#include "file"` relative to `shaders/include/`, once per file.
fn expand(path: &Path, root: &Path, seen: &mut HashSet<PathBuf>, out: &mut String) {
    println!("cargo:rerun-if-changed={}", path.display());
    let text = std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("cannot read shader {}: {e}", path.display()));
    for (n, line) in text.lines().enumerate() {
        let trimmed = line.trim_start();
        if let Some(rest) = trimmed.strip_prefix("#include") {
            let name = rest.trim().trim_matches('"');
            let inc = root.join("include").join(name);
            if let Some(generate) = generated(name) {
                // Generated from src/layout/, not a file.
                if seen.insert(inc) {
                    writeln!(out, "#line 1").unwrap();
                    out.push_str(&generate());
                    writeln!(out, "#line {}", n + 2).unwrap();
                }
            } else if seen.insert(inc.clone()) {
                writeln!(out, "#line 1").unwrap();
                expand(&inc, root, seen, out);
                writeln!(out, "#line {}", n + 2).unwrap();
            }
        } else {
            out.push_str(line);
            out.push('\n');
        }
    }
}

/// The includes generated from `src/layout/`: the hit record and the
/// shared structs and constants.
fn generated(include: &str) -> Option<fn() -> String> {
    match include {
        "record.glsl" => Some(record::glsl),
        "layout.glsl" => Some(generate::glsl),
        _ => None,
    }
}

fn stage_of(file: &str) -> ShaderStage {
    match file.rsplit('.').next().unwrap() {
        "rgen" => ShaderStage::RayGeneration,
        "rahit" => ShaderStage::AnyHit,
        "rchit" => ShaderStage::ClosestHit,
        "rmiss" => ShaderStage::Miss,
        "comp" => ShaderStage::Compute,
        other => panic!("unknown shader stage extension .{other}"),
    }
}

/// Feature `embree`: the C shim over Embree 3 (src/peer/embree_shim.c),
/// for the peer comparison; needs libembree-dev (Debian) or Embree 3's
/// headers and library where the C compiler finds them.
#[cfg(feature = "embree")]
fn embree_shim() {
    println!("cargo:rerun-if-changed=src/peer/embree_shim.c");
    let header = [
        "/usr/include/embree3/rtcore.h",
        "/usr/local/include/embree3/rtcore.h",
    ];
    if !header.iter().any(|h| Path::new(h).exists()) && std::env::var_os("EMBREE_DIR").is_none() {
        println!(
            "cargo:warning=feature embree: no embree3/rtcore.h in /usr/include or /usr/local/include \
             (install libembree-dev, or set EMBREE_DIR to an Embree 3 install)"
        );
    }
    let mut build = cc::Build::new();
    build
        .file("src/peer/embree_shim.c")
        .warnings(true)
        .warnings_into_errors(true);
    if let Some(dir) = std::env::var_os("EMBREE_DIR") {
        let dir = PathBuf::from(dir);
        build.include(dir.join("include"));
        println!(
            "cargo:rustc-link-search=native={}",
            dir.join("lib").display()
        );
    }
    build.compile("multihit_embree_shim");
    println!("cargo:rustc-link-lib=dylib=embree3");
}

fn main() {
    #[cfg(feature = "embree")]
    embree_shim();
    let root = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap()).join("shaders");
    println!("cargo:rerun-if-changed=src/passes/variants.rs");
    println!("cargo:rerun-if-changed=src/layout");
    println!("cargo:rerun-if-changed=shaders");
    let compiler = Compiler::acquire().expect("glslang initialisation failed");
    let options = CompilerOptions {
        source_language: SourceLanguage::GLSL,
        target: Target::Vulkan {
            version: VulkanVersion::Vulkan1_2,
            spirv_version: SpirvVersion::SPIRV1_5,
        },
        version_profile: None,
        ..Default::default()
    };
    let out_dir = PathBuf::from(std::env::var("OUT_DIR").unwrap());
    // The record's Rust mirrors, and the header applications include
    // (multihit.glsl with the generated record expanded).
    std::fs::write(out_dir.join("record.rs"), record::rust()).unwrap();
    std::fs::write(out_dir.join("layout.rs"), generate::rust()).unwrap();
    let mut header = String::new();
    expand(
        &root.join("include").join("multihit.glsl"),
        &root,
        &mut HashSet::new(),
        &mut header,
    );
    std::fs::write(out_dir.join("multihit.glsl"), header).unwrap();
    let mut table = String::from("&[\n");
    for variant in variants::shader_variants() {
        let mut src = String::new();
        let path = root.join(variant.source.file());
        // The variant's defines go right after `#version`.
        let mut body = String::new();
        expand(&path, &root, &mut HashSet::new(), &mut body);
        let mut lines = body.lines();
        let version = lines.next().expect("empty shader");
        assert!(
            version.starts_with("#version"),
            "{}: first line must be #version",
            variant.source.file()
        );
        src.push_str(version);
        src.push('\n');
        for d in &variant.defines() {
            writeln!(src, "#define {d} 1").unwrap();
        }
        writeln!(src, "#line 2").unwrap();
        for l in lines {
            src.push_str(l);
            src.push('\n');
        }
        let source = ShaderSource::from(src);
        let input = ShaderInput::new(
            &source,
            stage_of(variant.source.file()),
            &options,
            None::<&[(&str, Option<&str>)]>,
            None,
        )
        .unwrap();
        let name = variant.name();
        let shader = compiler
            .create_shader(input)
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        let log = shader.get_log();
        // Warnings are errors: a shader that compiles with a warning fails the build.
        if log.to_ascii_uppercase().contains("WARNING") {
            panic!("{name}: glslang warnings (treated as errors):\n{log}");
        }
        let words = shader.compile().unwrap_or_else(|e| panic!("{name}: {e}"));
        emit(&mut table, &out_dir, &name, &words);
    }
    for variant in variants::wgsl_variants() {
        let name = variant.name();
        let words = compile_wgsl(&root.join(variant.source.file()), &variant.defines(), &name);
        emit(&mut table, &out_dir, &name, &words);
    }
    table.push_str("]\n");
    std::fs::write(out_dir.join("shaders.rs"), table).unwrap();
}

/// Writes one variant's SPIR-V to OUT_DIR and its entry in the table.
fn emit(table: &mut String, out_dir: &Path, name: &str, words: &[u32]) {
    let file_name = name.replace(['/', '+', '.'], "_") + ".spv";
    let bytes: Vec<u8> = words.iter().flat_map(|w| w.to_le_bytes()).collect();
    std::fs::write(out_dir.join(&file_name), bytes).unwrap();
    writeln!(
        table,
        "    ({name:?}, include_bytes!(concat!(env!(\"OUT_DIR\"), \"/{file_name}\"))),"
    )
    .unwrap();
}

/// WGSL through naga: parse, validate, fix the `override` constants from the
/// variant's defines, write SPIR-V 1.5. Any error fails the build.
fn compile_wgsl(path: &Path, defines: &[&str], name: &str) -> Vec<u32> {
    use naga::back::spv;
    use naga::valid::{Capabilities, ValidationFlags, Validator};
    println!("cargo:rerun-if-changed={}", path.display());
    let mut text =
        std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    // The shared structs and constants, and the record's load/store,
    // generated (declarations may come in any order).
    text.push_str(&generate::wgsl());
    text.push_str(&record::wgsl());
    let module = naga::front::wgsl::parse_str(&text)
        .unwrap_or_else(|e| panic!("{name}:\n{}", e.emit_to_string(&text)));
    let mut validator = Validator::new(ValidationFlags::all(), Capabilities::all());
    let info = validator
        .validate(&module)
        .unwrap_or_else(|e| panic!("{name}:\n{}", e.emit_to_string(&text)));
    let mut constants = naga::back::PipelineConstants::default();
    let on = |d: &str| defines.contains(&d) as u8 as f64;
    constants.insert("SOA".into(), on("LAYOUT_SOA"));
    constants.insert("SORTED".into(), on("SORT_PROGRESSIVE"));
    let mode = ["MODE_KEEP", "MODE_CULL", "MODE_PROBE"]
        .iter()
        .position(|m| defines.contains(m))
        .expect("WGSL variant without a MODE define");
    constants.insert("MODE".into(), mode as f64);
    let (module, info) = naga::back::pipeline_constants::process_overrides(
        &module,
        &info,
        Some((naga::ShaderStage::Compute, "main")),
        &constants,
    )
    .unwrap_or_else(|e| panic!("{name}: overrides: {e}"));
    let options = spv::Options {
        lang_version: (1, 5),
        // Same work as the GLSL kernel: no inserted loop counters or
        // ray-query state tracking, so timings compare the compilers.
        force_loop_bounding: false,
        ray_query_initialization_tracking: false,
        flags: spv::WriterFlags::empty(),
        ..Default::default()
    };
    let pipeline = spv::PipelineOptions {
        shader_stage: naga::ShaderStage::Compute,
        entry_point: "main".into(),
    };
    spv::write_vec(&module, &info, &options, Some(&pipeline))
        .unwrap_or_else(|e| panic!("{name}: SPIR-V output: {e}"))
}
