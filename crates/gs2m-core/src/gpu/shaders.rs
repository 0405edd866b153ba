//! Every WGSL source of gs2m, and how a kernel variant is composed from it.
//!
//! A kernel is `common.wgsl` + its family's file, preceded by the variant's compile-time
//! constants (`const NUM_FEATURES: u32 = 4u;`). This is the only file that names a WGSL file.

/// Shared structs, constants and math, composed into every kernel.
pub const COMMON: &str = include_str!("../../../../shaders/common.wgsl");
/// Exclusive prefix sums over u32.
pub const SCAN: &str = include_str!("../../../../shaders/scan.wgsl");
/// Stable LSD radix sort of u32 keys with u32 values.
pub const SORT: &str = include_str!("../../../../shaders/sort.wgsl");
/// Per-Gaussian projection, forward and backward.
pub const PROJECT: &str = include_str!("../../../../shaders/project.wgsl");
/// Tile binning: intersection counts, emission and tile ranges.
pub const BIN: &str = include_str!("../../../../shaders/bin.wgsl");
/// Tile rasterizer of the G-buffer.
pub const RASTERIZE: &str = include_str!("../../../../shaders/rasterize.wgsl");
/// Rasterizer backward and the per-Gaussian gather of its partials.
pub const RASTERIZE_BACKWARD: &str = include_str!("../../../../shaders/rasterize_backward.wgsl");

/// Image losses: L1 + D-SSIM forward and backward, binary cross-entropy, and their reductions.
pub const LOSS_IMAGE: &str = include_str!("../../../../shaders/loss_image.wgsl");
/// Geometric losses: L_plane and the depth–normal consistency L_dn, forward and backward.
pub const GEOMETRY: &str = include_str!("../../../../shaders/geometry.wgsl");
/// Multi-view loss: forward–backward reprojection, normal consistency, homography NCC, gray images.
pub const MULTIVIEW: &str = include_str!("../../../../shaders/multiview.wgsl");
/// One bias-corrected Adam step in place.
pub const ADAM: &str = include_str!("../../../../shaders/adam.wgsl");
/// The trainer's elementwise kernels: activations, gradient chains, statistics, targets.
pub const TRAIN: &str = include_str!("../../../../shaders/train.wgsl");

/// One kernel variant: an entry point of a family with its compile-time constants.
#[derive(Clone, Debug)]
pub struct KernelSpec {
    /// The family's WGSL source (one of the constants above).
    pub source: &'static str,
    /// Entry point; also the label of the pipeline and the Rust function that dispatches it.
    pub entry: &'static str,
    /// Compile-time constants, emitted as `const NAME: u32 = value;`.
    pub consts: Vec<(&'static str, u32)>,
}

impl KernelSpec {
    /// A variant without constants.
    pub fn new(source: &'static str, entry: &'static str) -> Self {
        Self { source, entry, consts: Vec::new() }
    }

    /// Adds a compile-time constant.
    pub fn with(mut self, name: &'static str, value: u32) -> Self {
        self.consts.push((name, value));
        self
    }

    /// The full WGSL text of this variant.
    pub fn compose(&self) -> String {
        let mut text = String::new();
        for (name, value) in &self.consts {
            text.push_str(&format!("const {name}: u32 = {value}u;\n"));
        }
        text.push_str(COMMON);
        text.push('\n');
        text.push_str(self.source);
        text
    }

    /// Cache key: entry point and constants.
    pub fn key(&self) -> String {
        let mut key = self.entry.to_string();
        for (name, value) in &self.consts {
            key.push_str(&format!(";{name}={value}"));
        }
        key
    }
}
