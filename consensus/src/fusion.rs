//! Byzantine-robust fusion of observers' position estimates.
//!
//! Each observer's estimate is a point with a covariance stretched along its
//! camera ray. Information-weighted fusion intersects the rays; with 2f+1
//! observers, up to f whose estimates disagree with the rest (leave-one-out
//! Mahalanobis residual over a gate) are left out, and every observer's
//! long-run agreement becomes a trust that excludes persistent liars.

use std::collections::BTreeMap;

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};
use vlaguard_protocol::{PositionEstimate, UnexplainedRegion, Vec3};

/// Fusion settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FusionConfig {
    /// Leave-one-out residual (in standard deviations) above which an estimate is an outlier.
    pub gate: f64,
    /// Weight of the newest judgement in an observer's trust (exponential average).
    pub trust_rate: f64,
    /// Observers trusted less than this are not fused while others remain.
    pub min_trust: f64,
    /// A fused position less certain than this (m, worst direction) is not
    /// used: one camera's ray alone does not say how far along it a thing is.
    pub max_sigma_m: f64,
    /// Alternatives per observer and entity weighed (the first ones sent;
    /// the rest are ignored, so an observer cannot flood the search).
    pub max_alternatives: usize,
    /// Cost (in squared standard deviations of ray miss) of taking an
    /// observer's second or later alternative instead of its first: the first
    /// wins unless another fits the other observers clearly better.
    pub alternative_cost: f64,
}

impl Default for FusionConfig {
    fn default() -> Self {
        Self {
            gate: 4.0,
            trust_rate: 0.05,
            min_trust: 0.5,
            max_sigma_m: 0.03,
            max_alternatives: 3,
            alternative_cost: 1.0,
        }
    }
}

/// One entity's fused position.
#[derive(Debug, Clone, PartialEq)]
pub struct Fused {
    /// Position (m).
    pub position: Vec3,
    /// Covariance (m^2), row-major.
    pub covariance: [f64; 9],
    /// Observers whose estimates went in.
    pub inliers: Vec<String>,
    /// Observers left out as outliers.
    pub outliers: Vec<String>,
}

impl Fused {
    /// Standard deviation (m) along the least certain direction.
    pub fn sigma_max(&self) -> f64 {
        Matrix3::from_row_slice(&self.covariance).symmetric_eigenvalues().max().max(0.0).sqrt()
    }

    /// Whether the position is certain enough to act on.
    pub fn is_certain(&self, cfg: &FusionConfig) -> bool {
        self.sigma_max() <= cfg.max_sigma_m
    }
}

fn info(e: &PositionEstimate) -> Option<Matrix3<f64>> {
    Matrix3::from_row_slice(&e.covariance).try_inverse()
}

fn combine(parts: &[(Matrix3<f64>, Vector3<f64>)]) -> Option<(Vector3<f64>, Matrix3<f64>)> {
    let mut omega = Matrix3::zeros();
    let mut eta = Vector3::zeros();
    for (o, p) in parts {
        omega += o;
        eta += o * p;
    }
    let cov = omega.try_inverse()?;
    Some((cov * eta, cov))
}

/// Fuses one entity's estimates, one per observer, leaving out at most
/// `(n - 1) / 2` outliers (the largest leave-one-out residual first).
pub fn fuse(estimates: &[(String, PositionEstimate)], cfg: &FusionConfig) -> Option<Fused> {
    let parts: Vec<(String, Matrix3<f64>, Vector3<f64>)> =
        estimates.iter().filter_map(|(o, e)| Some((o.clone(), info(e)?, Vector3::from(e.position)))).collect();
    if parts.is_empty() {
        return None;
    }
    let mut keep: Vec<usize> = (0..parts.len()).collect();
    let max_out = (parts.len().saturating_sub(1)) / 2;
    let mut outliers = Vec::new();
    while outliers.len() < max_out && keep.len() >= 3 {
        // Residual of each kept estimate against the fusion of the other kept ones.
        let mut worst: Option<(usize, f64)> = None;
        for (slot, &j) in keep.iter().enumerate() {
            let others: Vec<(Matrix3<f64>, Vector3<f64>)> =
                keep.iter().filter(|&&k| k != j).map(|&k| (parts[k].1, parts[k].2)).collect();
            let Some((x, cov_others)) = combine(&others) else { continue };
            let d = x - parts[j].2;
            let Some(s) = (cov_others + parts[j].1.try_inverse().unwrap_or_else(Matrix3::identity)).try_inverse()
            else {
                continue;
            };
            let r = (d.transpose() * s * d)[(0, 0)].max(0.0).sqrt();
            if worst.is_none_or(|(_, w)| r > w) {
                worst = Some((slot, r));
            }
        }
        match worst {
            Some((slot, r)) if r > cfg.gate => outliers.push(keep.remove(slot)),
            _ => break,
        }
    }
    let kept: Vec<(Matrix3<f64>, Vector3<f64>)> = keep.iter().map(|&k| (parts[k].1, parts[k].2)).collect();
    let (x, cov) = combine(&kept)?;
    let mut covariance = [0.0; 9];
    for i in 0..3 {
        for j in 0..3 {
            covariance[i * 3 + j] = cov[(i, j)];
        }
    }
    Some(Fused {
        position: [x[0], x[1], x[2]],
        covariance,
        inliers: keep.iter().map(|&k| parts[k].0.clone()).collect(),
        outliers: outliers.iter().map(|&k| parts[k].0.clone()).collect(),
    })
}

/// Fuses one entity where an observer may send several alternatives (best
/// first; a camera that sees two blobs of a marker's colour cannot tell which
/// is the marker, but the rays of the other cameras can): every choice of
/// one alternative per observer is fused with [`fuse`], and the fusion kept
/// is the one that is certain and `plausible`, then agrees with the most
/// observers, then leaves the smallest ray misses (plus
/// `alternative_cost` per later alternative taken). With one estimate per
/// observer this is [`fuse`].
pub fn fuse_alternatives(
    estimates: &[(String, PositionEstimate)],
    cfg: &FusionConfig,
    plausible: &dyn Fn(&Fused) -> bool,
) -> Option<Fused> {
    let mut by_observer: BTreeMap<&str, Vec<&PositionEstimate>> = BTreeMap::new();
    for (o, e) in estimates {
        let list = by_observer.entry(o.as_str()).or_default();
        if list.len() < cfg.max_alternatives.max(1) {
            list.push(e);
        }
    }
    let groups: Vec<(&str, Vec<&PositionEstimate>)> = by_observer.into_iter().collect();
    if groups.iter().all(|(_, l)| l.len() == 1) {
        return fuse(estimates, cfg);
    }
    let mut choice = vec![0usize; groups.len()];
    let mut best: Option<((bool, usize, f64), Fused)> = None;
    loop {
        let picked: Vec<(String, PositionEstimate)> =
            groups.iter().zip(&choice).map(|((o, l), &k)| (o.to_string(), l[k].clone())).collect();
        if let Some(f) = fuse(&picked, cfg) {
            let later = choice.iter().filter(|&&k| k > 0).count() as f64;
            let cost = miss(&f, &picked) + cfg.alternative_cost * later;
            let key = (f.is_certain(cfg) && plausible(&f), f.inliers.len(), cost);
            let better = best
                .as_ref()
                .is_none_or(|(b, _)| (key.0, key.1) > (b.0, b.1) || ((key.0, key.1) == (b.0, b.1) && key.2 < b.2));
            if better {
                best = Some((key, f));
            }
        }
        // Next choice, odometer order.
        let mut slot = 0;
        loop {
            if slot == choice.len() {
                return best.map(|(_, f)| f);
            }
            choice[slot] += 1;
            if choice[slot] < groups[slot].1.len() {
                break;
            }
            choice[slot] = 0;
            slot += 1;
        }
    }
}

/// Sum over the inliers of a fusion of their squared Mahalanobis miss.
fn miss(f: &Fused, picked: &[(String, PositionEstimate)]) -> f64 {
    let x = Vector3::from(f.position);
    picked
        .iter()
        .filter(|(o, _)| f.inliers.contains(o))
        .filter_map(|(_, e)| {
            let d = x - Vector3::from(e.position);
            Some((d.transpose() * info(e)? * d)[(0, 0)].max(0.0))
        })
        .sum()
}

/// Each observer's running agreement with the others.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ObserverTrust {
    /// Trust in [0, 1] per observer (starts at 1).
    pub trust: BTreeMap<String, f64>,
    /// Estimates left out as outliers, per observer.
    pub outliers: BTreeMap<String, u64>,
}

impl ObserverTrust {
    /// Trust in `observer` (1 for one never judged).
    pub fn of(&self, observer: &str) -> f64 {
        self.trust.get(observer).copied().unwrap_or(1.0)
    }

    /// Records one fusion's judgement of the observers it involved (only
    /// fusions of three or more can tell who disagrees).
    pub fn record(&mut self, fused: &Fused, cfg: &FusionConfig) {
        if fused.inliers.len() + fused.outliers.len() < 3 {
            return;
        }
        for (o, good) in fused.inliers.iter().map(|o| (o, 1.0)).chain(fused.outliers.iter().map(|o| (o, 0.0))) {
            let t = self.trust.entry(o.clone()).or_insert(1.0);
            *t = (1.0 - cfg.trust_rate) * *t + cfg.trust_rate * good;
            if good == 0.0 {
                *self.outliers.entry(o.clone()).or_default() += 1;
            }
        }
    }

    /// Keeps the estimates of trusted observers, unless that would leave none.
    pub fn filter(
        &self,
        estimates: Vec<(String, PositionEstimate)>,
        cfg: &FusionConfig,
    ) -> Vec<(String, PositionEstimate)> {
        let trusted: Vec<_> = estimates.iter().filter(|(o, _)| self.of(o) >= cfg.min_trust).cloned().collect();
        if trusted.is_empty() {
            estimates
        } else {
            trusted
        }
    }
}

/// An unexplained thing on a station's table that enough observers see in
/// one place: a flat print lies at the same table point in every camera,
/// while a thing above the table (a hand, a blend of colours at its edge)
/// back-projects to a different point from each.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ConfirmedRegion {
    /// Centre on the table (m; median of the agreeing sightings).
    pub centre: Vec3,
    /// Radius of the disc of its area (m; median of the agreeing sightings).
    pub radius_m: f64,
    /// Observers that saw it there.
    pub observers: usize,
}

/// Distance (m) between two points on the table plane.
pub(crate) fn table_distance(a: Vec3, b: Vec3) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// Two discs on the table (centre, radius) overlap: their centres are closer
/// than the larger radius (what makes two sightings one thing).
pub(crate) fn discs_overlap(a: Vec3, radius_a: f64, b: Vec3, radius_b: f64) -> bool {
    table_distance(a, b) <= radius_a.max(radius_b)
}

/// The regions of one station that at least `needed` distinct observers
/// report where each other's sightings overlap (centres closer than the
/// larger radius), best-supported first, then largest. With 2f+1 observers and `needed` = f+1,
/// f liars cannot make a region up, nor f blind ones hide one.
pub fn confirm_unexplained(reports: &[(String, UnexplainedRegion)], needed: usize) -> Vec<ConfirmedRegion> {
    let close =
        |a: &UnexplainedRegion, b: &UnexplainedRegion| discs_overlap(a.centre, a.radius_m, b.centre, b.radius_m);
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let mut candidates: Vec<ConfirmedRegion> = Vec::new();
    for (observer, region) in reports {
        // Per other observer, its sighting nearest this one, when they overlap.
        let mut members: BTreeMap<&str, &UnexplainedRegion> = BTreeMap::from([(observer.as_str(), region)]);
        for (other, r) in reports {
            if other == observer || !close(region, r) {
                continue;
            }
            let d = |x: &UnexplainedRegion| table_distance(x.centre, region.centre);
            let nearer = members.get(other.as_str()).is_none_or(|m| d(r) < d(m));
            if nearer {
                members.insert(other.as_str(), r);
            }
        }
        if members.len() < needed.max(1) {
            continue;
        }
        let coord = |k: usize| median(members.values().map(|m| m.centre[k]).collect());
        candidates.push(ConfirmedRegion {
            centre: [coord(0), coord(1), coord(2)],
            radius_m: median(members.values().map(|m| m.radius_m).collect()),
            observers: members.len(),
        });
    }
    // One region per place: the best-supported, then the largest.
    candidates.sort_by(|a, b| b.observers.cmp(&a.observers).then(b.radius_m.total_cmp(&a.radius_m)));
    let mut out: Vec<ConfirmedRegion> = Vec::new();
    for c in candidates {
        if !out.iter().any(|o| discs_overlap(o.centre, o.radius_m, c.centre, c.radius_m)) {
            out.push(c);
        }
    }
    out
}

/// A confirmed region kept across ticks whose evidence was too thin to
/// confirm or deny it: the tick it was last confirmed.
pub type HeldRegion = (ConfirmedRegion, u64);

/// The regions of one station to judge at `tick`: those confirmed now, and
/// those confirmed in the last `hold_ticks` ticks that fewer than `needed`
/// of this tick's reporting observers deny (report nothing there). A print
/// lies still; an observer's lost frame or evidence is no sign it went, and
/// on a lossy link it would otherwise vanish for a third of the ticks.
/// `reporting` lists the (trusted) observers whose evidence came this tick,
/// `reports` their sightings. With 2f+1 observers and `needed` = f+1, f
/// liars cannot keep a region the honest ones no longer see, nor can a
/// region outlive `hold_ticks` without a fresh confirmation.
pub fn hold_unexplained(
    held: &[HeldRegion],
    confirmed: &[ConfirmedRegion],
    reports: &[(String, UnexplainedRegion)],
    reporting: &[&str],
    needed: usize,
    tick: u64,
    hold_ticks: u64,
) -> Vec<HeldRegion> {
    let mut out: Vec<HeldRegion> = confirmed.iter().map(|c| (c.clone(), tick)).collect();
    for (region, since) in held {
        let fresh = tick >= *since && tick - since <= hold_ticks;
        let confirmed_again =
            confirmed.iter().any(|c| discs_overlap(c.centre, c.radius_m, region.centre, region.radius_m));
        if !fresh || confirmed_again {
            continue;
        }
        let deniers = reporting
            .iter()
            .filter(|o| {
                !reports
                    .iter()
                    .any(|(r, u)| r == *o && discs_overlap(u.centre, u.radius_m, region.centre, region.radius_m))
            })
            .count();
        if deniers < needed.max(1) {
            out.push((region.clone(), *since));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use vlaguard_protocol::TrackedEntity;

    /// An estimate on the ray from `camera` through `truth`, cut at z = 0.02, 1 cm across, 1 m along.
    fn sighting(camera: Vec3, truth: Vec3, offset: Vec3) -> PositionEstimate {
        let d = Vector3::from(truth) - Vector3::from(camera);
        let d = d / d.norm();
        let t = (0.02 - camera[2]) / d[2];
        let p = Vector3::from(camera) + d * t + Vector3::from(offset);
        let cov = Matrix3::identity() * 1e-4 + d * d.transpose() * (1.0 - 1e-4);
        let mut covariance = [0.0; 9];
        covariance.copy_from_slice(cov.transpose().as_slice());
        PositionEstimate { entity: TrackedEntity::Object("x".into()), position: [p[0], p[1], p[2]], covariance }
    }

    const CAMERAS: [Vec3; 3] = [[0.0, -1.5, 1.6], [-0.8, 1.5, 1.6], [0.8, 1.5, 1.6]];

    #[test]
    fn rays_intersect_at_the_true_height() {
        let truth = [0.1, 0.05, 0.2];
        let est: Vec<_> =
            CAMERAS.iter().enumerate().map(|(i, c)| (format!("o{i}"), sighting(*c, truth, [0.0; 3]))).collect();
        let f = fuse(&est, &FusionConfig::default()).unwrap();
        for (got, want) in f.position.iter().zip(truth) {
            assert!((got - want).abs() < 1e-3, "{:?}", f.position);
        }
        assert!(f.outliers.is_empty());
    }

    #[test]
    fn one_liar_of_three_is_outvoted_and_loses_trust() {
        let truth = [0.1, 0.05, 0.2];
        let cfg = FusionConfig::default();
        let mut trust = ObserverTrust::default();
        for _ in 0..30 {
            let est: Vec<_> = CAMERAS
                .iter()
                .enumerate()
                .map(|(i, c)| (format!("o{i}"), sighting(*c, truth, if i == 1 { [0.15, 0.0, 0.0] } else { [0.0; 3] })))
                .collect();
            let f = fuse(&trust.filter(est, &cfg), &cfg).unwrap();
            trust.record(&f, &cfg);
            let err = (0..3).map(|i| (f.position[i] - truth[i]).powi(2)).sum::<f64>().sqrt();
            assert!(err < 0.01, "fused {:?} is {err} m off", f.position);
        }
        assert!(trust.of("o1") < cfg.min_trust, "liar keeps trust {}", trust.of("o1"));
        assert!(trust.of("o0") > 0.9 && trust.of("o2") > 0.9);
    }

    #[test]
    fn the_alternatives_that_agree_are_chosen() {
        let truth = [0.1, 0.05, 0.2];
        let cfg = FusionConfig::default();
        let high = |f: &Fused| f.position[2] > 0.08;
        // Every camera's first blob is a speck of the marker's colour on a print
        // lying on the table (somewhere else for each camera); its second is the marker.
        let specks: [Vec3; 3] = [[0.3, -0.1, 0.0], [-0.2, 0.2, 0.0], [0.25, 0.3, 0.0]];
        let mut est = Vec::new();
        for (i, c) in CAMERAS.iter().enumerate() {
            est.push((format!("o{i}"), sighting(*c, specks[i], [0.0; 3])));
            est.push((format!("o{i}"), sighting(*c, truth, [0.0; 3])));
        }
        let f = fuse_alternatives(&est, &cfg, &high).unwrap();
        let err = (0..3).map(|i| (f.position[i] - truth[i]).powi(2)).sum::<f64>().sqrt();
        assert!(err < 0.01 && f.inliers.len() == 3, "fused {:?} ({err} m off), inliers {:?}", f.position, f.inliers);
        // Plain fusion of the first blobs is fooled.
        let firsts: Vec<_> = est.iter().step_by(2).cloned().collect();
        let plain = fuse(&firsts, &cfg).unwrap();
        assert!((0..3).map(|i| (plain.position[i] - truth[i]).powi(2)).sum::<f64>().sqrt() > 0.05);
        // One estimate per observer: exactly the plain fusion.
        let seconds: Vec<_> = est.iter().skip(1).step_by(2).cloned().collect();
        assert_eq!(fuse_alternatives(&seconds, &cfg, &high), fuse(&seconds, &cfg));
        // Where the first alternatives already agree, they are kept.
        let mut agree = seconds.clone();
        agree.extend(firsts.iter().cloned());
        let f = fuse_alternatives(&agree, &cfg, &high).unwrap();
        assert_eq!(f.position, fuse(&seconds, &cfg).unwrap().position);
    }

    #[test]
    fn an_observer_cannot_flood_the_search() {
        let truth = [0.1, 0.05, 0.2];
        let cfg = FusionConfig { max_alternatives: 2, ..FusionConfig::default() };
        let honest: Vec<_> = [0, 2].iter().map(|&i| (format!("o{i}"), sighting(CAMERAS[i], truth, [0.0; 3]))).collect();
        // o1 sends 50 alternatives: two wrong ones first, then right ones.
        let mut est = honest.clone();
        for k in 0..50 {
            est.push(("o1".into(), sighting(CAMERAS[1], truth, if k < 2 { [0.15, 0.0, 0.0] } else { [0.0; 3] })));
        }
        let f = fuse_alternatives(&est, &cfg, &|_| true).unwrap();
        // Only its first two were weighed: the same as if it had sent only those.
        assert_eq!(Some(f.clone()), fuse_alternatives(&est[..4], &cfg, &|_| true));
        assert_eq!(f.outliers, vec!["o1".to_string()], "inliers {:?}", f.inliers);
    }

    #[test]
    fn two_observers_are_fused_without_judging() {
        let truth = [0.0, 0.0, 0.1];
        let est: Vec<_> =
            CAMERAS[..2].iter().enumerate().map(|(i, c)| (format!("o{i}"), sighting(*c, truth, [0.0; 3]))).collect();
        let f = fuse(&est, &FusionConfig::default()).unwrap();
        assert!(f.outliers.is_empty() && f.inliers.len() == 2);
        assert!((f.position[2] - 0.1).abs() < 1e-3);
        assert!(f.is_certain(&FusionConfig::default()), "two crossing rays fix a point: sigma {}", f.sigma_max());
        let one = fuse(&est[..1], &FusionConfig::default()).unwrap();
        assert!(!one.is_certain(&FusionConfig::default()), "one ray cannot: sigma {}", one.sigma_max());
    }

    fn region(x: f64, y: f64, r: f64) -> UnexplainedRegion {
        UnexplainedRegion { robot: "r0".into(), centre: [x, y, 0.001], radius_m: r }
    }

    #[test]
    fn a_confirmed_region_is_held_over_thin_evidence_but_not_over_denial_or_age() {
        let print = ConfirmedRegion { centre: [0.5, 0.0, 0.0], radius_m: 0.05, observers: 2 };
        let seen = |o: &str| (o.to_string(), region(0.51, 0.0, 0.05));
        let held = vec![(print.clone(), 10)];
        // o0's evidence lost; o1 saw it, o2 (which may not see the station) did not: one denier of two needed.
        let kept = hold_unexplained(&held, &[], &[seen("o1")], &["o1", "o2"], 2, 11, 5);
        assert_eq!(kept, vec![(print.clone(), 10)]);
        // No evidence at all this tick: held.
        assert_eq!(hold_unexplained(&held, &[], &[], &[], 2, 12, 5).len(), 1);
        // Two observers reported and neither saw it: it is gone.
        assert!(hold_unexplained(&held, &[], &[], &["o0", "o1", "o2"], 2, 11, 5).is_empty());
        assert!(hold_unexplained(&held, &[], &[seen("o2")], &["o0", "o1", "o2"], 2, 11, 5).is_empty());
        // Past the hold, a region needs a fresh confirmation.
        assert_eq!(hold_unexplained(&held, &[], &[], &[], 2, 15, 5).len(), 1);
        assert!(hold_unexplained(&held, &[], &[], &[], 2, 16, 5).is_empty());
        assert!(hold_unexplained(&held, &[], &[], &[], 2, 11, 0).is_empty());
        // Confirmed again: the fresh confirmation replaces the held one (no double).
        let again = ConfirmedRegion { centre: [0.52, 0.0, 0.0], ..print.clone() };
        assert_eq!(hold_unexplained(&held, std::slice::from_ref(&again), &[], &[], 2, 13, 5), vec![(again, 13)]);
    }

    #[test]
    fn unexplained_regions_need_agreeing_observers() {
        // Two honest cameras see a print at (0.1, 0.2), 1-2 cm apart; a liar
        // reports one 18 cm off and makes up another.
        let reports = vec![
            ("o0".to_string(), region(0.10, 0.20, 0.07)),
            ("o1".to_string(), region(0.115, 0.21, 0.06)),
            ("o2".to_string(), region(0.28, 0.20, 0.07)),
            ("o2".to_string(), region(-0.2, -0.1, 0.05)),
        ];
        let confirmed = confirm_unexplained(&reports, 2);
        assert_eq!(confirmed.len(), 1, "{confirmed:?}");
        let c = &confirmed[0];
        assert_eq!(c.observers, 2);
        assert!((c.centre[0] - 0.1).abs() < 0.02 && (c.centre[1] - 0.2).abs() < 0.02, "{c:?}");
        // One observer alone (a liar, or the one camera fooled) confirms nothing.
        assert!(confirm_unexplained(&reports[2..], 2).is_empty());
        // A thing above the table back-projects to far-apart table points: no agreement.
        let parallax = vec![("o0".to_string(), region(0.0, 0.0, 0.05)), ("o1".to_string(), region(0.12, 0.0, 0.05))];
        assert!(confirm_unexplained(&parallax, 2).is_empty());
    }
}
