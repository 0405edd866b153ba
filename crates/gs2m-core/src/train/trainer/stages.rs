//! The stages of one training step, in the method's order: pick the views, render them, record
//! the losses, back-propagate and gather, take the Adam steps, read the terms back, report.

use super::*;

impl Trainer {
    /// The iteration's view (a seeded shuffle), background and stages, and the views its
    /// multi-view terms compare with: a neighbour for L_mv in the geometry stage, a nearby view
    /// for L_ro in the material stage (GS-2M §5).
    pub(super) fn plan_step(&mut self) -> StepPlan {
        let it = self.iteration + 1;
        let view = self.next_view();
        let background = self.background();
        let cfg = &self.config;
        let geometry = cfg.geometry && it > cfg.geometry_from_iter;
        let plane = cfg.geometry && it > cfg.plane_from_iter;
        let materials = cfg.material_stage(it) && self.materials.is_some();
        // Neighbours are drawn from the seeded RNG only in their stage, so earlier draws do not
        // depend on whether a stage is on.
        let draw = |on: bool, list: &[usize], rng: &mut SplitMix64| match list {
            l if on && !l.is_empty() => Some(l[rng.below(l.len())]),
            _ => None,
        };
        let neighbour = draw(geometry, &self.neighbours[view], &mut self.rng);
        let nearby = draw(materials, &self.nearby[view], &mut self.rng);
        let features = if materials { self.params.material_features } else { 0 };
        StepPlan { it, view, background, geometry, plane, materials, neighbour, nearby, features }
    }

    /// Activates the parameters and renders the reference view, and the neighbour and nearby
    /// views when the plan has them.
    pub(super) fn render_views(&mut self, plan: &StepPlan) -> Result<StepRenders> {
        let ctx = self.ctx.clone();
        self.params.render.sh_degree = Some(self.config.sh_degree_at(plan.it));
        self.params.render.num_features = plan.features;
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        self.params.activate(&ctx, &mut enc)?;
        ctx.queue.submit([enc.finish()]);
        // The step reads no visibility counts (the trim renders its own), so the atomics are skipped.
        let opts = RenderOptions { background: Some(plan.background), observe: false, ..Default::default() };
        // Colour is evaluated only where a loss reads it: in the reference view before the material
        // stage (L_pbr replaces L_rgb). Elsewhere the DC-only colour skips the SH work.
        let dc_colour =
            |num_features| GaussianBuffers { num_features, sh_degree: Some(0), ..self.params.render.clone() };
        let scene = if plan.materials { dc_colour(plan.features) } else { self.params.render.clone() };
        let reference = render::render(&ctx, &scene, &self.data.views[plan.view].camera, &opts)?;
        // L_mv reads only the neighbour's depth and normals, L_ro only the nearby view's depth: no
        // material channels to blend (nor to back-propagate).
        let geometry_only = dc_colour(0);
        let render_view = |n: Option<usize>| -> Result<Option<(usize, render::RenderState)>> {
            n.map(|n| Ok((n, render::render(&ctx, &geometry_only, &self.data.views[n].camera, &opts)?))).transpose()
        };
        let neighbour = render_view(plan.neighbour)?;
        let nearby = render_view(plan.nearby)?;
        Ok(StepRenders { scene, geometry_only, reference, neighbour, nearby })
    }

    /// Records every loss of the stage into the upstream G-buffer gradients (and their terms):
    /// L_rgb = L1 + D-SSIM, or in the material stage L_pbr, L_ro, L_tv and L_sm; the alpha BCE with
    /// masks; L_dn and L_mv in the geometry stage.
    pub(super) fn record_losses(&mut self, plan: &StepPlan, renders: &StepRenders, s: &Scratch) -> Result<()> {
        let ctx = self.ctx.clone();
        let cfg = &self.config;
        let view = &self.views[plan.view];
        let camera = &self.data.views[plan.view].camera;
        let (w, h) = (camera.width, camera.height);
        let gray = view.gray();
        let stride = gbuffer_stride(plan.features);
        let grad_view = |b| ImageView { buffer: b, stride: stride - 1, offset: 0 };
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        enc.clear_buffer(&s.v_gbuffer, 0, None);
        composite_target(&ctx, &mut enc, &view.image, &view.mask, &s.target, w * h, plan.background)?;
        let pred = ImageView { buffer: &renders.reference.gbuffer, stride, offset: 0 };
        let target = ImageView { buffer: &s.target, stride: 3, offset: 0 };
        match self.materials.as_mut().filter(|_| plan.materials) {
            Some(m) => {
                let input = MaterialInputs {
                    state: &renders.reference,
                    camera,
                    target: &s.target,
                    gray,
                    nearby: renders
                        .nearby
                        .as_ref()
                        .map(|(n, st)| (st, self.views[*n].gray(), &self.data.views[*n].camera)),
                    background: plan.background,
                    v_gbuffer: &s.v_gbuffer,
                };
                m.record_losses(&ctx, &mut enc, &input, cfg)?;
            }
            None => l1_dssim(
                &ctx,
                &mut enc,
                pred,
                target,
                grad_view(&s.v_gbuffer),
                None,
                w,
                h,
                cfg.lambda_dssim,
                1.0,
                &s.terms,
            )?,
        }
        if self.data.has_masks() {
            let offset = GEOM_CHANNELS as u32 + plan.features;
            let alpha = ImageView { buffer: &renders.reference.gbuffer, stride, offset };
            let v_alpha = ImageView { buffer: &s.v_gbuffer, stride: stride - 1, offset };
            let m = ImageView { buffer: &view.mask, stride: 1, offset: 0 };
            bce(&ctx, &mut enc, alpha, m, v_alpha, w, h, cfg.lambda_alpha, &s.bce_terms)?;
        }
        if plan.geometry {
            let v = grad_view(&s.v_gbuffer);
            depth_normal_loss(&ctx, &mut enc, pred, target, v, camera, plan.features, cfg.lambda_dn, &s.dn_terms)?;
        }
        if let Some((n, nb)) = &renders.neighbour {
            enc.clear_buffer(&s.v_neighbour, 0, None);
            let weights = MultiViewWeights {
                geo: cfg.lambda_mv * cfg.mv_geo_weight,
                ncc: cfg.lambda_mv * cfg.mv_ncc_weight,
                roughness_weighted: plan.materials,
                ..Default::default()
            };
            let nb_stride = gbuffer_stride(nb.num_features);
            let nb_view = ImageView { buffer: &nb.gbuffer, stride: nb_stride, offset: 0 };
            let nb_grad = ImageView { buffer: &s.v_neighbour, stride: nb_stride - 1, offset: 0 };
            let nb_cam = &self.data.views[*n].camera;
            let reference =
                MvSide { gbuffer: pred, gray, camera, features: plan.features, grad: grad_view(&s.v_gbuffer) };
            let neighbour = MvSide {
                gbuffer: nb_view,
                gray: self.views[*n].gray(),
                camera: nb_cam,
                features: nb.num_features,
                grad: nb_grad,
            };
            multiview_loss(&ctx, &mut enc, &reference, &neighbour, &weights, &s.mv_terms)?;
        }
        ctx.queue.submit([enc.finish()]);
        Ok(())
    }

    /// The renderer's backward for the reference and the neighbour view, gathered per Gaussian
    /// (the neighbour's screen-space gradients do not feed densification, as in GS-2M), and
    /// L_plane's gradient on the scales. Returns the encoder the optimiser continues.
    pub(super) fn backward_and_gather(
        &mut self,
        plan: &StepPlan,
        renders: &StepRenders,
        s: &Scratch,
    ) -> Result<wgpu::CommandEncoder> {
        let ctx = self.ctx.clone();
        let cfg = &self.config;
        let grads = render::render_backward(&ctx, &renders.scene, &renders.reference, &s.v_gbuffer)?;
        let nb_grads = match &renders.neighbour {
            Some((_, nb)) => Some((render::render_backward(&ctx, &renders.geometry_only, nb, &s.v_neighbour)?, nb)),
            None => None,
        };
        let camera = &self.data.views[plan.view].camera;
        let size = [camera.width, camera.height];
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        self.params.clear_grads(&mut enc);
        let take = Gather { colour: !plan.materials, stats: plan.it <= cfg.densify_until };
        self.params.gather_grads(&ctx, &mut enc, &grads, &renders.reference.splats, size, take)?;
        if let Some((g, nb)) = &nb_grads {
            self.params.gather_grads(&ctx, &mut enc, g, &nb.splats, size, Gather { colour: false, stats: false })?;
        }
        if plan.plane {
            let p = &self.params;
            plane_loss(
                &ctx,
                &mut enc,
                &p.params[2],
                &renders.reference.splats,
                p.count,
                cfg.lambda_plane,
                &p.grads[2],
                &s.plane_terms,
            )?;
        }
        Ok(enc)
    }

    /// One Adam step on each parameter group the stage trains, and on the environment cubemap in
    /// the material stage.
    pub(super) fn optimise(&mut self, plan: &StepPlan, enc: &mut wgpu::CommandEncoder) -> Result<()> {
        let ctx = &self.ctx;
        let cfg = &self.config;
        let lrs = cfg.learning_rates(plan.it, self.extent);
        let trains = |g: usize| group_trains(g, plan.materials, cfg.learn_metallic);
        for (g, (_, width)) in GROUPS.iter().enumerate().filter(|(g, _)| trains(*g)) {
            let p = AdamParams { lr: lrs[g], beta1: BETA1, beta2: BETA2, eps: cfg.adam_eps, step: plan.it };
            let n = self.params.count * *width as u32;
            let q = &self.params;
            adam_step(ctx, enc, &q.params[g], &q.grads[g], &q.m[g], &q.v[g], n, &p)?;
        }
        if let Some(m) = self.materials.as_ref().filter(|_| plan.materials) {
            m.record_env_step(ctx, enc, cfg, plan.it - cfg.material_from_iter)?;
        }
        Ok(())
    }

    /// Submits `enc` with a copy of the terms of the losses that ran, side by side, and reads them
    /// back at once (the step's one read-back).
    pub(super) fn read_terms(
        &self,
        plan: &StepPlan,
        renders: &StepRenders,
        s: &Scratch,
        mut enc: wgpu::CommandEncoder,
    ) -> Result<StepTerms> {
        let ctx = &self.ctx;
        let masked = self.data.has_masks();
        let materials = self.materials.as_ref().filter(|_| plan.materials);
        let mut copy = |src: &wgpu::Buffer, at: u64, floats: u64, on: bool| {
            if on {
                enc.copy_buffer_to_buffer(src, 0, &s.readback, 4 * at, Some(4 * floats));
            }
        };
        copy(&s.terms, Readback::RGB, 2, materials.is_none());
        copy(&s.bce_terms, Readback::BCE, 1, masked);
        copy(&s.plane_terms, Readback::PLANE, 1, plan.plane);
        copy(&s.dn_terms, Readback::DN, 1, plan.geometry);
        copy(&s.mv_terms, Readback::MV, 3, renders.neighbour.is_some());
        if let Some(m) = materials {
            m.copy_terms(&mut enc, &s.readback, Readback::MATERIAL);
        }
        ctx.queue.submit([enc.finish()]);
        let t: Vec<f32> = ctx.read(&s.readback, Readback::LEN)?;
        let at = |k: u64, on: bool| if on { t[k as usize] } else { 0.0 };
        let material = match materials {
            Some(_) => MaterialTerms::from_floats(&t[Readback::MATERIAL as usize..], renders.nearby.is_some()),
            None => MaterialTerms { l1: t[0], ssim: t[1], ..Default::default() },
        };
        let m = &t[Readback::MV as usize..];
        let multiview = match renders.neighbour {
            Some(_) => {
                self.config.lambda_mv * (self.config.mv_geo_weight * (m[0] + m[1]) + self.config.mv_ncc_weight * m[2])
            }
            None => 0.0,
        };
        Ok(StepTerms {
            material,
            alpha_bce: at(Readback::BCE, masked),
            plane: at(Readback::PLANE, plan.plane),
            depth_normal: at(Readback::DN, plan.geometry),
            multiview,
        })
    }

    /// The step's report: its terms and the weighted total (GS-2M's loss), refused when not finite.
    pub(super) fn report(&self, it: u32, t: &StepTerms) -> Result<StepReport> {
        let cfg = &self.config;
        let mt = &t.material;
        let (l1, ssim) = (mt.l1, mt.ssim);
        let smoothness = cfg.lambda_normal_tv * mt.normal_tv
            + cfg.lambda_smooth * mt.rough_tv
            + cfg.lambda_albedo_tv * mt.albedo_tv
            + cfg.lambda_metallic_tv * mt.metallic_tv;
        let loss = (1.0 - cfg.lambda_dssim) * l1
            + cfg.lambda_dssim * (1.0 - ssim)
            + cfg.lambda_alpha * t.alpha_bce
            + cfg.lambda_plane * t.plane
            + cfg.lambda_dn * t.depth_normal
            + t.multiview
            + cfg.lambda_ro * mt.ro
            + smoothness;
        if !loss.is_finite() {
            return Err(Error::bad_input(
                "training",
                format!("the loss became {loss} at iteration {it}; lower the learning rates or resume from the last checkpoint"),
            ));
        }
        Ok(StepReport {
            iteration: it,
            loss,
            l1,
            ssim,
            alpha_bce: t.alpha_bce,
            plane: t.plane,
            depth_normal: t.depth_normal,
            multiview: t.multiview,
            roughness: mt.ro,
            smoothness,
            num_gaussians: self.num_gaussians(),
        })
    }
}
