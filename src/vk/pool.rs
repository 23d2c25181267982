//! Buffers kept after use for the next request of about their size.
//!
//! A trace allocates its hit slots and statistics per launch and frees
//! them when read back. gpu-allocator keeps only one empty memory block
//! per memory type, so a launch whose buffers do not fit the free space of
//! the blocks kept gets a block of its own, freed again after it: on a CPU
//! device (lavapipe) that is fresh host memory each call, every page of
//! it faulted in by the kernel's first write (havoc at 512x512, 40 slots a
//! ray: 6,800 faults a call). Kept buffers are written over as they are:
//! every pass writes what it reads later (the statistics of each ray, the
//! first `count` slots), as on a GPU, where new memory is not zeroed either.

use super::{Buffer, Context};
use crate::error::{Error, Result};
use ash::vk;
use gpu_allocator::MemoryLocation;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

/// Buffers returned by [`Pooled`] on drop, at most `keep_bytes` of them
/// (the oldest go first); all are freed when the pool is.
pub struct BufferPool {
    keep_bytes: AtomicU64,
    free: Mutex<Vec<Kept>>,
}

struct Kept {
    buffer: Buffer,
    location: MemoryLocation,
}

/// A buffer from a [`BufferPool`], handed back to it (as memory of its
/// location) when dropped; or a plain buffer, freed on drop, from
/// [`Pooled::owned`].
pub struct Pooled {
    buffer: Option<Buffer>,
    pool: Option<(Arc<BufferPool>, MemoryLocation)>,
}

impl BufferPool {
    /// A pool keeping at most `keep_bytes` of buffers between uses.
    pub fn new(keep_bytes: u64) -> Arc<Self> {
        Arc::new(Self {
            keep_bytes: AtomicU64::new(keep_bytes),
            free: Mutex::new(Vec::new()),
        })
    }

    /// Changes the bytes kept (0: none), freeing the oldest past it now.
    pub fn set_keep_bytes(&self, bytes: u64) {
        self.keep_bytes.store(bytes, Ordering::Relaxed);
        self.trim(&mut self.free.lock().expect("buffer pool poisoned"));
    }

    /// Bytes of buffers kept now.
    pub fn kept_bytes(&self) -> u64 {
        let free = self.free.lock().expect("buffer pool poisoned");
        free.iter().map(|k| k.buffer.size()).sum()
    }

    /// A buffer of at least `size` bytes: the smallest kept one of
    /// `location` that is not more than twice as large (plus 1 MiB), else
    /// a new one. The usage flags are `Buffer::new`'s with none added.
    pub fn take(
        self: &Arc<Self>,
        ctx: &Arc<Context>,
        name: &str,
        size: u64,
        location: MemoryLocation,
    ) -> Result<Pooled> {
        let most = size.saturating_mul(2).saturating_add(1 << 20);
        let reused = {
            let mut free = self.free.lock().expect("buffer pool poisoned");
            let best = free
                .iter()
                .enumerate()
                .filter(|(_, k)| {
                    k.location == location && k.buffer.size() >= size && k.buffer.size() <= most
                })
                .min_by_key(|(_, k)| k.buffer.size())
                .map(|(i, _)| i);
            best.map(|i| free.remove(i).buffer)
        };
        let buffer = match reused {
            Some(b) => b,
            None => self.allocate_or_release(|| {
                Buffer::new(ctx, name, size, vk::BufferUsageFlags::empty(), location)
            })?,
        };
        Ok(Pooled {
            buffer: Some(buffer),
            pool: Some((self.clone(), location)),
        })
    }

    /// `alloc`, and where it fails for want of memory, `alloc` again once
    /// every kept buffer is freed: memory held for later must not fail a
    /// request that fits without it (a scene traced after a larger one).
    fn allocate_or_release(&self, mut alloc: impl FnMut() -> Result<Buffer>) -> Result<Buffer> {
        match alloc() {
            Err(e) if out_of_memory(&e) && self.release_all() > 0 => alloc(),
            r => r,
        }
    }

    /// Frees every kept buffer now; the bytes they held.
    fn release_all(&self) -> u64 {
        let kept = std::mem::take(&mut *self.free.lock().expect("buffer pool poisoned"));
        kept.iter().map(|k| k.buffer.size()).sum()
    }

    fn give(&self, buffer: Buffer, location: MemoryLocation) {
        let mut free = self.free.lock().expect("buffer pool poisoned");
        free.push(Kept { buffer, location });
        self.trim(&mut free);
    }

    /// Frees the oldest kept buffers until at most `keep_bytes` remain.
    fn trim(&self, free: &mut Vec<Kept>) {
        let keep = self.keep_bytes.load(Ordering::Relaxed);
        let mut total: u64 = free.iter().map(|k| k.buffer.size()).sum();
        while total > keep {
            let oldest = free.remove(0);
            total -= oldest.buffer.size();
        }
    }
}

/// Whether `e` is a request the device had no memory for (the allocator's
/// or the driver's word for it).
fn out_of_memory(e: &Error) -> bool {
    matches!(
        e,
        Error::Alloc {
            source: gpu_allocator::AllocationError::OutOfMemory,
            ..
        } | Error::Vulkan {
            result: vk::Result::ERROR_OUT_OF_DEVICE_MEMORY | vk::Result::ERROR_OUT_OF_HOST_MEMORY,
            ..
        }
    )
}

impl Pooled {
    /// A buffer of no pool: freed on drop.
    pub fn owned(buffer: Buffer) -> Self {
        Self {
            buffer: Some(buffer),
            pool: None,
        }
    }
}

impl std::ops::Deref for Pooled {
    type Target = Buffer;
    fn deref(&self) -> &Buffer {
        self.buffer.as_ref().expect("a pooled buffer until dropped")
    }
}

impl Drop for Pooled {
    fn drop(&mut self) {
        // Callers wait for the GPU work using a buffer before dropping it,
        // so it is free for the next user as it would be for the allocator.
        if let (Some(b), Some((pool, location))) = (self.buffer.take(), &self.pool) {
            pool.give(b, *location);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ctx() -> Arc<Context> {
        Context::new(&crate::ContextOptions {
            validation: Some(true),
            ..Default::default()
        })
        .expect("a Vulkan device (run scripts/setup.sh)")
    }

    #[test]
    fn buffers_come_back_for_requests_of_about_their_size() {
        let ctx = ctx();
        let pool = BufferPool::new(64 << 20);
        let a = pool
            .take(&ctx, "a", 4 << 20, MemoryLocation::GpuOnly)
            .unwrap();
        let addr = a.address();
        drop(a);
        assert_eq!(pool.kept_bytes(), 4 << 20);
        // Larger than kept: a new buffer; within twice its size: the kept one.
        let big = pool
            .take(&ctx, "b", 8 << 20, MemoryLocation::GpuOnly)
            .unwrap();
        assert_ne!(big.address(), addr);
        let again = pool
            .take(&ctx, "c", 3 << 20, MemoryLocation::GpuOnly)
            .unwrap();
        assert_eq!(again.address(), addr);
        assert_eq!(pool.kept_bytes(), 0);
        // Far smaller than kept: not handed a buffer many times its size.
        drop(big);
        let small = pool.take(&ctx, "d", 4096, MemoryLocation::GpuOnly).unwrap();
        assert!(small.size() < 1 << 20);
        drop((again, small));
        // Past the limit the oldest go.
        pool.set_keep_bytes(5 << 20);
        assert!(pool.kept_bytes() <= 5 << 20);
        pool.set_keep_bytes(0);
        assert_eq!(pool.kept_bytes(), 0);
        let msgs = ctx.take_validation_messages();
        assert!(msgs.is_empty(), "validation messages:\n{}", msgs.join("\n"));
    }

    #[test]
    fn an_allocation_short_of_memory_is_retried_with_the_kept_buffers_freed() {
        let ctx = ctx();
        let pool = BufferPool::new(64 << 20);
        let new = || {
            Buffer::new(
                &ctx,
                "t",
                4096,
                vk::BufferUsageFlags::empty(),
                MemoryLocation::GpuOnly,
            )
        };
        let oom = || Error::Alloc {
            what: "t".into(),
            source: gpu_allocator::AllocationError::OutOfMemory,
        };
        drop(
            pool.take(&ctx, "kept", 1 << 20, MemoryLocation::GpuOnly)
                .unwrap(),
        );
        assert_eq!(pool.kept_bytes(), 1 << 20);
        // Out of memory: the kept buffer goes, then the second try runs.
        let mut tries = Vec::new();
        let got = pool.allocate_or_release(|| {
            tries.push(pool.kept_bytes());
            if tries.len() == 1 {
                Err(oom())
            } else {
                new()
            }
        });
        assert!(got.is_ok());
        assert_eq!(tries, [1 << 20, 0]);
        // Still out of memory with nothing kept: that error, after one try.
        let mut n = 0;
        let err = pool.allocate_or_release(|| {
            n += 1;
            Err(oom())
        });
        assert!(matches!(err, Err(Error::Alloc { .. })) && n == 1);
        // Another failure keeps what is kept.
        drop(
            pool.take(&ctx, "kept", 1 << 20, MemoryLocation::GpuOnly)
                .unwrap(),
        );
        let err = pool.allocate_or_release(|| Err(Error::Limit("too big".into())));
        assert!(matches!(err, Err(Error::Limit(_))));
        assert_eq!(pool.kept_bytes(), 1 << 20);
        drop(got);
        let msgs = ctx.take_validation_messages();
        assert!(msgs.is_empty(), "validation messages:\n{}", msgs.join("\n"));
    }
}
