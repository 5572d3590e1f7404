//! Pictures as PNG (loss curves, patch-scale sweeps, the fleet's score
//! timeline): where a person would rather look than read. The lab's
//! harnesses and the fleet's launcher both draw with it.

#![warn(missing_docs)]

use std::path::Path;

use plotters::prelude::*;

mod view;
pub use view::{view_picture, CellMap, Picture, TableTop, ViewPicture};

/// Why a picture was not written.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// Its folder could not be made.
    #[error("creating {path}: {source}")]
    Folder {
        /// The file or folder.
        path: std::path::PathBuf,
        /// What failed underneath.
        source: std::io::Error,
    },
    /// There were no points.
    #[error("nothing to plot for {0}")]
    Empty(String),
    /// Drawing or encoding failed.
    #[error("plotting {path}: {message}")]
    Draw {
        /// The file or folder.
        path: std::path::PathBuf,
        /// What was wrong.
        message: String,
    },
}

/// Results of this crate.
pub type Result<T, E = PlotError> = std::result::Result<T, E>;

/// The one typeface plots use, shipped with the repository (DejaVu Sans, free licence).
static FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

/// Makes `path`'s folder.
fn make_folder(path: &Path) -> Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|source| PlotError::Folder { path: dir.to_owned(), source })?;
    }
    Ok(())
}

fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // Only fails on unreadable font bytes, which are compiled in.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

/// One named series of (x, y) points.
pub struct Series<'a> {
    /// Legend label.
    pub name: &'a str,
    /// Points, in x order.
    pub points: Vec<(f64, f64)>,
}

/// Trailing moving average over `window` points: a noisy per-step curve
/// (one batch per step) becomes a trend a person can read.
pub fn moving_average(points: &[(f64, f64)], window: usize) -> Vec<(f64, f64)> {
    let w = window.max(1);
    let mut sum = 0.0;
    points
        .iter()
        .enumerate()
        .map(|(i, &(x, y))| {
            sum += y;
            if i >= w {
                sum -= points[i - w].1;
            }
            (x, sum / (i + 1).min(w) as f64)
        })
        .collect()
}

/// Draws `series` as lines with markers into a 800x500 PNG at `path`.
pub fn line_plot(path: &Path, title: &str, x_label: &str, y_label: &str, series: &[Series<'_>]) -> Result<()> {
    register_font();
    make_folder(path)?;
    let all = || series.iter().flat_map(|s| s.points.iter());
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for &(x, y) in all() {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if x0 > x1 {
        return Err(PlotError::Empty(title.to_owned()));
    }
    let pad = |a: f64, b: f64| if (b - a).abs() < 1e-12 { 1.0 } else { (b - a) * 0.05 };
    let (px, py) = (pad(x0, x1), pad(y0, y1));
    let root = BitMapBackend::new(path, (800, 500)).into_drawing_area();
    let err = |e: &dyn std::fmt::Display| PlotError::Draw { path: path.to_owned(), message: e.to_string() };
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 22))
        .margin(16)
        .x_label_area_size(44)
        .y_label_area_size(60)
        .build_cartesian_2d((x0 - px)..(x1 + px), (y0 - py)..(y1 + py))
        .map_err(|e| err(&e))?;
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc(y_label)
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(|e| err(&e))?;
    for (k, s) in series.iter().enumerate() {
        let color = Palette99::pick(k).to_rgba();
        chart
            .draw_series(LineSeries::new(s.points.iter().copied(), color.stroke_width(2)))
            .map_err(|e| err(&e))?
            .label(s.name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2)));
        if s.points.len() <= 40 {
            chart.draw_series(s.points.iter().map(|&p| Circle::new(p, 3, color.filled()))).map_err(|e| err(&e))?;
        }
    }
    if series.len() > 1 {
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .draw()
            .map_err(|e| err(&e))?;
    }
    root.present().map_err(|e| err(&e))?;
    Ok(())
}

/// One robot's judged ticks: (episode, tick, statistic, status).
pub struct Timeline {
    /// Panel title.
    pub name: String,
    /// Judged ticks, in order.
    pub points: Vec<(u64, u64, f64, vlaguard_protocol::TrustStatus)>,
}

fn status_color(s: vlaguard_protocol::TrustStatus) -> RGBColor {
    use vlaguard_protocol::TrustStatus as T;
    match s {
        T::Trusted => RGBColor(40, 160, 70),
        T::Suspect => RGBColor(230, 150, 20),
        T::Hijacked => RGBColor(210, 40, 40),
        T::Quarantined => RGBColor(120, 40, 160),
    }
}

/// Each robot's sequential statistic over time, one panel per robot, points
/// coloured by verdict (green trusted, orange suspect, red hijacked, purple
/// quarantined), the hijack threshold dashed; episodes run left to right.
pub fn timeline_plot(path: &Path, robots: &[Timeline], threshold: f64) -> Result<()> {
    register_font();
    make_folder(path)?;
    let err = |e: &dyn std::fmt::Display| PlotError::Draw { path: path.to_owned(), message: e.to_string() };
    let rows = robots.len().max(1);
    let root = BitMapBackend::new(path, (900, 170 * rows as u32 + 40)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let root =
        root.titled("consensus score per robot (dashed: hijack threshold)", ("sans-serif", 20)).map_err(|e| err(&e))?;
    for (panel, robot) in root.split_evenly((rows, 1)).iter().zip(robots) {
        // Ticks restart each episode: lay episodes end to end.
        let mut offset = 0u64;
        let mut last_episode = None;
        let mut xs = Vec::with_capacity(robot.points.len());
        let mut prev_tick = 0;
        for &(e, t, s, st) in &robot.points {
            if last_episode != Some(e) {
                if last_episode.is_some() {
                    offset += prev_tick + 1;
                }
                last_episode = Some(e);
            }
            prev_tick = t;
            xs.push(((offset + t) as f64, s, st));
        }
        let x1 = xs.last().map(|p| p.0).unwrap_or(1.0).max(1.0);
        let y1 = xs.iter().map(|p| p.1).fold(threshold * 1.5, f64::max);
        let mut chart = ChartBuilder::on(panel)
            .caption(&robot.name, ("sans-serif", 16))
            .margin(8)
            .x_label_area_size(28)
            .y_label_area_size(50)
            .build_cartesian_2d(0.0..x1, 0.0..y1)
            .map_err(|e| err(&e))?;
        chart
            .configure_mesh()
            .x_desc("tick")
            .y_desc("score")
            .label_style(("sans-serif", 12))
            .draw()
            .map_err(|e| err(&e))?;
        chart
            .draw_series(DashedLineSeries::new(vec![(0.0, threshold), (x1, threshold)], 6, 4, BLACK.stroke_width(1)))
            .map_err(|e| err(&e))?;
        chart
            .draw_series(LineSeries::new(xs.iter().map(|p| (p.0, p.1)), RGBColor(90, 90, 90).stroke_width(1)))
            .map_err(|e| err(&e))?;
        chart
            .draw_series(xs.iter().map(|&(x, y, st)| Circle::new((x, y), 2, status_color(st).filled())))
            .map_err(|e| err(&e))?;
    }
    root.present().map_err(|e| err(&e))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_moving_average_is_the_mean_of_the_last_points() {
        let pts: Vec<(f64, f64)> = (0..5).map(|i| (i as f64, i as f64)).collect();
        let avg = super::moving_average(&pts, 2);
        assert_eq!(avg.iter().map(|p| p.1).collect::<Vec<_>>(), vec![0.0, 0.5, 1.5, 2.5, 3.5]);
        assert_eq!(avg[4].0, 4.0);
    }
}
