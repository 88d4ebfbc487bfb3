//! `trainer probe-domain`: do a network's global features still tell photographs from renders?
//!
//! Domain-adversarial training (paper, "Domain Adaptation Loss") aims at global features from
//! which no classifier can tell the domain. Two readings say whether it got there:
//!
//! * the **trained domain classifier** on the samples: accuracy (logit > 0 means real) and the
//!   spread of its logits; a classifier whose logits barely move has collapsed to a constant,
//!   and then the reversed gradient carries nothing;
//! * a **linear probe**: an L2-regularised logistic regression fitted afresh on each branch's
//!   global feature, scored by cross-validation. Folds are split by pose (each synthetic sample
//!   joins the fold of the nearest photo's camera centre), so on `synth render --around test
//!   --trans 0 --rot 0` shards, where every photo has a render at its own pose, a fold holds
//!   both images of a pose and the probe can only read the domain. The same probe on shuffled
//!   labels is the control: it should sit near 0.5.
//!
//! Domain-invariant features put both near 0.5 on images the network did not train on.
//! BENCHMARKS.md, trainer, "Session 26" (the same probe, then in numpy) and "Session 27".
use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use nalgebra::{DMatrix, DVector};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use serde::Serialize;
use synth::shard::Domain;

use crate::backend::host_f32;
use crate::data::{self, Item};
use crate::eval::{self, NetworkArgs};
use crate::model::{GrlocNet, Variant};

/// Cross-validation folds (the usual 5).
pub const DEFAULT_FOLDS: usize = 5;
/// L2 penalty on the probe's weights, on the summed log-loss of standardised features:
/// scikit-learn's `LogisticRegression(C=1.0)` default.
pub const DEFAULT_L2: f64 = 1.0;
/// Seed of the shuffled-label control's permutation.
const SHUFFLE_SEED: u64 = 0;
/// Samples per forward pass.
const BATCH: usize = eval::EVAL_BATCH;

#[derive(Clone, Debug, clap::Args)]
pub struct ProbeArgs {
    #[command(flatten)]
    pub network: NetworkArgs,
    /// Shard folder of the real samples, and of the synthetic ones unless
    /// `--synthetic-shards` is given (`synth render --around test --trans 0 --rot 0`: the test
    /// photos and renders at exactly their poses).
    #[arg(long)]
    pub shards: PathBuf,
    /// Take the synthetic samples from this folder instead (e.g. the training photos of the
    /// training shards against renders of held-out poses).
    #[arg(long)]
    pub synthetic_shards: Option<PathBuf>,
    /// Cross-validation folds (split by pose).
    #[arg(long, default_value_t = DEFAULT_FOLDS)]
    pub folds: usize,
    /// L2 penalty of the probe (scikit-learn's `C = 1 / l2`).
    #[arg(long, default_value_t = DEFAULT_L2)]
    pub l2: f64,
    /// JSON report to write.
    #[arg(long)]
    pub out: PathBuf,
}

/// What the probe found on one branch.
#[derive(Clone, Debug, Serialize)]
pub struct BranchProbe {
    pub branch: String,
    /// Cross-validated accuracy of the linear probe (0.5: the features hide the domain).
    pub probe_accuracy: f64,
    /// The same with the labels shuffled (the control; near 0.5).
    pub shuffled_accuracy: f64,
    /// Accuracy of the network's own domain classifier (balanced: the mean of both domains').
    pub classifier_accuracy: f64,
    pub logit_mean_real: f64,
    pub logit_std_real: f64,
    pub logit_mean_synthetic: f64,
    pub logit_std_synthetic: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct ProbeReport {
    pub checkpoint: String,
    pub real_shards: String,
    pub synthetic_shards: String,
    pub n_real: usize,
    pub n_synthetic: usize,
    pub folds: usize,
    pub l2: f64,
    pub branches: Vec<BranchProbe>,
}

/// The branches of a variant in [`crate::model::NetConfig::init`]'s order.
pub fn branch_names(variant: Variant) -> &'static [&'static str] {
    match variant {
        Variant::Grloc | Variant::GrOnly => &["ray", "point"],
        Variant::NoPoint => &["ray"],
        Variant::NoRay => &["point"],
        Variant::Shared => &["shared"],
        Variant::Apr => &["pose"],
    }
}

pub fn run(args: &ProbeArgs) -> Result<()> {
    if args.folds < 2 {
        bail!("--folds {} must be at least 2", args.folds);
    }
    if !(args.l2.is_finite() && args.l2 > 0.0) {
        bail!("--l2 {} must be a positive number", args.l2);
    }
    let eval::LoadedNetwork { net, meta, device, .. } = eval::load_network(&args.network)?;
    let synthetic_dir = args.synthetic_shards.as_deref().unwrap_or(&args.shards);
    let real = eval::shard_items(&args.shards, Domain::Real, &meta.net, &meta.norm)?;
    let synthetic = eval::shard_items(synthetic_dir, Domain::Synthetic, &meta.net, &meta.norm)?;
    for (items, dir, domain) in [(&real, args.shards.as_path(), Domain::Real), (&synthetic, synthetic_dir, Domain::Synthetic)] {
        if items.len() < args.folds {
            bail!("{}: {} {} samples, fewer than --folds {}", dir.display(), items.len(), domain, args.folds);
        }
    }
    let real_features = features(&net, &real, &meta.norm, &device);
    let synthetic_features = features(&net, &synthetic, &meta.norm, &device);
    let fold = pose_folds(&centres(&real), &centres(&synthetic), args.folds);
    let names = branch_names(meta.net.variant);
    debug_assert_eq!(names.len(), net.branches.len(), "a name for every branch");
    let branches = names
        .iter()
        .zip(real_features.iter().zip(&synthetic_features))
        .map(|(name, (real, synthetic))| probe_branch(name, real, synthetic, &fold, args))
        .collect::<Result<Vec<_>>>()?;
    let report = ProbeReport {
        checkpoint: eval::resolve_checkpoint(&args.network.checkpoint)?.display().to_string(),
        real_shards: args.shards.display().to_string(),
        synthetic_shards: synthetic_dir.display().to_string(),
        n_real: real.len(),
        n_synthetic: synthetic.len(),
        folds: args.folds,
        l2: args.l2,
        branches,
    };
    println!("{}", format_table(&report));
    crate::write_file(&args.out, serde_json::to_string_pretty(&report)?.as_bytes())?;
    println!("wrote {}", args.out.display());
    Ok(())
}

/// Per branch: the global features `[sample][c]` and the domain logits `[sample]`.
struct BranchFeatures {
    global_nc: Vec<Vec<f64>>,
    logits_n: Vec<f64>,
}

fn features(net: &GrlocNet, items: &[Item], norm: &data::SceneNorm, device: &burn::tensor::Device) -> Vec<BranchFeatures> {
    let mut out: Vec<BranchFeatures> = (0..net.branches.len()).map(|_| BranchFeatures { global_nc: Vec::new(), logits_n: Vec::new() }).collect();
    for chunk in items.chunks(BATCH) {
        let refs: Vec<&Item> = chunk.iter().collect();
        let (images_b3hw, _) = data::batch(&refs, norm, device);
        for ((global_bc, logit_b1), branch) in net.domain_features(images_b3hw).into_iter().zip(out.iter_mut()) {
            let c = global_bc.dims()[1];
            branch.logits_n.extend(host_f32(logit_b1).into_iter().map(f64::from));
            branch.global_nc.extend(host_f32(global_bc).chunks(c).map(|row| row.iter().map(|&v| v as f64).collect::<Vec<_>>()));
        }
    }
    out
}

fn centres(items: &[Item]) -> Vec<glam::DVec3> {
    items.iter().map(|i| i.camera.c2w.w_axis.truncate()).collect()
}

/// Fold of every sample, real ones first: the photos take folds round-robin in their order;
/// each synthetic sample takes the fold of the photo whose camera centre is nearest, so a
/// photo and a render at its pose never land on both sides of a split.
pub fn pose_folds(real_centres: &[glam::DVec3], synthetic_centres: &[glam::DVec3], folds: usize) -> Vec<usize> {
    let real: Vec<usize> = (0..real_centres.len()).map(|i| i % folds).collect();
    let synthetic = synthetic_centres.iter().map(|c| {
        let nearest = real_centres
            .iter()
            .enumerate()
            .min_by(|a, b| a.1.distance_squared(*c).total_cmp(&b.1.distance_squared(*c)))
            .map(|(i, _)| i)
            .expect("at least one photo");
        real[nearest]
    });
    real.iter().copied().chain(synthetic).collect()
}

fn probe_branch(name: &str, real: &BranchFeatures, synthetic: &BranchFeatures, fold: &[usize], args: &ProbeArgs) -> Result<BranchProbe> {
    let x: Vec<Vec<f64>> = real.global_nc.iter().chain(&synthetic.global_nc).cloned().collect();
    let y: Vec<bool> = std::iter::repeat_n(true, real.global_nc.len()).chain(std::iter::repeat_n(false, synthetic.global_nc.len())).collect();
    let probe_accuracy = logistic::cross_validated_accuracy(&x, &y, fold, args.folds, args.l2).with_context(|| format!("branch {name}: the probe"))?;
    let mut shuffled = y.clone();
    shuffled.shuffle(&mut rand_pcg::Pcg64::seed_from_u64(SHUFFLE_SEED));
    let shuffled_accuracy = logistic::cross_validated_accuracy(&x, &shuffled, fold, args.folds, args.l2).with_context(|| format!("branch {name}: the control"))?;
    let hit = |logits: &[f64], real: bool| logits.iter().filter(|&&z| (z > 0.0) == real).count() as f64 / logits.len() as f64;
    let (mean_r, std_r) = mean_std(&real.logits_n);
    let (mean_s, std_s) = mean_std(&synthetic.logits_n);
    Ok(BranchProbe {
        branch: name.to_string(),
        probe_accuracy,
        shuffled_accuracy,
        classifier_accuracy: 0.5 * (hit(&real.logits_n, true) + hit(&synthetic.logits_n, false)),
        logit_mean_real: mean_r,
        logit_std_real: std_r,
        logit_mean_synthetic: mean_s,
        logit_std_synthetic: std_s,
    })
}

fn mean_std(v: &[f64]) -> (f64, f64) {
    let n = v.len().max(1) as f64;
    let mean = v.iter().sum::<f64>() / n;
    (mean, (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n).sqrt())
}

pub fn format_table(report: &ProbeReport) -> String {
    let mut s = format!(
        "{} photos, {} renders, {}-fold by pose\n\n| branch | linear probe | shuffled labels | own classifier | logit real mean / std | logit synthetic mean / std |\n|---|---|---|---|---|---|\n",
        report.n_real, report.n_synthetic, report.folds
    );
    for b in &report.branches {
        s += &format!(
            "| {} | {:.3} | {:.3} | {:.3} | {:.3} / {:.3} | {:.3} / {:.3} |\n",
            b.branch, b.probe_accuracy, b.shuffled_accuracy, b.classifier_accuracy, b.logit_mean_real, b.logit_std_real, b.logit_mean_synthetic, b.logit_std_synthetic
        );
    }
    s
}

pub mod logistic {
    //! L2-regularised logistic regression by Newton's method, on standardised features.
    use super::*;

    /// Newton iterations at most (the penalised log-loss is strictly convex; it converges in
    /// well under this).
    const MAX_NEWTON_STEPS: usize = 100;
    /// Stop when the gradient's largest entry falls below this.
    pub const GRADIENT_TOLERANCE: f64 = 1e-9;
    /// Keeps the unpenalised intercept's Hessian entry positive on single-class input.
    const INTERCEPT_RIDGE: f64 = 1e-9;
    /// Features whose spread in the training fold is below this are left unscaled.
    const MIN_STD: f64 = 1e-12;

    /// A fitted probe: `p(real) = sigmoid(w . (x - mean) / std + b)`.
    #[derive(Clone, Debug)]
    pub struct Probe {
        pub mean: Vec<f64>,
        pub std: Vec<f64>,
        pub w: Vec<f64>,
        pub b: f64,
    }

    impl Probe {
        pub fn logit(&self, x: &[f64]) -> f64 {
            self.b + x.iter().zip(&self.mean).zip(&self.std).zip(&self.w).map(|(((x, m), s), w)| w * (x - m) / s).sum::<f64>()
        }
    }

    /// Penalised log-loss `sum_i log(1 + exp(-s_i z_i)) + l2 / 2 |w|^2` of standardised `z`.
    pub fn loss(z: &DMatrix<f64>, y: &[bool], theta: &DVector<f64>, l2: f64) -> f64 {
        let d = z.ncols() - 1;
        let logits = z * theta;
        let data: f64 = logits.iter().zip(y).map(|(&t, &yi)| softplus(if yi { -t } else { t })).sum();
        data + 0.5 * l2 * theta.rows(0, d).norm_squared()
    }

    /// Gradient of [`loss`].
    pub fn gradient(z: &DMatrix<f64>, y: &[bool], theta: &DVector<f64>, l2: f64) -> DVector<f64> {
        let d = z.ncols() - 1;
        let residual = DVector::from_iterator(y.len(), (z * theta).iter().zip(y).map(|(&t, &yi)| sigmoid(t) - if yi { 1.0 } else { 0.0 }));
        let mut g = z.transpose() * residual;
        g.rows_mut(0, d).axpy(l2, &theta.rows(0, d), 1.0);
        g
    }

    /// Standardised design matrix `[n, d + 1]` (last column: the intercept's ones).
    pub fn design(x: &[&[f64]], mean: &[f64], std: &[f64]) -> DMatrix<f64> {
        let d = mean.len();
        DMatrix::from_fn(x.len(), d + 1, |i, j| if j == d { 1.0 } else { (x[i][j] - mean[j]) / std[j] })
    }

    pub fn fit(x: &[&[f64]], y: &[bool], l2: f64) -> Result<Probe> {
        let d = x.first().map(|r| r.len()).context("no samples to fit")?;
        if x.iter().any(|r| r.len() != d) {
            bail!("feature rows of different lengths");
        }
        if x.iter().any(|r| r.iter().any(|v| !v.is_finite())) {
            bail!("a feature is not finite");
        }
        let n = x.len() as f64;
        let mean: Vec<f64> = (0..d).map(|j| x.iter().map(|r| r[j]).sum::<f64>() / n).collect();
        let std: Vec<f64> = (0..d)
            .map(|j| (x.iter().map(|r| (r[j] - mean[j]).powi(2)).sum::<f64>() / n).sqrt())
            .map(|s| if s > MIN_STD { s } else { 1.0 })
            .collect();
        let z = design(x, &mean, &std);
        let mut theta = DVector::zeros(d + 1);
        for _ in 0..MAX_NEWTON_STEPS {
            let g = gradient(&z, y, &theta, l2);
            if g.amax() < GRADIENT_TOLERANCE {
                break;
            }
            let step = newton_step(&z, &theta, &g, l2)?;
            theta = backtrack(&z, y, &theta, &step, &g, l2);
        }
        Ok(Probe { w: theta.rows(0, d).iter().copied().collect(), b: theta[d], mean, std })
    }

    /// Solves `H step = -g` with `H = Z^T diag(p (1 - p)) Z + l2 I` (intercept unpenalised).
    fn newton_step(z: &DMatrix<f64>, theta: &DVector<f64>, g: &DVector<f64>, l2: f64) -> Result<DVector<f64>> {
        let d = z.ncols() - 1;
        let weights: Vec<f64> = (z * theta).iter().map(|&t| sigmoid(t) * (1.0 - sigmoid(t))).collect();
        let mut weighted = z.clone();
        for (mut row, w) in weighted.row_iter_mut().zip(&weights) {
            row *= *w;
        }
        let mut h = z.transpose() * weighted;
        for j in 0..d {
            h[(j, j)] += l2;
        }
        h[(d, d)] += INTERCEPT_RIDGE;
        let chol = nalgebra::Cholesky::new(h).context("the probe's Hessian is not positive definite")?;
        Ok(-chol.solve(g))
    }

    /// Halves the Newton step until the loss falls by Armijo's rule (a full step can overshoot
    /// far from the optimum).
    fn backtrack(z: &DMatrix<f64>, y: &[bool], theta: &DVector<f64>, step: &DVector<f64>, g: &DVector<f64>, l2: f64) -> DVector<f64> {
        const ARMIJO: f64 = 1e-4;
        const HALVINGS: usize = 40;
        let f0 = loss(z, y, theta, l2);
        let slope = g.dot(step);
        let mut t = 1.0;
        for _ in 0..HALVINGS {
            let next = theta + step * t;
            if loss(z, y, &next, l2) <= f0 + ARMIJO * t * slope {
                return next;
            }
            t *= 0.5;
        }
        theta.clone()
    }

    /// Share of samples whose held-out prediction is right, each fold predicted by a probe
    /// fitted on the others (`fold[i]` in `0..folds`).
    pub fn cross_validated_accuracy(x: &[Vec<f64>], y: &[bool], fold: &[usize], folds: usize, l2: f64) -> Result<f64> {
        if x.len() != y.len() || x.len() != fold.len() {
            bail!("{} feature rows, {} labels, {} fold indices", x.len(), y.len(), fold.len());
        }
        let mut right = 0usize;
        let mut scored = 0usize;
        for k in 0..folds {
            let (train, test): (Vec<usize>, Vec<usize>) = (0..x.len()).partition(|&i| fold[i] != k);
            if train.is_empty() || test.is_empty() {
                continue;
            }
            let rows: Vec<&[f64]> = train.iter().map(|&i| x[i].as_slice()).collect();
            let labels: Vec<bool> = train.iter().map(|&i| y[i]).collect();
            let probe = fit(&rows, &labels, l2)?;
            right += test.iter().filter(|&&i| (probe.logit(&x[i]) > 0.0) == y[i]).count();
            scored += test.len();
        }
        if scored == 0 {
            bail!("no fold had samples on both sides of its split");
        }
        Ok(right as f64 / scored as f64)
    }

    pub fn sigmoid(t: f64) -> f64 {
        1.0 / (1.0 + (-t).exp())
    }

    /// `log(1 + exp(t))` without overflow.
    fn softplus(t: f64) -> f64 {
        t.max(0.0) + (-t.abs()).exp().ln_1p()
    }
}

#[cfg(test)]
mod tests {
    use super::logistic::{cross_validated_accuracy, fit, sigmoid};
    use super::*;
    use rand::Rng;

    fn gaussian(rng: &mut impl Rng) -> f64 {
        // Box-Muller.
        let (u, v): (f64, f64) = (rng.random_range(1e-12..1.0), rng.random());
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }

    /// `n` samples per class in `d` dims, class `true` shifted by `shift` along axis 0.
    fn blobs(n: usize, d: usize, shift: f64, seed: u64) -> (Vec<Vec<f64>>, Vec<bool>) {
        let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
        let mut x = Vec::new();
        let mut y = Vec::new();
        for label in [true, false] {
            for _ in 0..n {
                let mut row: Vec<f64> = (0..d).map(|_| gaussian(&mut rng)).collect();
                if label {
                    row[0] += shift;
                }
                x.push(row);
                y.push(label);
            }
        }
        (x, y)
    }

    /// The penalised log-loss written out here in the raw features (not the module's code).
    fn objective(x: &[Vec<f64>], y: &[bool], p: &logistic::Probe, l2: f64) -> f64 {
        let data: f64 = x.iter().zip(y).map(|(r, &yi)| {
            let q = sigmoid(p.logit(r));
            -(if yi { q } else { 1.0 - q }).ln()
        }).sum();
        data + 0.5 * l2 * p.w.iter().map(|w| w * w).sum::<f64>()
    }

    #[test]
    fn the_fitted_probe_sits_where_the_objectives_finite_differences_vanish() {
        let (x, y) = blobs(40, 6, 1.0, 3);
        let rows: Vec<&[f64]> = x.iter().map(Vec::as_slice).collect();
        let l2 = 1.0;
        let p = fit(&rows, &y, l2).unwrap();
        let h = 1e-5;
        let f0 = objective(&x, &y, &p, l2);
        for j in 0..=p.w.len() {
            let at = |e: f64| {
                let mut q = p.clone();
                if j < q.w.len() { q.w[j] += e } else { q.b += e }
                objective(&x, &y, &q, l2)
            };
            let slope = (at(h) - at(-h)) / (2.0 * h);
            assert!(slope.abs() < 1e-5 * f0, "parameter {j}: slope {slope:e} at the optimum (objective {f0})");
            // And it is a minimum, not a saddle: a step either way costs.
            assert!(at(1e-2) > f0 && at(-1e-2) > f0, "parameter {j}");
        }
    }

    #[test]
    fn separated_classes_are_told_apart_and_one_distribution_is_not() {
        let folds = |n: usize| (0..n).map(|i| i % 5).collect::<Vec<_>>();
        let (x, y) = blobs(60, 10, 6.0, 4);
        let acc = cross_validated_accuracy(&x, &y, &folds(x.len()), 5, DEFAULT_L2).unwrap();
        assert!(acc >= 0.97, "6-sigma apart: accuracy {acc}");
        let (x, y) = blobs(60, 10, 0.0, 5);
        let acc = cross_validated_accuracy(&x, &y, &folds(x.len()), 5, DEFAULT_L2).unwrap();
        assert!((0.3..=0.7).contains(&acc), "one distribution: accuracy {acc}");
    }

    /// A photo and a render with the same features and opposite labels, in one fold: whatever
    /// the probe says about the pair, exactly one of the two is right.
    #[test]
    fn twins_with_opposite_labels_score_exactly_one_half() {
        let (mut x, _) = blobs(25, 4, 0.0, 6);
        x.truncate(25);
        let twins: Vec<Vec<f64>> = x.iter().cloned().chain(x.iter().cloned()).collect();
        let y: Vec<bool> = (0..50).map(|i| i < 25).collect();
        let centres: Vec<glam::DVec3> = (0..25).map(|i| glam::DVec3::new(i as f64, 0.5 * i as f64, 0.0)).collect();
        let fold = pose_folds(&centres, &centres, 5);
        assert_eq!(&fold[..25], &fold[25..], "a render joins its photo's fold");
        let acc = cross_validated_accuracy(&twins, &y, &fold, 5, DEFAULT_L2).unwrap();
        assert_eq!(acc, 0.5);
    }

    #[test]
    fn a_render_takes_the_fold_of_the_nearest_photo() {
        let photos: Vec<glam::DVec3> = (0..7).map(|i| glam::DVec3::new(i as f64, 0.0, 0.0)).collect();
        let renders = [glam::DVec3::new(3.2, 0.1, 0.0), glam::DVec3::new(5.9, 0.0, -0.2), glam::DVec3::new(-4.0, 0.0, 0.0)];
        let fold = pose_folds(&photos, &renders, 3);
        assert_eq!(&fold[..7], &[0, 1, 2, 0, 1, 2, 0]);
        assert_eq!(&fold[7..], &[0, 0, 0], "nearest photos 3, 6 and 0");
    }

    #[test]
    fn bad_feature_rows_are_refused() {
        let rows: Vec<&[f64]> = vec![&[1.0, 2.0], &[f64::NAN, 0.0]];
        assert!(fit(&rows, &[true, false], 1.0).unwrap_err().to_string().contains("not finite"));
        let rows: Vec<&[f64]> = vec![&[1.0, 2.0], &[0.0]];
        assert!(fit(&rows, &[true, false], 1.0).unwrap_err().to_string().contains("lengths"));
    }
}
