//! Checks of the encoder (against a small inflate written here and, when `FAME_PYTHON` names a Python
//! with zlib and Pillow, against those) and of the pictures.

use super::*;

/// Reads bits least significant first.
struct In<'a> {
    data: &'a [u8],
    pos: usize,
    bit: u32,
}

impl In<'_> {
    fn bit(&mut self) -> u32 {
        let b = (self.data[self.pos] >> self.bit) & 1;
        self.bit += 1;
        if self.bit == 8 {
            (self.bit, self.pos) = (0, self.pos + 1);
        }
        b as u32
    }
    fn bits(&mut self, n: u32) -> u32 {
        (0..n).fold(0, |acc, i| acc | self.bit() << i)
    }
    /// A Huffman code of `n` bits, most significant first.
    fn code(&mut self, n: u32) -> u32 {
        (0..n).fold(0, |acc, _| acc << 1 | self.bit())
    }
}

/// Inflates raw deflate with stored and fixed-Huffman blocks (what [`deflate`] writes).
fn inflate(data: &[u8]) -> Vec<u8> {
    const LB: [usize; 29] = [3, 4, 5, 6, 7, 8, 9, 10, 11, 13, 15, 17, 19, 23, 27, 31, 35, 43, 51, 59, 67, 83, 99, 115, 131, 163, 195, 227, 258];
    const LE: [u32; 29] = [0, 0, 0, 0, 0, 0, 0, 0, 1, 1, 1, 1, 2, 2, 2, 2, 3, 3, 3, 3, 4, 4, 4, 4, 5, 5, 5, 5, 0];
    let mut r = In { data, pos: 0, bit: 0 };
    let mut out = Vec::new();
    loop {
        let last = r.bit();
        match r.bits(2) {
            0 => {
                if r.bit != 0 {
                    (r.bit, r.pos) = (0, r.pos + 1);
                }
                let len = u16::from_le_bytes([data[r.pos], data[r.pos + 1]]) as usize;
                out.extend_from_slice(&data[r.pos + 4..r.pos + 4 + len]);
                r.pos += 4 + len;
            }
            1 => loop {
                // Fixed codes: 7-bit 0..=0x17 -> 256..=279; 8-bit 0x30..=0xBF -> 0..=143, 0xC0..=0xC7 ->
                // 280..=287; 9-bit 0x190..=0x1FF -> 144..=255.
                let mut c = r.code(7);
                let sym = if c <= 0x17 {
                    c + 256
                } else {
                    c = c << 1 | r.bit();
                    match c {
                        0x30..=0xBF => c - 0x30,
                        0xC0..=0xC7 => c - 0xC0 + 280,
                        _ => (c << 1 | r.bit()) - 0x190 + 144,
                    }
                };
                match sym {
                    0..=255 => out.push(sym as u8),
                    256 => break,
                    _ => {
                        let k = (sym - 257) as usize;
                        let len = LB[k] + r.bits(LE[k]) as usize;
                        let d = r.code(5) as usize;
                        let (base, extra) = if d < 4 { (d + 1, 0) } else { ((2 + (d & 1)) << ((d / 2) - 1), (d / 2 - 1) as u32) };
                        let dist = base + 1 + r.bits(extra) as usize - usize::from(d < 4);
                        assert!(dist <= out.len(), "distance {dist} before the start");
                        for _ in 0..len {
                            out.push(out[out.len() - dist]);
                        }
                    }
                }
            },
            t => panic!("block type {t} not written by this encoder"),
        }
        if last == 1 {
            return out;
        }
    }
}

/// A decoded PNG: width, height and RGB rows; checks the signature, chunk CRCs, zlib header and Adler-32.
fn decode_png(png: &[u8]) -> (u32, u32, Vec<u8>) {
    assert_eq!(&png[..8], &[0x89, b'P', b'N', b'G', 0x0D, 0x0A, 0x1A, 0x0A]);
    let (mut pos, mut idat, mut size, mut ended) = (8, Vec::new(), (0, 0), false);
    while pos < png.len() {
        let len = u32::from_be_bytes(png[pos..pos + 4].try_into().unwrap()) as usize;
        let kind = &png[pos + 4..pos + 8];
        let body = &png[pos + 8..pos + 8 + len];
        let crc = u32::from_be_bytes(png[pos + 8 + len..pos + 12 + len].try_into().unwrap());
        assert_eq!(crc, crc32(&png[pos + 4..pos + 8 + len]), "CRC of {}", String::from_utf8_lossy(kind));
        match kind {
            b"IHDR" => {
                size = (u32::from_be_bytes(body[0..4].try_into().unwrap()), u32::from_be_bytes(body[4..8].try_into().unwrap()));
                assert_eq!(&body[8..], &[8, 2, 0, 0, 0]);
            }
            b"IDAT" => idat.extend_from_slice(body),
            b"IEND" => ended = true,
            _ => {}
        }
        pos += 12 + len;
    }
    assert!(ended && pos == png.len());
    assert_eq!((idat[0] as u16 * 256 + idat[1] as u16) % 31, 0, "zlib header check");
    let raw = inflate(&idat[2..idat.len() - 4]);
    assert_eq!(u32::from_be_bytes(idat[idat.len() - 4..].try_into().unwrap()), adler32(&raw));
    let (w, h) = size;
    let stride = w as usize * 3;
    assert_eq!(raw.len(), (stride + 1) * h as usize);
    let mut rgb = vec![0u8; stride * h as usize];
    for y in 0..h as usize {
        let f = raw[y * (stride + 1)];
        for i in 0..stride {
            let x = raw[y * (stride + 1) + 1 + i];
            let a = if i >= 3 { rgb[y * stride + i - 3] } else { 0 };
            let b = if y > 0 { rgb[(y - 1) * stride + i] } else { 0 };
            let c = if i >= 3 && y > 0 { rgb[(y - 1) * stride + i - 3] } else { 0 };
            let pred = match f {
                0 => 0,
                1 => a,
                2 => b,
                3 => ((a as u16 + b as u16) / 2) as u8,
                4 => {
                    let p = a as i16 + b as i16 - c as i16;
                    let (pa, pb, pc) = ((p - a as i16).abs(), (p - b as i16).abs(), (p - c as i16).abs());
                    if pa <= pb && pa <= pc {
                        a
                    } else if pb <= pc {
                        b
                    } else {
                        c
                    }
                }
                _ => panic!("filter {f}"),
            };
            rgb[y * stride + i] = x.wrapping_add(pred);
        }
    }
    (w, h, rgb)
}

/// Inputs that exercise literals, every match length, long and short distances and the empty stream.
fn samples() -> Vec<Vec<u8>> {
    let mut state = 0x2545_F491_4F6C_DD1Du64;
    let mut rnd = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state as u8
    };
    let random: Vec<u8> = (0..70_000).map(|_| rnd()).collect();
    let mut lengths = Vec::new();
    for len in 1..=300 {
        let start = lengths.len();
        lengths.extend((0..len).map(|_| rnd() % 4));
        lengths.extend_from_within(start..start + len);
    }
    let mut far = random[..1000].to_vec();
    far.extend_from_slice(&random[1000..33_000]);
    far.extend_from_slice(&random[..1000]); // a match 32 768 bytes back, the window's edge
    let text = "the pictures of fame report, ".repeat(500).into_bytes();
    vec![Vec::new(), b"a".to_vec(), b"Wikipedia".to_vec(), vec![0; 100_000], random, lengths, far, text]
}

#[test]
fn crc32_and_adler32_check_values() {
    assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
    assert_eq!(crc32(b""), 0);
    assert_eq!(adler32(b"Wikipedia"), 0x11E6_0398);
    assert_eq!(adler32(b""), 1);
    // Long enough to need the modular reduction.
    let ones = vec![0xFFu8; 100_000];
    let (mut a, mut b) = (1u64, 0u64);
    for &x in &ones {
        a = (a + x as u64) % 65521;
        b = (b + a) % 65521;
    }
    assert_eq!(adler32(&ones), (b << 16 | a) as u32);
}

#[test]
fn deflate_inflates_back_and_compresses_repeats() {
    for s in samples() {
        let z = deflate(&s);
        assert_eq!(inflate(&z), s, "round trip of {} bytes", s.len());
    }
    assert!(deflate(&vec![0; 100_000]).len() < 1000);
    assert!(deflate(&"the pictures of fame report, ".repeat(500).into_bytes()).len() < 400);
}

fn chart() -> LineChart {
    LineChart::new("Training return & <more>", "environment steps", "mean episode return")
        .series("fame s0", (0..50).map(|i| (i as f64 * 100.0, (i as f64 / 8.0).sin())).collect())
        .series("reset s0", vec![(0.0, 0.5), (4900.0, 0.5)])
        .markers(vec![1600.0, 3200.0])
}

#[test]
fn svg_has_the_title_the_names_and_a_polyline_per_series() {
    let svg = chart().to_svg();
    assert!(svg.starts_with("<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"720\" height=\"420\""), "{svg}");
    assert!(svg.trim_end().ends_with("</svg>"));
    assert!(svg.contains(">Training return &amp; &lt;more&gt;</text>"), "{svg}");
    assert!(svg.contains(">fame s0</text>") && svg.contains(">reset s0</text>"));
    assert_eq!(svg.matches("<polyline").count(), 2);
    assert_eq!(svg.matches("stroke-dasharray=\"4 3\"").count(), 2, "one dashed line per marker");
    assert!(svg.contains("stroke=\"#1f77b4\"") && svg.contains("stroke=\"#d62728\""));
    assert!(svg.contains("transform=\"rotate(-90 16 210)\">mean episode return</text>"));
    assert_eq!(svg.matches("<circle").count(), 2, "dots on the short series only");
    assert!(!svg.contains("NaN") && !svg.contains("inf"));
    let bars = BarChart::new("Warm-up", "share", vec!["fast".into(), "meta".into(), "reset".into()])
        .series("fame s0", vec![0.5, 0.25, 0.25])
        .series("fame s1", vec![1.0, 0.0, 0.0]);
    let svg = bars.to_svg();
    assert!(svg.contains(">Warm-up</text>") && svg.contains(">fame s1</text>") && svg.contains(">meta</text>"));
    assert_eq!(svg.matches("<rect").count(), 1 + 6 + 2, "background, bars, legend keys");
    // Nothing to plot still draws axes, and NaN points are left out.
    let empty = LineChart::new("t", "x", "y").series("nan", vec![(0.0, f64::NAN), (1.0, f64::INFINITY)]).to_svg();
    assert!(!empty.contains("NaN") && !empty.contains("inf"), "{empty}");
}

#[test]
fn png_has_the_size_the_series_colours_and_the_text() {
    let c = chart();
    for scale in [1, PNG_SCALE, 3] {
        let (w, h, rgb) = decode_png(&c.layout().to_png(scale));
        assert_eq!((w, h), (720 * scale, 420 * scale));
        let img = Image { width: w, height: h, rgb };
        assert_eq!(img, c.layout().render(scale), "the PNG holds the rendered pixels");
        let k = scale as f64;
        // The middle of the flat series, away from its dots: its colour exactly.
        let (x, y) = c.project((2450.0, 0.5));
        assert_eq!(img.pixel((x * k) as u32, (y * k) as u32), series_colour(1), "scale {scale}");
        // The middle of a segment of the first series.
        let (a, b) = (c.project(c.series[0].points[20]), c.project(c.series[0].points[21]));
        let mid = ((a.0 + b.0) / 2.0 * k, (a.1 + b.1) / 2.0 * k);
        assert_eq!(img.pixel(mid.0 as u32, mid.1 as u32), series_colour(0), "scale {scale}");
        // Background: a corner and inside the plot area away from everything.
        assert_eq!(img.pixel(1, h - 2), Colour::WHITE);
        assert_eq!(img.pixel((600.0 * k) as u32, (380.0 * k) as u32), Colour::WHITE);
        // The title: ink on its line above the baseline at y = 22, none right of the plot there.
        let ink = |x0: f64, x1: f64, y0: f64, y1: f64| {
            let mut n = 0;
            for y in (y0 * k) as u32..(y1 * k) as u32 {
                for x in (x0 * k) as u32..(x1 * k) as u32 {
                    n += usize::from(img.pixel(x, y) != Colour::WHITE);
                }
            }
            n
        };
        assert!(ink(200.0, 410.0, 8.0, 23.0) > 100, "title at scale {scale}");
        assert_eq!(ink(560.0, 720.0, 0.0, 30.0), 0, "scale {scale}");
        // A dashed marker: ink and gaps along it.
        let mx = (c.project((1600.0, 0.0)).0 * k) as u32;
        let column: Vec<bool> = (60 * scale..360 * scale).map(|y| img.pixel(mx, y) != Colour::WHITE).collect();
        assert!(column.iter().any(|&b| b) && column.iter().any(|&b| !b), "dashes at scale {scale}");
    }
    let bars = BarChart::new("Warm-up", "share", vec!["fast".into(), "meta".into()]).series("a", vec![1.0, 0.5]).series("b", vec![0.25, 0.75]);
    let (w, h, rgb) = decode_png(&bars.to_png());
    assert_eq!((w, h), (720 * PNG_SCALE, 380 * PNG_SCALE));
    let img = Image { width: w, height: h, rgb };
    let first = bars.layout().marks.iter().find_map(|m| match m {
        Mark::Rect { x, y, width, height, fill } if *fill == series_colour(0) => Some((x + width / 2.0, y + height / 2.0)),
        _ => None,
    });
    let (x, y) = first.unwrap();
    let k = PNG_SCALE as f64;
    assert_eq!(img.pixel((x * k) as u32, (y * k) as u32), series_colour(0));
}

#[test]
fn text_fits_and_reads_upwards_when_vertical() {
    let mut img = Image::new(40, 40, Colour::WHITE);
    img.text(20.0, 30.0, "I", 1, false, Anchor::Start, true, Colour::BLACK);
    // 'I' turned anticlockwise: its bar runs along x at its middle row, glyph rows go left to right.
    let inked: Vec<(u32, u32)> = (0..40).flat_map(|y| (0..40).map(move |x| (x, y))).filter(|&(x, y)| img.pixel(x, y) == Colour::BLACK).collect();
    assert!(!inked.is_empty());
    assert!(inked.iter().all(|&(x, y)| (13..20).contains(&x) && (25..30).contains(&y)), "{inked:?}");
    assert_eq!(raster::text_width("abc", 2, false), 34);
}

/// With `FAME_PYTHON` set, zlib and Pillow there must read what is written here (and a failure fails).
#[test]
fn python_reads_the_streams_and_the_png() {
    let Ok(python) = std::env::var("FAME_PYTHON") else {
        eprintln!("FAME_PYTHON not set: the cross-check with zlib and Pillow is skipped");
        return;
    };
    let dir = std::env::temp_dir().join(format!("fame-plot-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let samples = samples();
    for (i, s) in samples.iter().enumerate() {
        std::fs::write(dir.join(format!("{i}.raw")), s).unwrap();
        std::fs::write(dir.join(format!("{i}.z")), zlib(s)).unwrap();
    }
    let c = chart();
    std::fs::write(dir.join("chart.png"), c.to_png()).unwrap();
    let (x, y) = c.project((2450.0, 0.5));
    let k = PNG_SCALE as f64;
    let script = format!(
        r#"
import sys, zlib
from PIL import Image
d = sys.argv[1]
for i in range({n}):
    raw = open(f"{{d}}/{{i}}.raw", "rb").read()
    assert zlib.decompress(open(f"{{d}}/{{i}}.z", "rb").read()) == raw, i
im = Image.open(f"{{d}}/chart.png")
im.load()
assert im.size == ({w}, {h}) and im.mode == "RGB", (im.size, im.mode)
assert im.getpixel(({x}, {y})) == {c}, im.getpixel(({x}, {y}))
assert im.getpixel((1, {h} - 2)) == (255, 255, 255)
print("ok")
"#,
        n = samples.len(),
        w = 720 * PNG_SCALE,
        h = 420 * PNG_SCALE,
        x = (x * k) as u32,
        y = (y * k) as u32,
        c = {
            let s = series_colour(1);
            format!("({}, {}, {})", s.0, s.1, s.2)
        },
    );
    let out = std::process::Command::new(&python).arg("-c").arg(&script).arg(&dir).output().unwrap_or_else(|e| panic!("running {python}: {e}"));
    let _ = std::fs::remove_dir_all(&dir);
    assert!(
        out.status.success() && String::from_utf8_lossy(&out.stdout).trim() == "ok",
        "{python} could not read the output:\n{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

fn close(a: &[f64], b: &[f64]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() <= 1e-9 * x.abs().max(y.abs()).max(1.0))
}

#[test]
fn ticks_are_nice_steps_inside_the_axis() {
    // The raw y range of the old picture: 0..8 by 2 inside, the ends stay at the data.
    let a = Axis::nice(-0.43, 8.93, 0.0);
    assert!(close(&a.ticks, &[0.0, 2.0, 4.0, 6.0, 8.0]), "{a:?}");
    assert_eq!(a.labels, ["0", "2", "4", "6", "8"]);
    assert_eq!((a.lo, a.hi, a.step), (-0.43, 8.93, 2.0));
    // Environment steps: the start moves to 0, thousands as k.
    let a = Axis::nice(100.0, 12_000.0, 0.0);
    assert!(close(&a.ticks, &[0.0, 2000.0, 4000.0, 6000.0, 8000.0, 10_000.0, 12_000.0]), "{a:?}");
    assert_eq!(a.labels, ["0", "2k", "4k", "6k", "8k", "10k", "12k"]);
    assert_eq!((a.lo, a.hi), (0.0, 12_000.0));
    let a = Axis::nice(0.0, 4900.0, 0.0);
    assert_eq!(a.labels, ["0", "1000", "2000", "3000", "4000", "5000"], "below 10 000 no k");
    assert_eq!((a.lo, a.hi), (0.0, 5000.0));
    // Not all whole thousands: plain integers throughout.
    let a = Axis::nice(0.0, 12_500.0, 0.0);
    assert_eq!(a.step, 2000.0);
    let a = Axis::nice(0.0, 2600.0, 0.0);
    assert_eq!(a.labels, ["0", "500", "1000", "1500", "2000", "2500"]);
    let a = Axis::nice(0.0, 25_000.0, 0.0);
    assert_eq!(a.labels, ["0", "5k", "10k", "15k", "20k", "25k"]);
    let a = Axis::nice(7000.0, 19_000.0, 0.0);
    assert_eq!(a.labels, ["6k", "8k", "10k", "12k", "14k", "16k", "18k"], "one end snapped, not both (8 ticks): {a:?}");
    let a = Axis::nice(9000.0, 11_500.0, 0.0);
    assert_eq!(a.labels, ["9000", "9500", "10000", "10500", "11000", "11500"], "9500 is no whole thousand");
    let a = Axis::nice(0.0, 2.6e6, 0.0);
    assert_eq!(a.labels, ["0", "500k", "1000k", "1500k", "2000k", "2500k"]);
    let a = Axis::nice(0.0, 5e6, 0.0);
    assert_eq!(a.labels, ["0", "1M", "2M", "3M", "4M", "5M"]);
    // Shares with the 5 % padding: the data does not touch the frame, the ticks end at 0 and 1.
    let a = Axis::nice(0.0, 1.0, 0.05);
    assert_eq!(a.labels, ["0.0", "0.2", "0.4", "0.6", "0.8", "1.0"]);
    assert!(a.lo < 0.0 && a.hi > 1.0 && a.lo > -0.1 && a.hi < 1.1, "{a:?}");
    // Same decimals on every label; 0.1-steps are the decimals they look like.
    let a = Axis::nice(0.0, 0.7, 0.0);
    assert_eq!(a.labels, ["0.0", "0.2", "0.4", "0.6"]);
    let a = Axis::nice(0.3, 0.75, 0.0);
    assert_eq!(a.labels, ["0.3", "0.4", "0.5", "0.6", "0.7"]);
    assert!(close(&a.ticks, &[0.3, 0.4, 0.5, 0.6, 0.7]) && a.ticks[0] == 0.3, "{a:?}");
    // No 1-2-5 step gives 4 to 7 ticks on -32.8..-31.2 (0.2: 9, 0.5: 3): 3 rather than 9.
    let a = Axis::nice(-32.8, -31.2, 0.0);
    assert_eq!(a.labels, ["-32.5", "-32.0", "-31.5"]);
    let a = Axis::nice(0.012, 0.031, 0.0);
    assert_eq!(a.labels, ["0.015", "0.020", "0.025", "0.030"], "{a:?}");
    let a = Axis::nice(-1.04, 0.98, 0.05);
    assert_eq!(a.labels, ["-1.0", "-0.5", "0.0", "0.5", "1.0"], "no -0.0: {a:?}");
}

#[test]
fn ticks_of_negative_flat_and_odd_ranges() {
    let a = Axis::nice(-12_000.0, -100.0, 0.0);
    assert_eq!(a.labels, ["-12k", "-10k", "-8k", "-6k", "-4k", "-2k", "0"]);
    let a = Axis::nice(-8.93, 0.43, 0.0);
    assert_eq!(a.labels, ["-8", "-6", "-4", "-2", "0"]);
    let a = Axis::nice(-250.0, -30.0, 0.05);
    assert_eq!(a.labels, ["-250", "-200", "-150", "-100", "-50", "0"], "{a:?}");
    assert!(a.lo < -250.0 && a.hi == 0.0, "{a:?}");
    // Zero width: one unit of the magnitude each side.
    let a = Axis::nice(3.0, 3.0, 0.05);
    assert_eq!((a.lo, a.hi), (2.0, 4.0));
    assert_eq!(a.labels, ["2.0", "2.5", "3.0", "3.5", "4.0"]);
    let a = Axis::nice(0.0, 0.0, 0.0);
    assert_eq!(a.labels, ["-1.0", "-0.5", "0.0", "0.5", "1.0"]);
    let a = Axis::nice(-4200.0, -4200.0, 0.0);
    assert_eq!(a.labels, ["-5000", "-4500", "-4000", "-3500", "-3000"], "{a:?}");
    assert!(a.lo == -5200.0 && a.hi == -3000.0, "{a:?}");
    // Reversed and non-finite input.
    assert_eq!(Axis::nice(8.93, -0.43, 0.0), Axis::nice(-0.43, 8.93, 0.0));
    let a = Axis::nice(f64::NAN, 1.0, 0.0);
    assert_eq!((a.lo, a.hi), (0.0, 1.0));
    // Many ranges: the data inside, 4 to 7 ticks inside the axis at multiples of a 1-2-5 step, the
    // axis hardly more than a step beyond the (padded) data, labels distinct with the same decimals.
    let mut state = 0x9E37_79B9_7F4A_7C15u64;
    let mut rnd = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut odd = 0;
    for _ in 0..20_000 {
        let scale = 10f64.powf(rnd() * 16.0 - 8.0);
        let (x, y) = ((rnd() - 0.5) * scale, (rnd() - 0.5) * scale * if rnd() < 0.2 { 0.01 } else { 1.0 });
        let (lo, hi) = (x.min(x + y), x.max(x + y));
        let pad = if rnd() < 0.5 { 0.0 } else { 0.05 };
        let a = Axis::nice(lo, hi, pad);
        let ctx = format!("[{lo}, {hi}] pad {pad}: {a:?}");
        assert!(a.lo <= lo && a.hi >= hi, "{ctx}");
        assert!((3..=8).contains(&a.ticks.len()), "{ctx}");
        odd += usize::from(!(4..=7).contains(&a.ticks.len()));
        assert!(a.ticks.iter().all(|&t| t >= a.lo - 1e-9 * a.step && t <= a.hi + 1e-9 * a.step), "{ctx}");
        let mant = a.step / 10f64.powi(a.step.log10().floor() as i32);
        assert!([1.0, 2.0, 5.0, 10.0].iter().any(|m| (mant - m).abs() < 1e-9), "{ctx}");
        assert!(a.ticks.windows(2).all(|w| ((w[1] - w[0]) / a.step - 1.0).abs() < 1e-6), "{ctx}");
        assert!(a.ticks.iter().all(|t| ((t / a.step) - (t / a.step).round()).abs() < 1e-6), "{ctx}");
        let width = if hi > lo { (hi - lo) * (1.0 + 2.0 * pad) } else { a.hi - a.lo };
        assert!(a.hi - a.lo <= width * 1.2 + 1e-9 * a.hi.abs().max(a.lo.abs()), "{ctx}");
        let decimals = |l: &String| l.split_once('.').map_or(0, |(_, d)| d.len());
        assert!(a.labels.iter().all(|l| decimals(l) == decimals(&a.labels[0])), "{ctx}");
        assert!(a.labels.windows(2).all(|w| w[0] != w[1]), "{ctx}");
    }
    assert!(odd < 20_000 / 10, "3 or 8 ticks only where no step gives 4 to 7: {odd} times");
    eprintln!("3 or 8 ticks in {odd} of 20 000 ranges");
}

#[test]
fn charts_label_their_axes_with_the_nice_ticks() {
    let svg = chart().to_svg();
    for label in ["0", "1000", "2000", "3000", "4000", "5000", "-1.0", "-0.5", "0.0", "0.5", "1.0"] {
        assert!(svg.contains(&format!(">{label}</text>")), "{label} in {svg}");
    }
    let (xa, ya) = chart().axes();
    assert_eq!((xa.lo, xa.hi), (0.0, 5000.0));
    assert!(ya.lo < -0.99 && ya.hi > 0.99);
    // Every data point inside the plot area.
    let c = chart().series("far", vec![(100.0, -0.43), (12_000.0, 8.93)]);
    let (left, right, top, bottom) = (70.0, 720.0 - 180.0, 40.0, 420.0 - 50.0);
    for p in c.series.iter().flat_map(|s| s.points.iter()) {
        let (x, y) = c.project(*p);
        assert!(x >= left - 1e-9 && x <= right + 1e-9 && y >= top - 1e-9 && y <= bottom + 1e-9, "{p:?} at {x}, {y}");
    }
    let svg = c.to_svg();
    assert!(svg.contains(">12k</text>") && svg.contains(">2k</text>") && !svg.contains(">2000</text>"), "{svg}");
    let bars = BarChart::new("Warm-up", "share", vec!["fast".into(), "meta".into()]).series("a", vec![0.93, 0.5]);
    let a = bars.axis();
    assert_eq!((a.lo, a.hi), (0.0, 1.0));
    assert_eq!(a.labels, ["0.0", "0.2", "0.4", "0.6", "0.8", "1.0"]);
    let neg = BarChart::new("d", "change", vec!["a".into(), "b".into()]).series("a", vec![-3.0, 7.0]).axis();
    assert!(neg.lo <= -3.0 && neg.hi >= 7.0 && neg.ticks.contains(&0.0), "{neg:?}");
    assert_eq!(BarChart::new("z", "y", vec!["a".into()]).series("a", vec![0.0]).axis().labels, ["0.0", "0.2", "0.4", "0.6", "0.8", "1.0"]);
}

/// A chart like the one whose ticks were -0.43, 1.45, 3.32 ... and 100, 2460, 4820 ...
fn steps_chart() -> LineChart {
    LineChart::new("Training return of the fast learner", "environment steps", "mean episode return")
        .series("fame s0", (0..=119).map(|i| (100.0 + i as f64 * 100.0, 4.5 + 4.2 * (i as f64 / 9.0).sin() * (i as f64 / 120.0))).collect())
        .series("reset s0", (1..=12).map(|i| (i as f64 * 1000.0, 0.04 + 0.7 * i as f64)).collect())
        .markers(vec![4000.0, 8000.0])
}

/// Writes a sample of each chart to `FAME_PLOT_SAMPLE` (a path prefix) to look at.
#[test]
fn sample_pictures() {
    let Ok(prefix) = std::env::var("FAME_PLOT_SAMPLE") else { return };
    let c = steps_chart();
    std::fs::write(format!("{prefix}.png"), c.to_png()).unwrap();
    std::fs::write(format!("{prefix}.svg"), c.to_svg()).unwrap();
    std::fs::write(format!("{prefix}-sin.png"), chart().to_png()).unwrap();
    let flat = LineChart::new("A flat run", "tasks trained", "mean evaluation return").series("flat", vec![(3.0, 3.0)]);
    std::fs::write(format!("{prefix}-flat.png"), flat.to_png()).unwrap();
    let bars = BarChart::new("Adaptive meta warm-up: share of task switches", "share", vec!["fast".into(), "meta".into(), "reset".into()])
        .series("fame s0", vec![0.5, 0.25, 0.25])
        .series("fame s1", vec![0.2, 0.8, 0.0])
        .series("reset s0", vec![0.0, 0.0, 1.0]);
    std::fs::write(format!("{prefix}-bars.png"), bars.to_png()).unwrap();
    std::fs::write(format!("{prefix}-bars-1x.png"), bars.layout().to_png(1)).unwrap();
}
