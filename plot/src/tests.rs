//! Checks of the axes, of what each figure draws (in its SVG and its PNG), and a golden SVG per kind of
//! figure so that a change of layout shows in review (`FAME_BLESS=1` rewrites them).

use super::*;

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
fn counts_have_whole_number_ticks() {
    let a = Axis::integer(1.0, 3.0, 0.04);
    assert_eq!(a.ticks, [1.0, 2.0, 3.0]);
    assert_eq!(a.labels, ["1", "2", "3"]);
    assert!(a.lo < 1.0 && a.hi > 3.0, "end dots clear the frame: {a:?}");
    let a = Axis::integer(1.0, 2.0, 0.04);
    assert_eq!(a.labels, ["1", "2"], "no 1.5");
    let a = Axis::integer(0.0, 40.0, 0.0);
    assert_eq!(a.labels, Axis::nice(0.0, 40.0, 0.0).labels, "wide counts keep the nice step");
}

#[test]
fn colours_are_distinct_for_many_methods() {
    let colours: Vec<Colour> = (0..40).map(series_colour).collect();
    for (i, a) in colours.iter().enumerate() {
        for b in &colours[i + 1..] {
            assert_ne!(a, b);
        }
    }
    assert_eq!(series_colour(0), Colour(0x1f, 0x77, 0xb4), "tab10 first");
}

/// Two methods over three tasks: means with bands, one method's runs thin behind it.
fn bands() -> LineChart {
    let mut c = LineChart::new("Average performance over the tasks met so far", "tasks trained", "mean evaluation return");
    c.x_integer = true;
    c.series.push(Series::new("fame (3 runs)", 0, vec![(1.0, 4.0), (2.0, 5.0), (3.0, 6.5)]).band(vec![(3.0, 5.0), (4.2, 5.9), (6.0, 7.0)]));
    c.series.push(Series::new("reset (3 runs)", 1, vec![(1.0, 4.0), (2.0, 2.5), (3.0, 2.0)]).band(vec![(3.5, 4.5), (2.0, 3.1), (1.2, 2.4)]));
    let mut run = Series::new("fame s0", 0, vec![(1.0, 3.0), (2.0, 5.5), (3.0, 7.0)]);
    (run.legend, run.thin) = (false, true);
    c.series.push(run);
    c
}

/// Training curves over three named tasks.
fn curves() -> LineChart {
    let mut c = LineChart::new("Training return of the fast learner", "environment steps", "mean episode return");
    let xs: Vec<f64> = (0..60).map(|i| 250.0 + i as f64 * 500.0).collect();
    c.series.push(Series::new("fame (2 runs)", 0, xs.iter().map(|&x| (x, (x / 3000.0).sin() + 2.0)).collect()).band(xs.iter().map(|&x| ((x / 3000.0).sin() + 1.5, (x / 3000.0).sin() + 2.5)).collect()));
    c.spans = ["minatar/breakout", "minatar/space_invaders", "minatar/freeway"]
        .iter()
        .enumerate()
        .map(|(i, n)| Span { from: i as f64 * 10_000.0, to: (i + 1) as f64 * 10_000.0, label: n.to_string(), short: i.to_string() })
        .collect();
    c
}

fn profile() -> LineChart {
    let mut c = LineChart::new("Performance profile of the final evaluation", "evaluation return threshold tau", "share of runs x tasks with score > tau");
    c.steps = true;
    c.y_range = Some((0.0, 1.0));
    let taus: Vec<f64> = (0..6).map(|i| i as f64 * 2.0).collect();
    c.series.push(Series::new("fame", 0, taus.iter().map(|&t| (t, 1.0 - t / 12.0)).collect()).band(taus.iter().map(|&t| ((0.9 - t / 12.0).max(0.0), (1.1 - t / 12.0).min(1.0))).collect()));
    c
}

fn bars() -> BarChart {
    let mut b = BarChart::new("Adaptive meta warm-up: the choice by kind of arriving task", "arriving task", "share of task switches", vec!["new (n = 4)".into(), "met before (n = 2)".into()]);
    b.y_range = Some((0.0, 1.0));
    b.series("meta", vec![0.25, 1.0]).series("fast", vec![0.25, 0.0]).series("reset", vec![0.5, 0.0])
}

fn intervals() -> IntervalChart {
    let mut c = IntervalChart::new("Aggregate final performance, 95% stratified bootstrap intervals", vec!["IQM".into(), "mean".into()], "mean evaluation return");
    c.rows.push(IntervalRow { name: "fame".into(), colour: 0, estimates: vec![Some(Estimate { point: 5.0, lower: 4.0, upper: 6.0 }), None] });
    c.rows.push(IntervalRow { name: "reset".into(), colour: 1, estimates: vec![Some(Estimate { point: 2.0, lower: 1.5, upper: 2.5 }), Some(Estimate { point: 2.2, lower: 1.0, upper: 3.0 })] });
    c
}

/// The text elements of an SVG, in order.
fn texts(svg: &str) -> Vec<String> {
    svg.split("<text").skip(1).map(|t| t.split_once('>').unwrap().1.split("</text>").next().unwrap().trim().to_string()).collect()
}

#[test]
fn line_charts_draw_bands_lines_names_and_integer_ticks() {
    let svg = bands().to_svg().unwrap();
    let t = texts(&svg);
    for want in ["Average performance over the tasks met so far", "tasks trained", "mean evaluation return", "1", "2", "3", "fame (3 runs)", "reset (3 runs)"] {
        assert!(t.iter().any(|s| s == want), "{want} in {t:?}");
    }
    assert!(!t.iter().any(|s| s == "1.5" || s == "2.5"), "no ticks between counts: {t:?}");
    assert!(!t.iter().any(|s| s == "fame s0"), "a run behind its method has no legend entry");
    assert_eq!(svg.matches("<polygon").count(), 2, "a band per method");
    assert!(svg.contains("font-family=\"sans-serif\"") && svg.contains("font-size=\"12\""), "vector text at 12 units");
    let names = texts(&curves().to_svg().unwrap());
    for want in ["minatar/breakout", "minatar/space_invaders", "minatar/freeway", "environment steps", "10k", "20k"] {
        assert!(names.iter().any(|s| s == want), "{want} in {names:?}");
    }
    // Steps: every value held until the next tau (two drawn points per step but the last).
    let p = profile();
    let (points, band) = p.drawn(&p.series[0]);
    assert_eq!(points.len(), 11);
    assert_eq!((points[1], points[2]), ((2.0, 1.0), (2.0, 1.0 - 2.0 / 12.0)));
    assert_eq!(band.unwrap().len(), 11);
    let (_, ya) = p.axes();
    assert!(ya.lo <= 0.0 && ya.hi >= 1.0);
}

#[test]
fn bars_and_intervals_name_their_rows_and_categories() {
    let t = texts(&bars().to_svg().unwrap());
    for want in ["new (n = 4)", "met before (n = 2)", "meta", "fast", "reset", "share of task switches", "1.0"] {
        assert!(t.iter().any(|s| s == want), "{want} in {t:?}");
    }
    let svg = intervals().to_svg().unwrap();
    let t = texts(&svg);
    for want in ["IQM", "mean", "fame", "reset", "mean evaluation return"] {
        assert!(t.iter().any(|s| s == want), "{want} in {t:?}");
    }
    let (_, h) = intervals().size();
    assert_eq!(h, 110.0 + 68.0);
    let a = intervals().axis(0);
    assert!(a.lo < 1.5 && a.hi > 6.0, "{a:?}");
}

/// Decodes a PNG with the `png` crate: width, height, RGB bytes.
fn decode(png: &[u8]) -> (u32, u32, Vec<u8>) {
    let mut reader = png::Decoder::new(std::io::Cursor::new(png)).read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!(info.color_type, png::ColorType::Rgb);
    buf.truncate(info.buffer_size());
    (info.width, info.height, buf)
}

#[test]
fn pngs_have_the_size_the_colours_and_antialiased_text() {
    let (w, h, rgb) = decode(&bands().to_png().unwrap());
    assert_eq!((w, h), (760 * PNG_SCALE, 440 * PNG_SCALE));
    let has = |c: Colour| rgb.chunks(3).any(|p| p == [c.0, c.1, c.2]);
    assert!(has(series_colour(0)) && has(series_colour(1)), "both methods' lines");
    // Greys between black and white: antialiased glyph edges (the lines are coloured, the grid lighter).
    let greys = rgb.chunks(3).filter(|p| p[0] == p[1] && p[1] == p[2] && p[0] > 40 && p[0] < 200).count();
    assert!(greys > 500, "{greys} grey pixels");
    for png in [curves().to_png().unwrap(), profile().to_png().unwrap(), bars().to_png().unwrap(), intervals().to_png().unwrap()] {
        let (w, _, rgb) = decode(&png);
        assert_eq!(w, 760 * PNG_SCALE);
        assert!(rgb.chunks(3).any(|p| p == [0, 0, 0]), "text and axes drawn");
    }
}

/// Each kind of figure against its golden SVG in `plot/golden/` (written anew with `FAME_BLESS=1`).
#[test]
fn svgs_match_their_goldens() {
    // The crate's directory as cargo gives it to the running test (a test binary reused from a build cache
    // made in another checkout would otherwise read that checkout's goldens).
    let crate_dir = std::env::var_os("CARGO_MANIFEST_DIR").map_or_else(|| env!("CARGO_MANIFEST_DIR").into(), std::path::PathBuf::from);
    let dir = crate_dir.join("golden");
    let figures = [
        ("line-bands", bands().to_svg().unwrap()),
        ("line-spans", curves().to_svg().unwrap()),
        ("profile-steps", profile().to_svg().unwrap()),
        ("bars", bars().to_svg().unwrap()),
        ("intervals", intervals().to_svg().unwrap()),
    ];
    let bless = std::env::var_os("FAME_BLESS").is_some();
    let mut changed = Vec::new();
    for (name, svg) in figures {
        let path = dir.join(format!("{name}.svg"));
        if bless {
            std::fs::create_dir_all(&dir).unwrap();
            std::fs::write(&path, &svg).unwrap();
        } else if std::fs::read_to_string(&path).ok().as_deref() != Some(svg.as_str()) {
            changed.push(path.display().to_string());
        }
    }
    assert!(changed.is_empty(), "layout changed (look at the figures, then FAME_BLESS=1 to accept): {changed:?}");
}

/// Writes each sample figure to `FAME_PLOT_SAMPLE` (a path prefix) to look at.
#[test]
fn sample_pictures() {
    let Ok(prefix) = std::env::var("FAME_PLOT_SAMPLE") else { return };
    std::fs::write(format!("{prefix}-bands.png"), bands().to_png().unwrap()).unwrap();
    std::fs::write(format!("{prefix}-spans.png"), curves().to_png().unwrap()).unwrap();
    std::fs::write(format!("{prefix}-profile.png"), profile().to_png().unwrap()).unwrap();
    std::fs::write(format!("{prefix}-bars.png"), bars().to_png().unwrap()).unwrap();
    std::fs::write(format!("{prefix}-intervals.png"), intervals().to_png().unwrap()).unwrap();
}
