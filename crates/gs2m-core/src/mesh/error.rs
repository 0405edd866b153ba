//! The one error type of mesh extraction, with messages that tell the user what to check.

use std::path::PathBuf;

/// Everything that can go wrong between a fused TSDF volume and a PLY file on disk.
#[derive(Debug, thiserror::Error)]
pub enum MeshError {
    /// The volume holds no surface (nothing observed, no zero crossing, or every component
    /// dropped by clean-up). Raised instead of writing an empty mesh.
    #[error("empty volume, no mesh was produced: {why}")]
    EmptyVolume {
        /// What was found and what to check.
        why: String,
    },
    /// A read, write or rename failed.
    #[error("I/O error on {}: {source}", path.display())]
    Io {
        /// The file or directory involved.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// A PLY file could not be parsed.
    #[error("cannot read PLY {}: {why}", path.display())]
    BadPly {
        /// The file being read.
        path: PathBuf,
        /// What was wrong with it.
        why: String,
    },
    /// An argument does not fit the others (buffer lengths, a volume spec, a camera).
    #[error("invalid input: {why}")]
    InvalidInput {
        /// Which argument and why.
        why: String,
    },
}

impl MeshError {
    pub(crate) fn invalid(why: impl Into<String>) -> Self {
        MeshError::InvalidInput { why: why.into() }
    }
}
