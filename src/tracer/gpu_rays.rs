//! Rays on the device.

use super::*;

impl GpuRays {
    /// Uploads `rays` into a device buffer owned by the result.
    pub fn upload(ctx: &Arc<Context>, rays: &Rays) -> Result<Self> {
        rays.validate()?;
        Self::upload_validated(ctx, rays.span(), true)
    }

    /// `upload` of rays the caller has validated; their packet spread
    /// (what `Traversal::Auto` decides by) only when `spread`.
    pub(super) fn upload_validated(
        ctx: &Arc<Context>,
        rays: RaySpan,
        spread: bool,
    ) -> Result<Self> {
        if rays.is_empty() {
            return Err(Error::Rays("no rays to upload".into()));
        }
        let buffer = Buffer::upload(ctx, "rays", rays.rays, vk::BufferUsageFlags::empty())?;
        let launch_width = launch_width(rays.len(), rays.image.map(|i| i.0));
        Ok(Self {
            address: buffer.address(),
            count: rays.len() as u32,
            launch_width,
            spread: spread.then(|| rays.packet_spread(launch_width)),
            buffer: Some(buffer),
        })
    }

    /// Rays the application wrote into its own buffer (for instance with a
    /// previous GPU pass): `count` records at `address`, which must have
    /// been created with `SHADER_DEVICE_ADDRESS` usage on the same device.
    /// `image_width`: launch them as rows of an image this wide (so 8x8
    /// ray tiles are pixel blocks), else as rows of 4096.
    ///
    /// Fails on an address not 8-byte aligned (the kernels read rays as
    /// 64-bit words) or no rays.
    ///
    /// # Safety
    /// The buffer must hold `count` valid records (finite origins and
    /// directions, 0 <= tmin <= tmax; the library cannot check rays it does
    /// not see) and outlive every command buffer recorded with them.
    pub unsafe fn from_address(address: u64, count: u32, image_width: Option<u32>) -> Result<Self> {
        if address % 8 != 0 {
            return Err(Error::Rays(format!(
                "ray buffer address {address:#x} is not 8-byte aligned"
            )));
        }
        if count == 0 {
            return Err(Error::Rays("no rays at the given address".into()));
        }
        Ok(Self {
            address,
            count,
            launch_width: launch_width(count as usize, image_width),
            spread: None,
            buffer: None,
        })
    }

    pub fn len(&self) -> usize {
        self.count as usize
    }

    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    pub fn address(&self) -> u64 {
        self.address
    }
}
