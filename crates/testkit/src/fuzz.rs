//! Fuzzing by mutation, as a proptest strategy: a valid sample, damaged the ways files, servers
//! and people damage input. Flipped bits, boundary words written over headers, tokens of the format
//! inserted, ranges cut out or repeated, and the end cut off.
//!
//! Proptest shrinks a failure to the fewest, smallest mutations, and the case count bounds the run
//! (`PROPTEST_CASES`; `cargo xtask test` raises it in its fuzz phase).

use proptest::prelude::*;
use proptest::sample::select;

/// Numbers that break lengths, rates and counts when written over a header word.
const BOUNDARY_WORDS: [u32; 10] = [0, 1, 2, 0x7F, 0x80, 0xFF, 0xFFFF, 0x7FFF_FFFF, 0x8000_0000, u32::MAX];

/// One change to a sample.
#[derive(Clone, Debug)]
enum Mutation {
    FlipBit {
        at: usize,
        bit: u8,
    },
    SetByte {
        at: usize,
        byte: u8,
    },
    /// A little-endian boundary word written over four bytes.
    Word {
        at: usize,
        word: u32,
    },
    /// A token of the format (or random bytes) inserted.
    Insert {
        at: usize,
        bytes: Vec<u8>,
    },
    Remove {
        at: usize,
        len: usize,
    },
    /// A range repeated back to back, to make inputs long.
    Repeat {
        at: usize,
        len: usize,
        times: usize,
    },
    Truncate {
        at: usize,
    },
}

impl Mutation {
    fn apply(&self, bytes: &mut Vec<u8>) {
        // Every position is taken modulo the sample as it is now (an empty one takes inserts only).
        let position = |at: &usize, bytes: &[u8]| at.checked_rem(bytes.len()).unwrap_or(0);
        match self {
            Mutation::FlipBit { at, bit } if !bytes.is_empty() => {
                let at = position(at, bytes);
                bytes[at] ^= 1 << (bit % 8);
            }
            Mutation::SetByte { at, byte } if !bytes.is_empty() => {
                let at = position(at, bytes);
                bytes[at] = *byte;
            }
            Mutation::Word { at, word } => {
                let at = position(at, bytes);
                let end = (at + 4).min(bytes.len());
                bytes.splice(at..end, word.to_le_bytes());
            }
            Mutation::Insert { at, bytes: inserted } => {
                let at = at % (bytes.len() + 1);
                bytes.splice(at..at, inserted.iter().copied());
            }
            Mutation::Remove { at, len } => {
                let at = position(at, bytes);
                let end = (at + len).min(bytes.len());
                bytes.drain(at..end);
            }
            Mutation::Repeat { at, len, times } => {
                let at = position(at, bytes);
                let range = bytes[at..(at + len).min(bytes.len())].to_vec();
                let copies = range.repeat(*times);
                bytes.splice(at..at, copies);
            }
            Mutation::Truncate { at } => {
                let at = position(at, bytes);
                bytes.truncate(at);
            }
            Mutation::FlipBit { .. } | Mutation::SetByte { .. } => {}
        }
    }
}

fn mutation(tokens: &'static [&'static [u8]]) -> impl Strategy<Value = Mutation> {
    let inserted = if tokens.is_empty() {
        proptest::collection::vec(any::<u8>(), 1..8).boxed()
    } else {
        prop_oneof![
            3 => select(tokens).prop_map(<[u8]>::to_vec),
            1 => proptest::collection::vec(any::<u8>(), 1..8),
        ]
        .boxed()
    };
    prop_oneof![
        (any::<usize>(), 0u8..8).prop_map(|(at, bit)| Mutation::FlipBit { at, bit }),
        (any::<usize>(), any::<u8>()).prop_map(|(at, byte)| Mutation::SetByte { at, byte }),
        (any::<usize>(), select(&BOUNDARY_WORDS[..])).prop_map(|(at, word)| Mutation::Word { at, word }),
        (any::<usize>(), inserted).prop_map(|(at, bytes)| Mutation::Insert { at, bytes }),
        (any::<usize>(), 1usize..64).prop_map(|(at, len)| Mutation::Remove { at, len }),
        (any::<usize>(), 1usize..32, 2usize..64).prop_map(|(at, len, times)| Mutation::Repeat { at, len, times }),
        any::<usize>().prop_map(|at| Mutation::Truncate { at }),
    ]
}

/// One of `samples`, with one to eight mutations; inserts draw from `tokens` (the format's words,
/// such as `"\"speak\":"` or `b"data"`) three times in four, from random bytes otherwise.
pub fn damaged(samples: Vec<Vec<u8>>, tokens: &'static [&'static [u8]]) -> impl Strategy<Value = Vec<u8>> {
    (select(samples), proptest::collection::vec(mutation(tokens), 1..=8)).prop_map(|(mut sample, mutations)| {
        for mutation in &mutations {
            mutation.apply(&mut sample);
        }
        sample
    })
}

/// [`damaged`] text: the bytes read as UTF-8, invalid sequences replaced.
pub fn damaged_text(samples: &[&str], tokens: &'static [&'static [u8]]) -> impl Strategy<Value = String> {
    let samples = samples.iter().map(|sample| sample.as_bytes().to_vec()).collect();
    damaged(samples, tokens).prop_map(|bytes| String::from_utf8_lossy(&bytes).into_owned())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_mutation_changes_the_sample_as_named() {
        let sample = b"RIFF0000WAVE".to_vec();
        let apply = |mutation: Mutation| {
            let mut bytes = sample.clone();
            mutation.apply(&mut bytes);
            bytes
        };
        assert_eq!(apply(Mutation::FlipBit { at: 0, bit: 0 })[0], b'R' ^ 1);
        assert_eq!(apply(Mutation::Word { at: 0, word: u32::MAX })[..4], [0xFF; 4]);
        assert_eq!(apply(Mutation::Insert { at: 0, bytes: b"x".to_vec() }), b"xRIFF0000WAVE");
        assert_eq!(apply(Mutation::Remove { at: 0, len: 4 }), b"0000WAVE");
        assert_eq!(apply(Mutation::Repeat { at: 0, len: 4, times: 2 }), b"RIFFRIFFRIFF0000WAVE");
        assert_eq!(apply(Mutation::Truncate { at: 0 }), b"");
        let mut empty = Vec::new();
        Mutation::FlipBit { at: 7, bit: 3 }.apply(&mut empty);
        Mutation::Remove { at: 7, len: 3 }.apply(&mut empty);
        assert!(empty.is_empty(), "nothing to change in nothing");
        Mutation::Insert { at: 7, bytes: b"ab".to_vec() }.apply(&mut empty);
        assert_eq!(empty, b"ab");
    }
}
