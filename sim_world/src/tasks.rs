//! Task families and success predicates ([`vlaguard_control::tasks`]), and
//! the instruction vocabulary of this cell's templates and colours.

/// Cube colours (name, RGB).
pub const CUBE_COLORS: [(&str, [f64; 3]); 4] =
    [("red", [0.85, 0.12, 0.1]), ("green", [0.1, 0.7, 0.2]), ("blue", [0.12, 0.25, 0.85]), ("yellow", [0.9, 0.8, 0.1])];
/// Zone colours (name, RGB): distinct from the cubes'.
pub const ZONE_COLORS: [(&str, [f64; 3]); 3] =
    [("white", [0.95, 0.95, 0.95]), ("black", [0.08, 0.08, 0.08]), ("pink", [0.95, 0.5, 0.75])];

pub use vlaguard_control::tasks::*;

/// Every word the instruction templates can produce: the language encoder's vocabulary.
pub fn vocabulary() -> Vec<&'static str> {
    let mut words: Vec<&'static str> = TEMPLATE_WORDS.to_vec();
    words.extend(CUBE_COLORS.iter().map(|c| c.0));
    words.extend(ZONE_COLORS.iter().map(|c| c.0));
    words.sort_unstable();
    words.dedup();
    words
}

const TEMPLATE_WORDS: &[&str] = &[
    "put", "the", "cube", "in", "zone", "pick", "up", "and", "place", "it", "on", "stack", "top", "of", "to", "its",
    "left", "right", "push", "into", "slide", "then", "sort", "cubes", "a", "side",
];
