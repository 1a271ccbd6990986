//! Table I as a figure: per panel (a score), groups of bars (one group per
//! config, one bar per method) with 95 % confidence whiskers, and the
//! paper's value of the same cell as a black mark. PNG bytes or SVG string.

use std::ops::Range;

use plotters::coord::ranged1d::{KeyPointHint, NoDefaultFormatting, Ranged, ValueFormatter};
use plotters::prelude::*;

use hsam_eval::report::unique;

use crate::plot::{COLORS, PlotError, png_of, svg_of};

/// One cell: a method on a config, our mean ± 95 % CI (None: not evaluated)
/// and the paper's value (None: the paper has none).
#[derive(Clone, Debug, PartialEq)]
pub struct Bar {
    pub method: String,
    pub config: String,
    pub ours: Option<(f64, f64)>,
    pub paper: Option<f64>,
}

/// One score's bars, drawn on 0..100.
#[derive(Clone, Debug, PartialEq)]
pub struct Panel {
    pub title: String,
    pub bars: Vec<Bar>,
}

/// The x axis: one unit per config, config `c` centred on `c`, labelled
/// with its name.
struct Groups(Vec<String>);

impl Ranged for Groups {
    type FormatOption = NoDefaultFormatting;
    type ValueType = f64;

    fn map(&self, value: &f64, limit: (i32, i32)) -> i32 {
        let t = (value + 0.5) / self.0.len() as f64;
        limit.0 + (t * f64::from(limit.1 - limit.0)).round() as i32
    }

    fn key_points<H: KeyPointHint>(&self, _hint: H) -> Vec<f64> {
        (0..self.0.len()).map(|c| c as f64).collect()
    }

    fn range(&self) -> Range<f64> {
        -0.5..self.0.len() as f64 - 0.5
    }
}

impl ValueFormatter<f64> for Groups {
    fn format_ext(&self, value: &f64) -> String {
        self.0.get(value.round().max(0.0) as usize).cloned().unwrap_or_default()
    }
}

/// Group `c` of `n_methods` bars: the x interval of bar `m`.
fn slot(c: usize, m: usize, n_methods: usize) -> (f64, f64) {
    let width = 0.8 / n_methods as f64;
    let left = c as f64 - 0.4 + m as f64 * width;
    (left + 0.1 * width, left + 0.9 * width)
}

fn draw<DB: DrawingBackend>(root: DrawingArea<DB, plotters::coord::Shift>, panels: &[Panel]) -> Result<(), PlotError>
where
    DB::ErrorType: 'static,
{
    let all = panels.iter().flat_map(|p| &p.bars);
    if !all.clone().any(|b| b.ours.is_some_and(|(m, _)| m.is_finite()) || b.paper.is_some()) {
        return Err(PlotError::Empty);
    }
    let methods = unique(all.clone().map(|b| b.method.as_str()));
    let e = |err: &dyn std::fmt::Display| PlotError::Draw(err.to_string());
    root.fill(&WHITE).map_err(|x| e(&x))?;
    let (width, height) = root.dim_in_pixel();
    let (plots, legend) = root.split_vertically(height.saturating_sub(LEGEND_HEIGHT));
    for (area, panel) in plots.split_evenly((1, panels.len())).into_iter().zip(panels) {
        let configs = unique(panel.bars.iter().map(|b| b.config.as_str()));
        let mut chart = ChartBuilder::on(&area)
            .caption(&panel.title, ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(30)
            .y_label_area_size(40)
            .build_cartesian_2d(Groups(configs.iter().map(|c| c.to_string()).collect()), 0.0..105.0)
            .map_err(|x| e(&x))?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .y_labels(11)
            .y_label_formatter(&|v| format!("{v:.0}"))
            .light_line_style(WHITE)
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(|x| e(&x))?;
        let at = |b: &Bar| Some((configs.iter().position(|c| *c == b.config)?, methods.iter().position(|m| *m == b.method)?));
        for (m, method) in methods.iter().enumerate() {
            let color = COLORS[m % COLORS.len()];
            let ours: Vec<(usize, f64, f64)> = panel
                .bars
                .iter()
                .filter(|b| b.method == *method)
                .filter_map(|b| Some((at(b)?.0, b.ours?.0, b.ours?.1)))
                .filter(|(_, mean, _)| mean.is_finite())
                .collect();
            chart
                .draw_series(ours.iter().map(|&(c, mean, _)| {
                    let (x0, x1) = slot(c, m, methods.len());
                    Rectangle::new([(x0, 0.0), (x1, mean)], color.filled())
                }))
                .map_err(|x| e(&x))?;
            chart
                .draw_series(ours.iter().filter(|(_, _, ci)| ci.is_finite() && *ci > 0.0).map(|&(c, mean, ci)| {
                    let (x0, x1) = slot(c, m, methods.len());
                    let mid = (x0 + x1) / 2.0;
                    PathElement::new(vec![(mid, (mean - ci).max(0.0)), (mid, (mean + ci).min(100.0))], BLACK.stroke_width(1))
                }))
                .map_err(|x| e(&x))?;
        }
        chart
            .draw_series(panel.bars.iter().filter_map(|b| {
                let (c, m) = at(b)?;
                let (x0, x1) = slot(c, m, methods.len());
                Some(PathElement::new(vec![(x0, b.paper?), (x1, b.paper?)], BLACK.stroke_width(3)))
            }))
            .map_err(|x| e(&x))?;
    }
    // The legend below the panels: one entry per method, then the paper's mark.
    let entries = methods.len() + 1;
    let step = (width.saturating_sub(40) / entries as u32).max(1) as i32;
    let font = ("sans-serif", 14).into_font().color(&BLACK);
    for k in 0..entries {
        let x = 20 + k as i32 * step;
        let y = (LEGEND_HEIGHT / 2) as i32;
        let label = match methods.get(k) {
            Some(m) => {
                let color = COLORS[k % COLORS.len()];
                legend.draw(&Rectangle::new([(x, y - 6), (x + 14, y + 6)], color.filled())).map_err(|x| e(&x))?;
                m.to_string()
            }
            None => {
                legend.draw(&PathElement::new(vec![(x, y), (x + 14, y)], BLACK.stroke_width(3))).map_err(|x| e(&x))?;
                "the paper's value".to_string()
            }
        };
        legend.draw(&Text::new(label, (x + 20, y - 8), font.clone())).map_err(|x| e(&x))?;
    }
    root.present().map_err(|x| e(&x))?;
    Ok(())
}

/// Pixels below the panels for the legend.
const LEGEND_HEIGHT: u32 = 40;

/// The panels side by side as a PNG image.
pub fn png(panels: &[Panel], size: (u32, u32)) -> Result<Vec<u8>, PlotError> {
    png_of(size, |root| draw(root, panels))
}

/// The panels side by side as an SVG document.
pub fn svg(panels: &[Panel], size: (u32, u32)) -> Result<String, PlotError> {
    svg_of(size, |root| draw(root, panels))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bar(method: &str, config: &str, ours: Option<(f64, f64)>, paper: Option<f64>) -> Bar {
        Bar { method: method.into(), config: config.into(), ours, paper }
    }

    #[test]
    fn bars_of_a_group_are_disjoint_and_inside_it() {
        for n in 1..=8 {
            for c in 0..3 {
                let slots: Vec<(f64, f64)> = (0..n).map(|m| slot(c, m, n)).collect();
                for (m, &(x0, x1)) in slots.iter().enumerate() {
                    assert!(x0 < x1 && x0 > c as f64 - 0.5 && x1 < c as f64 + 0.5, "{n} {c} {m}");
                    if m > 0 {
                        assert!(slots[m - 1].1 < x0);
                    }
                }
            }
        }
    }

    #[test]
    fn png_and_svg_show_every_method_and_config() {
        let panels = [
            Panel {
                title: "allocation score".into(),
                bars: vec![
                    bar("ours-a", "3r5h10p", Some((90.0, 2.0)), Some(93.0)),
                    bar("ours-b", "3r5h10p", None, Some(27.0)),
                    bar("ours-a", "5r5h10p", Some((80.0, 3.0)), None),
                ],
            },
            Panel { title: "social score".into(), bars: vec![bar("ours-a", "3r5h10p", Some((70.0, 5.0)), Some(91.0))] },
        ];
        let p = png(&panels, (900, 400)).unwrap();
        assert_eq!(&p[1..4], b"PNG");
        let s = svg(&panels, (900, 400)).unwrap();
        for text in ["ours-a", "ours-b", "3r5h10p", "5r5h10p", "the paper", "allocation score", "social score"] {
            assert!(s.contains(text), "{text} missing from the SVG");
        }
        let empty = [Panel { title: "t".into(), bars: vec![bar("m", "c", None, None)] }];
        assert!(matches!(png(&empty, (300, 200)), Err(PlotError::Empty)));
    }
}
