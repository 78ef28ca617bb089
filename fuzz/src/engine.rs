//! The fuzzing engine: mutation of valid seed inputs (bit flips, interesting integers, inserts,
//! deletions, duplications, splices between seeds, truncation, line shuffles for text) plus
//! insertion of each target's dictionary of format tokens (keys, opcodes, magic numbers), so
//! mutants keep enough structure to reach the deep parts of a parser. Every execution runs
//! under `catch_unwind`; a panic, an allocation over [`ALLOC_LIMIT`] or an execution slower
//! than [`SLOW`] is a finding, and its input is saved.

use stablehand_rng::Rng;
use std::alloc::{GlobalAlloc, Layout, System};
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

/// The largest single allocation a parser may ask for while fuzzed. A request above it is an
/// unbounded allocation (typically a length field trusted before it was checked): the input is
/// saved and the process aborts.
pub const ALLOC_LIMIT: usize = 512 << 20;
/// An execution slower than this is reported as a hang candidate.
pub const SLOW: Duration = Duration::from_secs(1);
/// Mutants are cut to this length.
pub const MAX_LEN: usize = 1 << 20;

/// Largest single allocation seen, and the input being executed (for the crash file).
static LARGEST: AtomicUsize = AtomicUsize::new(0);
static CURRENT: Mutex<Option<(PathBuf, Vec<u8>)>> = Mutex::new(None);
/// The message of the last panic, written by the campaign's panic hook.
static PANIC: Mutex<Option<String>> = Mutex::new(None);

/// The system allocator with a ceiling on single allocations.
pub struct Guarded;

// SAFETY: forwards to `System`; refuses (null) only requests above the limit.
unsafe impl GlobalAlloc for Guarded {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if layout.size() > ALLOC_LIMIT {
            oversize(layout.size());
            return std::ptr::null_mut();
        }
        LARGEST.fetch_max(layout.size(), Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if new_size > ALLOC_LIMIT {
            oversize(new_size);
            return std::ptr::null_mut();
        }
        LARGEST.fetch_max(new_size, Ordering::Relaxed);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

/// Save the input that asked for `bytes` before the allocation failure aborts the process.
fn oversize(bytes: usize) {
    if let Ok(Some((path, input))) = CURRENT.try_lock().map(|g| g.clone()) {
        let _ = std::fs::write(&path, input);
        eprintln!(
            "fuzz: an allocation of {bytes} bytes (over the {ALLOC_LIMIT}-byte limit); input saved to {}",
            path.display()
        );
    }
}

/// One parser under test.
pub struct Target {
    pub name: &'static str,
    /// Valid inputs of the format.
    pub seeds: fn() -> Vec<Vec<u8>>,
    /// Format tokens the mutator inserts.
    pub dictionary: &'static [&'static [u8]],
    /// Text formats also get line-level mutations.
    pub text: bool,
    /// Parse the bytes: `true` when they were accepted. Must return without panicking.
    pub run: fn(&[u8]) -> bool,
}

/// What one campaign found.
#[derive(Debug, Default)]
pub struct Report {
    pub executions: u64,
    pub seconds: f64,
    /// (message, saved input) of each panic, the first [`KEEP`] of them.
    pub panics: Vec<(String, PathBuf)>,
    pub panic_count: u64,
    pub slow: Vec<(Duration, PathBuf)>,
    pub slowest: Duration,
    pub largest_allocation: usize,
}

/// Findings kept with their inputs per campaign.
pub const KEEP: usize = 8;

const INTERESTING: [u64; 12] = [
    0,
    1,
    0x7f,
    0x80,
    0xff,
    0x7fff,
    0xffff,
    0x7fff_ffff,
    0xffff_ffff,
    0x8000_0000_0000_0000,
    u64::MAX,
    1 << 40,
];

fn below(rng: &mut Rng, n: usize) -> usize {
    (rng.next_u64() % n.max(1) as u64) as usize
}

/// Apply one to four random mutations to `data`.
pub fn mutate(data: &mut Vec<u8>, rng: &mut Rng, seeds: &[Vec<u8>], target: &Target) {
    for _ in 0..1 + below(rng, 4) {
        let len = data.len();
        match below(rng, if target.text { 12 } else { 10 }) {
            0 if len > 0 => {
                let i = below(rng, len);
                data[i] ^= 1 << below(rng, 8);
            }
            1 if len > 0 => {
                let i = below(rng, len);
                data[i] = INTERESTING[below(rng, 5)] as u8;
            }
            2 => {
                let at = below(rng, len + 1);
                let n = 1 + below(rng, 8);
                let bytes: Vec<u8> = (0..n).map(|_| rng.next_u64() as u8).collect();
                data.splice(at..at, bytes);
            }
            3 if len > 0 => {
                let a = below(rng, len);
                let b = (a + 1 + below(rng, 32)).min(len);
                data.drain(a..b);
            }
            4 if len > 0 => {
                let a = below(rng, len);
                let b = (a + 1 + below(rng, 64)).min(len);
                let copy = data[a..b].to_vec();
                let at = below(rng, len + 1);
                data.splice(at..at, copy);
            }
            5 if len >= 8 => {
                let v = INTERESTING[below(rng, INTERESTING.len())];
                let width = [2usize, 4, 8][below(rng, 3)];
                let at = below(rng, len - width + 1);
                let bytes = if rng.next_u64() & 1 == 0 {
                    v.to_le_bytes()
                } else {
                    v.to_be_bytes()
                };
                data[at..at + width].copy_from_slice(&bytes[..width]);
            }
            6 | 7 if !target.dictionary.is_empty() => {
                let token = target.dictionary[below(rng, target.dictionary.len())];
                let at = below(rng, len + 1);
                if below(rng, 2) == 0 || len == 0 {
                    data.splice(at..at, token.iter().copied());
                } else {
                    let end = (at + token.len()).min(len);
                    data.splice(at..end, token.iter().copied());
                }
            }
            8 if !seeds.is_empty() => {
                let other = &seeds[below(rng, seeds.len())];
                let cut = below(rng, len + 1);
                let from = below(rng, other.len() + 1);
                data.truncate(cut);
                data.extend_from_slice(&other[from..]);
            }
            9 if len > 0 => data.truncate(below(rng, len)),
            10 | 11 => mutate_lines(data, rng),
            _ => {}
        }
    }
    data.truncate(MAX_LEN);
}

/// Swap, duplicate or delete whole lines (text formats: YAML keeps its structure line by line).
fn mutate_lines(data: &mut Vec<u8>, rng: &mut Rng) {
    let mut lines: Vec<Vec<u8>> = data.split(|&b| b == b'\n').map(<[u8]>::to_vec).collect();
    if lines.len() < 2 {
        return;
    }
    let (a, b) = (below(rng, lines.len()), below(rng, lines.len()));
    match below(rng, 3) {
        0 => lines.swap(a, b),
        1 => {
            let l = lines[a].clone();
            lines.insert(b, l);
        }
        _ => {
            lines.remove(a);
        }
    }
    *data = lines.join(&b'\n');
}

/// Run `target` on `executions` mutants (seed `seed`), saving findings under `out`.
pub fn campaign(target: &Target, executions: u64, seed: u64, out: &Path) -> Report {
    let seeds = (target.seeds)();
    assert!(!seeds.is_empty(), "target {} has no seeds", target.name);
    let _ = std::fs::create_dir_all(out);
    let previous = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let loc = info
            .location()
            .map(|l| format!("{}:{}", l.file(), l.line()))
            .unwrap_or_default();
        let text = info
            .payload()
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| info.payload().downcast_ref::<String>().cloned())
            .unwrap_or_default();
        if let Ok(mut m) = PANIC.lock() {
            *m = Some(format!("{text} at {loc}"));
        }
    }));
    LARGEST.store(0, Ordering::Relaxed);
    let mut rng = Rng::new(seed);
    let mut report = Report::default();
    let start = Instant::now();
    // Every seed as it is first, then mutants.
    for i in 0..executions.max(seeds.len() as u64) {
        let mut input = seeds[i as usize % seeds.len()].clone();
        if i >= seeds.len() as u64 {
            mutate(&mut input, &mut rng, &seeds, target);
        }
        let crash = out.join(format!("{}-{i}.bin", target.name));
        if let Ok(mut c) = CURRENT.lock() {
            *c = Some((crash.clone(), input.clone()));
        }
        let t = Instant::now();
        let result = catch_unwind(AssertUnwindSafe(|| (target.run)(&input)));
        let took = t.elapsed();
        report.slowest = report.slowest.max(took);
        if took > SLOW && report.slow.len() < KEEP {
            let _ = std::fs::write(&crash, &input);
            report.slow.push((took, crash.clone()));
        }
        if result.is_err() {
            report.panic_count += 1;
            if report.panics.len() < KEEP {
                let _ = std::fs::write(&crash, &input);
                let m = PANIC
                    .lock()
                    .ok()
                    .and_then(|mut m| m.take())
                    .unwrap_or_default();
                report.panics.push((m, crash));
            }
        }
        report.executions += 1;
    }
    report.seconds = start.elapsed().as_secs_f64();
    report.largest_allocation = LARGEST.load(Ordering::Relaxed);
    if let Ok(mut c) = CURRENT.lock() {
        *c = None;
    }
    std::panic::set_hook(previous);
    report
}
