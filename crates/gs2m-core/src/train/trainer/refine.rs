//! Refinement between steps: densification, the opacity reset and raise, the multi-view trim.

use super::*;

impl Trainer {
    /// Reads everything back, applies densification / opacity reset / trim as scheduled, re-uploads.
    pub(super) fn refine(&mut self, it: u32) -> Result<()> {
        let ctx = self.ctx.clone();
        let mut host = self.params.read_groups(&ctx, &self.params.params)?;
        let mut m = self.params.read_groups(&ctx, &self.params.m)?;
        let mut v = self.params.read_groups(&ctx, &self.params.v)?;
        let mut stats: Vec<f32> = ctx.read(&self.params.stats, 4 * host.len())?;
        let cfg = self.config.clone();
        if cfg.densifies_at(it) {
            let d = densify::decide(&host, &stats, &cfg, it, self.extent);
            densify::apply(&mut host, &mut m, &mut v, &d, &mut self.rng);
            stats = vec![0.0; 4 * host.len()];
        }
        if cfg.trims_at(it) {
            let seen = self.views_observing(&host)?;
            let keep: Vec<bool> = seen.iter().map(|&s| s >= cfg.trim_min_views).collect();
            for h in [&mut host, &mut m, &mut v] {
                h.retain(&keep);
            }
            stats =
                stats.chunks_exact(4).zip(&keep).filter(|(_, k)| **k).flat_map(|(s, _)| s.iter().copied()).collect();
        }
        if cfg.resets_opacity_at(it) {
            densify::reset_opacity(&mut host, &mut m, &mut v, cfg.opacity_reset_value);
        }
        if cfg.raises_opacity_at(it) {
            densify::raise_opacity(&mut host, &mut m, &mut v, cfg.opacity_raise_value, cfg.opacity_raise_max_roughness);
            if cfg.propagate_scale != 1.0 && self.materials.is_some() {
                densify::propagate_scales(&mut host, &mut m, &mut v, cfg.propagate_scale, cfg.propagate_max_roughness);
            }
        }
        if host.is_empty() {
            return Err(Error::bad_input(
                "training",
                format!(
                    "every Gaussian was pruned at iteration {it}; check the poses and images, or lower prune_opacity"
                ),
            ));
        }
        let sh = self.params.render.sh_degree;
        let features = self.params.material_features;
        self.params = ParamBuffers::upload(&ctx, &host, Some((&m, &v)), Some(&stats), features)?;
        self.params.render.sh_degree = sh;
        Ok(())
    }

    /// For each Gaussian of `host`, the number of training views in which it is blended (T > 0.5).
    pub(super) fn views_observing(&self, host: &HostParams) -> Result<Vec<u32>> {
        let ctx = &self.ctx;
        let p = ParamBuffers::upload(ctx, host, None, None, self.params.material_features)?;
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        p.activate(ctx, &mut enc)?;
        ctx.queue.submit([enc.finish()]);
        let mut seen = vec![0u32; host.len()];
        let mut render_buffers = p.render;
        render_buffers.sh_degree = Some(0);
        for view in &self.data.views {
            let state = render::render(ctx, &render_buffers, &view.camera, &RenderOptions::default())?;
            let observe: Vec<u32> = ctx.read(&state.observe, host.len())?;
            for (s, o) in seen.iter_mut().zip(observe) {
                *s += u32::from(o > 0);
            }
        }
        Ok(seen)
    }
}
