//! The paper's objective (section "Training and Objective Functions"):
//! `L = w_syn L_syn + w_real L_real + w_domain (L_dom_syn + L_dom_real)` with
//! `L_x = L_pose + L_geo + L_reg`, each term scaled by a scale-adaptive weight that makes its
//! first magnitude 1 ([`AdaptiveWeights`]).
//!
//! Norms: `p` is 1 during warm-up, then 2. For a vector residual `||r||_p` is the p-norm
//! (`sum |r_k|`, or `sqrt(sum r_k^2 + eps)`), for the geodesic `d_g^p`, for the scalar
//! regularisers `|r|^p`; terms are means over the batch (and patches or neighbour pairs).
use burn::tensor::Tensor;
use serde::{Deserialize, Serialize};

use crate::model::Prediction;
use crate::solver;

/// Inside the square root of the 2-norm, so its gradient stays finite at zero residual.
const NORM_EPS: f32 = 1e-12;
/// Smallest first magnitude a term may be normalised by (a term that starts at 0 keeps w = 1).
const ADAPTIVE_MIN_MAGNITUDE: f32 = 1e-8;

/// Ground truth for one batch, in the network's normalised scene units.
pub struct Targets {
    /// `[b, n*n, 3]` world rays.
    pub rays_bn3: Tensor<3>,
    /// `[b, n*n, 3]` normalised world points.
    pub points_bn3: Tensor<3>,
    /// `[b, n*n, 3]` canonical camera rays `d_cam`.
    pub d_cam_bn3: Tensor<3>,
    /// `[b, 3, 3]` camera-to-world rotations.
    pub r_b33: Tensor<3>,
    /// `[b, 3]` normalised camera centres.
    pub t_b3: Tensor<2>,
}

/// The loss terms the paper names, in a fixed order (also the order of [`AdaptiveWeights`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Term {
    PoseRotation,
    PoseTranslation,
    GeoRay,
    GeoPoint,
    RegRay,
    RegPoint,
    Domain,
}

pub const TERMS: [Term; 7] = [Term::PoseRotation, Term::PoseTranslation, Term::GeoRay, Term::GeoPoint, Term::RegRay, Term::RegPoint, Term::Domain];

impl Term {
    pub fn name(&self) -> &'static str {
        match self {
            Term::PoseRotation => "pose_r",
            Term::PoseTranslation => "pose_t",
            Term::GeoRay => "geo_r",
            Term::GeoPoint => "geo_p",
            Term::RegRay => "reg_r",
            Term::RegPoint => "reg_p",
            Term::Domain => "domain",
        }
    }
    fn index(&self) -> usize {
        TERMS.iter().position(|t| t == self).expect("listed")
    }
}

/// Which groups of terms a variant trains with.
#[derive(Clone, Copy, Debug)]
pub struct LossSwitches {
    /// Pose supervision (off for `gr-only`).
    pub pose: bool,
    /// Geometry and regularisation (only where the variant predicts rays or points).
    pub geometry: bool,
}

/// `(term, scalar)` pairs of one batch, before weighting.
pub type Terms = Vec<(Term, Tensor<1>)>;

/// Pose loss: geodesic rotation error `d_g^p` and `||t - t_gt||_p`.
pub fn pose_terms(r_b33: Tensor<3>, t_b3: Tensor<2>, tg: &Targets, p: u32) -> Terms {
    let angle = solver::geodesic_b(r_b33, tg.r_b33.clone());
    let rot = if p == 1 { angle } else { angle.powf_scalar(2.0) };
    let trans = vector_norm(t_b3 - tg.t_b3.clone(), p);
    vec![(Term::PoseRotation, rot.mean()), (Term::PoseTranslation, trans.mean())]
}

/// `[b, k]` residuals -> `[b]` p-norms.
fn vector_norm(r_bk: Tensor<2>, p: u32) -> Tensor<1> {
    let [b, _] = r_bk.dims();
    let n = if p == 1 { r_bk.abs().sum_dim(1) } else { (r_bk.powf_scalar(2.0).sum_dim(1) + NORM_EPS).sqrt() };
    n.reshape([b])
}

/// Geometry loss: `1 - cos` on rays, `||p - p_gt||_p` on points (means over patches).
pub fn geometry_terms(pred: &Prediction, tg: &Targets, p: u32) -> Terms {
    let mut terms = Vec::new();
    if let Some(rays) = &pred.rays {
        let cos = (rays.clone() * tg.rays_bn3.clone()).sum_dim(2);
        terms.push((Term::GeoRay, (cos.neg() + 1.0).mean().reshape([1])));
    }
    if let Some(points) = &pred.points {
        let [b, n, _] = points.dims();
        let r = (points.clone() - tg.points_bn3.clone()).reshape([b * n, 3]);
        terms.push((Term::GeoPoint, vector_norm(r, p).mean()));
    }
    terms
}

/// Regularisation over 4-neighbour patch pairs: ray angles against the canonical rays', point
/// distances against the ground truth's.
pub fn regularization_terms(pred: &Prediction, tg: &Targets, grid: usize, p: u32) -> Terms {
    let mut terms = Vec::new();
    if let Some(rays) = &pred.rays {
        let dot = |x: &Tensor<3>| neighbour_pairs(x, grid, |a, b| (a * b).sum_dim(3));
        let r = dot(rays) - dot(&tg.d_cam_bn3);
        terms.push((Term::RegRay, scalar_power(r, p).mean()));
    }
    if let Some(points) = &pred.points {
        let dist = |x: &Tensor<3>| neighbour_pairs(x, grid, |a, b| ((a - b).powf_scalar(2.0).sum_dim(3) + NORM_EPS).sqrt());
        let r = dist(points) - dist(&tg.points_bn3);
        terms.push((Term::RegPoint, scalar_power(r, p).mean()));
    }
    terms
}

fn scalar_power(r: Tensor<1>, p: u32) -> Tensor<1> {
    if p == 1 { r.abs() } else { r.powf_scalar(2.0) }
}

/// `f` over every horizontal and vertical neighbour pair of an `[b, n*n, 3]` grid, flattened.
fn neighbour_pairs(x_bn3: &Tensor<3>, grid: usize, f: impl Fn(Tensor<4>, Tensor<4>) -> Tensor<4>) -> Tensor<1> {
    let [b, _, _] = x_bn3.dims();
    let g = x_bn3.clone().reshape([b, grid, grid, 3]);
    let mut parts = Vec::new();
    if grid > 1 {
        let right = f(g.clone().narrow(2, 0, grid - 1), g.clone().narrow(2, 1, grid - 1));
        let down = f(g.clone().narrow(1, 0, grid - 1), g.narrow(1, 1, grid - 1));
        parts.push(right.reshape([b * grid * (grid - 1)]));
        parts.push(down.reshape([b * grid * (grid - 1)]));
    } else {
        parts.push(Tensor::zeros([1], &x_bn3.device()));
    }
    Tensor::cat(parts, 0)
}

/// Binary cross-entropy with logits, summed over branches (label 0 synthetic, 1 real).
pub fn domain_bce(logits: &[Tensor<2>], label: f32) -> Tensor<1> {
    let per_branch: Vec<Tensor<1>> = logits
        .iter()
        .map(|z| {
            // max(z, 0) - z y + log(1 + exp(-|z|)): the stable form.
            let stable = z.clone().clamp_min(0.0) - z.clone().mul_scalar(label) + (z.clone().abs().neg().exp() + 1.0).log();
            stable.mean()
        })
        .collect();
    Tensor::cat(per_branch, 0).sum()
}

/// Scale-adaptive weights (paper, Implementation Details): each term's weight is fixed at
/// `1 / |first value|` the first time the term is seen, so every term starts at magnitude 1.
/// A user weight (the paper's `w_domain`) multiplies a term after this normalisation: applied
/// before it, the normalisation would divide it out again.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct AdaptiveWeights {
    pub weights: [Option<f32>; TERMS.len()],
}

impl AdaptiveWeights {
    /// Sets weights of terms seen for the first time and returns `sum w_k term_k` plus the
    /// weighted host values per term (for logging).
    pub fn combine(&mut self, terms: Terms) -> (Tensor<1>, Vec<(Term, f32)>) {
        self.combine_scaled(terms, |_| 1.0)
    }

    /// As [`Self::combine`], each normalised term then multiplied by `user_weight(term)`:
    /// `sum user_k w_k term_k`.
    pub fn combine_scaled(&mut self, terms: Terms, user_weight: impl Fn(Term) -> f32) -> (Tensor<1>, Vec<(Term, f32)>) {
        let mut total: Option<Tensor<1>> = None;
        let mut logged = Vec::with_capacity(terms.len());
        for (term, value) in terms {
            let host = scalar(&value);
            let adaptive = *self.weights[term.index()].get_or_insert_with(|| 1.0 / host.abs().max(ADAPTIVE_MIN_MAGNITUDE));
            let w = adaptive * user_weight(term);
            logged.push((term, host * w));
            let weighted = value.mul_scalar(w);
            total = Some(match total {
                Some(t) => t + weighted,
                None => weighted,
            });
        }
        (total.expect("at least one loss term"), logged)
    }
}

/// Host value of a one-element tensor.
pub fn scalar(t: &Tensor<1>) -> f32 {
    crate::backend::host_f32(t.clone())[0]
}
