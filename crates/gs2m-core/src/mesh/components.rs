//! Mesh clean-up (degenerate faces, connected components, unreferenced vertices) and statistics.
//!
//! Components are sets of faces connected through shared vertices (union-find over vertex
//! indices), so two surfaces touching at one vertex count as one component.

use super::Mesh;
use crate::error::{Error, Result};

/// Which connected components [`clean`] keeps.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Keep {
    /// Only the component with the most faces (ties: the one whose first face comes first).
    Largest,
    /// Every component with at least this many faces.
    AtLeast(usize),
    /// Every component.
    All,
}

/// Counts that describe a mesh and whether it is closed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MeshStats {
    /// Number of vertices (referenced or not).
    pub vertices: usize,
    /// Number of faces.
    pub faces: usize,
    /// Number of distinct undirected edges.
    pub edges: usize,
    /// Number of face-connected components.
    pub components: usize,
    /// Every undirected edge is used by exactly two faces, once in each direction (and there is
    /// at least one face).
    pub watertight: bool,
    /// Edges used by exactly one face.
    pub boundary_edges: usize,
    /// Edges used by more than two faces, or by two faces in the same direction.
    pub non_manifold_edges: usize,
}

impl MeshStats {
    /// Euler characteristic `V − E + F` (2 for one closed sphere-like surface).
    pub fn euler_characteristic(&self) -> i64 {
        self.vertices as i64 - self.edges as i64 + self.faces as i64
    }
}

impl std::fmt::Display for MeshStats {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} vertices, {} faces, {} component(s), {} ({} boundary edges, {} non-manifold edges)",
            self.vertices,
            self.faces,
            self.components,
            if self.watertight { "watertight" } else { "not watertight" },
            self.boundary_edges,
            self.non_manifold_edges
        )
    }
}

struct UnionFind {
    parent: Vec<u32>,
}

impl UnionFind {
    fn new(n: usize) -> Self {
        Self { parent: (0..n as u32).collect() }
    }

    fn find(&mut self, mut x: u32) -> u32 {
        while self.parent[x as usize] != x {
            let p = self.parent[x as usize];
            self.parent[x as usize] = self.parent[p as usize];
            x = p;
        }
        x
    }

    fn union(&mut self, a: u32, b: u32) {
        let (ra, rb) = (self.find(a), self.find(b));
        if ra != rb {
            let (lo, hi) = if ra < rb { (ra, rb) } else { (rb, ra) };
            self.parent[hi as usize] = lo;
        }
    }
}

/// Labels each face with its component (`0..count`, numbered in order of each component's first
/// face) and returns `(labels, count)`. Errors if a face indexes past the vertices.
pub fn face_components(mesh: &Mesh) -> Result<(Vec<u32>, usize)> {
    mesh.validate()?;
    let mut uf = UnionFind::new(mesh.vertices.len());
    for f in &mesh.faces {
        uf.union(f[0], f[1]);
        uf.union(f[0], f[2]);
    }
    let mut label_of_root = vec![u32::MAX; mesh.vertices.len()];
    let mut count = 0u32;
    let labels = mesh
        .faces
        .iter()
        .map(|f| {
            let r = uf.find(f[0]) as usize;
            if label_of_root[r] == u32::MAX {
                label_of_root[r] = count;
                count += 1;
            }
            label_of_root[r]
        })
        .collect();
    Ok((labels, count as usize))
}

fn is_degenerate(mesh: &Mesh, f: &[u32; 3]) -> bool {
    if f[0] == f[1] || f[1] == f[2] || f[0] == f[2] {
        return true;
    }
    let [a, b, c] = f.map(|i| mesh.vertices[i as usize].map(f64::from));
    let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
    let v = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
    let n = [u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]];
    n[0] == 0.0 && n[1] == 0.0 && n[2] == 0.0
}

/// Removes degenerate faces (a repeated index or zero area), keeps the components chosen by
/// `keep`, and drops vertices no kept face uses (vertex order is preserved). Errors with
/// the empty-volume error ([`Error::empty_volume`]) if no face is left.
pub fn clean(mesh: &Mesh, keep: Keep) -> Result<Mesh> {
    mesh.validate()?;
    let mut work =
        Mesh { faces: mesh.faces.iter().filter(|f| !is_degenerate(mesh, f)).copied().collect(), ..Mesh::default() };
    work.vertices = mesh.vertices.clone();
    let (labels, count) = face_components(&work)?;
    let mut sizes = vec![0usize; count];
    for &l in &labels {
        sizes[l as usize] += 1;
    }
    let keep_label: Vec<bool> = match keep {
        Keep::All => vec![true; count],
        Keep::AtLeast(n) => sizes.iter().map(|&s| s >= n).collect(),
        Keep::Largest => {
            let best = sizes.iter().enumerate().max_by(|a, b| a.1.cmp(b.1).then(b.0.cmp(&a.0)));
            (0..count).map(|i| best.map(|b| b.0) == Some(i)).collect()
        }
    };
    let faces: Vec<[u32; 3]> =
        work.faces.iter().zip(&labels).filter(|(_, &l)| keep_label[l as usize]).map(|(f, _)| *f).collect();
    if faces.is_empty() {
        return Err(Error::empty_volume(format!(
            "clean-up kept no face ({} faces in {count} component(s) before, {:?}); \
             lower the minimum component size",
            mesh.faces.len(),
            keep
        )));
    }
    let mut new_index = vec![u32::MAX; mesh.vertices.len()];
    for f in &faces {
        for &i in f {
            new_index[i as usize] = 0;
        }
    }
    let mut out = Mesh::default();
    for (old, slot) in new_index.iter_mut().enumerate() {
        if *slot == u32::MAX {
            continue;
        }
        *slot = out.vertices.len() as u32;
        out.vertices.push(mesh.vertices[old]);
        if !mesh.normals.is_empty() {
            out.normals.push(mesh.normals[old]);
        }
        if !mesh.colors.is_empty() {
            out.colors.push(mesh.colors[old]);
        }
    }
    out.faces = faces.iter().map(|f| f.map(|i| new_index[i as usize])).collect();
    Ok(out)
}

/// Vertex/face/edge/component counts and watertightness of `mesh`. Errors if a face indexes
/// past the vertices.
pub fn mesh_stats(mesh: &Mesh) -> Result<MeshStats> {
    let (_, components) = face_components(mesh)?;
    // Half-edges as (high, forward) bucketed by their low vertex with a counting sort (forward
    // when the face walks low → high): linear in the faces, where sorting them all took longer
    // than the rest of the clean-up.
    let half_edges = || mesh.faces.iter().flat_map(|f| (0..3).map(move |k| (f[k], f[(k + 1) % 3])));
    let mut start = vec![0usize; mesh.vertices.len() + 1];
    for (a, b) in half_edges() {
        start[a.min(b) as usize + 1] += 1;
    }
    for v in 0..mesh.vertices.len() {
        start[v + 1] += start[v];
    }
    let mut next = start.clone();
    let mut half = vec![(0u32, false); 3 * mesh.faces.len()];
    for (a, b) in half_edges() {
        let slot = &mut next[a.min(b) as usize];
        half[*slot] = (a.max(b), a < b);
        *slot += 1;
    }
    let (mut edges, mut boundary, mut bad) = (0usize, 0usize, 0usize);
    for v in 0..mesh.vertices.len() {
        let bucket = &mut half[start[v]..start[v + 1]];
        bucket.sort_unstable();
        for run in bucket.chunk_by(|x, y| x.0 == y.0) {
            let fwd = run.iter().filter(|h| h.1).count();
            edges += 1;
            if run.len() == 1 {
                boundary += 1;
            } else if run.len() > 2 || fwd != 1 {
                bad += 1;
            }
        }
    }
    Ok(MeshStats {
        vertices: mesh.vertices.len(),
        faces: mesh.faces.len(),
        edges,
        components,
        watertight: !mesh.faces.is_empty() && boundary == 0 && bad == 0,
        boundary_edges: boundary,
        non_manifold_edges: bad,
    })
}
