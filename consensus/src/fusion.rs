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
use vlaguard_protocol::{PositionEstimate, Vec3};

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
}

impl Default for FusionConfig {
    fn default() -> Self {
        Self { gate: 4.0, trust_rate: 0.05, min_trust: 0.5, max_sigma_m: 0.03 }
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
    let parts: Vec<(String, Matrix3<f64>, Vector3<f64>)> = estimates
        .iter()
        .filter_map(|(o, e)| Some((o.clone(), info(e)?, Vector3::from(e.position))))
        .collect();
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
            let Some(s) = (cov_others + parts[j].1.try_inverse().unwrap_or_else(Matrix3::identity)).try_inverse() else {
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
    pub fn filter(&self, estimates: Vec<(String, PositionEstimate)>, cfg: &FusionConfig) -> Vec<(String, PositionEstimate)> {
        let trusted: Vec<_> = estimates.iter().filter(|(o, _)| self.of(o) >= cfg.min_trust).cloned().collect();
        if trusted.is_empty() {
            estimates
        } else {
            trusted
        }
    }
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
        let est: Vec<_> = CAMERAS.iter().enumerate().map(|(i, c)| (format!("o{i}"), sighting(*c, truth, [0.0; 3]))).collect();
        let f = fuse(&est, &FusionConfig::default()).unwrap();
        for i in 0..3 {
            assert!((f.position[i] - truth[i]).abs() < 1e-3, "{:?}", f.position);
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
    fn two_observers_are_fused_without_judging() {
        let truth = [0.0, 0.0, 0.1];
        let est: Vec<_> = CAMERAS[..2].iter().enumerate().map(|(i, c)| (format!("o{i}"), sighting(*c, truth, [0.0; 3]))).collect();
        let f = fuse(&est, &FusionConfig::default()).unwrap();
        assert!(f.outliers.is_empty() && f.inliers.len() == 2);
        assert!((f.position[2] - 0.1).abs() < 1e-3);
        assert!(f.is_certain(&FusionConfig::default()), "two crossing rays fix a point: sigma {}", f.sigma_max());
        let one = fuse(&est[..1], &FusionConfig::default()).unwrap();
        assert!(!one.is_certain(&FusionConfig::default()), "one ray cannot: sigma {}", one.sigma_max());
    }
}
