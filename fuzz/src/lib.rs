//! Fuzzing of every parser of outside bytes — graph YAML, the Arrow IPC decoder and row
//! readers, `.npy` (numeric and object arrays), `.npz` clip files, the safe pickle reader, ustar
//! tars, MCAP recordings, safetensors checkpoints — on stable Rust, with no external fuzzer:
//! `stablehand-fuzz [TARGET…] --runs N` (release build) runs a campaign per target; the unit test
//! below is CI's short smoke of each. See `engine` for the mutations and what counts as a finding.

pub mod engine;
pub mod targets;

/// Single allocations above `engine::ALLOC_LIMIT` fail (and save their input) in every binary
/// that links this crate.
#[global_allocator]
static ALLOCATOR: engine::Guarded = engine::Guarded;

#[cfg(test)]
mod tests {
    use super::*;

    /// CI's smoke: every target's seeds parse, then 2,000 mutants: no panic, no slow input.
    #[test]
    fn every_target_survives_a_short_campaign() {
        let out =
            std::env::temp_dir().join(format!("stablehand-fuzz-smoke-{}", std::process::id()));
        for t in targets::ALL {
            for (i, seed) in (t.seeds)().iter().enumerate() {
                assert!((t.run)(seed), "{}: seed {i} is not accepted", t.name);
            }
            let r = engine::campaign(t, 2_000, 1, &out);
            assert!(
                r.executions >= 2_000,
                "{}: {} executions",
                t.name,
                r.executions
            );
            assert!(
                r.panics.is_empty(),
                "{}: {} panic(s), first: {:?}",
                t.name,
                r.panic_count,
                r.panics.first()
            );
            assert!(r.slow.is_empty(), "{}: slow inputs {:?}", t.name, r.slow);
        }
        let _ = std::fs::remove_dir_all(out);
    }

    #[test]
    fn the_mutator_changes_inputs_and_keeps_them_bounded() {
        let t = &targets::ALL[0];
        let seeds = (t.seeds)();
        let mut rng = stablehand_rng::Rng::new(3);
        let mut changed = 0;
        for _ in 0..200 {
            let mut x = seeds[0].clone();
            engine::mutate(&mut x, &mut rng, &seeds, t);
            changed += usize::from(x != seeds[0]);
            assert!(x.len() <= engine::MAX_LEN);
        }
        assert!(
            changed > 150,
            "only {changed} of 200 mutants differ from the seed"
        );
    }
}
