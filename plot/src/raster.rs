//! The RGB rasteriser of the PNG pictures: anti-aliased strokes with a width (round or butt ends,
//! dashes), filled rectangles and circles by pixel coverage, and text from the bitmap font of
//! [`crate::font`]. Coordinates are device pixels (`f64`), pixel `(i, j)` covering `[i, i+1] x [j, j+1]`.

use crate::font;
use crate::paint::{Anchor, Colour};

/// An RGB picture, row by row, 3 bytes a pixel.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Image {
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<u8>,
}

/// How a stroke ends.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Cap {
    /// Flush with the end points (SVG's default); for single lines and dashes.
    Butt,
    /// Half a width beyond the end points, which also rounds the joins of a polyline.
    Round,
}

impl Image {
    pub fn new(width: u32, height: u32, background: Colour) -> Image {
        let mut rgb = Vec::with_capacity(width as usize * height as usize * 3);
        for _ in 0..width as usize * height as usize {
            rgb.extend([background.0, background.1, background.2]);
        }
        Image { width, height, rgb }
    }

    /// The colour at pixel `(x, y)`.
    pub fn pixel(&self, x: u32, y: u32) -> Colour {
        let i = (y as usize * self.width as usize + x as usize) * 3;
        Colour(self.rgb[i], self.rgb[i + 1], self.rgb[i + 2])
    }

    /// The picture as a PNG file.
    pub fn to_png(&self) -> Vec<u8> {
        crate::png::encode_png(self.width, self.height, &self.rgb)
    }

    /// Mixes `c` into pixel `(x, y)` with opacity `alpha` (0..=1); outside the picture nothing happens.
    pub fn blend(&mut self, x: i64, y: i64, c: Colour, alpha: f64) {
        if x < 0 || y < 0 || x >= self.width as i64 || y >= self.height as i64 || alpha <= 0.0 {
            return;
        }
        let a = alpha.min(1.0);
        let i = (y as usize * self.width as usize + x as usize) * 3;
        for (k, v) in [c.0, c.1, c.2].into_iter().enumerate() {
            let old = self.rgb[i + k] as f64;
            self.rgb[i + k] = (old + (v as f64 - old) * a).round() as u8;
        }
    }

    /// Fills the rectangle `[x0, x1] x [y0, y1]`, edge pixels by the share of them it covers.
    pub fn fill_rect(&mut self, x0: f64, y0: f64, x1: f64, y1: f64, c: Colour) {
        let (x0, x1) = (x0.min(x1).max(0.0), x0.max(x1).min(self.width as f64));
        let (y0, y1) = (y0.min(y1).max(0.0), y0.max(y1).min(self.height as f64));
        if !(x1 > x0 && y1 > y0) {
            return;
        }
        for py in y0.floor() as i64..y1.ceil() as i64 {
            let cy = (y1.min(py as f64 + 1.0) - y0.max(py as f64)).max(0.0);
            for px in x0.floor() as i64..x1.ceil() as i64 {
                let cx = (x1.min(px as f64 + 1.0) - x0.max(px as f64)).max(0.0);
                self.blend(px, py, c, cx * cy);
            }
        }
    }

    /// Fills the disc of radius `r` around `(cx, cy)`.
    pub fn fill_circle(&mut self, cx: f64, cy: f64, r: f64, c: Colour) {
        let (x0, x1) = ((cx - r - 1.0).floor() as i64, (cx + r + 1.0).ceil() as i64);
        let (y0, y1) = ((cy - r - 1.0).floor() as i64, (cy + r + 1.0).ceil() as i64);
        for py in y0..=y1 {
            for px in x0..=x1 {
                let d = ((px as f64 + 0.5 - cx).powi(2) + (py as f64 + 0.5 - cy).powi(2)).sqrt();
                self.blend(px, py, c, (r + 0.5 - d).clamp(0.0, 1.0));
            }
        }
    }

    /// Strokes the polyline through `points` with `width`; each pixel takes the largest coverage of any
    /// segment, so joins are not darkened twice.
    pub fn stroke(&mut self, points: &[(f64, f64)], width: f64, cap: Cap, c: Colour) {
        if points.is_empty() || width <= 0.0 {
            return;
        }
        let hw = width / 2.0;
        let reach = hw + 1.0 + if cap == Cap::Round { hw } else { 0.0 };
        let fold = |f: fn(f64, f64) -> f64, init: f64, pick: fn(&(f64, f64)) -> f64| points.iter().map(pick).fold(init, f);
        let bx0 = (fold(f64::min, f64::INFINITY, |p| p.0) - reach).floor().max(0.0) as i64;
        let by0 = (fold(f64::min, f64::INFINITY, |p| p.1) - reach).floor().max(0.0) as i64;
        let bx1 = ((fold(f64::max, f64::NEG_INFINITY, |p| p.0) + reach).ceil() as i64).min(self.width as i64);
        let by1 = ((fold(f64::max, f64::NEG_INFINITY, |p| p.1) + reach).ceil() as i64).min(self.height as i64);
        if bx1 <= bx0 || by1 <= by0 {
            return;
        }
        let bw = (bx1 - bx0) as usize;
        let mut mask = vec![0f32; bw * (by1 - by0) as usize];
        let thin = width.min(1.0);
        let segments: Vec<((f64, f64), (f64, f64))> =
            if points.len() == 1 { vec![(points[0], points[0])] } else { points.windows(2).map(|w| (w[0], w[1])).collect() };
        for ((ax, ay), (bx, by)) in segments {
            let (dx, dy) = (bx - ax, by - ay);
            let len = (dx * dx + dy * dy).sqrt();
            let sx0 = ((ax.min(bx) - reach).floor() as i64).max(bx0);
            let sx1 = ((ax.max(bx) + reach).ceil() as i64).min(bx1);
            let sy0 = ((ay.min(by) - reach).floor() as i64).max(by0);
            let sy1 = ((ay.max(by) + reach).ceil() as i64).min(by1);
            for py in sy0..sy1 {
                for px in sx0..sx1 {
                    let (qx, qy) = (px as f64 + 0.5 - ax, py as f64 + 0.5 - ay);
                    let cov = if len < 1e-9 {
                        match cap {
                            Cap::Round => (hw + 0.5 - (qx * qx + qy * qy).sqrt()).clamp(0.0, 1.0),
                            Cap::Butt => 0.0,
                        }
                    } else {
                        let t = (qx * dx + qy * dy) / len; // along the segment
                        let across = (qx * dy - qy * dx).abs() / len;
                        match cap {
                            Cap::Butt => (hw + 0.5 - across).clamp(0.0, 1.0) * (t.min(len - t) + 0.5).clamp(0.0, 1.0),
                            Cap::Round => {
                                let tc = t.clamp(0.0, len);
                                let d = ((qx - tc * dx / len).powi(2) + (qy - tc * dy / len).powi(2)).sqrt();
                                (hw + 0.5 - d).clamp(0.0, 1.0)
                            }
                        }
                    };
                    let m = &mut mask[(py - by0) as usize * bw + (px - bx0) as usize];
                    *m = m.max((cov * thin) as f32);
                }
            }
        }
        for (k, &m) in mask.iter().enumerate() {
            if m > 0.0 {
                self.blend(bx0 + (k % bw) as i64, by0 + (k / bw) as i64, c, m as f64);
            }
        }
    }

    /// A dashed straight line: `on` drawn, `off` left out, alternately from the start (butt ends).
    pub fn dashed(&mut self, a: (f64, f64), b: (f64, f64), width: f64, on: f64, off: f64, c: Colour) {
        let (dx, dy) = (b.0 - a.0, b.1 - a.1);
        let len = (dx * dx + dy * dy).sqrt();
        if len < 1e-9 || on <= 0.0 {
            return;
        }
        let mut s = 0.0;
        while s < len {
            let e = (s + on).min(len);
            let at = |t: f64| (a.0 + dx * t / len, a.1 + dy * t / len);
            self.stroke(&[at(s), at(e)], width, Cap::Butt, c);
            s = e + off.max(0.0);
            if off <= 0.0 {
                break;
            }
        }
    }

    /// Text in the bitmap font with glyph pixels of `px` device pixels (`bold` widens each stroke),
    /// its baseline at `y`; `vertical` runs it upwards (rotated 90 degrees anticlockwise about `(x, y)`),
    /// as the y-axis label. Positions are rounded to whole pixels so glyphs stay sharp.
    #[allow(clippy::too_many_arguments)]
    pub fn text(&mut self, x: f64, y: f64, text: &str, px: u32, bold: bool, anchor: Anchor, vertical: bool, c: Colour) {
        let p = px.max(1) as f64;
        let extra = if bold { (px / 3).max(1) as f64 } else { 0.0 };
        let w = text_width(text, px, bold) as f64;
        let start = match anchor {
            Anchor::Start => 0.0,
            Anchor::Middle => -(w / 2.0).round(),
            Anchor::End => -w,
        };
        let (x, y) = (x.round(), y.round());
        for (n, ch) in text.chars().enumerate() {
            let g = font::glyph(ch);
            let u0 = start + n as f64 * (6.0 * p + extra);
            for (r, bits) in g.iter().enumerate() {
                let v0 = (r as f64 - font::ASCENT as f64) * p; // below the baseline is positive
                for col in 0..font::WIDTH {
                    if bits >> (font::WIDTH - 1 - col) & 1 == 0 {
                        continue;
                    }
                    let u = u0 + col as f64 * p;
                    if vertical {
                        self.fill_rect(x + v0, y - u - p - extra, x + v0 + p, y - u, c);
                    } else {
                        self.fill_rect(x + u, y + v0, x + u + p + extra, y + v0 + p, c);
                    }
                }
            }
        }
    }
}

/// The width in device pixels of `text` drawn by [`Image::text`].
pub fn text_width(text: &str, px: u32, bold: bool) -> u32 {
    let n = text.chars().count() as u32;
    let extra = if bold { (px / 3).max(1) } else { 0 };
    if n == 0 {
        0
    } else {
        n * (6 * px.max(1) + extra) - px.max(1)
    }
}
