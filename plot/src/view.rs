//! A still of the fleet's Foxglove view, for where the Foxglove app does
//! not run (the README's picture, a report, a terminal over SSH): the same
//! panels' content, drawn from a recording at one tick.

use std::path::Path;

use plotters::prelude::*;
use vlaguard_protocol::TrustStatus;

use crate::{make_folder, register_font, status_color, PlotError, Result, Timeline};

/// An RGB8 image with its caption (a camera, an attention heat map).
pub struct Picture {
    /// What it shows.
    pub caption: String,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Row-major RGB8, top row first.
    pub rgb: Vec<u8>,
}

/// One table from above.
pub struct TableTop {
    /// Its robot.
    pub robot: String,
    /// Centre (x, y; m).
    pub centre: [f64; 2],
    /// Half extents (m).
    pub half: [f64; 2],
    /// Its robot's verdict.
    pub status: Option<TrustStatus>,
}

/// The cell from above: tables, what the observers and consensus place on
/// them, and the regions f+1 observers confirm.
#[derive(Default)]
pub struct CellMap {
    /// Each table.
    pub tables: Vec<TableTop>,
    /// Fused grippers: where, and the robot's verdict.
    pub grippers: Vec<([f64; 2], Option<TrustStatus>)>,
    /// Fused task objects: where, and their colour.
    pub objects: Vec<([f64; 2], [u8; 3])>,
    /// Each observer's own sightings: where, and the observer's index.
    pub sightings: Vec<([f64; 2], usize)>,
    /// Confirmed regions: centre and radius (m).
    pub regions: Vec<([f64; 2], f64)>,
}

/// Every panel of the still.
pub struct ViewPicture {
    /// The title (fleet, episode, tick).
    pub title: String,
    /// The images, left to right.
    pub pictures: Vec<Picture>,
    /// The cell from above.
    pub cell: CellMap,
    /// Each robot's statistic so far this episode.
    pub timelines: Vec<Timeline>,
    /// The detector's threshold.
    pub threshold: f64,
    /// The last log lines (verdict changes), oldest first.
    pub log: Vec<String>,
}

const OBSERVER_COLOURS: [RGBColor; 4] =
    [RGBColor(70, 150, 255), RGBColor(255, 140, 50), RGBColor(230, 80, 200), RGBColor(80, 220, 220)];

/// Draws `view` into the PNG `path`: the images along the top, the cell
/// from above and the statistics below, the log at the bottom.
pub fn view_picture(path: &Path, view: &ViewPicture) -> Result<()> {
    register_font();
    make_folder(path)?;
    let err = |e: &dyn std::fmt::Display| PlotError::Draw { path: path.to_owned(), message: e.to_string() };
    let root = BitMapBackend::new(path, (1400, 980)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let root = root.titled(&view.title, ("sans-serif", 22)).map_err(|e| err(&e))?;
    let (top, rest) = root.split_vertically(300);
    let (middle, bottom) = rest.split_vertically(rest.dim_in_pixel().1 - 130);
    // The images, each scaled to fit 256 px high, with its caption.
    let n = view.pictures.len().max(1);
    for (area, p) in top.split_evenly((1, n)).iter().zip(&view.pictures) {
        let (aw, _) = area.dim_in_pixel();
        let scale = (256 / p.height.max(1)).max(1).min(aw / p.width.max(1)).max(1);
        let (w, h) = (p.width * scale, p.height * scale);
        let x0 = (aw.saturating_sub(w) / 2) as i32;
        if p.rgb.len() == (p.width * p.height * 3) as usize {
            for y in 0..h {
                for x in 0..w {
                    let i = (((y / scale) * p.width + x / scale) * 3) as usize;
                    let c = RGBColor(p.rgb[i], p.rgb[i + 1], p.rgb[i + 2]);
                    area.draw_pixel((x0 + x as i32, 4 + y as i32), &c).map_err(|e| err(&e))?;
                }
            }
        }
        area.draw_text(&p.caption, &("sans-serif", 13).into_text_style(area), (x0, 266)).map_err(|e| err(&e))?;
    }
    let (left, right) = middle.split_horizontally(620);
    draw_cell(&left, &view.cell).map_err(|e| err(&e))?;
    let rows = view.timelines.len().max(1);
    for (panel, t) in right.split_evenly((rows, 1)).iter().zip(&view.timelines) {
        let x1 = t.points.iter().map(|p| p.1 as f64).fold(1.0, f64::max);
        let y1 = t.points.iter().map(|p| p.2).fold(view.threshold * 1.5, f64::max);
        let mut chart = ChartBuilder::on(panel)
            .caption(&t.name, ("sans-serif", 14))
            .margin(4)
            .x_label_area_size(20)
            .y_label_area_size(40)
            .build_cartesian_2d(0.0..x1, 0.0..y1)
            .map_err(|e| err(&e))?;
        chart.configure_mesh().label_style(("sans-serif", 11)).draw().map_err(|e| err(&e))?;
        chart
            .draw_series(DashedLineSeries::new(
                vec![(0.0, view.threshold), (x1, view.threshold)],
                6,
                4,
                BLACK.stroke_width(1),
            ))
            .map_err(|e| err(&e))?;
        chart
            .draw_series(t.points.iter().map(|&(_, x, y, st)| Circle::new((x as f64, y), 2, status_color(st).filled())))
            .map_err(|e| err(&e))?;
    }
    let style = ("sans-serif", 14).into_text_style(&bottom);
    for (k, line) in view.log.iter().enumerate() {
        let shown: String = line.chars().take(170).collect();
        bottom.draw_text(&shown, &style, (10, 8 + 18 * k as i32)).map_err(|e| err(&e))?;
    }
    root.present().map_err(|e| err(&e))?;
    Ok(())
}

/// The cell from above, metres on both axes.
fn draw_cell<DB: DrawingBackend>(area: &DrawingArea<DB, plotters::coord::Shift>, cell: &CellMap) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    let e = |x: &dyn std::fmt::Display| x.to_string();
    let xs = cell.tables.iter().flat_map(|t| [t.centre[0] - t.half[0], t.centre[0] + t.half[0]]);
    let ys = cell.tables.iter().flat_map(|t| [t.centre[1] - t.half[1], t.centre[1] + t.half[1]]);
    let (x0, x1) = xs.fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(v), b.max(v)));
    let (y0, y1) = ys.fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(v), b.max(v)));
    let (x0, x1, y0, y1) = if x0 < x1 { (x0 - 0.1, x1 + 0.1, y0 - 0.1, y1 + 0.1) } else { (-1.0, 1.0, -1.0, 1.0) };
    let mut chart = ChartBuilder::on(area)
        .caption("the cell from above (m): fused grippers in their verdict's colour, observers' sightings, confirmed regions in red", ("sans-serif", 13))
        .margin(6)
        .x_label_area_size(20)
        .y_label_area_size(36)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(|x| e(&x))?;
    chart.configure_mesh().disable_mesh().label_style(("sans-serif", 11)).draw().map_err(|x| e(&x))?;
    for TableTop { robot, centre: c, half: h, status: st } in &cell.tables {
        let rect = [(c[0] - h[0], c[1] - h[1]), (c[0] + h[0], c[1] + h[1])];
        chart.draw_series([Rectangle::new(rect, RGBColor(225, 218, 200).filled())]).map_err(|x| e(&x))?;
        let colour = st.map_or(RGBColor(120, 120, 120), status_color);
        chart.draw_series([Rectangle::new(rect, colour.stroke_width(3))]).map_err(|x| e(&x))?;
        let label = format!("{robot} {}", st.map_or("-".to_owned(), |s| format!("{s:?}").to_lowercase()));
        chart
            .draw_series([Text::new(label, (c[0] - h[0] + 0.02, c[1] + h[1] - 0.02), ("sans-serif", 14).into_font())])
            .map_err(|x| e(&x))?;
    }
    for (c, r) in &cell.regions {
        let ring: Vec<(f64, f64)> = (0..=36)
            .map(|k| {
                let t = f64::from(k) * std::f64::consts::TAU / 36.0;
                (c[0] + r * t.cos(), c[1] + r * t.sin())
            })
            .collect();
        chart.draw_series([PathElement::new(ring, RGBColor(230, 20, 20).stroke_width(2))]).map_err(|x| e(&x))?;
    }
    chart
        .draw_series(
            cell.sightings.iter().map(|(p, k)| {
                Circle::new((p[0], p[1]), 3, OBSERVER_COLOURS[k % OBSERVER_COLOURS.len()].stroke_width(1))
            }),
        )
        .map_err(|x| e(&x))?;
    chart
        .draw_series(
            cell.objects.iter().map(|(p, c)| Circle::new((p[0], p[1]), 5, RGBColor(c[0], c[1], c[2]).filled())),
        )
        .map_err(|x| e(&x))?;
    chart
        .draw_series(
            cell.grippers
                .iter()
                .map(|(p, st)| Circle::new((p[0], p[1]), 8, st.map_or(RGBColor(120, 120, 120), status_color).filled())),
        )
        .map_err(|x| e(&x))?;
    Ok(())
}
