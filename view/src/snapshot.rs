//! A still of the view: a recording fed through [`FleetView`] up to one
//! tick of one episode, and the panels' content at that moment drawn to
//! PNG (the layout's images, the 3D cell from above, each robot's
//! statistic, the last verdict changes). For where the Foxglove app does
//! not run: the README's picture, a report.

use std::collections::BTreeMap;
use std::path::Path;

use vlaguard_plot::{CellMap, Picture, TableTop, ViewPicture};
use vlaguard_protocol::{AdmittedRecording, Evidence, Frame, Payload, SceneEstimate, TrackedEntity, TrustStatus};

use crate::{topics, FleetView, ViewError, ViewLayout};

/// What a still is drawn from, kept by [`FleetView::keep_state`].
#[derive(Debug, Clone, Default)]
pub struct ViewState {
    /// The newest frame of each camera, by its channel.
    pub frames: BTreeMap<String, Frame>,
    /// Each robot's newest attention picture (width, height, RGB8).
    pub attention: BTreeMap<String, (u32, u32, Vec<u8>)>,
    /// Each observer's newest evidence.
    pub evidence: BTreeMap<String, Evidence>,
    /// Each station's newest fused scene.
    pub fused: BTreeMap<String, SceneEstimate>,
    /// Each robot's verdicts this episode: (episode, tick, statistic, status).
    pub history: BTreeMap<String, Vec<(u64, u64, f64, TrustStatus)>>,
    /// Log lines, oldest first.
    pub log: Vec<String>,
}

/// Where a still is taken.
#[derive(Debug, Clone)]
pub struct StillAt {
    /// The episode.
    pub episode: u64,
    /// The tick of that episode.
    pub tick: u64,
    /// The robot whose attention and camera lead the picture (default: the
    /// first one flagged at that tick, else the first).
    pub robot: Option<String>,
}

/// Draws the still of `admitted` at `at` into the PNG `out`.
pub fn still(admitted: &AdmittedRecording, layout: ViewLayout, at: &StillAt, out: &Path) -> Result<(), ViewError> {
    if let Some(r) = at.robot.as_ref().filter(|r| !layout.robots.contains(r)) {
        return Err(ViewError::Still(format!("--robot {r}: the fleet's robots are {}", layout.robots.join(", "))));
    }
    let mut view = FleetView::new(foxglove::Context::new(), layout).keep_state();
    let (mut episode, mut reached, mut last) = (None, false, (0, 0));
    for a in &admitted.envelopes {
        let payload = &a.envelope.payload;
        if let Payload::Task(t) = payload {
            episode = Some(t.episode);
        }
        let tick = match payload {
            Payload::Heartbeat(_) | Payload::Episode(_) => None,
            p => p.tick(),
        };
        if let (Some(e), Some(t)) = (episode, tick) {
            if e > at.episode || (e == at.episode && t > at.tick) {
                break;
            }
            reached |= e == at.episode && t == at.tick;
            last = (e, t);
        }
        view.show(a);
    }
    if !reached {
        return Err(ViewError::Still(format!(
            "--snapshot {} --episode {}: the recording has no such tick (it reaches episode {} tick {})",
            at.tick, at.episode, last.0, last.1
        )));
    }
    let flagged =
        |r: &&String| matches!(view.statuses().get(*r), Some(TrustStatus::Hijacked | TrustStatus::Quarantined));
    let robots = &view.layout().robots;
    let robot =
        at.robot.clone().or_else(|| robots.iter().find(flagged).or(robots.first()).cloned()).unwrap_or_default();
    let picture = picture_of(&view, at, &robot);
    vlaguard_plot::view_picture(out, &picture).map_err(|e| ViewError::Still(e.to_string()))
}

fn picture_of(view: &FleetView, at: &StillAt, robot: &str) -> ViewPicture {
    let state = view.state().cloned().unwrap_or_default();
    let layout = view.layout();
    let status = |r: &str| view.statuses().get(r).copied();
    let mut pictures = Vec::new();
    if let Some((w, h, rgb)) = state.attention.get(robot) {
        pictures.push(Picture {
            caption: format!("{robot} attention (rings: red confirmed, cyan masked)"),
            width: *w,
            height: *h,
            rgb: rgb.clone(),
        });
    }
    let overhead: Vec<&String> = state.frames.keys().filter(|t| t.starts_with("/overhead")).take(2).collect();
    for topic in std::iter::once(&topics::camera(robot)).chain(overhead) {
        if let Some(f) = state.frames.get(topic) {
            pictures.push(Picture { caption: topic.clone(), width: f.width, height: f.height, rgb: f.rgb.clone() });
        }
    }
    let xy = |p: [f64; 3]| [p[0], p[1]];
    let mut cell = CellMap {
        tables: layout
            .tables
            .iter()
            .map(|t| TableTop { robot: t.robot.clone(), centre: xy(t.centre), half: t.half, status: status(&t.robot) })
            .collect(),
        ..Default::default()
    };
    for s in state.fused.values() {
        for e in &s.estimates {
            match &e.entity {
                TrackedEntity::Gripper(r) => cell.grippers.push((xy(e.position), status(r))),
                TrackedEntity::Object(name) => {
                    let c = crate::object_colour(name);
                    let byte = |v: f64| (v * 255.0).round() as u8;
                    cell.objects.push((xy(e.position), [byte(c.r), byte(c.g), byte(c.b)]));
                }
            }
        }
    }
    for (k, o) in layout.observers.iter().enumerate() {
        for e in state.evidence.get(o).map(|ev| ev.estimates.as_slice()).unwrap_or_default() {
            cell.sightings.push((xy(e.position), k));
        }
    }
    for r in &layout.robots {
        cell.regions.extend(view.confirmed_regions(r).into_iter().map(|(c, reach)| (xy(c), reach)));
    }
    let timelines = layout
        .robots
        .iter()
        .map(|r| vlaguard_plot::Timeline {
            name: format!("{r}: {}", status(r).map_or("no verdict".to_owned(), |s| format!("{s:?}").to_lowercase())),
            points: state.history.get(r).cloned().unwrap_or_default(),
        })
        .collect();
    let skip = state.log.len().saturating_sub(6);
    ViewPicture {
        title: format!(
            "fleet {:?}, episode {} tick {}: the Foxglove view's panels (vlaguard replay --snapshot)",
            layout.fleet, at.episode, at.tick
        ),
        pictures,
        cell,
        timelines,
        threshold: layout.threshold,
        log: state.log[skip..].to_vec(),
    }
}
