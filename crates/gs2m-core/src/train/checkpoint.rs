//! Checkpoints: parameters, Adam moments, densification statistics, iteration and RNG state, in
//! one little-endian binary file written atomically (temporary file, then rename).

use std::io::{Read, Write};
use std::path::Path;

use super::params::{HostParams, GROUPS};
use crate::error::{Error, Result};

const MAGIC: &[u8; 8] = b"GS2MCKPT";
const VERSION: u32 = 3; // 3: the metallic group

/// The environment of a material run: face resolution, texels and Adam moments (`[6, R, R, 3]` each).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct EnvState {
    /// Face resolution R.
    pub resolution: u32,
    /// Texels.
    pub texels: Vec<f32>,
    /// Adam first moments.
    pub m: Vec<f32>,
    /// Adam second moments.
    pub v: Vec<f32>,
}

/// Everything a run needs to continue bit-identically.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Checkpoint {
    /// Iterations completed.
    pub iteration: u32,
    /// RNG state.
    pub rng_state: u64,
    /// Views not yet drawn in the current shuffle, next first.
    pub queue: Vec<u32>,
    /// Raw parameters.
    pub params: HostParams,
    /// Adam first moments.
    pub m: HostParams,
    /// Adam second moments.
    pub v: HostParams,
    /// Densification statistics `[N, 4]`.
    pub stats: Vec<f32>,
    /// The environment (runs with materials).
    pub env: Option<EnvState>,
}

fn put_f32s(out: &mut Vec<u8>, v: &[f32]) {
    out.extend_from_slice(&(v.len() as u64).to_le_bytes());
    out.extend(v.iter().flat_map(|x| x.to_le_bytes()));
}

struct Reader<'a> {
    data: &'a [u8],
    path: &'a Path,
}

impl Reader<'_> {
    fn take(&mut self, n: usize) -> Result<&[u8]> {
        if self.data.len() < n {
            return Err(Error::bad_input(
                self.path.display().to_string(),
                "the checkpoint is truncated or corrupt; resume from an earlier one",
            ));
        }
        let (a, b) = self.data.split_at(n);
        self.data = b;
        Ok(a)
    }
    fn u32(&mut self) -> Result<u32> {
        Ok(u32::from_le_bytes(self.take(4)?.try_into().unwrap_or_default()))
    }
    fn u64(&mut self) -> Result<u64> {
        Ok(u64::from_le_bytes(self.take(8)?.try_into().unwrap_or_default()))
    }
    fn f32s(&mut self) -> Result<Vec<f32>> {
        let n = self.u64()? as usize;
        let bytes = self.take(n.saturating_mul(4))?;
        Ok(bytes.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect())
    }
}

/// Writes `path` atomically: a temporary file in the same folder, synced, then renamed over it.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let io = |source| Error::Io { path: path.to_path_buf(), source };
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let tmp = dir.join(format!(".{name}.tmp{}", std::process::id()));
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result.map_err(io)
}

impl Checkpoint {
    /// Serialises and writes the checkpoint atomically.
    pub fn save(&self, path: &Path) -> Result<()> {
        let mut out = Vec::new();
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&VERSION.to_le_bytes());
        out.extend_from_slice(&self.iteration.to_le_bytes());
        out.extend_from_slice(&self.rng_state.to_le_bytes());
        out.extend_from_slice(&(self.queue.len() as u32).to_le_bytes());
        out.extend(self.queue.iter().flat_map(|q| q.to_le_bytes()));
        for h in [&self.params, &self.m, &self.v] {
            for g in &h.groups {
                put_f32s(&mut out, g);
            }
        }
        put_f32s(&mut out, &self.stats);
        let env = self.env.clone().unwrap_or_default();
        out.extend_from_slice(&env.resolution.to_le_bytes());
        for a in [&env.texels, &env.m, &env.v] {
            put_f32s(&mut out, a);
        }
        write_atomic(path, &out)
    }

    /// Reads a checkpoint written by [`Checkpoint::save`].
    pub fn load(path: &Path) -> Result<Self> {
        let mut bytes = Vec::new();
        std::fs::File::open(path)
            .and_then(|mut f| f.read_to_end(&mut bytes))
            .map_err(|source| Error::Io { path: path.to_path_buf(), source })?;
        let mut r = Reader { data: &bytes, path };
        if r.take(8)? != MAGIC || r.u32()? != VERSION {
            return Err(Error::bad_input(
                path.display().to_string(),
                "not a gs2m checkpoint (or one from an incompatible version)",
            ));
        }
        let iteration = r.u32()?;
        let rng_state = r.u64()?;
        let nq = r.u32()? as usize;
        let queue = (0..nq).map(|_| r.u32()).collect::<Result<Vec<_>>>()?;
        let mut hosts = [HostParams::default(), HostParams::default(), HostParams::default()];
        for h in hosts.iter_mut() {
            for g in h.groups.iter_mut() {
                *g = r.f32s()?;
            }
        }
        let stats = r.f32s()?;
        let resolution = r.u32()?;
        let env = EnvState { resolution, texels: r.f32s()?, m: r.f32s()?, v: r.f32s()? };
        let texels = 18 * (resolution as usize).pow(2);
        let env_ok = [&env.texels, &env.m, &env.v].iter().all(|a| a.len() == texels);
        let [params, m, v] = hosts;
        let n = params.len();
        let consistent =
            [&params, &m, &v].iter().all(|h| GROUPS.iter().enumerate().all(|(g, (_, w))| h.groups[g].len() == n * w))
                && stats.len() == 4 * n
                && env_ok;
        if !consistent {
            return Err(Error::bad_input(
                path.display().to_string(),
                "the checkpoint's arrays disagree in size; it is corrupt",
            ));
        }
        let env = (resolution > 0).then_some(env);
        Ok(Self { iteration, rng_state, queue, params, m, v, stats, env })
    }
}
