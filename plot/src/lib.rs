//! `fame-plot`: the figures of `fame report` (curves with confidence bands, grouped bars, rliable's
//! interval estimates), as SVG and PNG.
//!
//! A figure is plain data ([`LineChart`], [`BarChart`], [`IntervalChart`]; `Serialize`, so the numbers
//! behind a picture can be written beside it). Its layout is written once, generic over plotters'
//! drawing backend ([`Figure::draw`]), and drawn twice: by plotters' SVG backend (text as `<text>` in
//! sans-serif, so it stays vector) and by its bitmap backend at [`PNG_SCALE`] pixels per SVG unit, encoded
//! by the `png` crate. Text is laid out and rasterised (antialiased) from DejaVu Sans, embedded, so the
//! same figure is the same picture on every machine.

mod axis;
mod bar;
mod interval;
mod line;

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters::style::{FontStyle, RGBColor};
use serde::Serialize;

pub use axis::{Axis, Ticked};
pub use bar::{BarChart, BarSeries};
pub use interval::{Estimate, IntervalChart, IntervalRow};
pub use line::{LineChart, Series, Span};

/// A figure could not be drawn or encoded.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    #[error("drawing {figure}: {message}")]
    Draw { figure: String, message: String },
    #[error("encoding {figure} as PNG: {message}")]
    Png { figure: String, message: String },
}

pub type Result<T> = std::result::Result<T, PlotError>;

/// An RGB colour.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct Colour(pub u8, pub u8, pub u8);

impl Colour {
    pub const WHITE: Colour = Colour(255, 255, 255);
    pub const BLACK: Colour = Colour(0, 0, 0);
    /// Grid lines.
    pub const GRID: Colour = Colour(0xe4, 0xe4, 0xe4);
    /// Task boundaries and reference lines.
    pub const MARKER: Colour = Colour(0x88, 0x88, 0x88);

    /// `#rrggbb`.
    pub fn hex(self) -> String {
        format!("#{:02x}{:02x}{:02x}", self.0, self.1, self.2)
    }

    fn rgb(self) -> RGBColor {
        RGBColor(self.0, self.1, self.2)
    }
}

/// matplotlib's tab10, the palette rliable's figures use.
pub const PALETTE: [Colour; 10] = [
    Colour(0x1f, 0x77, 0xb4),
    Colour(0xff, 0x7f, 0x0e),
    Colour(0x2c, 0xa0, 0x2c),
    Colour(0xd6, 0x27, 0x28),
    Colour(0x94, 0x67, 0xbd),
    Colour(0x8c, 0x56, 0x4b),
    Colour(0xe3, 0x77, 0xc2),
    Colour(0x7f, 0x7f, 0x7f),
    Colour(0xbc, 0xbd, 0x22),
    Colour(0x17, 0xbe, 0xcf),
];

/// The colour of the `i`th method (or series): tab10 for the first ten, then hues a golden angle apart
/// at two lightnesses, so that no two indices share a colour.
pub fn series_colour(i: usize) -> Colour {
    if let Some(c) = PALETTE.get(i) {
        return *c;
    }
    let j = i - PALETTE.len();
    let hue = (j as f64 * 137.507_764).rem_euclid(360.0);
    let light = if j.is_multiple_of(2) { 0.42 } else { 0.6 };
    hsl(hue, 0.65, light)
}

fn hsl(h: f64, s: f64, l: f64) -> Colour {
    let c = (1.0 - (2.0 * l - 1.0).abs()) * s;
    let x = c * (1.0 - ((h / 60.0).rem_euclid(2.0) - 1.0).abs());
    let (r, g, b) = match (h / 60.0) as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = l - c / 2.0;
    let byte = |v: f64| ((v + m) * 255.0).round().clamp(0.0, 255.0) as u8;
    Colour(byte(r), byte(g), byte(b))
}

/// PNG pixels per SVG unit: 2, so a 760 x 440 figure is a 1520 x 880 PNG, sharp on high-density screens.
pub const PNG_SCALE: u32 = 2;

/// The font family: plotters looks it up among the fonts registered here; SVG viewers use their sans-serif.
const FAMILY: &str = "sans-serif";
/// Font sizes in SVG units: tick labels and legends, axis names, titles.
pub const TEXT_SIZE: f64 = 12.0;
pub const LABEL_SIZE: f64 = 13.0;
pub const TITLE_SIZE: f64 = 15.0;

fn register_fonts() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // The embedded fonts parse (they are DejaVu's own files); a failure would leave text undrawn, which
        // the tests of every figure would see.
        let _ = plotters::style::register_font(FAMILY, FontStyle::Normal, dejavu::sans::regular());
        let _ = plotters::style::register_font(FAMILY, FontStyle::Bold, dejavu::sans::bold());
    });
}

/// The font at `size` SVG units, scaled by `k` device pixels per unit.
fn font(size: f64, k: f64) -> FontDesc<'static> {
    // plotters writes an SVG text's font-size as its own size / 1.24 (its bitmap glyph scale against the
    // SVG em), so 1.24 times `size` is `size` units in the SVG and the same glyphs in the PNG.
    FontDesc::new(FontFamily::Name(FAMILY), size * k * 1.24, FontStyle::Normal)
}

fn bold(size: f64, k: f64) -> FontDesc<'static> {
    font(size, k).style(FontStyle::Bold)
}

/// `v` SVG units at `k` pixels per unit, as whole pixels.
fn px(v: f64, k: f64) -> i32 {
    (v * k).round() as i32
}

/// The error of a drawing call, named by its figure.
fn drawing<E: std::error::Error + Send + Sync>(figure: &str) -> impl Fn(DrawingAreaErrorKind<E>) -> PlotError + '_ {
    move |e| PlotError::Draw { figure: figure.to_string(), message: e.to_string() }
}

/// A figure: a size in SVG units and a layout that draws it on any plotters backend.
pub trait Figure {
    /// The title, which also names the figure in errors.
    fn title(&self) -> &str;

    /// Width and height in SVG units.
    fn size(&self) -> (f64, f64);

    /// Draws the figure on `root` at `k` device pixels per SVG unit.
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>, k: f64) -> Result<()>;

    /// The figure as an SVG document.
    fn to_svg(&self) -> Result<String> {
        register_fonts();
        let (w, h) = self.size();
        let mut svg = String::new();
        {
            let root = SVGBackend::with_string(&mut svg, (w.round() as u32, h.round() as u32)).into_drawing_area();
            self.draw(&root, 1.0)?;
            root.present().map_err(drawing(self.title()))?;
        }
        Ok(svg)
    }

    /// The figure as a PNG image, [`PNG_SCALE`] pixels per SVG unit (8-bit RGB).
    fn to_png(&self) -> Result<Vec<u8>> {
        register_fonts();
        let (w, h) = self.size();
        let k = PNG_SCALE as f64;
        let (pw, ph) = ((w * k).round() as u32, (h * k).round() as u32);
        let mut pixels = vec![255u8; pw as usize * ph as usize * 3];
        {
            let root = BitMapBackend::with_buffer(&mut pixels, (pw, ph)).into_drawing_area();
            self.draw(&root, k)?;
            root.present().map_err(drawing(self.title()))?;
        }
        let bad = |e: png::EncodingError| PlotError::Png { figure: self.title().to_string(), message: e.to_string() };
        let mut out = Vec::new();
        let mut encoder = png::Encoder::new(&mut out, pw, ph);
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        // Flat colours and antialiased edges: adaptive filtering with the best deflate halves the file
        // against the defaults, for a few milliseconds more.
        encoder.set_compression(png::Compression::Best);
        encoder.set_adaptive_filter(png::AdaptiveFilterType::Adaptive);
        let mut writer = encoder.write_header().map_err(bad)?;
        writer.write_image_data(&pixels).map_err(bad)?;
        writer.finish().map_err(bad)?;
        Ok(out)
    }
}

/// A chart on `area` with axes on the left and bottom: margins (`top` units above the plot, for names
/// drawn there), the axes' ticks and labels from `x` and `y`, their names (`labels`), a light horizontal grid.
fn axes_chart<'a, DB: DrawingBackend>(
    area: &'a DrawingArea<DB, Shift>,
    (x, y): (Axis, Axis),
    labels: (&str, &str),
    top: f64,
    k: f64,
    figure: &str,
) -> Result<ChartContext<'a, DB, Cartesian2d<Ticked, Ticked>>> {
    let err = drawing(figure);
    let mut chart = ChartBuilder::on(area)
        .margin(px(10.0, k))
        .margin_top(px(top, k))
        .x_label_area_size(px(44.0, k))
        .y_label_area_size(px(62.0, k))
        .build_cartesian_2d(Ticked(x), Ticked(y))
        .map_err(&err)?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        .bold_line_style(Colour::GRID.rgb().stroke_width(1))
        .axis_style(BLACK.stroke_width(1))
        .x_desc(labels.0)
        .y_desc(labels.1)
        .label_style(font(TEXT_SIZE, k))
        .axis_desc_style(font(LABEL_SIZE, k))
        .set_all_tick_mark_size(px(4.0, k))
        .draw()
        .map_err(&err)?;
    Ok(chart)
}

/// One entry of a legend: a colour, a name, and whether its swatch shows a band behind the line.
struct LegendEntry<'a> {
    colour: Colour,
    name: &'a str,
    band: bool,
    bar: bool,
}

/// The width of `text` in SVG units at `size` (from the embedded font's metrics).
fn text_width<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, text: &str, size: f64, k: f64) -> f64 {
    area.estimate_text_size(text, &font(size, k).into()).map_or(text.len() as f64 * size * 0.6 * k, |(w, _)| w as f64) / k
}

/// The largest size from `size` down to 9 at which `text` is at most `room` SVG units wide (bold text
/// measured a tenth wider than regular).
fn fitting_size<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, text: &str, size: f64, k: f64, room: f64, is_bold: bool) -> f64 {
    let widen = if is_bold { 1.1 } else { 1.0 };
    let mut s = size;
    while s > 9.0 && text_width(area, text, s, k) * widen > room {
        s -= 0.5;
    }
    s
}

/// Draws `title` centred at the top of `root` (shrunk to fit its width) and returns the area below it.
fn titled<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, title: &str, k: f64) -> Result<DrawingArea<DB, Shift>> {
    let (w, _) = root.dim_in_pixel();
    let size = fitting_size(root, title, TITLE_SIZE, k, w as f64 / k - 20.0, true);
    root.margin(px(8.0, k), 0, 0, 0).titled(title, bold(size, k)).map_err(drawing(title))
}

/// `text` shortened with an ellipsis until it is at most `room` SVG units wide.
fn fit<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, text: &str, size: f64, k: f64, room: f64) -> String {
    if text_width(area, text, size, k) <= room {
        return text.to_string();
    }
    let chars: Vec<char> = text.chars().collect();
    for n in (1..chars.len()).rev() {
        let short: String = chars[..n].iter().collect::<String>() + "…";
        if text_width(area, &short, size, k) <= room {
            return short;
        }
    }
    "…".to_string()
}

/// Draws a legend down the area `area` (its own coordinates), from its top left.
fn draw_legend<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, entries: &[LegendEntry], k: f64, figure: &str) -> Result<()> {
    let err = drawing(figure);
    let (w, _) = area.dim_in_pixel();
    let room = w as f64 / k - 44.0;
    for (i, e) in entries.iter().enumerate() {
        let y = 12.0 + 20.0 * i as f64;
        let c = e.colour.rgb();
        if e.bar {
            area.draw(&Rectangle::new([(px(8.0, k), px(y - 6.0, k)), (px(30.0, k), px(y + 6.0, k))], c.filled())).map_err(&err)?;
        } else {
            if e.band {
                area.draw(&Rectangle::new([(px(8.0, k), px(y - 6.0, k)), (px(30.0, k), px(y + 6.0, k))], c.mix(0.2).filled())).map_err(&err)?;
            }
            area.draw(&PathElement::new(vec![(px(8.0, k), px(y, k)), (px(30.0, k), px(y, k))], c.stroke_width(px(2.5, k).max(1) as u32)))
                .map_err(&err)?;
        }
        let style = font(TEXT_SIZE, k).into_text_style(area).pos(Pos::new(HPos::Left, VPos::Center));
        area.draw(&Text::new(fit(area, e.name, TEXT_SIZE, k, room), (px(36.0, k), px(y, k)), style)).map_err(&err)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests;
