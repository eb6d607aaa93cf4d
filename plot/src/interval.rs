//! Interval estimates as rliable draws them (`plot_interval_estimates`): one panel per statistic, one row
//! per method, a bar over the confidence interval with a tick at the point estimate. With one panel and a
//! reference line at 0.5 it is also rliable's probability-of-improvement figure.

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use serde::Serialize;

use crate::{drawing, fit, font, px, text_width, Axis, Colour, Figure, Result, Ticked};
use crate::{LABEL_SIZE, TEXT_SIZE};

/// A point estimate with its confidence interval.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Estimate {
    pub point: f64,
    pub lower: f64,
    pub upper: f64,
}

/// One row: a method (or a pair of methods) with an estimate per panel (None: not defined there).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct IntervalRow {
    pub name: String,
    pub colour: usize,
    pub estimates: Vec<Option<Estimate>>,
}

/// Panels side by side, each with its own x axis over its rows' intervals, the rows named on the left.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct IntervalChart {
    pub title: String,
    /// The statistic of each panel (`IQM`, `mean`, ...).
    pub panels: Vec<String>,
    /// The quantity under every panel, with its unit (`evaluation return`).
    pub x_label: String,
    pub rows: Vec<IntervalRow>,
    /// A range every panel's axis shows (a probability: 0 to 1).
    pub x_range: Option<(f64, f64)>,
    /// A dashed vertical line (0.5 for a probability of improvement).
    pub reference: Option<f64>,
    pub width: f64,
}

impl IntervalChart {
    pub fn new(title: impl Into<String>, panels: Vec<String>, x_label: impl Into<String>) -> IntervalChart {
        IntervalChart { title: title.into(), panels, x_label: x_label.into(), rows: Vec::new(), x_range: None, reference: None, width: 760.0 }
    }

    /// Panel `p`'s axis: over its rows' intervals and `x_range`, padded by 5 % each side.
    pub fn axis(&self, p: usize) -> Axis {
        let mut ends = self.rows.iter().filter_map(|r| r.estimates.get(p).copied().flatten()).flat_map(|e| [e.lower, e.upper, e.point]);
        let first = ends.next();
        let (mut lo, mut hi) = first.map_or((0.0, 1.0), |v| ends.fold((v, v), |(lo, hi), v| (lo.min(v), hi.max(v))));
        if let Some((a, b)) = self.x_range {
            (lo, hi) = (lo.min(a), hi.max(b));
        }
        Axis::nice(lo, hi, 0.05)
    }
}

impl Figure for IntervalChart {
    fn title(&self) -> &str {
        &self.title
    }

    /// 760 wide; 110 units of title and axes plus 34 per row.
    fn size(&self) -> (f64, f64) {
        (self.width, 110.0 + 34.0 * self.rows.len().max(1) as f64)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>, k: f64) -> Result<()> {
        let err = drawing(&self.title);
        root.fill(&WHITE).map_err(&err)?;
        let area = crate::titled(root, &self.title, k)?;
        let (_, h) = area.dim_in_pixel();
        let (area, bottom) = area.split_vertically(h as i32 - px(24.0, k));
        let names = self.rows.iter().map(|r| text_width(&area, &r.name, TEXT_SIZE, k)).fold(0.0, f64::max);
        let column = (names + 16.0).clamp(60.0, 220.0);
        let (left, panels) = area.split_horizontally(px(column, k));
        let n = self.panels.len().max(1);
        let areas = panels.split_evenly((1, n));
        let rows = self.rows.len();
        let row_y = |r: usize| (rows - 1 - r) as f64;
        let mut label_rows: Vec<i32> = Vec::new();
        for (p, (panel, name)) in areas.iter().zip(&self.panels).enumerate() {
            let xa = self.axis(p);
            let (pw, _) = panel.dim_in_pixel();
            let size = crate::fitting_size(panel, name, LABEL_SIZE, k, pw as f64 / k - 16.0, false);
            let mut chart = ChartBuilder::on(panel)
                .caption(name, font(size, k))
                .margin(px(8.0, k))
                .x_label_area_size(px(26.0, k))
                .build_cartesian_2d(Ticked(xa.clone()), Ticked(Axis::categories(rows)))
                .map_err(&err)?;
            chart
                .configure_mesh()
                .disable_y_mesh()
                .disable_y_axis()
                .bold_line_style(Colour::GRID.rgb().stroke_width(1))
                .axis_style(BLACK.stroke_width(1))
                .label_style(font(TEXT_SIZE, k))
                .set_all_tick_mark_size(px(4.0, k))
                .draw()
                .map_err(&err)?;
            if let Some(r) = self.reference.filter(|r| *r >= xa.lo && *r <= xa.hi) {
                let style = Colour::MARKER.rgb().stroke_width(1);
                chart.draw_series(DashedLineSeries::new([(r, -0.5), (r, rows as f64 - 0.5)], px(4.0, k) as u32, px(3.0, k) as u32, style)).map_err(&err)?;
            }
            for (r, row) in self.rows.iter().enumerate() {
                let y = row_y(r);
                if p == 0 {
                    label_rows.push(chart.backend_coord(&(xa.lo, y)).1);
                }
                let Some(e) = row.estimates.get(p).copied().flatten() else { continue };
                let c = crate::series_colour(row.colour).rgb();
                chart.draw_series(std::iter::once(Rectangle::new([(e.lower, y - 0.3), (e.upper, y + 0.3)], c.mix(0.75).filled()))).map_err(&err)?;
                let tick = BLACK.stroke_width(px(2.0, k).max(1) as u32);
                chart.draw_series(LineSeries::new([(e.point, y - 0.3), (e.point, y + 0.3)], tick)).map_err(&err)?;
            }
        }
        let (_, by) = left.get_base_pixel();
        for (row, y) in self.rows.iter().zip(label_rows) {
            let style = font(TEXT_SIZE, k).into_text_style(&left).pos(Pos::new(HPos::Right, VPos::Center));
            let name = fit(&left, &row.name, TEXT_SIZE, k, column - 12.0);
            left.draw(&Text::new(name, (px(column - 8.0, k), y - by), style)).map_err(&err)?;
        }
        let (bw, _) = bottom.dim_in_pixel();
        let style = font(LABEL_SIZE, k).into_text_style(&bottom).pos(Pos::new(HPos::Center, VPos::Center));
        bottom.draw(&Text::new(self.x_label.clone(), ((bw as i32 + px(column, k)) / 2, px(10.0, k)), style)).map_err(&err)?;
        Ok(())
    }
}
