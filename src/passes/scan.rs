//! The exact-size output's prefix sum (shaders/scan/scan.comp): per-ray
//! slot counts (the count pass's candidates, at most N) into CSR offsets,
//! a multi-level parallel block scan on the GPU.

use super::spirv;
use super::variants::{Source, Variant};
use crate::error::Result;
use crate::vk::{shader_barrier, Buffer, ComputePipeline, Context, MemoryLocation};
use ash::vk;
use std::sync::Arc;

/// Values one workgroup scans (`local_size_x` 256 x 4).
const BLOCK: u64 = 1024;

#[repr(C)]
#[derive(Debug, Clone, Copy, Default, bytemuck::Pod, bytemuck::Zeroable)]
struct ScanPush {
    src: u64,
    dst: u64,
    sums: u64,
    n: u32,
    valid: u32,
    phase: u32,
    clamp_to: u32,
}
const _: () = assert!(std::mem::size_of::<ScanPush>() == 40);

pub struct ScanPass {
    pipeline: ComputePipeline,
}

/// The buffers of one scan: the offsets (`rays + 1` words) and the block
/// sums of every level.
pub struct ScanBuffers {
    pub offsets: Buffer,
    levels: Vec<(Buffer, Buffer, u64)>,
}

impl ScanPass {
    pub fn new(ctx: &Arc<Context>) -> Result<Self> {
        let pipeline = ComputePipeline::new(
            ctx,
            spirv(&Variant::of(Source::Scan))?,
            std::mem::size_of::<ScanPush>() as u32,
            None,
        )?;
        Ok(Self { pipeline })
    }

    /// Allocates what scanning `rays` rays needs.
    pub fn buffers(ctx: &Arc<Context>, rays: u32) -> Result<ScanBuffers> {
        let n = rays as u64 + 1;
        let gpu = |what: &str, words: u64| {
            Buffer::new(
                ctx,
                what,
                4 * words.max(1),
                vk::BufferUsageFlags::empty(),
                MemoryLocation::GpuOnly,
            )
        };
        let offsets = gpu("CSR offsets", n)?;
        // Level l scans n_l values into blocks; its sums (n_{l+1} values)
        // are scanned at level l + 1, until one block holds them.
        let mut levels = Vec::new();
        let mut len = n;
        loop {
            let blocks = len.div_ceil(BLOCK);
            let sums = gpu("scan block sums", blocks)?;
            let scanned = gpu("scanned block sums", blocks)?;
            levels.push((sums, scanned, len));
            if blocks <= 1 {
                break;
            }
            len = blocks;
        }
        Ok(ScanBuffers { offsets, levels })
    }

    /// Records the scan of `min(stats[r].candidates, clamp_to)` for `rays`
    /// rays (RayStats at `stats`) into `b.offsets`; offsets[rays] is the
    /// total.
    pub fn record(
        &self,
        cmd: vk::CommandBuffer,
        ctx: &Context,
        stats: u64,
        rays: u32,
        clamp_to: u32,
        b: &ScanBuffers,
    ) {
        let run = |p: ScanPush, n: u64| {
            self.pipeline
                .record(cmd, bytemuck::bytes_of(&p), n.div_ceil(BLOCK) as u32);
            shader_barrier(ctx, cmd);
        };
        // Down: scan each level, its block totals into `sums`.
        for (l, (sums, _, len)) in b.levels.iter().enumerate() {
            let (src, dst, phase) = if l == 0 {
                (stats, b.offsets.address(), 0)
            } else {
                (b.levels[l - 1].0.address(), b.levels[l - 1].1.address(), 1)
            };
            run(
                ScanPush {
                    src,
                    dst,
                    sums: sums.address(),
                    n: *len as u32,
                    valid: rays,
                    phase,
                    clamp_to,
                },
                *len,
            );
        }
        // Up: add each block's scanned total to its values.
        for l in (0..b.levels.len() - 1).rev() {
            let dst = if l == 0 {
                b.offsets.address()
            } else {
                b.levels[l - 1].1.address()
            };
            run(
                ScanPush {
                    src: 0,
                    dst,
                    sums: b.levels[l].1.address(),
                    n: b.levels[l].2 as u32,
                    valid: rays,
                    phase: 2,
                    clamp_to,
                },
                b.levels[l].2,
            );
        }
    }
}
