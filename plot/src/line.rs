//! Line charts: curves per method with shaded confidence bands, step functions (performance profiles), and
//! the tasks of a run as named spans along the x axis.

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use serde::Serialize;

use crate::{axes_chart, draw_legend, drawing, font, px, text_width, Axis, Colour, Figure, LegendEntry, Result};
use crate::TEXT_SIZE;

/// One line of a [`LineChart`].
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Series {
    /// The legend's name (`fame (5 runs)`).
    pub name: String,
    /// Its colour's index ([`crate::series_colour`]): one per method, shared by the method's runs.
    pub colour: usize,
    /// Whether the legend lists it (a method's per-run lines share the entry of one of them).
    pub legend: bool,
    /// Drawn thin and light: a run behind its method's mean.
    pub thin: bool,
    /// The points, in x order; non-finite ones are left out.
    pub points: Vec<(f64, f64)>,
    /// Per point, a band's (lower, upper), such as a 95% bootstrap interval of the mean over runs, drawn
    /// shaded behind the line.
    pub band: Option<Vec<(f64, f64)>>,
}

impl Series {
    pub fn new(name: impl Into<String>, colour: usize, points: Vec<(f64, f64)>) -> Series {
        Series { name: name.into(), colour, legend: true, thin: false, points, band: None }
    }

    /// With a band, one (lower, upper) per point.
    pub fn band(mut self, band: Vec<(f64, f64)>) -> Series {
        self.band = Some(band);
        self
    }
}

/// A stretch of the x axis with a name: a task of the run, from its first step to its last. Boundaries
/// between spans are dashed lines; each name is written above its span where it fits, else `short`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Span {
    pub from: f64,
    pub to: f64,
    pub label: String,
    pub short: String,
}

/// A line chart: nice axes ([`Axis::nice`], or whole numbers for counts), a light horizontal grid, bands
/// then lines, dots where a line has at most 12 points, named spans, and a legend on the right.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct LineChart {
    pub title: String,
    /// Axis names with their units (`environment steps`, `mean evaluation return`).
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
    pub spans: Vec<Span>,
    /// The x axis is a count: whole-number ticks.
    pub x_integer: bool,
    /// The lines are step functions: each value holds until the next point's x (a performance profile).
    pub steps: bool,
    /// A range the y axis always shows (shares: 0 to 1), whatever the data.
    pub y_range: Option<(f64, f64)>,
    /// Size in SVG units (760 x 440 by default).
    pub width: f64,
    pub height: f64,
}

/// A series as drawn: its points, and its band's (x, lower, upper) where it has one.
pub type Drawn = (Vec<(f64, f64)>, Option<Vec<(f64, f64, f64)>>);

/// The legend's width, in SVG units.
const LEGEND: f64 = 190.0;

impl LineChart {
    pub fn new(title: impl Into<String>, x_label: impl Into<String>, y_label: impl Into<String>) -> LineChart {
        LineChart {
            title: title.into(),
            x_label: x_label.into(),
            y_label: y_label.into(),
            series: Vec::new(),
            spans: Vec::new(),
            x_integer: false,
            steps: false,
            y_range: None,
            width: 760.0,
            height: 440.0,
        }
    }

    /// Adds a series with the next colour.
    pub fn series(mut self, name: impl Into<String>, points: Vec<(f64, f64)>) -> LineChart {
        let colour = self.series.len();
        self.series.push(Series::new(name, colour, points));
        self
    }

    /// The series' points as drawn: steps expanded (each value held until the next x), non-finite left out;
    /// with the band's (x, lower, upper) per drawn point.
    pub fn drawn(&self, s: &Series) -> Drawn {
        let keep: Vec<usize> = (0..s.points.len()).filter(|&i| s.points[i].0.is_finite() && s.points[i].1.is_finite()).collect();
        let band = s.band.as_ref().filter(|b| b.len() == s.points.len());
        let mut points = Vec::new();
        let mut shaded = Vec::new();
        for (n, &i) in keep.iter().enumerate() {
            let (x, y) = s.points[i];
            let b = band.map(|b| b[i]).filter(|b| b.0.is_finite() && b.1.is_finite());
            points.push((x, y));
            shaded.extend(b.map(|b| (x, b.0, b.1)));
            if let (true, Some(&next)) = (self.steps, keep.get(n + 1)) {
                points.push((s.points[next].0, y));
                shaded.extend(b.map(|b| (s.points[next].0, b.0, b.1)));
            }
        }
        (points, band.map(|_| shaded))
    }

    /// The axes: x over the points' extent (counts padded a little, so end dots clear the frame), y over the
    /// points, bands and `y_range`, padded by 5 % each side; `0..1` where there are no points.
    pub fn axes(&self) -> (Axis, Axis) {
        let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
        for s in &self.series {
            let (points, band) = self.drawn(s);
            for (x, y) in points {
                (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
            }
            for (_, lo, hi) in band.unwrap_or_default() {
                (y0, y1) = (y0.min(lo), y1.max(hi));
            }
        }
        if !x0.is_finite() {
            (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
        }
        if let Some((lo, hi)) = self.y_range {
            (y0, y1) = (y0.min(lo), y1.max(hi));
        }
        let x = if self.x_integer { Axis::integer(x0, x1, 0.04) } else { Axis::nice(x0, x1, 0.0) };
        (x, Axis::nice(y0, y1, 0.05))
    }
}

impl Figure for LineChart {
    fn title(&self) -> &str {
        &self.title
    }

    fn size(&self) -> (f64, f64) {
        (self.width, self.height)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>, k: f64) -> Result<()> {
        let err = drawing(&self.title);
        root.fill(&WHITE).map_err(&err)?;
        let entries: Vec<LegendEntry> = self
            .series
            .iter()
            .filter(|s| s.legend)
            .map(|s| LegendEntry { colour: crate::series_colour(s.colour), name: &s.name, band: s.band.is_some(), bar: false })
            .collect();
        let legend = if entries.is_empty() { 0.0 } else { LEGEND };
        // The title over the whole width, then room under it for the task names (plotters' own caption
        // sits inside the margins, above any room left there).
        let body = crate::titled(root, &self.title, k)?;
        let (titled, side) = body.split_horizontally(px(self.width - legend, k));
        let (xa, ya) = self.axes();
        let named = !self.spans.is_empty();
        let top = if named { 22.0 } else { 6.0 };
        let mut chart = axes_chart(&titled, (xa.clone(), ya.clone()), (&self.x_label, &self.y_label), top, k, &self.title)?;
        let line = |w: f64| px(w, k).max(1) as u32;
        let drawn: Vec<_> = self.series.iter().map(|s| self.drawn(s)).collect();
        for (s, (_, band)) in self.series.iter().zip(&drawn) {
            if let Some(b) = band.as_ref().filter(|b| !b.is_empty()) {
                let outline: Vec<(f64, f64)> = b.iter().map(|&(x, _, hi)| (x, hi)).chain(b.iter().rev().map(|&(x, lo, _)| (x, lo))).collect();
                let c = crate::series_colour(s.colour).rgb();
                chart.draw_series(std::iter::once(Polygon::new(outline, c.mix(0.2).filled()))).map_err(&err)?;
            }
        }
        for span in self.spans.iter().skip(1) {
            let style = Colour::MARKER.rgb().stroke_width(1);
            chart.draw_series(DashedLineSeries::new([(span.from, ya.lo), (span.from, ya.hi)], px(4.0, k) as u32, px(3.0, k) as u32, style)).map_err(&err)?;
        }
        // Runs first, so every method's mean lies on top.
        let mut order: Vec<usize> = (0..self.series.len()).collect();
        order.sort_by_key(|&i| !self.series[i].thin);
        for i in order {
            let (s, (points, _)) = (&self.series[i], &drawn[i]);
            let c = crate::series_colour(s.colour).rgb();
            let style = if s.thin { c.mix(0.45).stroke_width(line(1.0)) } else { c.stroke_width(line(2.0)) };
            chart.draw_series(LineSeries::new(points.iter().copied(), style)).map_err(&err)?;
            if !self.steps && !s.thin && s.points.len() <= 12 {
                chart.draw_series(points.iter().map(|&p| Circle::new(p, px(3.0, k), c.filled()))).map_err(&err)?;
            }
        }
        // Task names above their spans, where they fit.
        let (bx, by) = titled.get_base_pixel();
        for span in &self.spans {
            let (x0, top) = chart.backend_coord(&(span.from.max(xa.lo), ya.hi));
            let (x1, _) = chart.backend_coord(&(span.to.min(xa.hi), ya.hi));
            let room = (x1 - x0) as f64 / k - 4.0;
            let label = [&span.label, &span.short].into_iter().find(|l| text_width(&titled, l, TEXT_SIZE, k) <= room);
            if let Some(label) = label {
                let style = font(TEXT_SIZE, k).into_text_style(&titled).pos(Pos::new(HPos::Center, VPos::Bottom));
                titled.draw(&Text::new(label.clone(), ((x0 + x1) / 2 - bx, top - by - px(3.0, k)), style)).map_err(&err)?;
            }
        }
        if !entries.is_empty() {
            draw_legend(&side.margin(px(22.0, k), 0, 0, 0), &entries, k, &self.title)?;
        }
        Ok(())
    }
}
