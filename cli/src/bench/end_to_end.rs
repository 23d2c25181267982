//! What a user waits for: one all-hit call's wall clock next to its GPU
//! time, and its peak memory, in a fresh `multihit trace` process (device,
//! scene, build, shaders, trace, write: everything) and on a warm
//! `Tracer` (the trace alone, as an application calling it again pays).

use multihit::query::{Backend, MaxHits, Query};
use multihit::rays::Rays;
use multihit::tracer::{PassTimes, Tracer};
use multihit::HitList;

/// One backend's all-hit call (gather, AoS, progressive sort, no cap: the
/// sampled capacity with the overflowed rays traced again), median of
/// `calls`.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct EndToEndRow {
    pub scene: String,
    pub backend: Backend,
    /// `fresh process`, `fresh process, BVH cached` (compute, with
    /// `--bvh-cache` and the file there) or `warm tracer`.
    pub mode: String,
    pub calls: u32,
    /// Median wall ms of a call, and of its GPU time (timestamps).
    pub wall_ms: f64,
    pub gpu_ms: f64,
    /// Peak resident host memory, MB (on lavapipe device memory is host
    /// memory too): the process's, or the warm call's high-water mark.
    pub peak_rss_mb: Option<f64>,
    /// Device bytes of hit slots the call reserved, and the hits it
    /// returned.
    pub hit_slot_bytes: u64,
    pub hits: u64,
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(0.0)
}

/// `calls` fresh `multihit trace` processes of `spec` at `res`, output to
/// a discarded bin file; the GPU time from their `--timings`. With
/// `cached`, `--bvh-cache` after one untimed process that stores the BVH:
/// what a later process on the same scene waits for.
pub fn fresh_process(
    spec: &str,
    name: &str,
    res: (u32, u32),
    backend: Backend,
    calls: u32,
    cached: bool,
) -> anyhow::Result<EndToEndRow> {
    let exe = std::env::current_exe()?;
    let (mut wall, mut gpu, mut rss) = (Vec::new(), Vec::new(), Vec::new());
    let (mut hits, mut slot_mib) = (0u64, None);
    let cache: &[&str] = if cached { &["--bvh-cache"] } else { &[] };
    for call in 0..calls.max(1) + cached as u32 {
        let started = std::time::Instant::now();
        let mut child = std::process::Command::new(&exe)
            .args(["trace", "--scene", spec, "--res"])
            .arg(format!("{}x{}", res.0, res.1))
            .args(["--backend", backend_flag(backend), "--max-hits", "all"])
            .args(["--format", "bin", "-o", null_path(), "--timings"])
            .args(cache)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()?;
        let mut err = String::new();
        std::io::Read::read_to_string(&mut child.stderr.take().expect("piped"), &mut err)?;
        let (ok, peak) = wait_with_peak(child)?;
        if !ok {
            anyhow::bail!("multihit trace --scene {spec} failed: {}", err.trim());
        }
        if cached && call == 0 {
            continue; // it stored the BVH
        }
        wall.push(started.elapsed().as_secs_f64() * 1e3);
        let step = |name: &str| {
            err.lines()
                .find_map(|l| l.trim().strip_prefix(name))
                .and_then(|v| v.trim().trim_end_matches("MB").trim().parse::<f64>().ok())
        };
        // The child's own peak where it reports one (`wait4`'s counts the
        // bench's memory at the fork).
        rss.extend(step("peak RSS").or(peak));
        gpu.push(step("GPU trace").unwrap_or(0.0));
        // "..., 1203238 hits (1.15/ray), ..., 20 slots per ray (sampled)"
        let word_before = |what: &str| {
            err.split(',').find_map(|part| {
                let part = part.trim();
                part.strip_suffix(what)
                    .or_else(|| part.split_once(what).map(|(a, _)| a))
                    .and_then(|a| a.trim().rsplit(' ').next())
                    .and_then(|n| n.parse::<u64>().ok())
            })
        };
        hits = word_before(" hits").unwrap_or(0);
        // "..., 11.7 MiB of hit slots on the device": the launches' at once.
        slot_mib = err.lines().flat_map(|l| l.split(',')).find_map(|part| {
            part.trim()
                .strip_suffix("MiB of hit slots on the device")
                .and_then(|n| n.trim().parse::<f64>().ok())
        });
    }
    Ok(EndToEndRow {
        scene: name.to_string(),
        backend,
        mode: if cached {
            "fresh process, BVH cached".into()
        } else {
            "fresh process".into()
        },
        calls: calls.max(1),
        wall_ms: median(wall),
        gpu_ms: median(gpu),
        peak_rss_mb: (!rss.is_empty()).then(|| median(rss)),
        hit_slot_bytes: slot_mib.map_or(0, |m| (m * (1 << 20) as f64) as u64),
        hits,
    })
}

/// `calls` all-hit calls on a tracer already built (after one untimed).
pub fn warm_tracer(
    tracer: &Tracer,
    name: &str,
    rays: &Rays,
    backend: Backend,
    calls: u32,
) -> multihit::error::Result<EndToEndRow> {
    // What `trace` and Python run: host sorting on the compute backend
    // where the capacity sample says it pays.
    let base = Query {
        backend,
        max_hits: MaxHits::All,
        sort: if backend == Backend::Compute {
            multihit::SortMode::Host
        } else {
            multihit::SortMode::Progressive
        },
        ..Query::default()
    };
    let call = || -> multihit::error::Result<(HitList, PassTimes)> {
        let (hits, _, _, gpu) = tracer.trace_uncapped(rays, &base)?;
        Ok((hits, gpu))
    };
    call()?;
    let (mut wall, mut gpu, mut rss) = (Vec::new(), Vec::new(), Vec::new());
    let (mut hits, mut slots) = (0, 0);
    for _ in 0..calls.max(1) {
        let resettable = reset_peak_rss();
        tracer.take_hit_slot_peak();
        let started = std::time::Instant::now();
        let (h, t) = call()?;
        wall.push(started.elapsed().as_secs_f64() * 1e3);
        gpu.push(t.total_ms());
        if resettable {
            rss.extend(crate::commands::timings::peak_rss_mb());
        }
        hits = h.hits.len() as u64;
        // The launches' slots alive at once, not one launch of all rays.
        slots = tracer.take_hit_slot_peak();
    }
    Ok(EndToEndRow {
        scene: name.to_string(),
        backend,
        mode: "warm tracer".into(),
        calls: calls.max(1),
        wall_ms: median(wall),
        gpu_ms: median(gpu),
        peak_rss_mb: (!rss.is_empty()).then(|| median(rss)),
        hit_slot_bytes: slots,
        hits,
    })
}

fn backend_flag(b: Backend) -> &'static str {
    match b {
        Backend::Pipeline => "pipeline",
        Backend::RayQuery => "query",
        Backend::Wgsl => "wgsl",
        Backend::Compute => "compute",
    }
}

fn null_path() -> &'static str {
    if cfg!(windows) {
        "NUL"
    } else {
        "/dev/null"
    }
}

/// Waits for `child`; its success and, on Unix, its peak RSS in MB from
/// `wait4`'s rusage: this child's, not every child's so far, but on Linux
/// at least the parent's RSS at the fork, so only a fallback for children
/// that do not report their own.
#[cfg(unix)]
fn wait_with_peak(child: std::process::Child) -> anyhow::Result<(bool, Option<f64>)> {
    let pid = child.id() as libc::pid_t;
    let mut status = 0;
    // SAFETY: plain out-parameters; `pid` is our child, not yet reaped
    // (std's Child is dropped without waiting).
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    let r = unsafe { libc::wait4(pid, &mut status, 0, &mut usage) };
    drop(child);
    if r != pid {
        anyhow::bail!(
            "waiting for multihit trace: {}",
            std::io::Error::last_os_error()
        );
    }
    let ok = libc::WIFEXITED(status) && libc::WEXITSTATUS(status) == 0;
    Ok((ok, Some(usage.ru_maxrss as f64 / 1024.0)))
}

#[cfg(not(unix))]
fn wait_with_peak(mut child: std::process::Child) -> anyhow::Result<(bool, Option<f64>)> {
    Ok((child.wait()?.success(), None))
}

/// Resets this process's peak RSS (Linux: `/proc/self/clear_refs` "5");
/// false where it cannot.
fn reset_peak_rss() -> bool {
    std::fs::write("/proc/self/clear_refs", "5").is_ok()
}
