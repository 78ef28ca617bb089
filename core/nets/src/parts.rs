//! One part of a forward pass's rows per core, for the denoiser's fused CPU path.
//!
//! Run op by op, every kernel of a DiT block forks over both cores and joins again — some
//! fifteen fork-joins a block, each handing a layer's rows to whichever core is free — and each
//! small gemm splits its columns across the cores, where one core alone runs that shape nearer
//! its peak. Split once instead: each core takes a contiguous part of the rows and runs whole
//! blocks on it alone ([`crate::fused::serial`]), so a part's activations stay in its core's
//! cache and the cores meet only where the rows need each other. Along the batch (each part
//! whole sequences) they never do; along the tokens (batch 1) they meet once a block, at
//! self-attention, where each part's queries attend to every token's keys and values.

use candle_core::{Result, Tensor};
use rayon::prelude::*;

/// Below this many rows a part's gemms lose more than the split saves.
const MIN_ROWS: usize = 64;

/// Token parts of one sequence each pack every weight panel for themselves (the gemm's own
/// threads pack a share each), a cost that grows with the number of parts while each part's
/// work shrinks: on more than two cores a token part needs this many tokens.
const MIN_TOKENS: usize = 256;

/// Which axis of [B, N, ·] the parts split, and each part's `(start, len)` along it.
#[derive(Clone, Debug, PartialEq)]
pub struct Parts {
    /// 0: whole sequences per part; 1: a range of tokens of the single sequence.
    pub axis: usize,
    pub ranges: Vec<(usize, usize)>,
}

impl Parts {
    /// The split for `batch` sequences of `tokens` rows over `threads` cores, each part at least
    /// 64 rows: along the batch when it shares out within an eighth of even (9 sequences as 4
    /// and 5 on two cores, not 5 as 2 and 3), else along the tokens at batch 1 (on more than
    /// two cores at least 256 tokens a part), else none, and none on one core: the kernels'
    /// own threading stays.
    pub fn plan(batch: usize, tokens: usize, threads: usize) -> Option<Self> {
        if threads < 2 {
            return None;
        }
        let even_enough = 8 * batch.div_ceil(threads) * threads <= 9 * batch;
        let part_tokens = tokens / threads;
        let (axis, len) = if even_enough && (batch / threads) * tokens >= MIN_ROWS {
            (0, batch)
        } else if batch == 1
            && part_tokens >= MIN_ROWS
            && (threads == 2 || part_tokens >= MIN_TOKENS)
        {
            (1, tokens)
        } else {
            return None;
        };
        let ranges = (0..threads)
            .map(|i| {
                (
                    i * len / threads,
                    (i + 1) * len / threads - i * len / threads,
                )
            })
            .collect();
        Some(Self { axis, ranges })
    }

    /// Whether the parts are whole sequences (attention never crosses them).
    pub fn whole_sequences(&self) -> bool {
        self.axis == 0
    }

    /// Each part of `t` [B, N, ·] (views: along either axis a part of a batch-1 or batch-major
    /// tensor is contiguous).
    pub fn views(&self, t: &Tensor) -> Result<Vec<Tensor>> {
        self.ranges
            .iter()
            .map(|&(start, len)| t.narrow(self.axis, start, len))
            .collect()
    }

    /// `f(part)` for every part at once, one core each, with every fused kernel inside on that
    /// core alone.
    pub fn run<T: Send>(&self, f: impl Fn(usize) -> Result<T> + Sync + Send) -> Result<Vec<T>> {
        (0..self.ranges.len())
            .into_par_iter()
            .map(|i| crate::fused::serial(|| f(i)))
            .collect()
    }

    /// The parts joined back into one tensor.
    pub fn join(&self, parts: &[Tensor]) -> Result<Tensor> {
        Tensor::cat(parts, self.axis)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parts_cover_the_rows_once_in_order() {
        let p = Parts::plan(1, 800, 3).unwrap();
        assert_eq!(p.axis, 1);
        assert_eq!(p.ranges, vec![(0, 266), (266, 267), (533, 267)]);
        let p = Parts::plan(1, 600, 2).unwrap();
        assert_eq!((p.axis, p.ranges), (1, vec![(0, 300), (300, 300)]));
        let p = Parts::plan(8, 600, 2).unwrap();
        assert_eq!((p.axis, p.ranges), (0, vec![(0, 4), (4, 4)]));
        let p = Parts::plan(9, 256, 2).unwrap();
        assert_eq!((p.axis, p.ranges), (0, vec![(0, 4), (4, 5)]));
        let p = Parts::plan(1, 256, 2).unwrap();
        assert_eq!((p.axis, p.ranges), (1, vec![(0, 128), (128, 128)]));
    }

    #[test]
    fn no_split_where_it_cannot_pay_or_would_be_too_uneven() {
        assert_eq!(Parts::plan(1, 600, 1), None);
        assert_eq!(Parts::plan(1, 100, 2), None);
        assert_eq!(Parts::plan(1, 600, 4), None);
        assert_eq!(Parts::plan(2, 40, 2), None);
        assert_eq!(Parts::plan(3, 600, 2), None);
        assert_eq!(Parts::plan(5, 600, 2), None);
        assert_eq!(Parts::plan(3, 600, 4), None);
    }
}
