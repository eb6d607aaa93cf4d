//! Grouped bar charts: one group per category, one bar per series in each (the warm-up choices per kind of
//! arriving task).

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use serde::Serialize;

use crate::{axes_chart, draw_legend, drawing, fit, font, px, Axis, Figure, LegendEntry, Result};
use crate::TEXT_SIZE;

/// One series of a [`BarChart`]: its legend name, colour index and a value per category (missing ones 0).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct BarSeries {
    pub name: String,
    pub colour: usize,
    pub values: Vec<f64>,
}

/// A grouped bar chart: bars from 0 to the value, nice y ticks with a light grid, category names under
/// their groups, a legend on the right.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct BarChart {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub categories: Vec<String>,
    pub series: Vec<BarSeries>,
    /// A range the y axis always shows (shares: 0 to 1).
    pub y_range: Option<(f64, f64)>,
    /// Size in SVG units (760 x 400 by default).
    pub width: f64,
    pub height: f64,
}

impl BarChart {
    pub fn new(title: impl Into<String>, x_label: impl Into<String>, y_label: impl Into<String>, categories: Vec<String>) -> BarChart {
        BarChart {
            title: title.into(),
            x_label: x_label.into(),
            y_label: y_label.into(),
            categories,
            series: Vec::new(),
            y_range: None,
            width: 760.0,
            height: 400.0,
        }
    }

    /// Adds a series with the next colour.
    pub fn series(mut self, name: impl Into<String>, values: Vec<f64>) -> BarChart {
        let colour = self.series.len();
        self.series.push(BarSeries { name: name.into(), colour, values });
        self
    }

    /// The y axis: from 0 (or the smallest value, when negative) to the largest value and `y_range`, with
    /// nice ticks; `0..1` when every value is 0.
    pub fn axis(&self) -> Axis {
        let values = self.series.iter().flat_map(|s| s.values.iter()).copied().filter(|v| v.is_finite());
        let (mut lo, mut hi) = values.fold((0.0f64, 0.0f64), |(lo, hi), v| (lo.min(v), hi.max(v)));
        if let Some((a, b)) = self.y_range {
            (lo, hi) = (lo.min(a), hi.max(b));
        }
        if lo == hi {
            Axis::nice(0.0, 1.0, 0.0)
        } else {
            Axis::nice(lo, hi, 0.0)
        }
    }
}

impl Figure for BarChart {
    fn title(&self) -> &str {
        &self.title
    }

    fn size(&self) -> (f64, f64) {
        (self.width, self.height)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>, k: f64) -> Result<()> {
        let err = drawing(&self.title);
        root.fill(&WHITE).map_err(&err)?;
        let body = crate::titled(root, &self.title, k)?;
        let (titled, side) = body.split_horizontally(px(self.width - 190.0, k));
        let ya = self.axis();
        let n = self.categories.len().max(1);
        let mut chart = axes_chart(&titled, (Axis::categories(n), ya.clone()), (&self.x_label, &self.y_label), 6.0, k, &self.title)?;
        let width = 0.8 / self.series.len().max(1) as f64;
        for (i, s) in self.series.iter().enumerate() {
            let c = crate::series_colour(s.colour).rgb();
            let bars = (0..self.categories.len()).map(|j| {
                let v = s.values.get(j).copied().filter(|v| v.is_finite()).unwrap_or(0.0).clamp(ya.lo, ya.hi);
                let x = j as f64 - 0.4 + width * i as f64;
                Rectangle::new([(x, 0.0), (x + width, v)], c.filled())
            });
            chart.draw_series(bars).map_err(&err)?;
        }
        chart.draw_series(LineSeries::new([(-0.5, 0.0), (n as f64 - 0.5, 0.0)], BLACK.stroke_width(1))).map_err(&err)?;
        let (bx, by) = titled.get_base_pixel();
        let room = chart.backend_coord(&(1.0, 0.0)).0 - chart.backend_coord(&(0.0, 0.0)).0;
        for (j, cat) in self.categories.iter().enumerate() {
            let (x, y) = chart.backend_coord(&(j as f64, ya.lo));
            let style = font(TEXT_SIZE, k).into_text_style(&titled).pos(Pos::new(HPos::Center, VPos::Top));
            let label = fit(&titled, cat, TEXT_SIZE, k, room as f64 / k - 4.0);
            titled.draw(&Text::new(label, (x - bx, y - by + px(6.0, k)), style)).map_err(&err)?;
        }
        let entries: Vec<LegendEntry> =
            self.series.iter().map(|s| LegendEntry { colour: crate::series_colour(s.colour), name: &s.name, band: false, bar: true }).collect();
        draw_legend(&side.margin(px(22.0, k), 0, 0, 0), &entries, k, &self.title)
    }
}
