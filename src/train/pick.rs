//! Choosing one GDVAE among independently seeded runs of one config,
//! without labels (#13): the run whose exported epoch has the lowest
//! **held-out objective** — the terms of the training objective that are
//! measured on the validation codes, with the run's own weights:
//!
//! `J = L_V + β₁·TC_intra + β₂·KL_dim + β₃·I + β₄·TC_inter + ζ·L_λ`
//!
//! (`val_l_v`, the exact held-out HFVAE terms `val_tc_intra`, `val_kl_dim`,
//! `val_mutual_info`, `val_tc_inter`, and `val_spectral`; model card
//! `metrics.vae`). The spectral term is self-supervised: its target is the
//! body's Laplace–Beltrami spectrum, computed from the mesh, not a label.
//! Left out, because they are not logged on held-out codes: the quaternion
//! loss, the covariance and Jacobian penalties (regularisers of the
//! encoder's geometry). Identity, phenotype and pose labels are never read.
//!
//! Runs are only comparable when they optimise the same objective on the
//! same validation set: different weights, validation set sizes or
//! ablations are refused rather than ranked.

use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::error::{Error, Location, Result};
use crate::train::config::TrainConfig;

/// The held-out terms of one run's exported epoch.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct HeldOutTerms {
    /// `val_l_v`: reconstruction of the held-out AE codes.
    pub l_v: f64,
    /// `val_tc_intra`, `val_kl_dim`, `val_mutual_info`, `val_tc_inter`.
    pub hf: [f64; 4],
    /// `val_spectral`: the spectrum predicted from z_I.
    pub spectral: f64,
}

/// The weights of the held-out objective, from the run's config.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct ObjectiveWeights {
    /// β₁ … β₄.
    pub beta: [f64; 4],
    /// ζ.
    pub zeta: f64,
}

impl HeldOutTerms {
    /// `J` with these weights.
    pub fn objective(&self, w: &ObjectiveWeights) -> f64 {
        self.l_v
            + self.hf.iter().zip(w.beta).map(|(t, b)| t * b).sum::<f64>()
            + w.zeta * self.spectral
    }
}

/// One run as the ranking sees it.
#[derive(Debug, Clone, Serialize)]
pub struct Candidate {
    /// The run or model folder.
    pub dir: PathBuf,
    /// Its config's seed.
    pub seed: u64,
    /// The exported epoch.
    pub epoch: u64,
    /// Its held-out terms there.
    pub terms: HeldOutTerms,
    /// `J`.
    pub objective: f64,
}

/// What makes two runs comparable.
#[derive(Debug, Clone, PartialEq)]
struct Comparable {
    weights: ObjectiveWeights,
    validation_shapes: u64,
    /// What the validation set's views, subsets and noise were drawn with:
    /// `metrics.validation_seed` (`samples::VALIDATION_SEED` since session
    /// 24), else the run's own seed — what runs before then used, so
    /// differently seeded ones were scored on different sets.
    validation_seed: u64,
    ablation: serde_json::Value,
}

/// Reads one folder (a `train vae --out` folder or a model folder).
///
/// # Errors
/// [`Error::Parse`] naming the file when the card lacks a held-out term or
/// the config cannot be found or read.
fn read_candidate(dir: &Path) -> Result<(Candidate, Comparable)> {
    let card_path = dir.join("model.json");
    let text = std::fs::read_to_string(&card_path).map_err(|e| Error::io(&card_path, e))?;
    let card: serde_json::Value = serde_json::from_str(&text)
        .map_err(|e| Error::parse(&card_path, Location::Header, e.to_string()))?;
    let metrics = &card["metrics"];
    let vae = &metrics["vae"];
    let term = |name: &str| -> Result<f64> {
        vae[name]
            .as_f64()
            .filter(|v| v.is_finite())
            .ok_or_else(|| {
                Error::parse(
                    &card_path,
                    Location::Header,
                    format!("metrics.vae.{name} is missing or not finite: the run has no held-out terms (a GDVAE trained with validation_shapes > 0 since session 14)"),
                )
            })
    };
    let terms = HeldOutTerms {
        l_v: term("val_l_v")?,
        hf: [
            term("val_tc_intra")?,
            term("val_kl_dim")?,
            term("val_mutual_info")?,
            term("val_tc_inter")?,
        ],
        spectral: term("val_spectral")?,
    };
    let cfg = run_config(dir)?;
    let weights = ObjectiveWeights {
        beta: cfg.vae.beta,
        zeta: cfg.vae.zeta,
    };
    let epoch = metrics["selected_epoch"].as_u64().unwrap_or(0);
    let objective = terms.objective(&weights);
    Ok((
        Candidate {
            dir: dir.to_path_buf(),
            seed: cfg.seed,
            epoch,
            terms,
            objective,
        },
        Comparable {
            weights,
            validation_shapes: metrics["validation_shapes"].as_u64().unwrap_or(0),
            validation_seed: metrics["validation_seed"].as_u64().unwrap_or(cfg.seed),
            ablation: metrics["ablation"].clone(),
        },
    ))
}

/// The config a folder was trained with: `config.toml` (model folders in
/// `models/`) or the effective config its `vae.state.json` checkpoint
/// records (training output folders).
pub(crate) fn run_config(dir: &Path) -> Result<TrainConfig> {
    let toml_path = dir.join("config.toml");
    if toml_path.exists() {
        return TrainConfig::load(&toml_path);
    }
    let state = dir.join("vae.state.json");
    let text = std::fs::read_to_string(&state).map_err(|_| {
        Error::parse(
            dir,
            Location::Header,
            "neither config.toml nor vae.state.json: which config trained this run is unknown"
                .to_string(),
        )
    })?;
    let v: serde_json::Value = serde_json::from_str(&text)
        .map_err(|e| Error::parse(&state, Location::Header, e.to_string()))?;
    let cfg_text = v["config"].as_str().ok_or_else(|| {
        Error::parse(&state, Location::Header, "no \"config\" string".to_string())
    })?;
    toml::from_str(cfg_text).map_err(|e| Error::parse(&state, Location::Header, e.to_string()))
}

/// Ranks the runs by their held-out objective, lowest first.
///
/// # Errors
/// A folder that cannot be read (no `model.json` with every held-out
/// term, or no readable config); no folder at all; runs with different
/// objective weights, validation set sizes or ablations
/// ([`Error::InvalidParameter`]: their `J` are not comparable).
pub fn rank_runs(dirs: &[PathBuf]) -> Result<Vec<Candidate>> {
    if dirs.is_empty() {
        return Err(Error::invalid("runs", "no run folders given"));
    }
    let mut first: Option<(PathBuf, Comparable)> = None;
    let mut out = Vec::with_capacity(dirs.len());
    for d in dirs {
        let (c, cmp) = read_candidate(d)?;
        match &first {
            None => first = Some((d.clone(), cmp)),
            Some((d0, c0)) if *c0 != cmp => {
                return Err(Error::invalid(
                    "runs",
                    format!(
                        "{} and {} do not share one objective (weights {:?} vs {:?}, validation shapes {} vs {}, validation set seeded by {:#x} vs {:#x}, ablation {} vs {}): their held-out objectives are not comparable{}",
                        d0.display(),
                        d.display(),
                        c0.weights,
                        cmp.weights,
                        c0.validation_shapes,
                        cmp.validation_shapes,
                        c0.validation_seed,
                        cmp.validation_seed,
                        c0.ablation,
                        cmp.ablation,
                        if c0.validation_seed != cmp.validation_seed {
                            " (runs trained before session 24 drew their validation views with their own seed; retrain them to rank them)"
                        } else {
                            ""
                        }
                    ),
                ))
            }
            Some(_) => {}
        }
        out.push(c);
    }
    out.sort_by(|a, b| a.objective.total_cmp(&b.objective));
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    const CONFIG: &str = "configs/small-views-zeta.toml";

    /// A model folder with the shipped config (ζ 5000, β = [1, 1, 1, 50])
    /// and the given held-out terms.
    fn folder(root: &Path, name: &str, seed: u64, t: &HeldOutTerms, shapes: u64) -> PathBuf {
        let d = root.join(name);
        std::fs::create_dir_all(&d).unwrap();
        let cfg = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join(CONFIG))
            .unwrap()
            .replace("seed = 0", &format!("seed = {seed}"));
        std::fs::write(d.join("config.toml"), cfg).unwrap();
        let card = serde_json::json!({"metrics": {
            "selected_epoch": 40, "validation_shapes": shapes,
            "validation_seed": crate::train::samples::VALIDATION_SEED,
            "ablation": {"no_covariance": false, "no_jacobian": false},
            "vae": {"val_l_v": t.l_v, "val_tc_intra": t.hf[0], "val_kl_dim": t.hf[1],
                    "val_mutual_info": t.hf[2], "val_tc_inter": t.hf[3], "val_spectral": t.spectral,
                    "val_et_ze": 0.1}}});
        std::fs::write(d.join("model.json"), card.to_string()).unwrap();
        d
    }

    fn terms(l_v: f64, spectral: f64, tc_inter: f64) -> HeldOutTerms {
        HeldOutTerms {
            l_v,
            hf: [4.0, 10.0, 6.0, tc_inter],
            spectral,
        }
    }

    #[test]
    fn the_objective_is_the_weighted_sum_and_the_lowest_ranks_first() {
        let tmp = tempfile::tempdir().unwrap();
        // By hand with β = [1, 1, 1, 50], ζ = 5000:
        // a: 0.39 + 4 + 10 + 6 + 50·1.5 + 5000·0.25 = 1345.39
        // b: 0.46 + 20 + 50·1.8 + 5000·0.23 = 1260.46 (worse l_v, better J)
        // c: 0.20 + 20 + 50·1.0 + 5000·0.26 = 1370.20 (best l_v, worst J)
        let a = folder(tmp.path(), "a", 0, &terms(0.39, 0.25, 1.5), 500);
        let b = folder(tmp.path(), "b", 1, &terms(0.46, 0.23, 1.8), 500);
        let c = folder(tmp.path(), "c", 2, &terms(0.20, 0.26, 1.0), 500);
        let r = rank_runs(&[a, b.clone(), c]).unwrap();
        let got: Vec<(u64, f64)> = r.iter().map(|c| (c.seed, c.objective)).collect();
        let want = [(1, 1260.46), (0, 1345.39), (2, 1370.20)];
        for ((s, j), (ws, wj)) in got.iter().zip(want) {
            assert_eq!(*s, ws);
            assert!((j - wj).abs() < 1e-9, "J {j} vs {wj}");
        }
        assert_eq!(r[0].dir, b);
        assert_eq!(r[0].epoch, 40);
    }

    /// Runs from before session 24 (no `validation_seed` in the card) drew
    /// their validation views with their own seed: two of them with
    /// different seeds, or one beside a newer run, are refused; a newer
    /// pair is ranked.
    #[test]
    fn runs_scored_on_different_validation_sets_are_refused() {
        let tmp = tempfile::tempdir().unwrap();
        let old = |name: &str, seed: u64| {
            let d = folder(tmp.path(), name, seed, &terms(0.39, 0.25, 1.5), 500);
            let card = std::fs::read_to_string(d.join("model.json")).unwrap();
            let mut v: serde_json::Value = serde_json::from_str(&card).unwrap();
            v["metrics"]
                .as_object_mut()
                .unwrap()
                .remove("validation_seed");
            std::fs::write(d.join("model.json"), v.to_string()).unwrap();
            d
        };
        let (o0, o1) = (old("o0", 0), old("o1", 1));
        let e = rank_runs(&[o0.clone(), o1]).unwrap_err().to_string();
        assert!(
            e.contains("validation set seeded by 0x0 vs 0x1") && e.contains("before session 24"),
            "{e}"
        );
        let n1 = folder(tmp.path(), "n1", 1, &terms(0.46, 0.23, 1.8), 500);
        let e = rank_runs(&[o0, n1.clone()]).unwrap_err().to_string();
        assert!(e.contains("not comparable"), "{e}");
        let n2 = folder(tmp.path(), "n2", 2, &terms(0.20, 0.26, 1.0), 500);
        assert_eq!(rank_runs(&[n1.clone(), n2]).unwrap()[0].dir, n1);
    }

    #[test]
    fn runs_of_different_objectives_or_without_held_out_terms_are_refused() {
        let tmp = tempfile::tempdir().unwrap();
        let a = folder(tmp.path(), "a", 0, &terms(0.39, 0.25, 1.5), 500);
        let b = folder(tmp.path(), "b", 1, &terms(0.46, 0.23, 1.8), 250);
        let e = rank_runs(&[a.clone(), b]).unwrap_err().to_string();
        assert!(
            e.contains("not comparable") && e.contains("500 vs 250"),
            "{e}"
        );
        // Another ζ.
        let z = folder(tmp.path(), "z", 3, &terms(0.3, 0.2, 1.0), 500);
        let cfg = std::fs::read_to_string(z.join("config.toml")).unwrap();
        std::fs::write(
            z.join("config.toml"),
            cfg.replace("zeta = 5000.0", "zeta = 500.0"),
        )
        .unwrap();
        let e = rank_runs(&[a.clone(), z]).unwrap_err().to_string();
        assert!(
            e.contains("not comparable") && e.contains("zeta: 500.0"),
            "{e}"
        );
        // A shipped model trained before the held-out HFVAE terms were logged.
        let old = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/small-views-metric");
        let e = rank_runs(&[a.clone(), old]).unwrap_err().to_string();
        assert!(
            e.contains("val_tc_intra") && e.contains("small-views-metric"),
            "{e}"
        );
        // No held-out spectral term.
        let n = folder(tmp.path(), "n", 2, &terms(0.3, f64::NAN, 1.0), 500);
        let e = rank_runs(&[a, n]).unwrap_err().to_string();
        assert!(
            e.contains("val_spectral") && e.contains("n/model.json"),
            "{e}"
        );
        assert!(rank_runs(&[]).is_err());
    }
}
