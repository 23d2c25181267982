//! A `VkPipelineCache` kept on disk, one file per device, driver and
//! library version, so a driver without a shader cache of its own compiles
//! each pipeline once per machine rather than once per process.
//!
//! Where: `$XDG_CACHE_HOME/multihit`, else `~/.cache/multihit`. Off with
//! `MULTIHIT_NO_CACHE=1`, and by default on Mesa's drivers, which keep
//! their own disk cache (`MULTIHIT_CACHE=1` turns it on there). A file
//! whose header is not this device's (vendor, device, pipeline cache
//! UUID) or that the driver refuses is ignored with a warning, never
//! trusted.

use ash::vk;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};

/// VkPipelineCacheHeaderVersionOne: length, version, vendor, device, UUID.
const HEADER_BYTES: usize = 32;

pub(crate) struct PipelineCache {
    pub(crate) raw: vk::PipelineCache,
    /// Where it is saved; None when off.
    path: Option<PathBuf>,
    /// Set when a pipeline was created with it since it was loaded.
    pub(crate) used: AtomicBool,
}

/// Whether the cache is on for this driver (see the module docs).
fn wanted(driver_name: &str) -> bool {
    if crate::cache_dir::caches_off() {
        return false;
    }
    std::env::var("MULTIHIT_CACHE").is_ok_and(|v| v == "1")
        || !driver_name.to_ascii_lowercase().contains("mesa") && !driver_name.contains("llvmpipe")
}

/// Why `data` is not a cache of this device, if it is not.
fn foreign(data: &[u8], props: &vk::PhysicalDeviceProperties) -> Option<String> {
    if data.len() < HEADER_BYTES {
        return Some(format!("{} bytes, shorter than its header", data.len()));
    }
    let word = |i: usize| u32::from_le_bytes([data[i], data[i + 1], data[i + 2], data[i + 3]]);
    if (word(0) as usize) < HEADER_BYTES || word(4) != 1 {
        return Some("not a version-one pipeline cache header".into());
    }
    if word(8) != props.vendor_id || word(12) != props.device_id {
        return Some("made by another device".into());
    }
    if data[16..32] != props.pipeline_cache_uuid {
        return Some("made by another driver build".into());
    }
    None
}

impl PipelineCache {
    /// The device's cache: loaded from its file where there is a good one,
    /// else empty (and in memory only when the cache is off).
    pub(crate) fn open(
        instance: &ash::Instance,
        device: &ash::Device,
        physical: vk::PhysicalDevice,
        driver_name: &str,
    ) -> Self {
        // SAFETY: a valid physical device of this instance.
        let props = unsafe { instance.get_physical_device_properties(physical) };
        let path = wanted(driver_name)
            .then(crate::cache_dir::cache_dir)
            .flatten()
            .map(|dir| {
                let uuid: String = props
                    .pipeline_cache_uuid
                    .iter()
                    .map(|b| format!("{b:02x}"))
                    .collect();
                dir.join(format!(
                    "pipelines-{:04x}-{:04x}-{uuid}-{:x}-v{}.bin",
                    props.vendor_id,
                    props.device_id,
                    props.driver_version,
                    env!("CARGO_PKG_VERSION")
                ))
            });
        let mut data = path
            .as_ref()
            .and_then(|p| std::fs::read(p).ok())
            .unwrap_or_default();
        if !data.is_empty() {
            if let Some(why) = foreign(&data, &props) {
                warn(&path, &why);
                data.clear();
            }
        }
        let create = |data: &[u8]| {
            let ci = vk::PipelineCacheCreateInfo::default().initial_data(data);
            // SAFETY: a valid device; the data was checked against its header.
            unsafe { device.create_pipeline_cache(&ci, None) }
        };
        let raw = match create(&data) {
            Ok(c) => c,
            Err(e) if !data.is_empty() => {
                warn(&path, &format!("the driver refused it ({e})"));
                create(&[]).unwrap_or(vk::PipelineCache::null())
            }
            Err(_) => vk::PipelineCache::null(),
        };
        Self {
            raw,
            path,
            used: AtomicBool::new(false),
        }
    }

    /// Writes the cache to its file (through a temporary file, renamed)
    /// where it is on and pipelines were created; failures only warn.
    pub(crate) fn save(&self, device: &ash::Device) {
        let Some(path) = &self.path else { return };
        if self.raw == vk::PipelineCache::null() || !self.used.load(Ordering::Relaxed) {
            return;
        }
        // SAFETY: the cache belongs to this device.
        let Ok(data) = (unsafe { device.get_pipeline_cache_data(self.raw) }) else {
            return;
        };
        let write = || -> std::io::Result<()> {
            if let Some(dir) = path.parent() {
                std::fs::create_dir_all(dir)?;
            }
            let tmp = path.with_extension(format!("tmp{}", std::process::id()));
            std::fs::write(&tmp, &data)?;
            std::fs::rename(&tmp, path)
        };
        if let Err(e) = write() {
            warn(&self.path, &format!("could not be saved ({e})"));
        }
    }

    /// Destroys the handle (after `save`).
    pub(crate) fn destroy(&mut self, device: &ash::Device) {
        if self.raw != vk::PipelineCache::null() {
            // SAFETY: no pipeline creation is running (the context is dropping).
            unsafe { device.destroy_pipeline_cache(self.raw, None) };
            self.raw = vk::PipelineCache::null();
        }
    }
}

fn warn(path: &Option<PathBuf>, why: &str) {
    let p = path
        .as_ref()
        .map_or("-".into(), |p| p.display().to_string());
    eprintln!("multihit: ignoring the pipeline cache {p}: {why}");
}

#[cfg(test)]
mod tests {
    use super::*;

    fn props() -> vk::PhysicalDeviceProperties {
        vk::PhysicalDeviceProperties {
            vendor_id: 0x10de,
            device_id: 0x2330,
            pipeline_cache_uuid: [7; 16],
            ..Default::default()
        }
    }

    fn header(vendor: u32, device: u32, uuid: [u8; 16]) -> Vec<u8> {
        let mut h = Vec::new();
        for w in [32u32, 1, vendor, device] {
            h.extend(w.to_le_bytes());
        }
        h.extend(uuid);
        h.extend([1, 2, 3]);
        h
    }

    #[test]
    fn only_this_devices_caches_are_trusted() {
        let p = props();
        assert_eq!(foreign(&header(0x10de, 0x2330, [7; 16]), &p), None);
        assert!(foreign(&header(0x1002, 0x2330, [7; 16]), &p).is_some());
        assert!(foreign(&header(0x10de, 0x2330, [8; 16]), &p).is_some());
        assert!(foreign(&[0u8; 10], &p).is_some());
        let mut bad = header(0x10de, 0x2330, [7; 16]);
        bad[4] = 2;
        assert!(foreign(&bad, &p).is_some());
    }
}
