//! The INRIA 3DGS `.ply` layout (x y z, nx ny nz, f_dc_*, f_rest_* channel-major, opacity as a
//! logit, scale_* as logs, rot_* as w x y z), which SuperSplat and other viewers open, followed by
//! gs2m's material logits (albedo_0..2, roughness, metallic) that viewers ignore.

use std::path::Path;

use super::checkpoint::write_atomic;
use super::params::{HostParams, MATERIAL_INIT_LOGIT, METALLIC_INIT_LOGIT, NUM_REST};
use crate::error::{Error, Result};

fn property_names() -> Vec<String> {
    let mut names: Vec<String> =
        ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"].map(String::from).to_vec();
    names.extend((0..3 * NUM_REST).map(|i| format!("f_rest_{i}")));
    names.push("opacity".into());
    names.extend((0..3).map(|i| format!("scale_{i}")));
    names.extend((0..4).map(|i| format!("rot_{i}")));
    names.extend((0..3).map(|i| format!("albedo_{i}")));
    names.push("roughness".into());
    names.push("metallic".into());
    names
}

/// Writes the scene as a binary little-endian INRIA splat PLY, atomically.
pub fn write_splats(path: &Path, p: &HostParams) -> Result<()> {
    let names = property_names();
    let mut out = format!("ply\nformat binary_little_endian 1.0\nelement vertex {}\n", p.len()).into_bytes();
    for n in &names {
        out.extend_from_slice(format!("property float {n}\n").as_bytes());
    }
    out.extend_from_slice(b"end_header\n");
    for i in 0..p.len() {
        let rest = p.row(5, i); // [REST, 3] → channel-major [3, REST]
        let mut row: Vec<f32> = p.row(0, i).to_vec();
        row.extend([0.0; 3]);
        row.extend_from_slice(p.row(4, i));
        row.extend((0..3).flat_map(|c| (0..NUM_REST).map(move |k| rest[3 * k + c])));
        row.extend_from_slice(p.row(3, i));
        row.extend_from_slice(p.row(2, i));
        row.extend_from_slice(p.row(1, i));
        row.extend_from_slice(p.row(6, i));
        row.extend_from_slice(p.row(7, i));
        row.extend_from_slice(p.row(8, i));
        out.extend(row.iter().flat_map(|x| x.to_le_bytes()));
    }
    write_atomic(path, &out)
}

/// Reads an INRIA splat PLY (binary little-endian floats; missing f_rest_* are zero, missing
/// material logits their initial values).
pub fn read_splats(path: &Path) -> Result<HostParams> {
    let bad = |why: &str| Error::bad_input(path.display().to_string(), why.to_string());
    let bytes = std::fs::read(path).map_err(|source| Error::Io { path: path.to_path_buf(), source })?;
    let end =
        bytes.windows(11).position(|w| w == b"end_header\n").ok_or_else(|| bad("not a PLY file (no end_header)"))?;
    let header = String::from_utf8_lossy(&bytes[..end]);
    if !header.starts_with("ply") || !header.contains("format binary_little_endian") {
        return Err(bad("only binary little-endian splat PLY files are supported"));
    }
    let mut count = 0usize;
    let mut props = Vec::new();
    for line in header.lines() {
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            ["element", "vertex", n] => count = n.parse().map_err(|_| bad("bad vertex count"))?,
            ["element", other, ..] if *other != "vertex" => return Err(bad("unexpected element after the vertices")),
            ["property", "float", name] => props.push(name.to_string()),
            ["property", ..] => return Err(bad("every splat property must be a float")),
            _ => {}
        }
    }
    let stride = props.len();
    let data = &bytes[end + 11..];
    if data.len() < count * stride * 4 {
        return Err(bad("the file is truncated"));
    }
    let col = |name: &str| props.iter().position(|p| p == name);
    let need = |name: &str| col(name).ok_or_else(|| bad(&format!("missing property '{name}'")));
    let idx: Vec<usize> = [
        "x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1",
        "rot_2", "rot_3",
    ]
    .iter()
    .map(|n| need(n))
    .collect::<Result<_>>()?;
    let rest: Vec<Option<usize>> = (0..3 * NUM_REST).map(|i| col(&format!("f_rest_{i}"))).collect();
    let material: Vec<Option<usize>> =
        ["albedo_0", "albedo_1", "albedo_2", "roughness", "metallic"].iter().map(|n| col(n)).collect();
    let initial =
        [MATERIAL_INIT_LOGIT, MATERIAL_INIT_LOGIT, MATERIAL_INIT_LOGIT, MATERIAL_INIT_LOGIT, METALLIC_INIT_LOGIT];
    let mut h = HostParams::default();
    for i in 0..count {
        let at = |c: usize| {
            let o = 4 * (i * stride + c);
            f32::from_le_bytes([data[o], data[o + 1], data[o + 2], data[o + 3]])
        };
        let v: Vec<f32> = idx.iter().map(|&c| at(c)).collect();
        let r: Vec<f32> = (0..NUM_REST)
            .flat_map(|k| (0..3).map(move |c| (k, c)))
            .map(|(k, c)| rest[c * NUM_REST + k].map(at).unwrap_or(0.0))
            .collect();
        let m: Vec<f32> = material.iter().zip(initial).map(|(c, init)| c.map(at).unwrap_or(init)).collect();
        h.push([&v[0..3], &v[10..14], &v[7..10], &v[6..7], &v[3..6], &r, &m[0..3], &m[3..4], &m[4..5]]);
    }
    Ok(h)
}
