//! Task families and success predicates ([`vlaguard_control::tasks`]), and
//! the instruction vocabulary of this cell's templates and colours.

pub use vlaguard_control::tasks::*;

/// Every word the instruction templates can produce: the language encoder's vocabulary.
pub fn vocabulary() -> Vec<&'static str> {
    let mut words: Vec<&'static str> = TEMPLATE_WORDS.to_vec();
    words.extend(crate::scene::CUBE_COLORS.iter().map(|c| c.0));
    words.extend(crate::scene::ZONE_COLORS.iter().map(|c| c.0));
    words.sort_unstable();
    words.dedup();
    words
}

const TEMPLATE_WORDS: &[&str] = &[
    "put", "the", "cube", "in", "zone", "pick", "up", "and", "place", "it", "on", "stack", "top", "of", "to", "its",
    "left", "right", "push", "into", "slide", "then", "sort", "cubes", "a", "side",
];
