//! Learning curves: one line per method (the mean over its runs) with a band
//! (min to max over runs) where every run has a point, each run that goes on
//! past the others as its own thinner line; as PNG bytes and as an SVG string.
//! The legend sits below the chart, long labels wrapped, so that it never
//! covers a curve and no label is cut off.

use plotters::prelude::*;

/// One method's runs: each run a list of (env steps, value).
#[derive(Clone, Debug, PartialEq)]
pub struct Curve {
    pub label: String,
    pub runs: Vec<Vec<(f64, f64)>>,
}

#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    #[error("nothing to plot: no finite values")]
    Empty,
    #[error("drawing failed: {0}")]
    Draw(String),
    #[error("PNG encoding failed: {0}")]
    Png(#[from] png::EncodingError),
}

/// One colour per curve; a figure with more curves than colours repeats them.
pub(crate) const COLORS: [RGBColor; 12] = [
    RGBColor(40, 112, 200),
    RGBColor(210, 60, 50),
    RGBColor(60, 160, 80),
    RGBColor(140, 63, 194),
    RGBColor(240, 160, 30),
    RGBColor(27, 158, 158),
    RGBColor(120, 120, 120),
    RGBColor(150, 90, 40),
    RGBColor(225, 110, 175),
    RGBColor(20, 40, 110),
    RGBColor(150, 150, 20),
    RGBColor(20, 20, 20),
];

/// (x, mean, min, max) at each index shared by all runs of a curve.
fn band(c: &Curve) -> Vec<(f64, f64, f64, f64)> {
    let len = c.runs.iter().map(Vec::len).min().unwrap_or(0);
    (0..len)
        .filter_map(|i| {
            let vals: Vec<f64> = c.runs.iter().map(|r| r[i].1).filter(|v| v.is_finite()).collect();
            if vals.is_empty() {
                return None;
            }
            let mean = vals.iter().sum::<f64>() / vals.len() as f64;
            let lo = vals.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = vals.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            Some((c.runs[0][i].0, mean, lo, hi))
        })
        .collect()
}

/// The finite points of each run past the steps all runs of `c` share
/// (from the last shared point on, so the line joins the band's end); none
/// for a single run.
fn tails(c: &Curve) -> Vec<Vec<(f64, f64)>> {
    let len = c.runs.iter().map(Vec::len).min().unwrap_or(0);
    if c.runs.len() < 2 {
        return Vec::new();
    }
    c.runs
        .iter()
        .filter(|r| r.len() > len)
        .map(|r| r[len.saturating_sub(1)..].iter().copied().filter(|p| p.1.is_finite()).collect())
        .collect()
}

fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, plotters::coord::Shift>,
    curves: &[Curve],
    title: &str,
    y_label: &str,
    legend: &[Vec<String>],
) -> Result<(), PlotError>
where
    DB::ErrorType: 'static,
{
    let bands: Vec<Vec<(f64, f64, f64, f64)>> = curves.iter().map(band).collect();
    let tails: Vec<Vec<Vec<(f64, f64)>>> = curves.iter().map(tails).collect();
    let tail_pts = tails.iter().flatten().flatten().map(|&(x, y)| (x, y, y, y));
    let pts = bands.iter().flatten().map(|&(x, _, lo, hi)| (x, lo, lo, hi)).chain(tail_pts);
    let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for (x, _, lo, hi) in pts {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(lo);
        y1 = y1.max(hi);
    }
    if !x0.is_finite() || !y0.is_finite() {
        return Err(PlotError::Empty);
    }
    if x1 <= x0 {
        x1 = x0 + 1.0;
    }
    let pad = ((y1 - y0) * 0.05).max(1e-3);
    let e = |err: &dyn std::fmt::Display| PlotError::Draw(err.to_string());
    root.fill(&WHITE).map_err(|x| e(&x))?;
    let (_, height) = root.dim_in_pixel();
    let (plot_area, legend_area) = root.split_vertically(height.saturating_sub(legend_height(legend)));
    let mut chart = ChartBuilder::on(&plot_area)
        .caption(title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(x0..x1, (y0 - pad)..(y1 + pad))
        .map_err(|x| e(&x))?;
    chart.configure_mesh().x_desc("environment steps").x_label_formatter(&|x| steps_label(*x)).y_desc(y_label).draw().map_err(|x| e(&x))?;
    for (k, (c, b)) in curves.iter().zip(&bands).enumerate() {
        let color = COLORS[k % COLORS.len()];
        if c.runs.len() > 1 {
            let poly: Vec<(f64, f64)> = b.iter().map(|p| (p.0, p.3)).chain(b.iter().rev().map(|p| (p.0, p.2))).collect();
            chart.draw_series(std::iter::once(Polygon::new(poly, color.mix(0.2).filled()))).map_err(|x| e(&x))?;
        }
        chart.draw_series(LineSeries::new(b.iter().map(|p| (p.0, p.1)), color.stroke_width(2))).map_err(|x| e(&x))?;
        for tail in &tails[k] {
            chart.draw_series(LineSeries::new(tail.iter().copied(), color.mix(0.8).stroke_width(1))).map_err(|x| e(&x))?;
        }
    }
    let font = ("sans-serif", LEGEND_FONT).into_font();
    let mut row = 0;
    for (k, lines) in legend.iter().enumerate() {
        let color = COLORS[k % COLORS.len()];
        let y = LEGEND_PAD + LEGEND_LINE * row + LEGEND_LINE / 2;
        legend_area.draw(&PathElement::new(vec![(LEGEND_LEFT, y), (LEGEND_LEFT + 24, y)], color.stroke_width(3))).map_err(|x| e(&x))?;
        for line in lines {
            let top = LEGEND_PAD + LEGEND_LINE * row + (LEGEND_LINE - LEGEND_FONT) / 2;
            legend_area.draw(&Text::new(line.clone(), (LEGEND_LEFT + LEGEND_TEXT, top), font.clone())).map_err(|x| e(&x))?;
            row += 1;
        }
    }
    root.present().map_err(|x| e(&x))?;
    Ok(())
}

/// Legend geometry (pixels): font size, line height, padding above and below, left margin
/// (where the colour swatch starts), the text's offset from it.
const LEGEND_FONT: i32 = 13;
const LEGEND_LINE: i32 = 18;
const LEGEND_PAD: i32 = 6;
const LEGEND_LEFT: i32 = 60;
const LEGEND_TEXT: i32 = 32;
/// Average width of a legend character (DejaVu Sans at [`LEGEND_FONT`]), for wrapping.
const LEGEND_CHAR: f64 = 7.2;

/// Pixels the legend takes below the chart: one line each, padding above and below.
fn legend_height(legend: &[Vec<String>]) -> u32 {
    let lines: usize = legend.iter().map(Vec::len).sum();
    u32::try_from(2 * LEGEND_PAD + LEGEND_LINE * i32::try_from(lines).unwrap_or(i32::MAX / 32)).unwrap_or(0)
}

/// Each curve's legend entry — its label and run count — as lines of at
/// most `max_chars` characters, broken after ", " or before " (" where
/// possible (a single longer piece stays whole).
fn legend_entries(curves: &[Curve], max_chars: usize) -> Vec<Vec<String>> {
    curves
        .iter()
        .map(|c| wrap(&format!("{} ({} run{})", c.label, c.runs.len(), if c.runs.len() == 1 { "" } else { "s" }), max_chars))
        .collect()
}

fn wrap(text: &str, max_chars: usize) -> Vec<String> {
    let mut breaks: Vec<usize> =
        text.match_indices(", ").map(|(i, m)| i + m.len()).chain(text.match_indices(" (").map(|(i, _)| i + 1)).collect();
    breaks.sort_unstable();
    breaks.dedup();
    let mut lines: Vec<String> = Vec::new();
    let mut start = 0;
    for end in breaks.into_iter().chain(std::iter::once(text.len())) {
        let piece = &text[start..end];
        start = end;
        match lines.last_mut() {
            Some(line) if line.chars().count() + piece.chars().count() <= max_chars => line.push_str(piece),
            _ if piece.is_empty() => {}
            _ => lines.push(piece.to_string()),
        }
    }
    for line in &mut lines {
        line.truncate(line.trim_end().len());
    }
    lines
}

/// The image size for a chart of `size` with the legend of `legend` below it.
fn with_legend(size: (u32, u32), legend: &[Vec<String>]) -> (u32, u32) {
    (size.0, size.1 + legend_height(legend))
}

fn legend_for(curves: &[Curve], width: u32) -> Vec<Vec<String>> {
    let room = (f64::from(width) - f64::from(LEGEND_LEFT + LEGEND_TEXT) - 12.0) / LEGEND_CHAR;
    legend_entries(curves, room.max(20.0) as usize)
}

/// An env-step count as a tick label: 0, 500, 50k, 1.5M.
pub fn steps_label(x: f64) -> String {
    let short = |v: f64, unit: &str| {
        let text = format!("{v:.1}");
        format!("{}{unit}", text.strip_suffix(".0").unwrap_or(&text))
    };
    match x.abs() {
        a if a >= 1e6 => short(x / 1e6, "M"),
        a if a >= 1e3 => short(x / 1e3, "k"),
        _ => format!("{x:.0}"),
    }
}

pub(crate) fn register_font() {
    // DejaVu Sans, shipped by the `dejavu` crate: no system fonts needed.
    let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, dejavu::sans::regular());
}

/// Draws with `draw` on a `size` bitmap and encodes it as PNG.
pub(crate) fn png_of<F>(size: (u32, u32), draw: F) -> Result<Vec<u8>, PlotError>
where
    F: FnOnce(DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>) -> Result<(), PlotError>,
{
    register_font();
    let mut buf = vec![0u8; (size.0 * size.1 * 3) as usize];
    draw(BitMapBackend::with_buffer(&mut buf, size).into_drawing_area())?;
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, size.0, size.1);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        enc.write_header()?.write_image_data(&buf)?;
    }
    Ok(out)
}

/// Draws with `draw` on a `size` SVG document.
pub(crate) fn svg_of<F>(size: (u32, u32), draw: F) -> Result<String, PlotError>
where
    F: FnOnce(DrawingArea<SVGBackend<'_>, plotters::coord::Shift>) -> Result<(), PlotError>,
{
    register_font();
    let mut s = String::new();
    draw(SVGBackend::with_string(&mut s, size).into_drawing_area())?;
    Ok(s)
}

/// The curves as a PNG image: the chart at `size`, its legend below it
/// (the image is taller by the legend's lines).
pub fn png(curves: &[Curve], title: &str, y_label: &str, size: (u32, u32)) -> Result<Vec<u8>, PlotError> {
    let legend = legend_for(curves, size.0);
    png_of(with_legend(size, &legend), |root| draw(root, curves, title, y_label, &legend))
}

/// The curves as an SVG document (sized as [`png`]).
pub fn svg(curves: &[Curve], title: &str, y_label: &str, size: (u32, u32)) -> Result<String, PlotError> {
    let legend = legend_for(curves, size.0);
    svg_of(with_legend(size, &legend), |root| draw(root, curves, title, y_label, &legend))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_colour_is_distinct() {
        for (i, a) in COLORS.iter().enumerate() {
            assert!(COLORS[..i].iter().all(|b| (a.0, a.1, a.2) != (b.0, b.1, b.2)), "colour {i} repeats an earlier one");
        }
    }

    #[test]
    fn band_is_mean_min_max_over_runs() {
        let c = Curve { label: "m".into(), runs: vec![vec![(0.0, 1.0), (10.0, 3.0)], vec![(0.0, 3.0), (10.0, 5.0), (20.0, 9.0)]] };
        assert_eq!(band(&c), vec![(0.0, 2.0, 1.0, 3.0), (10.0, 4.0, 3.0, 5.0)]);
    }

    #[test]
    fn runs_past_the_shared_steps_are_drawn_alone_from_the_last_shared_point() {
        let c = Curve { label: "m".into(), runs: vec![vec![(0.0, 1.0), (10.0, 3.0)], vec![(0.0, 3.0), (10.0, 5.0), (20.0, 9.0)]] };
        assert_eq!(tails(&c), vec![vec![(10.0, 5.0), (20.0, 9.0)]]);
        let one = Curve { label: "m".into(), runs: vec![vec![(0.0, 1.0), (10.0, 3.0)]] };
        assert!(tails(&one).is_empty(), "a single run is its own mean line");
    }

    #[test]
    fn step_ticks_read_as_counts() {
        let labels: Vec<String> = [0.0, 500.0, 50_000.0, 1_000_000.0, 1_500_000.0, 10_000_000.0].map(steps_label).to_vec();
        assert_eq!(labels, ["0", "500", "50k", "1M", "1.5M", "10M"]);
    }

    #[test]
    fn long_legend_labels_wrap_at_commas_and_keep_every_character() {
        let label = "MLP-SAMARL on c, warm start: greedy-orca (a.b = team, train.shield.human_responsibility = 1.0, train.shield.safety_space = 0.05)";
        let lines = wrap(label, 50);
        assert!(lines.len() >= 3, "{lines:?}");
        assert!(lines.iter().all(|l| l.chars().count() <= 50), "{lines:?}");
        assert_eq!(lines.concat().replace(' ', ""), label.replace(' ', ""), "nothing lost or reordered");
        assert_eq!(lines[1], "(a.b = team,", "a break before the parenthesis, after each comma");
        assert_eq!(wrap("short (1 run)", 50), vec!["short (1 run)".to_string()]);
        let one_piece = "x".repeat(80);
        assert_eq!(wrap(&one_piece, 50), vec![one_piece.clone()], "a piece longer than a line stays whole");
    }

    #[test]
    fn the_image_grows_by_the_legend_lines() {
        let c = |label: &str| Curve { label: label.into(), runs: vec![vec![(0.0, 1.0), (10.0, 3.0)]] };
        let curves = [c("a"), c(&"b, ".repeat(60))];
        let legend = legend_for(&curves, 900);
        assert_eq!(legend[0], vec!["a (1 run)".to_string()]);
        assert!(legend[1].len() >= 2);
        let lines: usize = legend.iter().map(Vec::len).sum();
        let grown = 560 + 2 * 6 + 18 * u32::try_from(lines).unwrap();
        assert_eq!(legend_height(&legend), grown - 560);
        assert_eq!(with_legend((900, 560), &legend), (900, grown));
        assert!(svg(&curves, "t", "y", (900, 560)).unwrap().contains(&format!("height=\"{grown}\"")));
    }

    #[test]
    fn png_and_svg_are_produced() {
        let c = Curve { label: "m".into(), runs: vec![vec![(0.0, 1.0), (10.0, 3.0)]] };
        let p = png(std::slice::from_ref(&c), "t", "y", (320, 240)).unwrap();
        assert_eq!(&p[1..4], b"PNG");
        assert!(svg(&[c], "t", "y", (320, 240)).unwrap().contains("<svg"));
        assert!(matches!(png(&[], "t", "y", (320, 240)), Err(PlotError::Empty)));
    }
}
