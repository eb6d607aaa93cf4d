//! `fame-plot`: the pictures of `fame report` (training curves, average performance after each task,
//! warm-up choices, performance profiles), drawn as SVG and as PNG from one layout, with no dependencies.
//!
//! A chart is plain data ([`LineChart`], [`BarChart`]); its layout ([`LineChart::layout`]) places the
//! axes, ticks, grid, markers, series and legend as [`Mark`]s on a [`Scene`] in SVG units, and the scene
//! is written either as SVG text ([`Scene::to_svg`]) or rasterised ([`raster`]) and encoded as PNG by
//! hand ([`png`]: deflate with fixed Huffman codes and LZ77, zlib, CRC-32). The two files therefore
//! show the same picture; the PNG uses a built-in 5 x 7 bitmap font ([`font`]) instead of sans-serif.

pub mod font;
mod paint;
pub mod png;
pub mod raster;

use std::fmt::Write as _;

pub use png::{adler32, crc32, deflate, encode_png, zlib};
pub use paint::{Anchor, Colour};
pub use raster::Image;

/// The series colours, in order: matplotlib's tab10 with red second (so two runs contrast) and its grey
/// and olive left out; the same as the SVG figures of `fame report` always had.
pub const PALETTE: [Colour; 8] = [
    Colour(0x1f, 0x77, 0xb4),
    Colour(0xd6, 0x27, 0x28),
    Colour(0x2c, 0xa0, 0x2c),
    Colour(0xff, 0x7f, 0x0e),
    Colour(0x94, 0x67, 0xbd),
    Colour(0x8c, 0x56, 0x4b),
    Colour(0xe3, 0x77, 0xc2),
    Colour(0x17, 0xbe, 0xcf),
];

/// The colour of series `i` (the palette repeats).
pub fn series_colour(i: usize) -> Colour {
    PALETTE[i % PALETTE.len()]
}

/// PNG pixels per SVG unit of [`LineChart::to_png`] and [`BarChart::to_png`]: 2, so a 720 x 420 chart
/// is a 1440 x 840 PNG, sharp on high-density screens and in papers.
pub const PNG_SCALE: u32 = 2;

/// One thing drawn on a [`Scene`], in SVG units (y down).
#[derive(Clone, Debug, PartialEq)]
pub enum Mark {
    Rect { x: f64, y: f64, width: f64, height: f64, fill: Colour },
    /// A straight line; `dash` is (drawn, gap) lengths.
    Line { from: (f64, f64), to: (f64, f64), stroke: Colour, width: f64, dash: Option<(f64, f64)> },
    Polyline { points: Vec<(f64, f64)>, stroke: Colour, width: f64 },
    Circle { centre: (f64, f64), r: f64, fill: Colour },
    /// Text with its baseline at `at.1`; `vertical` turns it 90 degrees anticlockwise about `at`.
    Text { at: (f64, f64), text: String, size: f64, anchor: Anchor, vertical: bool },
}

/// A laid-out picture: a size in SVG units and the marks in drawing order.
#[derive(Clone, Debug, PartialEq)]
pub struct Scene {
    pub width: f64,
    pub height: f64,
    pub marks: Vec<Mark>,
}

/// The font size (SVG units) of axis ticks, labels and legends; titles are [`TITLE_SIZE`].
pub const TEXT_SIZE: f64 = 12.0;
/// The font size of titles.
pub const TITLE_SIZE: f64 = 15.0;

impl Scene {
    /// The scene as an SVG document (sans-serif text).
    pub fn to_svg(&self) -> String {
        let (w, h) = (num(self.width), num(self.height));
        let mut s = format!(
            "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" viewBox=\"0 0 {w} {h}\" font-family=\"sans-serif\" font-size=\"{}\">\n",
            num(TEXT_SIZE)
        );
        for m in &self.marks {
            let _ = match m {
                Mark::Rect { x, y, width, height, fill } => writeln!(
                    s,
                    r#"<rect x="{}" y="{}" width="{}" height="{}" fill="{}"/>"#,
                    num(*x),
                    num(*y),
                    num(*width),
                    num(*height),
                    fill.hex()
                ),
                Mark::Line { from, to, stroke, width, dash } => {
                    let mut extra = String::new();
                    if *width != 1.0 {
                        let _ = write!(extra, r#" stroke-width="{}""#, num(*width));
                    }
                    if let Some((on, off)) = dash {
                        let _ = write!(extra, r#" stroke-dasharray="{} {}""#, num(*on), num(*off));
                    }
                    writeln!(
                        s,
                        r#"<line x1="{}" y1="{}" x2="{}" y2="{}" stroke="{}"{extra}/>"#,
                        num(from.0),
                        num(from.1),
                        num(to.0),
                        num(to.1),
                        stroke.hex()
                    )
                }
                Mark::Polyline { points, stroke, width } => {
                    let pts: Vec<String> = points.iter().map(|&(x, y)| format!("{},{}", num(x), num(y))).collect();
                    writeln!(s, r#"<polyline fill="none" stroke="{}" stroke-width="{}" points="{}"/>"#, stroke.hex(), num(*width), pts.join(" "))
                }
                Mark::Circle { centre, r, fill } => {
                    writeln!(s, r#"<circle cx="{}" cy="{}" r="{}" fill="{}"/>"#, num(centre.0), num(centre.1), num(*r), fill.hex())
                }
                Mark::Text { at, text, size, anchor, vertical } => {
                    let (x, y) = (num(at.0), num(at.1));
                    let _ = write!(s, r#"<text x="{x}" y="{y}""#);
                    if *size != TEXT_SIZE {
                        let _ = write!(s, r#" font-size="{}""#, num(*size));
                    }
                    match anchor {
                        Anchor::Start => {}
                        Anchor::Middle => s.push_str(r#" text-anchor="middle""#),
                        Anchor::End => s.push_str(r#" text-anchor="end""#),
                    }
                    if *vertical {
                        let _ = write!(s, r#" transform="rotate(-90 {x} {y})""#);
                    }
                    writeln!(s, ">{}</text>", escape(text))
                }
            };
        }
        s.push_str("</svg>\n");
        s
    }

    /// The scene rasterised at `scale` pixels per SVG unit (at least 1).
    pub fn render(&self, scale: u32) -> Image {
        let k = scale.max(1) as f64;
        let mut img = Image::new((self.width * k).round() as u32, (self.height * k).round() as u32, Colour::WHITE);
        let at = |p: (f64, f64)| (p.0 * k, p.1 * k);
        for m in &self.marks {
            match m {
                Mark::Rect { x, y, width, height, fill } => img.fill_rect(x * k, y * k, (x + width) * k, (y + height) * k, *fill),
                Mark::Line { from, to, stroke, width, dash: None } => img.stroke(&[at(*from), at(*to)], width * k, raster::Cap::Butt, *stroke),
                Mark::Line { from, to, stroke, width, dash: Some((on, off)) } => img.dashed(at(*from), at(*to), width * k, on * k, off * k, *stroke),
                Mark::Polyline { points, stroke, width } => {
                    let pts: Vec<(f64, f64)> = points.iter().map(|&p| at(p)).collect();
                    img.stroke(&pts, width * k, raster::Cap::Round, *stroke);
                }
                Mark::Circle { centre, r, fill } => img.fill_circle(centre.0 * k, centre.1 * k, r * k, *fill),
                Mark::Text { at: p, text, size, anchor, vertical } => {
                    // 12-unit text gets glyph pixels of `scale` device pixels; larger text is bolder and,
                    // from scale 2 on, larger; nothing grows past the picture's width.
                    let bold = *size > TEXT_SIZE;
                    let mut px = ((size * k / TEXT_SIZE).round() as u32).max(1);
                    let room = if *vertical { img.height } else { img.width };
                    while px > 1 && raster::text_width(text, px, bold) > room {
                        px -= 1;
                    }
                    img.text(p.0 * k, p.1 * k, text, px, bold, *anchor, *vertical, Colour::BLACK);
                }
            }
        }
        img
    }

    /// The scene as a PNG file at `scale` pixels per SVG unit.
    pub fn to_png(&self, scale: u32) -> Vec<u8> {
        self.render(scale).to_png()
    }
}

/// A number for SVG: at most one decimal, none when whole.
fn num(v: f64) -> String {
    let r = (v * 10.0).round() / 10.0;
    if r == r.trunc() {
        format!("{r:.0}")
    } else {
        format!("{r:.1}")
    }
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;")
}

/// One axis of a chart: the range it shows and its ticks, every one a multiple of a "nice" step (1, 2
/// or 5 times a power of ten) inside that range, with labels formatted alike (see [`Axis::nice`]).
#[derive(Clone, Debug, PartialEq)]
pub struct Axis {
    /// The ends of the axis (data values); the data lies between them.
    pub lo: f64,
    pub hi: f64,
    /// The distance between ticks.
    pub step: f64,
    /// The tick values, increasing, all in `lo..=hi`.
    pub ticks: Vec<f64>,
    /// A label per tick: the same number of decimals on all of them (those of the step), and thousands
    /// as `k` (millions as `M`) only where every label is a whole thousand (million) and the largest is
    /// at least 10 000 (1 000 000).
    pub labels: Vec<String>,
}

/// How far past the (padded) data an end of an [`Axis`] may move to reach a whole step, as a share of
/// the padded range: a little, so `100..12 000` shows `0..12k`, but not so far that the data shrinks.
const SNAP: f64 = 0.1;

impl Axis {
    /// A nice axis for data in `[lo, hi]`, padded by `pad` times its width on each side: the step is
    /// the one of 1, 2 or 5 times a power of ten that puts closest to 5 ticks on the axis, 4 to 7 (8,
    /// or else 3, for the few ranges where no such step gives 4 to 7). Each end moves out to the next
    /// whole step when that is near (at most a tenth of the range further, and not past 7 ticks), so
    /// the axis often ends on a labelled tick; otherwise it stays at the padded data and the ticks lie
    /// inside. A range of zero width (`[3, 3]`) is widened to one unit of its magnitude each side
    /// (`[2, 4]`, `[-1, 1]` around 0); non-finite ends give `[0, 1]`.
    pub fn nice(lo: f64, hi: f64, pad: f64) -> Axis {
        let (mut lo, mut hi) = if lo.is_finite() && hi.is_finite() { (lo.min(hi), lo.max(hi)) } else { (0.0, 1.0) };
        let mut pad = if pad.is_finite() { pad.max(0.0) } else { 0.0 };
        if hi - lo <= 1e-12 * lo.abs().max(hi.abs()) {
            let v = (lo + hi) / 2.0;
            let unit = if v == 0.0 { 1.0 } else { 10f64.powi(v.abs().log10().floor() as i32) };
            (lo, hi, pad) = (v - unit, v + unit, 0.0);
        }
        let span = hi - lo;
        let (plo, phi) = (lo - pad * span, hi + pad * span);
        let pspan = phi - plo;
        let top = pspan.log10().floor() as i32;
        let mut best: Option<(f64, Axis, i32)> = None;
        // The range is 1 to 10 times 10^top: steps of 10^(top-1) to 5 * 10^top cover 4 to 7 ticks.
        for exp in top - 1..=top {
            for mult in [1i64, 2, 5] {
                let axis = Axis::with_step(plo, phi, mult, exp);
                let n = axis.ticks.len() as f64;
                // Outside 4..=7 (where no step fits): 8 ticks rather than 3, 3 rather than 9.
                let score = if n < 4.0 { 10.0 * (4.0 - n) } else if n > 7.0 { 5.0 * (n - 7.0) } else { 0.0 } + (n - 5.0).abs();
                if !matches!(&best, Some((b, _, _)) if *b <= score) {
                    best = Some((score, axis, exp));
                }
            }
        }
        let (_, mut axis, exp) = best.expect("candidate steps");
        axis.labels = labels(&axis.ticks, exp);
        axis
    }

    /// The axis over `[lo, hi]` with step `mult * 10^exp`, its ends moved to whole steps when near
    /// (without labels).
    fn with_step(lo: f64, hi: f64, mult: i64, exp: i32) -> Axis {
        let span = hi - lo;
        // Multiples as `i * mult` units of 10^exp, divided rather than multiplied for negative powers
        // so that 0.1-steps come out as the decimals they are.
        let scale = 10f64.powi(exp.abs());
        let value = |i: i64| if exp < 0 { (i * mult) as f64 / scale } else { (i * mult) as f64 * scale };
        let step = value(1);
        let tol = 1e-9;
        let (below, above) = ((lo / step + tol).floor() as i64, (hi / step - tol).ceil() as i64);
        let (first, last) = ((lo / step - tol).ceil() as i64, (hi / step + tol).floor() as i64);
        let (gap_lo, gap_hi) = (lo - value(below), value(above) - hi);
        // Snap the nearer end first, and neither if that makes more than 7 ticks.
        let (mut a, mut b, mut n) = (lo, hi, last - first + 1);
        for lower in if gap_lo <= gap_hi { [true, false] } else { [false, true] } {
            let (gap, new) = if lower { (gap_lo, value(below)) } else { (gap_hi, value(above)) };
            if gap <= SNAP * span && (gap <= tol * step || n < 7) {
                if lower {
                    a = new.min(lo);
                    n += i64::from(below < first);
                } else {
                    b = new.max(hi);
                    n += i64::from(above > last);
                }
            }
        }
        let ticks: Vec<f64> = ((a / step - tol).ceil() as i64..=(b / step + tol).floor() as i64).map(value).collect();
        Axis { lo: a, hi: b, step, ticks, labels: Vec::new() }
    }
}

/// Tick labels of one axis whose step is a whole number of `10^exp`: `-exp` decimals when `exp < 0`;
/// whole thousands (millions) as `k` (`M`) when all of them are and the largest is 10 000 (1 000 000) or
/// more; otherwise plain integers.
fn labels(ticks: &[f64], exp: i32) -> Vec<String> {
    let decimals = (-exp).max(0) as usize;
    let largest = ticks.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let whole = |unit: f64| exp >= 0 && ticks.iter().all(|v| v % unit == 0.0);
    let (unit, suffix) = if whole(1e6) && largest >= 1e6 {
        (1e6, "M")
    } else if whole(1e3) && largest >= 1e4 {
        (1e3, "k")
    } else {
        (1.0, "")
    };
    ticks
        .iter()
        .map(|&v| {
            let s = format!("{:.*}", decimals, v / unit);
            if s.bytes().all(|c| matches!(c, b'-' | b'0' | b'.')) {
                s.trim_start_matches('-').to_string() // zero: no "-0", no "0k"
            } else {
                s + suffix
            }
        })
        .collect()
}

/// One line of a [`LineChart`]: its legend name and its points (non-finite points are left out).
#[derive(Clone, Debug, PartialEq)]
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
}

impl Series {
    pub fn new(name: impl Into<String>, points: Vec<(f64, f64)>) -> Series {
        Series { name: name.into(), points }
    }
}

/// The margins around the plot area, in SVG units: left, right (the legend), top, bottom.
const MARGIN: (f64, f64, f64, f64) = (70.0, 180.0, 40.0, 50.0);

/// A line chart: axes with ticks and a light grid, one polyline per series (dots where a series has at
/// most 12 points), a legend on the right, and dashed vertical markers such as task boundaries.
#[derive(Clone, Debug, PartialEq)]
pub struct LineChart {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
    /// x positions of dashed vertical lines.
    pub markers: Vec<f64>,
    /// Size in SVG units (720 x 420 by default).
    pub width: f64,
    pub height: f64,
}

impl LineChart {
    pub fn new(title: impl Into<String>, x_label: impl Into<String>, y_label: impl Into<String>) -> LineChart {
        LineChart {
            title: title.into(),
            x_label: x_label.into(),
            y_label: y_label.into(),
            series: Vec::new(),
            markers: Vec::new(),
            width: 720.0,
            height: 420.0,
        }
    }

    /// Adds a series.
    pub fn series(mut self, name: impl Into<String>, points: Vec<(f64, f64)>) -> LineChart {
        self.series.push(Series::new(name, points));
        self
    }

    /// Sets the vertical markers.
    pub fn markers(mut self, markers: Vec<f64>) -> LineChart {
        self.markers = markers;
        self
    }

    /// The axes: x over the points' extent, y over it padded by 5 % each side, both with nice ticks
    /// ([`Axis::nice`]); `0..1` where there are no points.
    pub fn axes(&self) -> (Axis, Axis) {
        let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
        for &(x, y) in self.series.iter().flat_map(|s| s.points.iter()).filter(|p| p.0.is_finite() && p.1.is_finite()) {
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
        if !x0.is_finite() {
            (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
        }
        (Axis::nice(x0, x1, 0.0), Axis::nice(y0, y1, 0.05))
    }

    /// The ranges `(x0, x1, y0, y1)` the axes show (see [`LineChart::axes`]).
    pub fn ranges(&self) -> (f64, f64, f64, f64) {
        let (x, y) = self.axes();
        (x.lo, x.hi, y.lo, y.hi)
    }

    /// Where data point `(x, y)` lands, in SVG units.
    pub fn project(&self, p: (f64, f64)) -> (f64, f64) {
        let (xa, ya) = self.axes();
        self.projector(&xa, &ya)(p)
    }

    fn projector(&self, xa: &Axis, ya: &Axis) -> impl Fn((f64, f64)) -> (f64, f64) {
        let (left, right, top, bottom) = MARGIN;
        let (x0, x1, y0, y1) = (xa.lo, xa.hi, ya.lo, ya.hi);
        let (pw, ph, h) = (self.width - left - right, self.height - top - bottom, self.height);
        move |(x, y)| (left + (x - x0) / (x1 - x0) * pw, h - bottom - (y - y0) / (y1 - y0) * ph)
    }

    /// The chart laid out as marks.
    pub fn layout(&self) -> Scene {
        let (w, h) = (self.width, self.height);
        let (left, right, top, bottom) = MARGIN;
        let (xa, ya) = self.axes();
        let project = self.projector(&xa, &ya);
        let px = |x: f64| project((x, ya.lo)).0;
        let py = |y: f64| project((xa.lo, y)).1;
        let mut m = vec![Mark::Rect { x: 0.0, y: 0.0, width: w, height: h, fill: Colour::WHITE }];
        m.push(text(((left + w - right) / 2.0, 22.0), &self.title, TITLE_SIZE, Anchor::Middle));
        // Grid first, so the axes stay on top of it.
        for &yv in &ya.ticks {
            m.push(Mark::Line { from: (left, py(yv)), to: (w - right, py(yv)), stroke: Colour::GRID, width: 1.0, dash: None });
        }
        for (&xv, label) in xa.ticks.iter().zip(&xa.labels) {
            m.push(Mark::Line { from: (px(xv), h - bottom), to: (px(xv), h - bottom + 4.0), stroke: Colour::BLACK, width: 1.0, dash: None });
            m.push(text((px(xv), h - bottom + 16.0), label, TEXT_SIZE, Anchor::Middle));
        }
        for (&yv, label) in ya.ticks.iter().zip(&ya.labels) {
            m.push(Mark::Line { from: (left - 4.0, py(yv)), to: (left, py(yv)), stroke: Colour::BLACK, width: 1.0, dash: None });
            m.push(text((left - 6.0, py(yv) + 4.0), label, TEXT_SIZE, Anchor::End));
        }
        for &mx in self.markers.iter().filter(|&&v| v >= xa.lo && v <= xa.hi) {
            m.push(Mark::Line { from: (px(mx), top), to: (px(mx), h - bottom), stroke: Colour::MARKER, width: 1.0, dash: Some((4.0, 3.0)) });
        }
        m.push(Mark::Line { from: (left, h - bottom), to: (w - right, h - bottom), stroke: Colour::BLACK, width: 1.0, dash: None });
        m.push(Mark::Line { from: (left, top), to: (left, h - bottom), stroke: Colour::BLACK, width: 1.0, dash: None });
        m.push(text(((left + w - right) / 2.0, h - 12.0), &self.x_label, TEXT_SIZE, Anchor::Middle));
        m.push(Mark::Text { at: (16.0, h / 2.0), text: self.y_label.clone(), size: TEXT_SIZE, anchor: Anchor::Middle, vertical: true });
        for (i, se) in self.series.iter().enumerate() {
            let c = series_colour(i);
            let pts: Vec<(f64, f64)> = se.points.iter().filter(|p| p.0.is_finite() && p.1.is_finite()).map(|&p| project(p)).collect();
            if se.points.len() <= 12 {
                m.push(Mark::Polyline { points: pts.clone(), stroke: c, width: 2.0 });
                m.extend(pts.into_iter().map(|centre| Mark::Circle { centre, r: 3.0, fill: c }));
            } else {
                m.push(Mark::Polyline { points: pts, stroke: c, width: 2.0 });
            }
            let ly = top + 10.0 + 18.0 * i as f64;
            m.push(Mark::Line { from: (w - right + 10.0, ly), to: (w - right + 30.0, ly), stroke: c, width: 3.0, dash: None });
            m.push(text((w - right + 35.0, ly + 4.0), &se.name, TEXT_SIZE, Anchor::Start));
        }
        Scene { width: w, height: h, marks: m }
    }

    pub fn to_svg(&self) -> String {
        self.layout().to_svg()
    }

    /// The chart as PNG, [`PNG_SCALE`] pixels per SVG unit.
    pub fn to_png(&self) -> Vec<u8> {
        self.layout().to_png(PNG_SCALE)
    }
}

fn text(at: (f64, f64), s: &str, size: f64, anchor: Anchor) -> Mark {
    Mark::Text { at, text: s.to_string(), size, anchor, vertical: false }
}

/// One series of a [`BarChart`]: its legend name and a value per category (missing ones are 0).
#[derive(Clone, Debug, PartialEq)]
pub struct BarSeries {
    pub name: String,
    pub values: Vec<f64>,
}

/// A grouped bar chart: one group per category, one bar per series in each, bars from 0 (the axis)
/// to the value, nice y ticks ([`BarChart::axis`]) with a light grid, a legend on the right.
#[derive(Clone, Debug, PartialEq)]
pub struct BarChart {
    pub title: String,
    pub y_label: String,
    pub categories: Vec<String>,
    pub series: Vec<BarSeries>,
    /// Size in SVG units (720 x 380 by default).
    pub width: f64,
    pub height: f64,
}

impl BarChart {
    pub fn new(title: impl Into<String>, y_label: impl Into<String>, categories: Vec<String>) -> BarChart {
        BarChart { title: title.into(), y_label: y_label.into(), categories, series: Vec::new(), width: 720.0, height: 380.0 }
    }

    /// Adds a series.
    pub fn series(mut self, name: impl Into<String>, values: Vec<f64>) -> BarChart {
        self.series.push(BarSeries { name: name.into(), values });
        self
    }

    /// The y axis: from 0 (or the smallest value, when negative) to the largest value, with nice ticks
    /// ([`Axis::nice`]); `0..1` when every value is 0.
    pub fn axis(&self) -> Axis {
        let values = self.series.iter().flat_map(|s| s.values.iter()).copied().filter(|v| v.is_finite());
        let (lo, hi) = values.fold((0.0f64, 0.0f64), |(lo, hi), v| (lo.min(v), hi.max(v)));
        if lo == hi {
            Axis::nice(0.0, 1.0, 0.0)
        } else {
            Axis::nice(lo, hi, 0.0)
        }
    }

    /// The chart laid out as marks.
    pub fn layout(&self) -> Scene {
        let (w, h) = (self.width, self.height);
        let (left, right, top, bottom) = MARGIN;
        let ya = self.axis();
        let gw = (w - left - right) / self.categories.len().max(1) as f64;
        let bw = gw * 0.8 / self.series.len().max(1) as f64;
        let py = |y: f64| h - bottom - (y - ya.lo) / (ya.hi - ya.lo) * (h - top - bottom);
        let mut m = vec![Mark::Rect { x: 0.0, y: 0.0, width: w, height: h, fill: Colour::WHITE }];
        m.push(text(((left + w - right) / 2.0, 22.0), &self.title, TITLE_SIZE, Anchor::Middle));
        m.push(Mark::Text { at: (16.0, h / 2.0), text: self.y_label.clone(), size: TEXT_SIZE, anchor: Anchor::Middle, vertical: true });
        for (&v, label) in ya.ticks.iter().zip(&ya.labels) {
            m.push(Mark::Line { from: (left, py(v)), to: (w - right, py(v)), stroke: Colour::GRID, width: 1.0, dash: None });
            m.push(text((left - 6.0, py(v) + 4.0), label, TEXT_SIZE, Anchor::End));
        }
        for (c, cat) in self.categories.iter().enumerate() {
            let gx = left + gw * c as f64 + gw * 0.1;
            for (i, se) in self.series.iter().enumerate() {
                let v = se.values.get(c).copied().filter(|v| v.is_finite()).unwrap_or(0.0).clamp(ya.lo, ya.hi);
                let (y, base) = (py(v), py(0.0));
                m.push(Mark::Rect { x: gx + bw * i as f64, y: y.min(base), width: bw, height: (base - y).abs(), fill: series_colour(i) });
            }
            m.push(text((gx + gw * 0.4, h - bottom + 16.0), cat, TEXT_SIZE, Anchor::Middle));
        }
        // The bars' base line, at 0.
        m.push(Mark::Line { from: (left, py(0.0)), to: (w - right, py(0.0)), stroke: Colour::BLACK, width: 1.0, dash: None });
        for (i, se) in self.series.iter().enumerate() {
            let ly = top + 10.0 + 18.0 * i as f64;
            m.push(Mark::Rect { x: w - right + 10.0, y: ly - 5.0, width: 20.0, height: 10.0, fill: series_colour(i) });
            m.push(text((w - right + 35.0, ly + 4.0), &se.name, TEXT_SIZE, Anchor::Start));
        }
        Scene { width: w, height: h, marks: m }
    }

    pub fn to_svg(&self) -> String {
        self.layout().to_svg()
    }

    /// The chart as PNG, [`PNG_SCALE`] pixels per SVG unit.
    pub fn to_png(&self) -> Vec<u8> {
        self.layout().to_png(PNG_SCALE)
    }
}

#[cfg(test)]
mod tests;
