//! PLY in and out.
//!
//! [`write_ply`] writes binary little-endian PLY: `float x y z`, then `float nx ny nz` if the mesh
//! has normals, then `uchar red green blue` if it has colours, and faces as
//! `list uchar int vertex_indices`. It writes to a temporary file in the target's directory and
//! renames it into place, so readers never see a half-written file and a failed write leaves
//! nothing behind. [`read_ply`] reads that layout and also ASCII and big-endian PLY, any scalar
//! type for the vertex properties, polygons (fan-triangulated), and skips other elements.

use std::fs;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use super::{invalid, Mesh};
use crate::error::{Error, Result};

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> Error + '_ {
    move |source| Error::Io { path: path.to_path_buf(), source }
}

/// Writes `mesh` to `path` as binary little-endian PLY, atomically (temporary file + rename).
///
/// Refuses a mesh without faces (the empty-volume error, [`Error::empty_volume`]) rather than writing an empty file.
pub fn write_ply(path: &Path, mesh: &Mesh) -> Result<()> {
    mesh.validate()?;
    if mesh.faces.is_empty() {
        return Err(Error::empty_volume(format!(
            "the mesh has no faces; refusing to write an empty {}",
            path.display()
        )));
    }
    if mesh.vertices.len() > i32::MAX as usize {
        return Err(invalid(format!("{} vertices do not fit PLY's int vertex indices", mesh.vertices.len())));
    }
    let name = path.file_name().ok_or_else(|| invalid(format!("output path {} has no file name", path.display())))?;
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let tmp = dir.join(format!(
        ".{}.tmp-{}-{}",
        name.to_string_lossy(),
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::Relaxed)
    ));
    let result = write_to(&tmp, mesh).and_then(|()| fs::rename(&tmp, path).map_err(io_err(path)));
    if result.is_err() {
        // Best effort: the temporary file may not even exist.
        let _ = fs::remove_file(&tmp);
    }
    result
}

fn write_to(tmp: &Path, mesh: &Mesh) -> Result<()> {
    let file = fs::OpenOptions::new().write(true).create_new(true).open(tmp).map_err(io_err(tmp))?;
    let mut w = BufWriter::with_capacity(1 << 20, file);
    let mut header = String::from("ply\nformat binary_little_endian 1.0\ncomment written by gs2m\n");
    header += &format!("element vertex {}\n", mesh.vertices.len());
    header += "property float x\nproperty float y\nproperty float z\n";
    if !mesh.normals.is_empty() {
        header += "property float nx\nproperty float ny\nproperty float nz\n";
    }
    if !mesh.colors.is_empty() {
        header += "property uchar red\nproperty uchar green\nproperty uchar blue\n";
    }
    header += &format!("element face {}\nproperty list uchar int vertex_indices\nend_header\n", mesh.faces.len());
    let write = |w: &mut BufWriter<fs::File>| -> std::io::Result<()> {
        w.write_all(header.as_bytes())?;
        for i in 0..mesh.vertices.len() {
            for x in mesh.vertices[i] {
                w.write_all(&x.to_le_bytes())?;
            }
            if let Some(n) = mesh.normals.get(i) {
                for x in n {
                    w.write_all(&x.to_le_bytes())?;
                }
            }
            if let Some(c) = mesh.colors.get(i) {
                w.write_all(c)?;
            }
        }
        for f in &mesh.faces {
            w.write_all(&[3u8])?;
            for &i in f {
                w.write_all(&(i as i32).to_le_bytes())?;
            }
        }
        w.flush()?;
        w.get_ref().sync_all()
    };
    write(&mut w).map_err(io_err(tmp))
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }

    fn is_float(self) -> bool {
        matches!(self, Scalar::F32 | Scalar::F64)
    }
}

#[derive(Clone, Debug)]
struct Property {
    name: String,
    /// `Some(count type)` for a list property.
    list: Option<Scalar>,
    ty: Scalar,
}

#[derive(Clone, Debug)]
struct Element {
    name: String,
    count: usize,
    props: Vec<Property>,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Format {
    Ascii,
    BinaryLe,
    BinaryBe,
}

/// Pulls values out of the body, in ASCII or binary.
struct Body<'a> {
    format: Format,
    bytes: &'a [u8],
    pos: usize,
}

impl Body<'_> {
    fn next(&mut self, ty: Scalar) -> Result<f64, String> {
        if self.format == Format::Ascii {
            while self.pos < self.bytes.len() && self.bytes[self.pos].is_ascii_whitespace() {
                self.pos += 1;
            }
            let start = self.pos;
            while self.pos < self.bytes.len() && !self.bytes[self.pos].is_ascii_whitespace() {
                self.pos += 1;
            }
            let tok = std::str::from_utf8(&self.bytes[start..self.pos]).map_err(|e| e.to_string())?;
            if tok.is_empty() {
                return Err("the file ends before all elements were read".into());
            }
            return tok.parse::<f64>().map_err(|_| format!("'{tok}' is not a number"));
        }
        let n = ty.size();
        let raw = self
            .bytes
            .get(self.pos..self.pos + n)
            .ok_or_else(|| "the file ends before all elements were read".to_string())?;
        self.pos += n;
        let mut b = [0u8; 8];
        b[..n].copy_from_slice(raw);
        if self.format == Format::BinaryBe {
            b[..n].reverse();
        }
        Ok(match ty {
            Scalar::I8 => f64::from(b[0] as i8),
            Scalar::U8 => f64::from(b[0]),
            Scalar::I16 => f64::from(i16::from_le_bytes([b[0], b[1]])),
            Scalar::U16 => f64::from(u16::from_le_bytes([b[0], b[1]])),
            Scalar::I32 => f64::from(i32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            Scalar::U32 => f64::from(u32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            Scalar::F32 => f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            Scalar::F64 => f64::from_le_bytes(b),
        })
    }
}

fn parse_header(text: &str) -> Result<(Format, Vec<Element>), String> {
    let mut lines = text.lines().map(str::trim);
    if lines.next() != Some("ply") {
        return Err("the file does not start with 'ply'".into());
    }
    let mut format = None;
    let mut elements: Vec<Element> = Vec::new();
    for line in lines {
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            [] | ["comment", ..] | ["obj_info", ..] => {}
            ["format", f, _] => {
                format = Some(match *f {
                    "ascii" => Format::Ascii,
                    "binary_little_endian" => Format::BinaryLe,
                    "binary_big_endian" => Format::BinaryBe,
                    other => return Err(format!("unknown format '{other}'")),
                })
            }
            ["element", name, count] => elements.push(Element {
                name: (*name).to_string(),
                count: count.parse().map_err(|_| format!("bad element count in '{line}'"))?,
                props: Vec::new(),
            }),
            ["property", "list", ct, it, name] => {
                let el = elements.last_mut().ok_or("a property comes before any element")?;
                el.props.push(Property {
                    name: (*name).to_string(),
                    list: Some(Scalar::parse(ct).ok_or_else(|| format!("unknown type in '{line}'"))?),
                    ty: Scalar::parse(it).ok_or_else(|| format!("unknown type in '{line}'"))?,
                });
            }
            ["property", ty, name] => {
                let el = elements.last_mut().ok_or("a property comes before any element")?;
                el.props.push(Property {
                    name: (*name).to_string(),
                    list: None,
                    ty: Scalar::parse(ty).ok_or_else(|| format!("unknown type in '{line}'"))?,
                });
            }
            ["end_header"] => break,
            _ => return Err(format!("cannot parse header line '{line}'")),
        }
    }
    Ok((format.ok_or("the header has no format line")?, elements))
}

/// Reads a PLY triangle (or polygon) mesh: positions, and normals and colours when present.
pub fn read_ply(path: &Path) -> Result<Mesh> {
    let bytes = fs::read(path).map_err(io_err(path))?;
    let bad = |why: String| Error::bad_input(format!("cannot read PLY {}", path.display()), why);
    let marker = b"end_header";
    let end = bytes
        .windows(marker.len())
        .position(|w| w == marker)
        .ok_or_else(|| bad("no 'end_header' line found".into()))?;
    let mut body_start = end + marker.len();
    while body_start < bytes.len() && bytes[body_start] != b'\n' {
        body_start += 1;
    }
    body_start += 1;
    let header = String::from_utf8_lossy(&bytes[..end + marker.len()]);
    let (format, elements) = parse_header(&header).map_err(bad)?;
    let mut body = Body { format, bytes: bytes.get(body_start..).unwrap_or(&[]), pos: 0 };
    let mut mesh = Mesh::default();
    let mut saw_vertex = false;
    for el in &elements {
        match el.name.as_str() {
            "vertex" => {
                saw_vertex = true;
                read_vertices(&mut body, el, &mut mesh).map_err(bad)?;
            }
            "face" => read_faces(&mut body, el, &mut mesh).map_err(bad)?,
            _ => skip_element(&mut body, el).map_err(bad)?,
        }
    }
    if !saw_vertex {
        return Err(bad("the file has no 'vertex' element".into()));
    }
    let n = mesh.vertices.len();
    if let Some(f) = mesh.faces.iter().find(|f| f.iter().any(|&i| i as usize >= n)) {
        return Err(bad(format!("face {f:?} refers past the {n} vertices")));
    }
    Ok(mesh)
}

fn read_vertices(body: &mut Body<'_>, el: &Element, mesh: &mut Mesh) -> Result<(), String> {
    let find = |n: &[&str]| el.props.iter().position(|p| p.list.is_none() && n.contains(&p.name.as_str()));
    let pos = [find(&["x"]), find(&["y"]), find(&["z"])];
    let nrm = [find(&["nx"]), find(&["ny"]), find(&["nz"])];
    let col = [
        find(&["red", "r", "diffuse_red"]),
        find(&["green", "g", "diffuse_green"]),
        find(&["blue", "b", "diffuse_blue"]),
    ];
    let [Some(px), Some(py), Some(pz)] = pos else {
        return Err("the vertex element lacks x, y or z".into());
    };
    let nrm = if let [Some(a), Some(b), Some(c)] = nrm { Some([a, b, c]) } else { None };
    let col = if let [Some(a), Some(b), Some(c)] = col { Some([a, b, c]) } else { None };
    let mut row = vec![0f64; el.props.len()];
    for _ in 0..el.count {
        for (k, p) in el.props.iter().enumerate() {
            if let Some(ct) = p.list {
                let n = body.next(ct)? as usize;
                for _ in 0..n {
                    body.next(p.ty)?;
                }
            } else {
                row[k] = body.next(p.ty)?;
            }
        }
        mesh.vertices.push([row[px] as f32, row[py] as f32, row[pz] as f32]);
        if let Some(n) = nrm {
            mesh.normals.push(n.map(|k| row[k] as f32));
        }
        if let Some(c) = col {
            mesh.colors.push(c.map(|k| {
                let v = if el.props[k].ty.is_float() { row[k] * 255.0 } else { row[k] };
                v.round().clamp(0.0, 255.0) as u8
            }));
        }
    }
    Ok(())
}

fn read_faces(body: &mut Body<'_>, el: &Element, mesh: &mut Mesh) -> Result<(), String> {
    let idx = el
        .props
        .iter()
        .position(|p| p.list.is_some() && (p.name == "vertex_indices" || p.name == "vertex_index"))
        .ok_or("the face element has no 'vertex_indices' list")?;
    let mut poly: Vec<u32> = Vec::new();
    for _ in 0..el.count {
        for (k, p) in el.props.iter().enumerate() {
            let Some(ct) = p.list else {
                body.next(p.ty)?;
                continue;
            };
            let n = body.next(ct)?;
            if !(0.0..=1e6).contains(&n) {
                return Err(format!("a face has {n} vertices"));
            }
            poly.clear();
            for _ in 0..n as usize {
                let v = body.next(p.ty)?;
                if !(v >= 0.0 && v <= f64::from(u32::MAX)) {
                    return Err(format!("vertex index {v} is out of range"));
                }
                poly.push(v as u32);
            }
            if k == idx {
                for i in 1..poly.len().saturating_sub(1) {
                    mesh.faces.push([poly[0], poly[i], poly[i + 1]]);
                }
            }
        }
    }
    Ok(())
}

fn skip_element(body: &mut Body<'_>, el: &Element) -> Result<(), String> {
    for _ in 0..el.count {
        for p in &el.props {
            if let Some(ct) = p.list {
                let n = body.next(ct)? as usize;
                for _ in 0..n {
                    body.next(p.ty)?;
                }
            } else {
                body.next(p.ty)?;
            }
        }
    }
    Ok(())
}
