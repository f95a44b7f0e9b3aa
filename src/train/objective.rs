//! The GDVAE objective on one batch (paper §4): `𝔏 = η L_V + L_HF +
//! L_COV + w_J L_J + ζ L_S`, plus two terms of ours when asked: `w_P L_P`,
//! the pose distillation of `vae.pose_teacher`, and the view consistency of
//! z_I (`vae.view_consistency`, #13). Owns the names of its terms as the
//! training log writes them ([`LOSS_COLUMNS`]); the loop is `train::vae`'s.

use burn::tensor::{Distribution, Tensor};

use crate::train::config::{Ablation, TrainConfig};
use crate::train::losses::{
    covariance_penalty, hfvae_terms, jacobian_penalty, quaternion_loss, spectral_loss,
    vae_reconstruction, view_consistency, view_contrast,
};
use crate::train::nets::Gdvae;

/// Loss-term columns of the VAE log (training-batch means; `pose_distill`
/// is NaN without a pose teacher, `view_consistency` and `view_contrast`
/// without their weights).
pub const LOSS_COLUMNS: [&str; 15] = [
    "loss",
    "l_v",
    "l_q",
    "tc_intra",
    "kl_dim",
    "mutual_info",
    "tc_inter",
    "covariance",
    "jacobian",
    "jac_e_wrt_i",
    "jac_i_wrt_e",
    "spectral",
    "pose_distill",
    "view_consistency",
    "view_contrast",
];

/// Where the optional terms' columns start in [`LOSS_COLUMNS`]: they are
/// its last three, in [`Terms::optional`] order.
pub(crate) const OPTIONAL_FROM: usize = LOSS_COLUMNS.len() - 3;

/// One batch's terms.
pub(crate) struct Terms {
    pub(crate) total: Tensor<1>,
    /// `LOSS_COLUMNS[1..]` up to `spectral`.
    pub(crate) parts: Vec<Tensor<1>>,
    /// L_P, with a teacher's targets.
    pub(crate) pose: Option<Tensor<1>>,
    /// View consistency of μ_I, with its weight (rows paired).
    pub(crate) views: Option<Tensor<1>>,
    /// View contrast of μ_I, with its weight (rows paired).
    pub(crate) contrast: Option<Tensor<1>>,
}

impl Terms {
    /// The optional terms, in the order of `LOSS_COLUMNS[OPTIONAL_FROM..]`.
    pub(crate) fn optional(&self) -> [&Option<Tensor<1>>; 3] {
        [&self.pose, &self.views, &self.contrast]
    }
}

/// The GDVAE objective on one batch (`pose`: a teacher's `[B, z_e]`
/// targets; with a view term (`vae.paired_views()`), rows `2k`, `2k + 1` are two copies
/// of one body).
#[allow(clippy::too_many_arguments)] // the batch's tensors and the run's settings
pub(crate) fn objective(
    vae: &Gdvae,
    r: Tensor<2>,
    x: Tensor<2>,
    lambda: Tensor<2>,
    pose: Option<Tensor<2>>,
    cfg: &TrainConfig,
    ablation: Ablation,
    dataset_size: usize,
) -> Terms {
    let a = &cfg.arch;
    let v = &cfg.vae;
    let post = vae.encoder.forward(r.clone(), x.clone());
    let (mu, logvar) = (post.mu(), post.logvar());
    let eps = mu.random_like(Distribution::Normal(0.0, 1.0));
    let z = mu.clone() + (logvar.clone().mul_scalar(0.5)).exp() * eps;
    let zx = a.z_e + a.z_i;
    let z_r = z.clone().narrow(1, 0, a.z_r);
    let z_x = z.clone().narrow(1, a.z_r, zx);
    let z_i = z.clone().narrow(1, a.z_r + a.z_e, a.z_i);
    let (r_hat, x_hat) = vae.decode(z_r, z_x);
    let l_q = quaternion_loss(r.clone(), r_hat.clone()).mean();
    let l_v = vae_reconstruction(x, x_hat, r, r_hat, v.w_q).mean();
    let groups = [a.z_r, a.z_e, a.z_i];
    let hf = hfvae_terms(z, mu.clone(), logvar, &groups, dataset_size);
    let cov = covariance_penalty(mu.clone(), &groups);
    let mu_x = post.mu_x.clone();
    let f = |m: Tensor<2>| vae.encoder.shape_mu(vae.shape_decoder.forward(m));
    let (jac, blocks) =
        jacobian_penalty(f, mu_x, &[a.z_e, a.z_i], v.jacobian_step, v.jacobian_probes);
    let spec = spectral_loss(
        lambda,
        vae.spectrum.forward(z_i).mul_scalar(v.spectrum_scale),
    )
    .mean();
    let gamma = if ablation.no_covariance {
        0.0
    } else {
        v.gamma_i
    };
    let w_j = if ablation.no_jacobian { 0.0 } else { v.w_j };
    let mut total = l_v.clone().mul_scalar(v.eta)
        + hf.weighted(v.beta)
        + cov.clone().mul_scalar(gamma)
        + jac.clone().mul_scalar(w_j)
        + spec.clone().mul_scalar(v.zeta);
    // L_P: the posterior mean of z_E against the teacher's z_E.
    let pose_term = pose.map(|t| {
        let d = mu.clone().narrow(1, a.z_r, a.z_e) - t;
        (d.clone() * d).mean()
    });
    if let Some(p) = &pose_term {
        total = total + p.clone().mul_scalar(v.pose_distill);
    }
    let views = (v.view_consistency > 0.0)
        .then(|| view_consistency(mu.clone().narrow(1, a.z_r + a.z_e, a.z_i), 1e-8));
    if let Some(c) = &views {
        total = total + c.clone().mul_scalar(v.view_consistency);
    }
    let contrast = (v.view_contrast > 0.0).then(|| {
        let mu_i = mu.clone().narrow(1, a.z_r + a.z_e, a.z_i);
        view_contrast(mu_i, v.view_temperature, 1e-8)
    });
    if let Some(c) = &contrast {
        total = total + c.clone().mul_scalar(v.view_contrast);
    }
    let parts = vec![
        l_v,
        l_q,
        hf.tc_intra,
        hf.kl_dim,
        hf.mutual_info,
        hf.tc_inter,
        cov,
        jac,
        blocks[1].clone(),
        blocks[2].clone(),
        spec,
    ];
    Terms {
        total,
        parts,
        pose: pose_term,
        views,
        contrast,
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::train::ae::floats;
    use burn::tensor::Device;

    /// The tests that re-seed the (process-wide) device to replay the same
    /// posterior noise take this, so they do not re-seed each other's.
    static DEVICE_SEED: std::sync::Mutex<()> = std::sync::Mutex::new(());

    fn booth_config() -> TrainConfig {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        TrainConfig::load(&root.join("configs/small-views-booth.toml")).unwrap()
    }

    /// A fresh GDVAE of `cfg` on a device seeded with `seed`, and a batch
    /// of 8 random inputs for it: quaternions, X and spectra.
    fn random_batch(cfg: &TrainConfig, seed: u64) -> (Device, Gdvae, [Tensor<2>; 3]) {
        let a = &cfg.arch;
        let device = Device::flex().autodiff();
        device.seed(seed);
        let vae = Gdvae::new(a, &cfg.vae.spectral_widths, cfg.vae.spectrum_len, &device);
        let b = 8;
        let r = Tensor::<2>::random([b, 4], Distribution::Uniform(-1.0, 1.0), &device);
        let x = Tensor::<2>::random([b, a.latent], Distribution::Normal(0.0, 1.0), &device);
        let l = Tensor::<2>::random(
            [b, cfg.vae.spectrum_len],
            Distribution::Uniform(1.0, 50.0),
            &device,
        );
        (device, vae, [r, x, l])
    }

    /// The posterior means of `len` code dimensions from `from` (detached).
    fn mu_of(vae: &Gdvae, r: &Tensor<2>, x: &Tensor<2>, from: usize, len: usize) -> Tensor<2> {
        vae.encoder
            .forward(r.clone(), x.clone())
            .mu()
            .narrow(1, from, len)
            .detach()
    }

    /// L_P against its definition: 0 when the targets are the posterior
    /// means of z_E, δ² when every target is off by δ, and it enters the
    /// total with its weight (the same posterior noise: the device is
    /// re-seeded; the Jacobian probes' draws differ, a few 1e-5 of w_J);
    /// without targets the term is absent.
    #[test]
    fn pose_distillation_is_the_mean_squared_gap_to_the_teacher() {
        let _seeded = DEVICE_SEED.lock().unwrap_or_else(|e| e.into_inner());
        let mut cfg = booth_config();
        cfg.vae.pose_distill = 1000.0;
        let a = cfg.arch.clone();
        let (device, vae, [r, x, l]) = random_batch(&cfg, 3);
        let mu_e = mu_of(&vae, &r, &x, a.z_r, a.z_e);
        let run = |pose: Option<Tensor<2>>| {
            device.seed(11);
            let t = objective(
                &vae,
                r.clone(),
                x.clone(),
                l.clone(),
                pose,
                &cfg,
                Ablation::default(),
                1000,
            );
            let total = floats(t.total).unwrap()[0] as f64;
            let mut parts: Vec<f64> = t
                .parts
                .into_iter()
                .map(|p| floats(p).unwrap()[0] as f64)
                .collect();
            assert!(t.views.is_none(), "no view term at weight 0");
            assert!(t.contrast.is_none(), "no contrast term at weight 0");
            parts.extend(t.pose.map(|p| floats(p).unwrap()[0] as f64));
            (total, parts)
        };
        let (t_none, p_none) = run(None);
        assert_eq!(
            LOSS_COLUMNS[OPTIONAL_FROM..],
            ["pose_distill", "view_consistency", "view_contrast"]
        );
        // Index among the parts (which skip the "loss" column).
        let pose = OPTIONAL_FROM - 1;
        assert_eq!(p_none.len(), pose, "no pose term without targets");
        let (t_zero, p_zero) = run(Some(mu_e.clone()));
        let (t_off, p_off) = run(Some(mu_e.add_scalar(0.5)));
        assert!(p_zero[pose].abs() < 1e-10, "{}", p_zero[pose]);
        assert!((p_off[pose] - 0.25).abs() < 1e-5, "{}", p_off[pose]);
        // The Jacobian probes (parts 7–9) draw their own directions.
        for k in (0..pose).filter(|k| !(7..10).contains(k)) {
            assert_eq!(p_none[k], p_zero[k], "term {k} unchanged");
        }
        let rel = |a: f64, b: f64| (a - b).abs() / b.abs().max(1.0);
        assert!(rel(t_zero, t_none) < 1e-5, "{t_zero} vs {t_none}");
        assert!(rel(t_off - t_zero, 250.0) < 1e-3, "{t_off} - {t_zero}");
    }

    /// Runs the objective with one optional term at weight 0 and at `w`
    /// (`set` writes the weight into the config, `pick` takes the term from
    /// the result) and checks the term is absent at 0, equals `want` at
    /// `w`, and enters the total as `w · want`.
    fn enters_with_its_weight(
        mut cfg: TrainConfig,
        set: impl Fn(&mut TrainConfig, f64),
        pick: impl Fn(&Terms) -> Option<Tensor<1>>,
        want: impl Fn(Tensor<2>) -> Tensor<1>,
        w: f64,
    ) {
        let _seeded = DEVICE_SEED.lock().unwrap_or_else(|e| e.into_inner());
        let a = cfg.arch.clone();
        let (device, vae, [r, x, l]) = random_batch(&cfg, 4);
        let mu_i = mu_of(&vae, &r, &x, a.z_r + a.z_e, a.z_i);
        let want = floats(want(mu_i)).unwrap()[0] as f64;
        let mut run = |weight: f64| {
            set(&mut cfg, weight);
            device.seed(11);
            let t = objective(
                &vae,
                r.clone(),
                x.clone(),
                l.clone(),
                None,
                &cfg,
                Ablation::default(),
                1000,
            );
            let term = pick(&t).map(|v| floats(v).unwrap()[0] as f64);
            (floats(t.total).unwrap()[0] as f64, term)
        };
        let (t0, v0) = run(0.0);
        let (t1, v1) = run(w);
        assert!(v0.is_none());
        let v1 = v1.unwrap();
        assert!((v1 - want).abs() < 1e-5 && v1 > 0.0, "{v1} vs {want}");
        assert!(
            ((t1 - t0) - w * want).abs() < 1e-3 * (w * want).max(1.0),
            "{t1} - {t0}"
        );
    }

    /// The view term enters the total with its weight and is
    /// `view_consistency` of the batch's μ_I (rows paired as given).
    #[test]
    fn view_consistency_enters_with_its_weight() {
        enters_with_its_weight(
            booth_config(),
            |c, w| c.vae.view_consistency = w,
            |t| t.views.clone(),
            |mu_i| view_consistency(mu_i, 1e-8),
            1000.0,
        );
    }

    /// The contrast term enters the total with its weight and is
    /// `view_contrast` of the batch's μ_I at the configured temperature
    /// (and the consistency term stays off).
    #[test]
    fn view_contrast_enters_with_its_weight() {
        let mut cfg = booth_config();
        cfg.vae.view_temperature = 0.2;
        enters_with_its_weight(
            cfg,
            |c, w| c.vae.view_contrast = w,
            |t| {
                assert!(t.views.is_none());
                t.contrast.clone()
            },
            |mu_i| view_contrast(mu_i, 0.2, 1e-8),
            50.0,
        );
    }
}
