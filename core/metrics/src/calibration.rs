//! How well a predicted error follows the true one (the supplement's "Predicted-Quality
//! Calibration"): Spearman's rank correlation, and the mean true error per decile of predicted
//! error. ρ(q̂, q) = ρ(ê, e), since q = exp(−e/σ) is decreasing in e for any σ > 0.

use serde::{Deserialize, Serialize};

/// Ranks from 1, ties given their mean rank (the standard correction for Spearman's ρ).
fn ranks(x: &[f64]) -> Vec<f64> {
    let mut order: Vec<usize> = (0..x.len()).collect();
    order.sort_by(|&a, &b| x[a].total_cmp(&x[b]));
    let mut r = vec![0.0; x.len()];
    let mut i = 0;
    while i < order.len() {
        let mut j = i + 1;
        while j < order.len() && x[order[j]] == x[order[i]] {
            j += 1;
        }
        let mean = (i + j + 1) as f64 / 2.0;
        for &k in &order[i..j] {
            r[k] = mean;
        }
        i = j;
    }
    r
}

/// Pearson's correlation; `None` for fewer than two pairs or a constant side.
fn pearson(x: &[f64], y: &[f64]) -> Option<f64> {
    let n = x.len() as f64;
    if x.len() < 2 || x.len() != y.len() {
        return None;
    }
    let (mx, my) = (x.iter().sum::<f64>() / n, y.iter().sum::<f64>() / n);
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for (a, b) in x.iter().zip(y) {
        sxy += (a - mx) * (b - my);
        sxx += (a - mx) * (a - mx);
        syy += (b - my) * (b - my);
    }
    (sxx > 0.0 && syy > 0.0).then(|| sxy / (sxx * syy).sqrt())
}

/// Spearman's ρ: Pearson's correlation of the ranks (ties averaged). `None` when it is not
/// defined (fewer than two pairs, or one side constant, e.g. a network that predicts one value).
pub fn spearman(x: &[f64], y: &[f64]) -> Option<f64> {
    pearson(&ranks(x), &ranks(y))
}

/// One bin of predicted error: its samples' mean predicted and mean true error.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Bin {
    pub predicted: f64,
    pub truth: f64,
    pub count: usize,
}

/// The pairs `(predicted, truth)` sorted by predicted value and cut into `bins` bins of equal
/// count (the first ones one larger when it does not divide), each with its means. Empty bins are
/// left out, so fewer pairs than bins give one bin per pair.
pub fn binned(pairs: &[(f64, f64)], bins: usize) -> Vec<Bin> {
    let mut sorted = pairs.to_vec();
    sorted.sort_by(|a, b| a.0.total_cmp(&b.0));
    let (n, bins) = (sorted.len(), bins.max(1));
    let mut out = Vec::with_capacity(bins);
    let mut start = 0;
    for b in 0..bins {
        let len = n / bins + usize::from(b < n % bins);
        let chunk = &sorted[start..start + len];
        start += len;
        if chunk.is_empty() {
            continue;
        }
        let mean = |f: fn(&(f64, f64)) -> f64| chunk.iter().map(f).sum::<f64>() / len as f64;
        out.push(Bin {
            predicted: mean(|p| p.0),
            truth: mean(|p| p.1),
            count: len,
        });
    }
    out
}

/// Whether the bins' true error rises from the first bin to the last, step by step (ties
/// allowed up to `slack` of the overall mean, for bins that noise makes level).
pub fn rises(bins: &[Bin], slack: f64) -> bool {
    let mean = bins.iter().map(|b| b.truth).sum::<f64>() / bins.len().max(1) as f64;
    bins.windows(2)
        .all(|w| w[1].truth >= w[0].truth - slack * mean)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spearman_of_closed_form_cases() {
        let x = [1.0, 2.0, 3.0, 4.0, 5.0];
        // Any increasing map is 1, any decreasing one −1.
        assert_eq!(spearman(&x, &x.map(|v: f64| v.exp())), Some(1.0));
        assert_eq!(spearman(&x, &x.map(|v| -v * v * v)), Some(-1.0));
        // d = rank differences (0, 0, 1, −1, 0): ρ = 1 − 6 Σd² / (n(n² − 1)) = 1 − 12/120.
        let y = [1.0, 2.0, 4.0, 3.0, 5.0];
        assert!((spearman(&x, &y).unwrap() - 0.9).abs() < 1e-12);
        // Ties take their mean rank: [1, 2.5, 2.5, 4] against [1, 2, 3, 4].
        let r = spearman(&[0.0, 1.0, 1.0, 2.0], &[0.0, 1.0, 2.0, 3.0]).unwrap();
        let want = 4.5 / (5.0f64 * 4.5).sqrt(); // Σ(a−ā)(b−b̄) / √(Σ(a−ā)² Σ(b−b̄)²)
        assert!((r - want).abs() < 1e-12, "{r} vs {want}");
        assert_eq!(spearman(&[1.0, 1.0, 1.0], &[1.0, 2.0, 3.0]), None);
        assert_eq!(spearman(&[1.0], &[1.0]), None);
    }

    #[test]
    fn bins_hold_equal_counts_in_order_of_the_prediction() {
        // Predicted 0..10 shuffled, truth = 10 × predicted.
        let pairs: Vec<(f64, f64)> = [3, 7, 0, 9, 1, 5, 8, 2, 6, 4]
            .iter()
            .map(|&p| (f64::from(p), 10.0 * f64::from(p)))
            .collect();
        let b = binned(&pairs, 5);
        assert_eq!(b.len(), 5);
        assert_eq!(
            b[0],
            Bin {
                predicted: 0.5,
                truth: 5.0,
                count: 2
            }
        );
        assert_eq!(
            b[4],
            Bin {
                predicted: 8.5,
                truth: 85.0,
                count: 2
            }
        );
        assert!(rises(&b, 0.0));
        let uneven = binned(&pairs, 3);
        assert_eq!(
            uneven.iter().map(|b| b.count).collect::<Vec<_>>(),
            [4, 3, 3]
        );
        assert_eq!(binned(&pairs[..2], 10).len(), 2);
        let mut falling = b.clone();
        falling.reverse();
        assert!(!rises(&falling, 0.05));
    }
}
