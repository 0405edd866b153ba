//! The sparse fused volume: the bricks a plan marks ([`BrickMask`]) and the voxels of those
//! bricks only ([`SparseVolume`]), as the GPU integrates and reads them back.
//!
//! A brick is [`BRICK`]³ voxels; brick `(x, y, z)` holds the voxels `BRICK · (x, y, z) + (0..BRICK)³`
//! (bricks on the volume's far faces reach past it when a dim is odd; those voxels are never
//! observed). A voxel outside every marked brick is no corner of a cell the surface crosses (see
//! [`super::plan`]), so it is not stored: it reads as unobserved.

use crate::gpu::registry::gpu_struct;

use super::{ChunkRegion, TsdfChunk, VolumeSpec};

/// Edge of a brick, in voxels.
pub const BRICK: usize = 2;
/// Voxels per brick.
pub const BRICK_VOXELS: usize = BRICK * BRICK * BRICK;

/// Marked bricks of a volume: bit `b` of `bits` for brick `(x, y, z)`, `b = x + dims₀ (y + dims₁ z)`,
/// with the count of marked bricks before each word, so a brick's place among the marked ones
/// (its slot in a [`SparseVolume`]) takes one popcount.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct BrickMask {
    dims: [usize; 3],
    bits: Vec<u32>,
    before: Vec<u32>,
}

impl BrickMask {
    /// The mask of `spec`'s bricks for which `marked(b)` holds (`b` the linear brick index).
    pub fn new(spec: &VolumeSpec, marked: impl Fn(usize) -> bool) -> Self {
        let dims = spec.dims.map(|d| d.div_ceil(BRICK));
        let total = dims.iter().product::<usize>();
        let mut bits = vec![0u32; total.div_ceil(32).max(1)];
        for b in (0..total).filter(|&b| marked(b)) {
            bits[b / 32] |= 1 << (b % 32);
        }
        let mut before = Vec::with_capacity(bits.len());
        let mut count = 0u32;
        for w in &bits {
            before.push(count);
            count += w.count_ones();
        }
        Self { dims, bits, before }
    }

    /// Every brick of `spec`.
    pub fn full(spec: &VolumeSpec) -> Self {
        Self::new(spec, |_| true)
    }

    /// Bricks per axis, `ceil(volume dims / BRICK)`.
    pub fn dims(&self) -> [usize; 3] {
        self.dims
    }

    /// Number of marked bricks.
    pub fn count(&self) -> usize {
        self.before.last().map_or(0, |&c| c as usize) + self.bits.last().map_or(0, |w| w.count_ones() as usize)
    }

    /// Whether brick `(x, y, z)` is marked.
    pub fn get(&self, x: usize, y: usize, z: usize) -> bool {
        let b = x + self.dims[0] * (y + self.dims[1] * z);
        self.bits[b / 32] >> (b % 32) & 1 == 1
    }

    /// The place of brick `(x, y, z)` among the marked bricks, in linear order; `None` if unmarked.
    pub fn slot(&self, x: usize, y: usize, z: usize) -> Option<usize> {
        let b = x + self.dims[0] * (y + self.dims[1] * z);
        let word = self.bits[b / 32];
        let bit = 1u32 << (b % 32);
        (word & bit != 0).then(|| (self.before[b / 32] + (word & (bit - 1)).count_ones()) as usize)
    }

    /// Linear indices of the marked bricks, ascending.
    pub fn marked(&self) -> Vec<u32> {
        let mut out = Vec::with_capacity(self.count());
        for (w, &word) in self.bits.iter().enumerate() {
            let mut rest = word;
            while rest != 0 {
                out.push(32 * w as u32 + rest.trailing_zeros());
                rest &= rest - 1;
            }
        }
        out
    }
}

gpu_struct! {
    /// One fused voxel (`Voxel` in tsdf.wgsl): the mean TSDF, its weight and the mean colour.
    #[derive(Default, PartialEq)]
    pub struct Voxel {
        /// Truncated signed distance in `[-1, 1]` (in units of the truncation), positive in free space.
        pub tsdf: f32,
        /// Integration weight (number of observations); 0 = never observed.
        pub weight: f32,
        /// Mean colour, linear RGB in `[0, 1]`.
        pub color: [f32; 3],
    }
}

/// The fused voxels of the marked bricks of a volume.
#[derive(Clone, Debug)]
pub struct SparseVolume {
    /// The volume.
    pub spec: VolumeSpec,
    /// The bricks that are stored.
    pub bricks: BrickMask,
    /// [`BRICK_VOXELS`] per marked brick in linear brick order, x fastest within a brick.
    pub voxels: Vec<Voxel>,
}

impl SparseVolume {
    /// The voxels of `region` as a dense chunk, unobserved outside the marked bricks (the chunk's
    /// `color_weight` is empty: it stays on the device).
    pub fn chunk(&self, region: ChunkRegion) -> TsdfChunk {
        let n = region.dims.iter().product::<usize>();
        let mut chunk = TsdfChunk {
            spec: self.spec,
            offset: region.offset,
            dims: region.dims,
            tsdf: vec![1.0; n],
            weight: vec![0.0; n],
            color: vec![[0.0; 3]; n],
            color_weight: Vec::new(),
        };
        let (lo, end) = (region.offset, std::array::from_fn::<usize, 3, _>(|a| region.offset[a] + region.dims[a]));
        for bz in lo[2] / BRICK..end[2].div_ceil(BRICK) {
            for by in lo[1] / BRICK..end[1].div_ceil(BRICK) {
                for bx in lo[0] / BRICK..end[0].div_ceil(BRICK) {
                    let Some(slot) = self.bricks.slot(bx, by, bz) else { continue };
                    let brick = &self.voxels[slot * BRICK_VOXELS..(slot + 1) * BRICK_VOXELS];
                    for (l, v) in brick.iter().enumerate() {
                        let g =
                            [bx * BRICK + l % BRICK, by * BRICK + l / BRICK % BRICK, bz * BRICK + l / (BRICK * BRICK)];
                        if (0..3).all(|a| (lo[a]..end[a]).contains(&g[a])) {
                            let i = chunk.index(g[0] - lo[0], g[1] - lo[1], g[2] - lo[2]);
                            chunk.tsdf[i] = v.tsdf;
                            chunk.weight[i] = v.weight;
                            chunk.color[i] = v.color;
                        }
                    }
                }
            }
        }
        chunk
    }
}
