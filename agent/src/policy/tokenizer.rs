//! Word-level tokenizer built from the instruction templates' vocabulary.
//! Unknown words map to `[UNK]`; nothing a user types can make it panic.

use serde::{Deserialize, Serialize};

/// Padding token id.
pub const PAD: i64 = 0;
/// Unknown-word token id.
pub const UNK: i64 = 1;

/// Maps words to ids.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Tokenizer {
    words: Vec<String>,
}

impl Tokenizer {
    /// A tokenizer over `words` (ids 2.. in this order; duplicates dropped).
    pub fn new<S: AsRef<str>>(words: &[S]) -> Self {
        let mut out: Vec<String> = Vec::new();
        for w in words {
            let w = w.as_ref().to_lowercase();
            if !out.contains(&w) {
                out.push(w);
            }
        }
        Self { words: out }
    }

    /// Tokens in the vocabulary, padding and unknown included.
    pub fn vocab_size(&self) -> i64 {
        self.words.len() as i64 + 2
    }

    /// Ids of `text`'s words (lower-cased, split on anything not a letter),
    /// cut or padded to `len`; and how many are real words.
    pub fn encode(&self, text: &str, len: usize) -> (Vec<i64>, usize) {
        let mut ids: Vec<i64> = text
            .split(|c: char| !c.is_alphabetic())
            .filter(|w| !w.is_empty())
            .map(|w| {
                let w = w.to_lowercase();
                self.words.iter().position(|v| *v == w).map(|i| i as i64 + 2).unwrap_or(UNK)
            })
            .take(len)
            .collect();
        let real = ids.len();
        ids.resize(len, PAD);
        (ids, real)
    }
}
