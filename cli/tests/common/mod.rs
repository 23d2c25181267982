//! The library's shared fixtures (one device per test binary, validation
//! on), and running the `multihit` binary.

#![allow(dead_code)]

#[path = "../../../tests/common/mod.rs"]
mod shared;
#[allow(unused_imports)]
pub use shared::*;

/// Runs the `multihit` binary with `args`; fails the test unless it exits
/// 0. Returns its standard output.
pub fn run_ok<S: AsRef<std::ffi::OsStr>>(args: &[S]) -> String {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_multihit"))
        .args(args)
        .output()
        .expect("running multihit");
    let shown: Vec<_> = args.iter().map(|a| a.as_ref().to_string_lossy()).collect();
    assert!(
        out.status.success(),
        "multihit {}: {}",
        shown.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("UTF-8 output")
}

/// A temporary folder for this test binary's files.
pub fn temp_dir(what: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("multihit-{what}-{}", std::process::id()));
    std::fs::create_dir_all(&d).expect("creating a temporary folder");
    d
}

/// Points `cmd`'s caches (the pipeline and BVH caches) at `dir`, keeping
/// Mesa's shader cache where it was (else every shader compiles cold).
pub fn own_caches(cmd: &mut std::process::Command, dir: &std::path::Path) {
    let mesa = std::env::var_os("MESA_SHADER_CACHE_DIR").unwrap_or_else(|| {
        let base = std::env::var_os("XDG_CACHE_HOME")
            .filter(|v| !v.is_empty())
            .map(std::path::PathBuf::from)
            .unwrap_or_else(|| {
                std::path::PathBuf::from(std::env::var_os("HOME").unwrap_or_default())
                    .join(".cache")
            });
        base.join("mesa_shader_cache").into()
    });
    cmd.env("XDG_CACHE_HOME", dir)
        .env("MESA_SHADER_CACHE_DIR", mesa)
        .env_remove("MULTIHIT_NO_CACHE");
}
