//! The one error type of gs2m-core: every variant says what happened and what to do about it.

use std::path::PathBuf;

/// Result alias used across the crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Every failure gs2m-core reports. Messages are written for the person running the tool.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// No adapter could be found on any backend that was tried.
    #[error(
        "no GPU adapter found (tried: {tried}). To run on the CPU instead, install Mesa's \
         lavapipe Vulkan driver: `apt-get install mesa-vulkan-drivers libvulkan1` on Debian/Ubuntu \
         (`dnf install mesa-vulkan-drivers` on Fedora)"
    )]
    NoAdapter {
        /// What was tried, for example `"Vulkan: none"`.
        tried: String,
    },
    /// Adapters exist but none matches what was asked for.
    #[error("no adapter matches '{wanted}'; available adapters: {available}. Use 'auto', 'cpu' or a part of one of these names (GS2M_ADAPTER or adapter=...)")]
    AdapterNotFound {
        /// The requested choice.
        wanted: String,
        /// Names of the adapters that were found.
        available: String,
    },
    /// The adapter refused to create a device.
    #[error("could not open a device on adapter '{adapter}': {why}")]
    RequestDevice {
        /// Adapter name.
        adapter: String,
        /// The driver's reason.
        why: String,
    },
    /// An allocation larger than the device allows, or one the device could not satisfy.
    #[error("out of GPU memory: {what} needs {bytes} bytes but the limit is {limit} bytes on '{adapter}'. Lower the image resolution or the number of Gaussians (--resolution, --max-gaussians)")]
    OutOfMemory {
        /// What was being allocated.
        what: String,
        /// Bytes asked for.
        bytes: u64,
        /// The device limit that applies (0 when the driver gave no number).
        limit: u64,
        /// Adapter name.
        adapter: String,
    },
    /// The device was lost (driver reset, hang, or removed GPU).
    #[error("the GPU device was lost: {0}. Outputs written so far are intact; rerun (with --resume for training)")]
    DeviceLost(String),
    /// wgpu reported a validation error: a bug in gs2m, please report it.
    #[error("GPU validation error in {kernel}: {why} (this is a bug in gs2m; please report it with the output of `gs2m devices`)")]
    Validation {
        /// Kernel or operation that failed.
        kernel: String,
        /// wgpu's message.
        why: String,
    },
    /// A shader failed to compose, parse or bind: a bug in gs2m.
    #[error("shader '{kernel}': {why}")]
    Shader {
        /// Kernel name.
        kernel: String,
        /// What went wrong.
        why: String,
    },
    /// Bad input from the caller (shapes, values, files).
    #[error("{what}: {why}")]
    BadInput {
        /// The argument or file at fault.
        what: String,
        /// What is wrong and how to fix it.
        why: String,
    },
    /// An input file could not be read or an output written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
}

/// The `what` of the [`Error::BadInput`] that mesh extraction returns when the volume holds no
/// surface (nothing observed, no zero crossing, or every component dropped by clean-up): raised
/// instead of writing an empty mesh. Test for it with [`Error::is_empty_volume`].
pub const EMPTY_VOLUME: &str = "empty volume, no mesh was produced";

impl Error {
    /// Shorthand for [`Error::BadInput`].
    pub fn bad_input(what: impl Into<String>, why: impl Into<String>) -> Self {
        Self::BadInput { what: what.into(), why: why.into() }
    }

    /// The error of a volume without surface ([`EMPTY_VOLUME`]); `why` says what was found and
    /// what to check. It is bad input (Python: `gs2m.InputError`), not a failure of the tool.
    pub fn empty_volume(why: impl Into<String>) -> Self {
        Self::bad_input(EMPTY_VOLUME, why)
    }

    /// True for the error of a volume without surface (see [`Error::empty_volume`]).
    pub fn is_empty_volume(&self) -> bool {
        matches!(self, Self::BadInput { what, .. } if what == EMPTY_VOLUME)
    }
}
