//! Image files: decoding for the dataset loaders, with errors that name the file.

use std::path::Path;

use crate::error::{Error, Result};

/// Decodes a PNG or JPEG file into 8-bit samples `[H, W, C]` (C = 1, 3 or 4), returned with H, W, C.
/// Pixels are returned as stored: no EXIF rotation is applied (COLMAP models refer to stored pixels).
pub fn read_image(path: &Path) -> Result<(Vec<u8>, usize, usize, usize)> {
    let bytes = std::fs::read(path).map_err(|source| Error::Io { path: path.to_path_buf(), source })?;
    let decoded = image::load_from_memory(&bytes).map_err(|e| {
        Error::bad_input(
            path.display().to_string(),
            format!(
                "cannot decode the image ({e}); is it a valid PNG or JPEG? Re-export it or remove it from the folder"
            ),
        )
    })?;
    let (w, h) = (decoded.width() as usize, decoded.height() as usize);
    let (data, c) = match decoded.color().channel_count() {
        1 => (decoded.into_luma8().into_raw(), 1),
        3 => (decoded.into_rgb8().into_raw(), 3),
        _ => (decoded.into_rgba8().into_raw(), 4),
    };
    Ok((data, h, w, c))
}
