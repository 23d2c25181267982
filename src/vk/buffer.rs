//! Buffers with their memory, freed on drop. Every buffer is usable by device
//! address, since the passes reach rays and hits through addresses (so no
//! buffer is limited by maxStorageBufferRange).

use super::Context;
use crate::error::{Error, Result, VkContext};
use ash::vk;
use gpu_allocator::vulkan::{Allocation, AllocationCreateDesc, AllocationScheme};
use gpu_allocator::MemoryLocation;
use std::sync::Arc;

/// A Vulkan buffer and its memory.
pub struct Buffer {
    ctx: Arc<Context>,
    pub(crate) raw: vk::Buffer,
    allocation: Option<Allocation>,
    size: u64,
    address: u64,
}

impl Buffer {
    /// A buffer of at least `size` bytes (Vulkan forbids empty buffers).
    pub fn new(
        ctx: &Arc<Context>,
        name: &str,
        size: u64,
        usage: vk::BufferUsageFlags,
        location: MemoryLocation,
    ) -> Result<Self> {
        let size = size.max(16).next_multiple_of(16);
        if let Some(max) = ctx.info().max_buffer_size {
            if size > max {
                return Err(Error::Limit(format!(
                    "{name} needs {size} bytes, over maxBufferSize ({max})"
                )));
            }
        }
        let usage = usage
            | vk::BufferUsageFlags::SHADER_DEVICE_ADDRESS
            | vk::BufferUsageFlags::STORAGE_BUFFER
            | vk::BufferUsageFlags::TRANSFER_SRC
            | vk::BufferUsageFlags::TRANSFER_DST;
        let ci = vk::BufferCreateInfo::default()
            .size(size)
            .usage(usage)
            .sharing_mode(vk::SharingMode::EXCLUSIVE);
        let device = &ctx.device;
        // SAFETY: valid create info; the buffer is destroyed in Drop.
        let raw = unsafe { device.create_buffer(&ci, None) }.vk("creating a buffer")?;
        let requirements = unsafe { device.get_buffer_memory_requirements(raw) };
        let alloc = ctx
            .allocator
            .lock()
            .expect("allocator lock poisoned")
            .allocate(&AllocationCreateDesc {
                name,
                requirements,
                location,
                linear: true,
                // Big hit buffers get their own memory object; small ones share blocks.
                allocation_scheme: if size > 64 << 20 {
                    AllocationScheme::DedicatedBuffer(raw)
                } else {
                    AllocationScheme::GpuAllocatorManaged
                },
            });
        let allocation = match alloc {
            Ok(a) => a,
            Err(source) => {
                unsafe { device.destroy_buffer(raw, None) };
                return Err(Error::Alloc {
                    what: format!("{name} ({size} bytes)"),
                    source,
                });
            }
        };
        let mut this = Self {
            ctx: ctx.clone(),
            raw,
            allocation: None,
            size,
            address: 0,
        };
        // SAFETY: the allocation satisfies the buffer's requirements.
        unsafe { device.bind_buffer_memory(raw, allocation.memory(), allocation.offset()) }
            .vk("binding buffer memory")?;
        this.allocation = Some(allocation);
        let ai = vk::BufferDeviceAddressInfo::default().buffer(raw);
        this.address = unsafe { device.get_buffer_device_address(&ai) };
        Ok(this)
    }

    /// A host-visible buffer filled with `data`.
    pub fn from_slice<T: bytemuck::Pod>(
        ctx: &Arc<Context>,
        name: &str,
        data: &[T],
        usage: vk::BufferUsageFlags,
    ) -> Result<Self> {
        let bytes: &[u8] = bytemuck::cast_slice(data);
        let mut b = Self::new(
            ctx,
            name,
            bytes.len() as u64,
            usage,
            MemoryLocation::CpuToGpu,
        )?;
        b.write(0, bytes)?;
        Ok(b)
    }

    /// A device-local buffer filled with `data` (through a staging copy when
    /// device memory is not host-visible).
    pub fn upload<T: bytemuck::Pod>(
        ctx: &Arc<Context>,
        name: &str,
        data: &[T],
        usage: vk::BufferUsageFlags,
    ) -> Result<Self> {
        let bytes: &[u8] = bytemuck::cast_slice(data);
        let mut b = Self::new(
            ctx,
            name,
            bytes.len() as u64,
            usage,
            MemoryLocation::GpuOnly,
        )?;
        if b.mapped().is_some() {
            b.write(0, bytes)?;
            return Ok(b);
        }
        let staging =
            Self::from_slice(ctx, "upload staging", bytes, vk::BufferUsageFlags::empty())?;
        ctx.submit_and_wait("uploading a buffer", |cmd| {
            let region = vk::BufferCopy {
                src_offset: 0,
                dst_offset: 0,
                size: bytes.len().max(1) as u64,
            };
            // SAFETY: both buffers are alive and large enough.
            unsafe {
                ctx.device
                    .cmd_copy_buffer(cmd, staging.raw, b.raw, &[region])
            };
            Ok(())
        })?;
        Ok(b)
    }

    pub fn size(&self) -> u64 {
        self.size
    }

    /// The buffer's device address.
    pub fn address(&self) -> u64 {
        self.address
    }

    fn mapped(&self) -> Option<&[u8]> {
        self.allocation.as_ref().and_then(|a| a.mapped_slice())
    }

    /// Writes bytes at `offset` into a host-visible buffer.
    pub fn write(&mut self, offset: usize, bytes: &[u8]) -> Result<()> {
        let slice = self
            .allocation
            .as_mut()
            .and_then(|a| a.mapped_slice_mut())
            .ok_or(Error::Query("buffer is not host-visible".into()))?;
        slice[offset..offset + bytes.len()].copy_from_slice(bytes);
        Ok(())
    }

    /// Reads `len` bytes from `offset`, through a staging copy when the
    /// memory is not host-visible.
    pub fn read(&self, offset: u64, len: u64) -> Result<Vec<u8>> {
        self.read_with(offset, len, |b| b.to_vec())
    }

    /// Hands `f` the `len` bytes from `offset` where they lie: the mapped
    /// memory itself when host-visible, else a staging copy. Saves the
    /// copy `read` makes (a hit buffer may be hundreds of MB).
    pub fn read_with<R>(&self, offset: u64, len: u64, f: impl FnOnce(&[u8]) -> R) -> Result<R> {
        if let Some(m) = self.mapped() {
            return Ok(f(&m[offset as usize..(offset + len) as usize]));
        }
        let staging = Buffer::new(
            &self.ctx,
            "readback staging",
            len,
            vk::BufferUsageFlags::empty(),
            MemoryLocation::GpuToCpu,
        )?;
        self.ctx.submit_and_wait("reading a buffer back", |cmd| {
            let region = vk::BufferCopy {
                src_offset: offset,
                dst_offset: 0,
                size: len.max(1),
            };
            // SAFETY: both buffers are alive and large enough.
            unsafe {
                self.ctx
                    .device
                    .cmd_copy_buffer(cmd, self.raw, staging.raw, &[region])
            };
            Ok(())
        })?;
        Ok(f(&staging.mapped().ok_or(Error::Query(
            "staging buffer is not host-visible".into(),
        ))?[..len as usize]))
    }

    /// Fills the buffer with zero bytes on the device.
    /// Fills the first `bytes` (a multiple of 4, or `WHOLE_SIZE`) with zeros.
    pub fn record_zero_prefix(&self, cmd: vk::CommandBuffer, bytes: u64) {
        // SAFETY: the buffer is alive; size is a multiple of 4 by construction.
        unsafe { self.ctx.device.cmd_fill_buffer(cmd, self.raw, 0, bytes, 0) };
    }
}

impl Drop for Buffer {
    fn drop(&mut self) {
        // SAFETY: callers wait for the GPU work using a buffer before dropping it.
        unsafe { self.ctx.device.destroy_buffer(self.raw, None) };
        if let Some(a) = self.allocation.take() {
            let _ = self.ctx.allocator.lock().map(|mut al| al.free(a));
        }
    }
}
