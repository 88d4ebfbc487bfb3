//! The exact two-sided permutation test of a difference of means, as the ablation table
//! compares two rows' seed medians: unpaired, it asks only whether the two rows' seeds could
//! be one population (`scripts/analysis/ablation-seeds.py` computes the same).

/// Splits enumerated at most: C(20, 10) = 184 756 fits, so up to ten seeds a row against ten.
pub const MAX_SPLITS: u64 = 200_000;
/// Differences within this of the observed one are ties (the f64 rounding of equal means).
const TIE_TOLERANCE: f64 = 1e-9;

/// `C(n, k)`, saturating.
fn binomial(n: u64, k: u64) -> u64 {
    let k = k.min(n - k);
    (0..k).fold(1u64, |c, i| c.saturating_mul(n - i) / (i + 1))
}

/// The smallest p the test can give `m` values against `n`: 1 / C(m + n, m), the observed
/// split alone as extreme, or 2 / C(m + n, m) when `m == n`, where the split that swaps the
/// two groups is always as extreme (1 at most).
pub fn min_p(m: usize, n: usize) -> f64 {
    let extreme = if m == n { 2.0 } else { 1.0 };
    (extreme / binomial((m + n) as u64, m as u64) as f64).min(1.0)
}

/// The share of the splits of `a` and `b` pooled into groups of their sizes whose
/// |mean difference| is at least the observed one. `None` when either is empty or the splits
/// number more than [`MAX_SPLITS`].
pub fn permutation_p(a: &[f64], b: &[f64]) -> Option<f64> {
    let (m, n) = (a.len(), b.len());
    if m == 0 || n == 0 || binomial((m + n) as u64, m as u64) > MAX_SPLITS {
        return None;
    }
    let pooled: Vec<f64> = a.iter().chain(b).copied().collect();
    let total: f64 = pooled.iter().sum();
    let gap = |sum_first: f64| (sum_first / m as f64 - (total - sum_first) / n as f64).abs();
    let observed = gap(a.iter().sum());
    let (mut hits, mut splits) = (0u64, 0u64);
    // `idx`: the first group's indices into `pooled`, in lexicographic order.
    let mut idx: Vec<usize> = (0..m).collect();
    loop {
        splits += 1;
        hits += u64::from(gap(idx.iter().map(|&i| pooled[i]).sum()) >= observed - TIE_TOLERANCE);
        let Some(i) = (0..m).rev().find(|&i| idx[i] < i + n) else { break };
        idx[i] += 1;
        for j in i + 1..m {
            idx[j] = idx[j - 1] + 1;
        }
    }
    Some(hits as f64 / splits as f64)
}

/// Significant digits a p value is written with: the floor for six seeds against eight,
/// 1 / 3003, must not print as 0.
const P_DIGITS: i32 = 2;

/// `p` for a table: [`P_DIGITS`] significant digits, and at least two decimals (0.61, 0.016,
/// 0.00033, 1.00).
pub fn format_p(p: f64) -> String {
    let decimals = if p > 0.0 && p.is_finite() { (P_DIGITS - 1 - p.log10().floor() as i32).max(2) } else { 2 };
    format!("{p:.*}", decimals as usize)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn p_values_keep_two_significant_digits() {
        assert_eq!(format_p(0.611), "0.61");
        assert_eq!(format_p(0.0163), "0.016");
        assert_eq!(format_p(min_p(6, 8)), "0.00033");
        assert_eq!(format_p(0.1), "0.10");
        assert_eq!(format_p(1.0), "1.00");
        assert_eq!(format_p(0.0), "0.00");
    }

    /// Cases worked out by hand: {1, 2} against {3, 4} has 6 splits, of which 2 (the
    /// observed and its mirror) are as far apart; equal values tie at every split.
    #[test]
    fn small_cases_match_a_hand_count() {
        assert_eq!(permutation_p(&[1.0, 2.0], &[3.0, 4.0]), Some(2.0 / 6.0));
        assert_eq!(permutation_p(&[1.0, 1.0], &[1.0, 1.0]), Some(1.0));
        assert_eq!(permutation_p(&[1.0], &[5.0]), Some(1.0));
        assert_eq!(permutation_p(&[], &[5.0]), None);
        assert_eq!(min_p(5, 5), 2.0 / 252.0);
        assert_eq!(min_p(3, 4), 1.0 / 35.0);
        // Three far above four: no other split of the seven is as far apart, not even the one
        // with the three smallest values in the first group (its gap is smaller).
        assert_eq!(permutation_p(&[10.0, 11.0, 12.0], &[1.0, 2.0, 3.0, 4.0]), Some(min_p(3, 4)));
        assert_eq!(min_p(1, 1), 1.0);
        assert_eq!(binomial(20, 10), 184_756);
        assert!(permutation_p(&[0.0; 11], &[0.0; 11]).is_none(), "C(22, 11) splits are over the cap");
    }

    /// Against the Python script's count on session 44's seed medians (two decimals): W/o ray
    /// 162 of 252 splits, APR 14 of 252, and APR's first three against GRLoc's five 7 of 56.
    #[test]
    fn ablation_seeds_match_the_analysis_scripts_counts() {
        let grloc = [42.87, 52.26, 59.70, 60.77, 43.09];
        let no_ray = [48.40, 49.99, 53.01, 48.43, 49.46];
        let apr = [65.12, 61.79, 58.92, 70.86, 56.07];
        assert_eq!(permutation_p(&no_ray, &grloc), Some(162.0 / 252.0));
        assert_eq!(permutation_p(&apr, &grloc), Some(14.0 / 252.0));
        assert_eq!(permutation_p(&apr[..3], &grloc), Some(7.0 / 56.0));
        // Separated groups reach the floor.
        assert_eq!(permutation_p(&[10.0, 11.0, 12.0], &[1.0, 2.0, 3.0]), Some(min_p(3, 3)));
    }
}
