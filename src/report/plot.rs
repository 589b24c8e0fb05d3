//! The PNG figures (plotters, bitmap backend, an embedded font).
use super::{mean_std, out_err, Group, Run};
use crate::Result;
use plotters::prelude::*;
use std::path::Path;

const SIZE: (u32, u32) = (900, 540);

/// (x, mean, min, max) points of a curve with its band.
pub type Band = Vec<(f64, f64, f64, f64)>;

fn color(variant: &str) -> RGBColor {
    let [r, g, b] = super::style(variant).map_or([127, 127, 127], |s| s.colour);
    RGBColor(r, g, b)
}

/// A white PNG canvas of [`SIZE`] at `path`.
fn canvas(path: &Path) -> Result<DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>> {
    let root = BitMapBackend::new(path, SIZE).into_drawing_area();
    root.fill(&WHITE).map_err(|e| out_err(path, e))?;
    Ok(root)
}

/// A chart's title, margin and label areas (`y_area` wide on the left) on `root`.
fn frame<'a, 'b>(
    root: &'a DrawingArea<BitMapBackend<'b>, plotters::coord::Shift>,
    title: &str,
    y_area: u32,
) -> ChartBuilder<'a, 'b, BitMapBackend<'b>> {
    let mut c = ChartBuilder::on(root);
    c.caption(title, ("sans-serif", 24))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(y_area);
    c
}

/// The band's fill: the variant's colour at this opacity over white.
pub const BAND_ALPHA: f64 = 0.2;

/// The fill of `variant`'s band as it lands on the white background.
pub fn band_rgb(variant: &str) -> [u8; 3] {
    let c = color(variant);
    let mix = |x: u8| (x as f64 * BAND_ALPHA + 255.0 * (1.0 - BAND_ALPHA)).round() as u8;
    [mix(c.0), mix(c.1), mix(c.2)]
}

/// Registers the embedded font for plotters' "sans-serif" family once.
fn fonts() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // An error only means no text; the plot itself still draws.
        let _ = plotters::style::register_font(
            "sans-serif",
            FontStyle::Normal,
            epaint_default_fonts::UBUNTU_LIGHT,
        );
    });
}

/// A run's evaluations on the group's grid (multiples of the interval, the nearest within
/// half an interval).
fn on_grid(r: &Run, interval: u64, k: u64) -> Option<f64> {
    let t = k * interval;
    let &(s, v) = r
        .metrics
        .evals
        .iter()
        .min_by_key(|(s, _)| (s.abs_diff(t), *s))?;
    (2 * s.abs_diff(t) < interval.max(1)).then_some(v)
}

/// (mean, min, max) of `xs`, or None for none.
fn spread(xs: &[f64]) -> Option<(f64, f64, f64)> {
    let m = mean_std(xs)?.mean;
    let lo = xs.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = xs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    Some((m, lo, hi))
}

/// (label, points) of one group's returns: the mean over seeds on the evaluation grid with
/// the seeds' min-max band, or one line per seed for a mixed group.
pub fn return_series(g: &Group) -> Vec<(String, Band)> {
    let v = &g.key.variant;
    if g.is_mixed() || !g.dup_seeds.is_empty() {
        return g
            .runs
            .iter()
            .map(|r| {
                let pts = r
                    .metrics
                    .evals
                    .iter()
                    .map(|&(s, m)| (s as f64, m, m, m))
                    .collect();
                (format!("{v} seed {} (mixed, not averaged)", r.seed), pts)
            })
            .collect();
    }
    let Some(interval) = g.interval() else {
        return Vec::new();
    };
    let max = g
        .runs
        .iter()
        .filter_map(|r| r.metrics.evals.last().map(|e| e.0))
        .max()
        .unwrap_or(0);
    let mut pts = Vec::new();
    for k in 0..=(max + interval / 2) / interval.max(1) {
        let xs: Vec<f64> = g
            .runs
            .iter()
            .filter_map(|r| on_grid(r, interval, k))
            .collect();
        if let Some((m, lo, hi)) = spread(&xs) {
            pts.push(((k * interval) as f64, m, lo, hi));
        }
    }
    let label = match g.runs.len() {
        1 => format!("{v} (1 seed)"),
        n => format!("{v} (mean of {n} seeds, band min-max)"),
    };
    vec![(label, pts)]
}

/// A variant's paper values: colour, label, (env step, mean, std) points.
pub type Marker = (RGBColor, String, Vec<(f64, f64, f64)>);

/// The paper's values for `variant` on `task` as (env step, mean, std): its Table 1 column where
/// it has one, else Table 2 (100k, no std).
pub fn paper_points(task: &str, variant: &str) -> Vec<(f64, f64, f64)> {
    if super::paper_table1_name(variant).is_some() {
        return super::TARGETS
            .iter()
            .filter_map(|&t| super::paper_table1(variant, task, t).map(|(m, s)| (t as f64, m, s)))
            .collect();
    }
    super::paper_table2(task, variant)
        .map(|m| vec![(super::TARGETS[0] as f64, m, 0.0)])
        .unwrap_or_default()
}

/// A curve's band as one polygon: the upper edge left to right, then the lower back.
fn band_polygon(p: &Band) -> Vec<(f64, f64)> {
    p.iter()
        .map(|q| (q.0, q.3))
        .chain(p.iter().rev().map(|q| (q.0, q.2)))
        .collect()
}

/// The evaluation returns of `groups` (one task): per group the mean over seeds with a
/// min-max band, from env step 0, and the paper's values as markers with their std.
pub fn returns(path: &Path, title: &str, task: &str, groups: &[&Group]) -> Result<()> {
    fonts();
    let series: Vec<(RGBColor, String, Band)> = groups
        .iter()
        .flat_map(|g| {
            let c = color(&g.key.variant);
            return_series(g).into_iter().map(move |(l, p)| (c, l, p))
        })
        .filter(|s| !s.2.is_empty())
        .collect();
    let (mut x1, mut y0, mut y1) = (1.0f64, f64::INFINITY, f64::NEG_INFINITY);
    for &(x, _, lo, hi) in series.iter().flat_map(|s| s.2.iter()) {
        x1 = x1.max(x);
        y0 = y0.min(lo);
        y1 = y1.max(hi);
    }
    // The axis ends at the runs' last step; each variant's next paper value past it is an arrow
    // at the right edge.
    let all = paper_markers(task, groups);
    let runs_end = (!series.is_empty()).then_some(x1);
    x1 = axis_end(runs_end, all.iter().flat_map(|m| m.2.iter().map(|p| p.0)));
    let (markers, beyond) = split_markers(all, x1);
    for &(_, m, sd) in markers.iter().flat_map(|m| m.2.iter()) {
        y0 = y0.min(m - sd);
        y1 = y1.max(m + sd);
    }
    for &(_, _, m) in &beyond {
        (y0, y1) = (y0.min(m), y1.max(m));
    }
    if !y0.is_finite() {
        (y0, y1) = (0.0, 1.0);
    }
    let pad = ((y1 - y0) * 0.05).max(1.0);
    let e = |e| out_err(path, e);
    let root = canvas(path)?;
    let mut chart = frame(&root, title, 65)
        .build_cartesian_2d(0f64..x1 * 1.04, (y0 - pad)..(y1 + pad))
        .map_err(e)?;
    chart
        .configure_mesh()
        .x_desc("environment steps")
        .y_desc("evaluation return")
        .x_label_formatter(&|x| format!("{:.0}k", x / 1000.0))
        .y_label_formatter(&|y| format!("{y:.0}"))
        .draw()
        .map_err(e)?;
    for (c, _, p) in &series {
        if p.iter().any(|q| q.3 > q.2) {
            chart
                .draw_series(std::iter::once(Polygon::new(
                    band_polygon(p),
                    c.mix(BAND_ALPHA).filled(),
                )))
                .map_err(e)?;
        }
    }
    for (c, label, p) in &series {
        let c = *c;
        chart
            .draw_series(LineSeries::new(
                p.iter().map(|q| (q.0, q.1)),
                c.stroke_width(2),
            ))
            .map_err(e)?
            .label(label.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
    }
    for (c, label, pts) in &markers {
        let c = *c;
        for &(x, m, sd) in pts.iter().filter(|p| p.2 > 0.0) {
            chart
                .draw_series(std::iter::once(PathElement::new(
                    vec![(x, m - sd), (x, m + sd)],
                    c.stroke_width(2),
                )))
                .map_err(e)?;
        }
        chart
            .draw_series(
                pts.iter()
                    .map(|&(x, m, _)| TriangleMarker::new((x, m), 8, c.filled())),
            )
            .map_err(e)?
            .label(label.clone())
            .legend(move |(x, y)| TriangleMarker::new((x + 10, y), 6, c.filled()));
    }
    let edge = x1 * 1.04;
    for &(c, step, m) in &beyond {
        let arrow = EmptyElement::at((edge, m))
            + Polygon::new(vec![(-12, -7), (0, 0), (-12, 7)], c.filled())
            + Text::new(
                format!("{:.0}k", step / 1000.0),
                (-46, -6),
                ("sans-serif", 14).into_font().color(&c),
            );
        chart.plotting_area().draw(&arrow).map_err(e)?;
    }
    finish(&mut chart, &root, SeriesLabelPosition::LowerRight, path)
}

/// Where the returns' x axis ends: at the runs' last step, or with no runs at the last paper
/// value (so a run just past 100k is not drawn on a 500k axis).
pub fn axis_end(runs_end: Option<f64>, markers: impl Iterator<Item = f64>) -> f64 {
    runs_end
        .unwrap_or_else(|| markers.fold(1.0, f64::max))
        .max(1.0)
}

/// The markers at or before `x_end`, and for each variant its first value past it, as
/// (colour, env step, mean) for an arrow at the edge.
pub fn split_markers(all: Vec<Marker>, x_end: f64) -> (Vec<Marker>, Vec<(RGBColor, f64, f64)>) {
    let mut beyond = Vec::new();
    let inside = all
        .into_iter()
        .map(|(c, label, pts)| {
            let (ins, outs): (Vec<_>, Vec<_>) = pts.into_iter().partition(|p| p.0 <= x_end);
            if let Some(p) = outs.iter().min_by(|a, b| a.0.total_cmp(&b.0)) {
                beyond.push((c, p.0, p.1));
            }
            // Kept when empty: its legend entry names the arrows' variant.
            (c, label, ins)
        })
        .collect();
    (inside, beyond)
}

/// The paper's values for the groups' variants, as markers.
fn paper_markers(task: &str, groups: &[&Group]) -> Vec<Marker> {
    let mut variants: Vec<&str> = groups.iter().map(|g| g.key.variant.as_str()).collect();
    variants.dedup();
    variants
        .iter()
        .map(|v| {
            let pts = paper_points(task, v);
            let src = match super::paper_table1_name(v) {
                Some(_) => "Table 1, ± std",
                None => "Table 2",
            };
            (color(v), format!("paper {v} ({src})"), pts)
        })
        .filter(|m| !m.2.is_empty())
        .collect()
}

/// (label, dashed, points) of one group's auxiliary terms (its variant's, in their order; the
/// first solid, the others dashed): each seed's mean in at most 200 bins along the steps, then
/// the mean over seeds with their min-max; only positive values (log axis).
pub fn aux_series(g: &Group) -> Vec<(String, bool, Band)> {
    let max = g
        .runs
        .iter()
        .flat_map(|r| r.metrics.aux.iter().map(|a| a.env_step))
        .max()
        .unwrap_or(0);
    let width = (max / 200).max(1);
    let mut out = Vec::new();
    let names: Vec<&str> = match g.key.variant.parse::<crate::config::Variant>() {
        Ok(v) => v.algo().terms.iter().map(|t| t.name).collect(),
        Err(_) => super::term_names(),
    };
    for (k, name) in names.into_iter().enumerate() {
        let dashed = k > 0;
        // bin -> each seed's mean there.
        let mut bins: std::collections::BTreeMap<u64, Vec<f64>> = Default::default();
        for r in &g.runs {
            let mut mine: std::collections::BTreeMap<u64, (f64, usize)> = Default::default();
            for a in &r.metrics.aux {
                if let Some(v) = a.get(name).filter(|v| *v > 0.0) {
                    let b = mine.entry(a.env_step / width).or_insert((0.0, 0));
                    b.0 += v;
                    b.1 += 1;
                }
            }
            for (b, (sum, n)) in mine {
                bins.entry(b).or_default().push(sum / n as f64);
            }
        }
        if !bins.is_empty() {
            let pts = bins
                .into_iter()
                .filter_map(|(b, xs)| {
                    let (m, lo, hi) = spread(&xs)?;
                    Some((((b * width) + width / 2) as f64, m, lo, hi))
                })
                .collect();
            out.push((format!("{} {name}", g.key.variant), dashed, pts));
        }
    }
    out
}

/// The auxiliary terms of `groups`: the mean over seeds with a min-max band.
pub fn aux_losses(path: &Path, title: &str, groups: &[&Group]) -> Result<()> {
    fonts();
    let series: Vec<(RGBColor, String, bool, Band)> = groups
        .iter()
        .flat_map(|g| {
            let c = color(&g.key.variant);
            let n = g.runs.len();
            aux_series(g).into_iter().map(move |(l, d, p)| {
                let l = match n {
                    1 => l,
                    n => format!("{l} (mean of {n}, band min-max)"),
                };
                (c, l, d, p)
            })
        })
        .collect();
    let (mut x1, mut y0, mut y1) = (1.0f64, f64::INFINITY, 0.0f64);
    for &(x, _, lo, hi) in series.iter().flat_map(|s| s.3.iter()) {
        x1 = x1.max(x);
        y0 = y0.min(lo);
        y1 = y1.max(hi);
    }
    if !y0.is_finite() {
        (y0, y1) = (1e-3, 1.0);
    }
    let (y0, y1) = (y0 / 1.5, (y1 * 1.5).max(y0 * 10.0));
    let e = |e| out_err(path, e);
    let root = canvas(path)?;
    let mut chart = frame(&root, title, 75)
        .build_cartesian_2d(0f64..x1 * 1.02, (y0..y1).log_scale())
        .map_err(e)?;
    chart
        .configure_mesh()
        .x_desc("environment steps")
        .y_desc("loss (log scale)")
        .x_label_formatter(&|x| format!("{:.0}k", x / 1000.0))
        .y_label_formatter(&|y| format!("{y:.1e}"))
        .draw()
        .map_err(e)?;
    for (c, _, _, p) in &series {
        if p.iter().any(|q| q.3 > q.2) {
            chart
                .draw_series(std::iter::once(Polygon::new(
                    band_polygon(p),
                    c.mix(BAND_ALPHA / 2.0).filled(),
                )))
                .map_err(e)?;
        }
    }
    for (c, label, dashed, p) in &series {
        let c = *c;
        let style = c.stroke_width(2);
        let line = p.iter().map(|q| (q.0, q.1));
        if *dashed {
            chart
                .draw_series(DashedLineSeries::new(line, 8, 5, style))
                .map_err(e)?
                .label(label.clone())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 8, y)], c.stroke_width(2))
                });
        } else {
            chart
                .draw_series(LineSeries::new(line, style))
                .map_err(e)?
                .label(label.clone())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2))
                });
        }
    }
    finish(&mut chart, &root, SeriesLabelPosition::UpperRight, path)
}

/// The legend in its corner, then the PNG written.
fn finish<'a, CT: plotters::coord::CoordTranslate>(
    chart: &mut ChartContext<'a, BitMapBackend<'a>, CT>,
    root: &DrawingArea<BitMapBackend<'a>, plotters::coord::Shift>,
    corner: SeriesLabelPosition,
    path: &Path,
) -> Result<()> {
    let e = |e| out_err(path, e);
    chart
        .configure_series_labels()
        .position(corner)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(e)?;
    root.present().map_err(e)
}
