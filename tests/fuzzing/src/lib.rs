//! Byte mutations for the parsers' fuzz tests (every crate's): a real file, changed by a list
//! of edits that `proptest` generates and shrinks. A crate of its own that only tests depend
//! on, so every crate's tests mutate inputs the same way and no build of the binary compiles
//! proptest.

/// One edit of an input: where (taken modulo the length) and what.
#[derive(Clone, Debug)]
pub enum Edit {
    /// Set the byte at `at` to `to`.
    Set { at: usize, to: u8 },
    /// Flip one bit of the byte at `at`.
    Flip { at: usize, bit: u8 },
    /// Insert `bytes` before `at`.
    Insert { at: usize, bytes: Vec<u8> },
    /// Remove up to `len` bytes from `at`.
    Remove { at: usize, len: usize },
    /// Repeat the `len` bytes from `at`, `times` times (long lines, many fields).
    Repeat { at: usize, len: usize, times: usize },
    /// Cut the input at `at`.
    Truncate { at: usize },
}

/// Bytes that parsers treat specially: digits, signs, quotes, brackets, separators, UTF-8
/// lead bytes, and the frames' field codes.
pub const INTERESTING: &[u8] = b"0123456789-+.eE\"'{}[]:,\n\r\t \\/#%\x00\x01\x02\xff\xc3\xe2";

/// `seed` with `edits` applied in order. Total for any input: never panics.
pub fn mutate(seed: &[u8], edits: &[Edit]) -> Vec<u8> {
    let mut out = seed.to_vec();
    for e in edits {
        let n = out.len();
        let pos = |at: usize| if n == 0 { 0 } else { at % (n + 1) };
        match e {
            Edit::Set { at, to } if n > 0 => out[at % n] = *to,
            Edit::Flip { at, bit } if n > 0 => out[at % n] ^= 1 << (bit % 8),
            Edit::Insert { at, bytes } => {
                let p = pos(*at);
                out.splice(p..p, bytes.iter().copied());
            }
            Edit::Remove { at, len } if n > 0 => {
                let p = at % n;
                let end = (p + len).min(n);
                out.drain(p..end);
            }
            Edit::Repeat { at, len, times } if n > 0 => {
                let p = at % n;
                let end = (p + len.max(&1)).min(n);
                let chunk = out[p..end].to_vec();
                // Bounded growth: a test input stays under a few MB.
                let times = (*times).min((4 << 20) / chunk.len().max(1));
                for _ in 0..times {
                    out.splice(end..end, chunk.iter().copied());
                }
            }
            Edit::Truncate { at } => out.truncate(pos(*at)),
            _ => {}
        }
    }
    out
}

/// The edits proptest draws: up to eight, biased to the bytes parsers care about.
pub fn edits() -> impl proptest::strategy::Strategy<Value = Vec<Edit>> {
    use proptest::prelude::*;
    let byte = prop_oneof![
        3 => proptest::sample::select(INTERESTING),
        1 => any::<u8>(),
    ];
    let edit = prop_oneof![
        (any::<usize>(), byte.clone()).prop_map(|(at, to)| Edit::Set { at, to }),
        (any::<usize>(), 0u8..8).prop_map(|(at, bit)| Edit::Flip { at, bit }),
        (any::<usize>(), proptest::collection::vec(byte, 1..8))
            .prop_map(|(at, bytes)| Edit::Insert { at, bytes }),
        (any::<usize>(), 1usize..64).prop_map(|(at, len)| Edit::Remove { at, len }),
        (any::<usize>(), 1usize..32, 1usize..4096).prop_map(|(at, len, times)| Edit::Repeat {
            at,
            len,
            times
        }),
        any::<usize>().prop_map(|at| Edit::Truncate { at }),
    ];
    proptest::collection::vec(edit, 1..8)
}

/// Feed `parse` mutations of `seeds` (real files): 2,000 inputs from a fixed seed in a test
/// run, or `SCENE_LLM_FUZZ_CASES` from a random one (the soak, `scripts/fuzz_soak.sh`).
/// A panic fails with the smallest input proptest finds; errors are what parsers should give.
/// Returns how many inputs ran.
pub fn run(name: &str, seeds: &[Vec<u8>], parse: impl Fn(&[u8])) -> u32 {
    use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};
    let soak = std::env::var("SCENE_LLM_FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse::<u32>().ok());
    let config = Config {
        cases: soak.unwrap_or(2_000),
        failure_persistence: None,
        ..Config::default()
    };
    let mut runner = match soak {
        Some(_) => TestRunner::new(config.clone()),
        None => TestRunner::new_with_rng(
            config.clone(),
            TestRng::deterministic_rng(RngAlgorithm::ChaCha),
        ),
    };
    let strategy = (0..seeds.len().max(1), edits());
    let outcome = runner.run(&strategy, |(i, e)| {
        let input = mutate(seeds.get(i).map_or(&[][..], Vec::as_slice), &e);
        parse(&input);
        Ok(())
    });
    if let Err(e) = outcome {
        panic!("{name}: {e}");
    }
    eprintln!("fuzz {name}: {} inputs, none panicked", config.cases);
    config.cases
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn edits_do_what_they_say() {
        let s = b"abcdef";
        assert_eq!(mutate(s, &[Edit::Set { at: 7, to: b'X' }]), b"aXcdef");
        assert_eq!(mutate(s, &[Edit::Flip { at: 0, bit: 5 }]), b"Abcdef");
        assert_eq!(
            mutate(
                s,
                &[Edit::Insert {
                    at: 3,
                    bytes: b"--".to_vec()
                }]
            ),
            b"abc--def"
        );
        assert_eq!(mutate(s, &[Edit::Remove { at: 1, len: 2 }]), b"adef");
        assert_eq!(
            mutate(
                s,
                &[Edit::Repeat {
                    at: 0,
                    len: 2,
                    times: 2
                }]
            ),
            b"abababcdef"
        );
        assert_eq!(mutate(s, &[Edit::Truncate { at: 2 }]), b"ab");
        assert_eq!(
            mutate(
                b"",
                &[Edit::Set { at: 3, to: 1 }, Edit::Remove { at: 0, len: 9 }]
            ),
            b""
        );
    }
}
