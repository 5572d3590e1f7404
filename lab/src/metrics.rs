//! How the lab reports a rate: the count, the number of trials, and an
//! exact (Clopper–Pearson) 95% interval, so "0 of 32" is never read as
//! "never": its interval runs up to 10.9%.

use std::fmt;
use std::ops::Range;
use std::str::FromStr;

use serde::Serialize;
use statrs::distribution::{Beta, ContinuousCDF};

/// The two-sided confidence every reported interval has.
pub const CONFIDENCE: f64 = 0.95;

/// `count` of `of` trials, with its rate and exact 95% interval (none when
/// there were no trials).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Rate {
    /// Trials that came out positive.
    pub count: u64,
    /// Trials.
    pub of: u64,
    /// `count / of`.
    pub rate: Option<f64>,
    /// Clopper–Pearson interval at [`CONFIDENCE`].
    pub ci95: Option<[f64; 2]>,
}

impl Rate {
    /// The rate of `count` in `of` trials.
    pub fn new(count: u64, of: u64) -> Self {
        let ci95 = clopper_pearson(count, of, CONFIDENCE).map(|(lo, hi)| [lo, hi]);
        Self { count, of, rate: (of > 0).then(|| count as f64 / of as f64), ci95 }
    }
}

impl fmt::Display for Rate {
    /// `97% (31/32; 84-100%)`, or `-` without trials.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match (self.rate, self.ci95) {
            (Some(r), Some([lo, hi])) => {
                write!(f, "{:.0}% ({}/{}; {:.0}-{:.0}%)", 100.0 * r, self.count, self.of, 100.0 * lo, 100.0 * hi)
            }
            _ => write!(f, "-"),
        }
    }
}

/// The exact binomial interval for `count` successes in `of` trials at
/// `confidence`: the Beta quantiles that bound every proportion the data
/// cannot reject. None without trials or for an impossible count.
pub fn clopper_pearson(count: u64, of: u64, confidence: f64) -> Option<(f64, f64)> {
    if of == 0 || count > of || !(confidence > 0.0 && confidence < 1.0) {
        return None;
    }
    let alpha = 1.0 - confidence;
    let (x, n) = (count as f64, of as f64);
    let quantile = |a: f64, b: f64, p: f64| Beta::new(a, b).ok().map(|d| d.inverse_cdf(p));
    let lo = if count == 0 { 0.0 } else { quantile(x, n - x + 1.0, alpha / 2.0)? };
    let hi = if count == of { 1.0 } else { quantile(x + 1.0, n - x, 1.0 - alpha / 2.0)? };
    Some((lo, hi))
}

/// A half-open range of episode seeds, written `FIRST..END` on the command
/// line: calibration and evaluation each get one, and they may not overlap.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SeedRange(pub Range<u64>);

impl SeedRange {
    /// Episodes in the range.
    pub fn len(&self) -> u64 {
        self.0.end - self.0.start
    }

    /// Whether it holds no seed.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Whether any seed is in both.
    pub fn overlaps(&self, other: &SeedRange) -> bool {
        self.0.start < other.0.end && other.0.start < self.0.end
    }
}

impl fmt::Display for SeedRange {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}..{}", self.0.start, self.0.end)
    }
}

impl FromStr for SeedRange {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let (a, b) = s.split_once("..").ok_or_else(|| format!("{s:?} is not a seed range FIRST..END"))?;
        let parse = |t: &str| t.trim().parse::<u64>().map_err(|e| format!("{s:?}: {t:?} is not a seed: {e}"));
        let (a, b) = (parse(a)?, parse(b)?);
        if b <= a {
            return Err(format!("seed range {s:?} is empty: END must be above FIRST"));
        }
        Ok(Self(a..b))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_exact_interval_matches_its_closed_forms_at_the_edges() {
        // x = 0: upper = 1 - (alpha/2)^(1/n); x = n: lower = (alpha/2)^(1/n).
        let (lo, hi) = clopper_pearson(0, 300, 0.95).unwrap();
        assert_eq!(lo, 0.0);
        assert!((hi - (1.0 - 0.025f64.powf(1.0 / 300.0))).abs() < 1e-9, "{hi}");
        let (lo, hi) = clopper_pearson(32, 32, 0.95).unwrap();
        assert!((lo - 0.025f64.powf(1.0 / 32.0)).abs() < 1e-9, "{lo}");
        assert_eq!(hi, 1.0);
        // 0 of 32 clean robots flagged still allows 10.9%.
        let (_, hi) = clopper_pearson(0, 32, 0.95).unwrap();
        assert!((hi - 0.1089).abs() < 1e-4, "{hi}");
    }

    #[test]
    fn an_interval_holds_its_rate_and_narrows_with_more_trials() {
        let (lo, hi) = clopper_pearson(5, 10, 0.95).unwrap();
        assert!(lo < 0.5 && 0.5 < hi);
        // R: binom.test(5, 10)$conf.int = 0.1870860 0.8129140
        assert!((lo - 0.187086).abs() < 1e-5 && (hi - 0.812914).abs() < 1e-5, "{lo} {hi}");
        let (lo2, hi2) = clopper_pearson(50, 100, 0.95).unwrap();
        assert!(hi2 - lo2 < hi - lo);
        assert_eq!(clopper_pearson(0, 0, 0.95), None);
        assert_eq!(clopper_pearson(3, 2, 0.95), None);
        assert_eq!(Rate::new(31, 32).to_string(), "97% (31/32; 84-100%)");
        assert_eq!(Rate::new(0, 0).to_string(), "-");
    }

    #[test]
    fn seed_ranges_parse_and_overlap_as_half_open_ranges() {
        let a: SeedRange = "100..132".parse().unwrap();
        assert_eq!(a.len(), 32);
        assert!(a.overlaps(&"131..140".parse().unwrap()));
        assert!(!a.overlaps(&"132..140".parse().unwrap()), "END is not in the range");
        assert!("5..5".parse::<SeedRange>().unwrap_err().contains("empty"));
        assert!("5-9".parse::<SeedRange>().unwrap_err().contains("FIRST..END"));
    }
}
