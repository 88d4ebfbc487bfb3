//! PNG charts with `plotters` (bitmap backend only): error CDFs for pose estimates, line
//! charts for training curves, bar pairs for ablations and scatter plots (the slide-yaw coupling).
//!
//! Text goes through plotters' pure-Rust `ab_glyph` font path, so the crate builds without
//! fontconfig or freetype. The font file is looked up at run time: `$GRLOC_FONT` if set, else the
//! first of [`FONT_CANDIDATES`] that exists. Without any font the charts are drawn without text
//! (axes, grid and lines only) and a warning is printed once. Every PNG is written atomically
//! (`splat::output::write_png`).

use std::ops::Range;
use std::path::Path;
use std::sync::OnceLock;

use anyhow::{bail, Context, Result};
use plotters::coord::Shift;
use plotters::prelude::*;

/// Environment variable naming a TTF/OTF file for chart text.
pub const FONT_ENV: &str = "GRLOC_FONT";
/// Font files tried in order when `$GRLOC_FONT` is unset (Debian/Ubuntu, Fedora, Arch, macOS,
/// Windows).
pub const FONT_CANDIDATES: &[&str] = &[
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu-sans-fonts/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
    "/usr/share/fonts/liberation-sans/LiberationSans-Regular.ttf",
    "/System/Library/Fonts/Supplemental/Arial.ttf",
    "/Library/Fonts/Arial.ttf",
    "C:\\Windows\\Fonts\\arial.ttf",
];
/// Size of an error-CDF PNG (two panels side by side).
pub const CDF_SIZE: (u32, u32) = (1200, 500);
/// Size of a line-chart PNG.
pub const LINE_SIZE: (u32, u32) = (900, 540);
/// Layout shared by every chart: blank border, title size, height of the x-axis label band.
const CHART_MARGIN_PX: u32 = 15;
const TITLE_FONT_PX: u32 = 24;
const X_LABEL_AREA_PX: u32 = 40;

/// Registers a font under "sans-serif" once; `true` when chart text can be drawn.
pub fn font_available() -> bool {
    static FONT: OnceLock<bool> = OnceLock::new();
    *FONT.get_or_init(|| {
        let env = std::env::var(FONT_ENV).ok();
        let candidates = env.iter().map(String::as_str).chain(FONT_CANDIDATES.iter().copied());
        for path in candidates {
            if let Ok(bytes) = std::fs::read(path) {
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                if plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok() {
                    return true;
                }
            }
        }
        eprintln!("warning: no font file found (set {FONT_ENV}); charts are drawn without text");
        false
    })
}

/// Line colours, cycled.
const PALETTE: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(23, 190, 207),
];

fn colour(i: usize) -> RGBColor {
    PALETTE[i % PALETTE.len()]
}

fn plot_err<E: std::error::Error + Send + Sync>(e: DrawingAreaErrorKind<E>) -> anyhow::Error {
    anyhow::anyhow!("drawing the chart: {e}")
}

/// The empirical CDF of `values` as (value, fraction <= value) steps, starting at (0, 0).
pub fn cdf_points(values: &[f64]) -> Vec<(f64, f64)> {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    v.sort_by(f64::total_cmp);
    let n = v.len().max(1) as f64;
    let mut out = vec![(0.0, 0.0)];
    for (i, x) in v.iter().enumerate() {
        out.push((*x, i as f64 / n));
        out.push((*x, (i + 1) as f64 / n));
    }
    out
}

/// Error at the `q` quantile (for the x range of a CDF panel).
fn quantile(values: &[f64], q: f64) -> f64 {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

fn draw_cdf_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    x_label: &str,
    curves: &[(&str, Vec<f64>)],
    text: bool,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    // x range: the 95th percentile of the worst curve (a few outliers would squash the rest).
    let x_max = curves.iter().map(|(_, v)| quantile(v, 0.95)).fold(0.0f64, f64::max);
    let x_max = if x_max > 0.0 { x_max * 1.1 } else { 1.0 };
    let mut builder = ChartBuilder::on(area);
    builder.margin(CHART_MARGIN_PX);
    if text {
        builder.x_label_area_size(X_LABEL_AREA_PX).y_label_area_size(50);
    }
    let mut chart = builder.build_cartesian_2d(0.0..x_max, 0.0..1.0).map_err(plot_err)?;
    let mut mesh = chart.configure_mesh();
    if text {
        mesh.x_desc(x_label).y_desc("fraction of frames");
    } else {
        mesh.x_labels(0).y_labels(0);
    }
    mesh.draw().map_err(plot_err)?;
    for (i, (name, values)) in curves.iter().enumerate() {
        let c = colour(i);
        let points: Vec<(f64, f64)> = cdf_points(values).into_iter().map(|(x, y)| (x.min(x_max), y)).collect();
        let series = chart.draw_series(LineSeries::new(points, c.stroke_width(2))).map_err(plot_err)?;
        if text {
            let name = name.to_string();
            series.label(name).legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
        }
    }
    if text && !curves.is_empty() {
        draw_legend(&mut chart, SeriesLabelPosition::LowerRight)?;
    }
    Ok(())
}

/// The series' legend, boxed on a translucent white background.
fn draw_legend<'a, DB: DrawingBackend + 'a, CT: plotters::coord::CoordTranslate>(chart: &mut ChartContext<'a, DB, CT>, at: SeriesLabelPosition) -> Result<()>
where
    DB::ErrorType: 'static,
{
    chart.configure_series_labels().position(at).background_style(WHITE.mix(0.8)).border_style(BLACK).draw().map_err(plot_err)
}

/// Draws `draw` on a white bitmap of `(w, h)` pixels and writes it to `path` as a PNG.
fn draw_png(path: &Path, (w, h): (u32, u32), draw: impl FnOnce(&DrawingArea<BitMapBackend<'_>, Shift>) -> Result<()>) -> Result<()> {
    let mut buf = vec![0u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(plot_err)?;
        draw(&root)?;
        root.present().map_err(plot_err)?;
    }
    let img = image::RgbImage::from_raw(w, h, buf).context("chart buffer size")?;
    splat::output::write_png(path, &img)
}

/// Two panels side by side: the CDF of the translation error (cm) and of the rotation error
/// (deg), one line per curve; `curves` holds `(name, [(t_cm, r_deg)])`.
pub fn error_cdf_png(path: &Path, title: &str, curves: &[(&str, Vec<(f64, f64)>)]) -> Result<()> {
    let text = font_available();
    draw_png(path, CDF_SIZE, |root| {
        let body = if text { root.titled(title, ("sans-serif", TITLE_FONT_PX)).map_err(plot_err)? } else { root.clone() };
        let panels = body.split_evenly((1, 2));
        let t: Vec<(&str, Vec<f64>)> = curves.iter().map(|(n, e)| (*n, e.iter().map(|x| x.0).collect())).collect();
        let r: Vec<(&str, Vec<f64>)> = curves.iter().map(|(n, e)| (*n, e.iter().map(|x| x.1).collect())).collect();
        draw_cdf_panel(&panels[0], "translation error (cm)", &t, text)?;
        draw_cdf_panel(&panels[1], "rotation error (deg)", &r, text)?;
        Ok(())
    })
}

/// A line chart of `series` (`(name, [(x, y)])`), e.g. loss against step; `log_y` plots y on a
/// log scale (non-positive values are dropped there).
pub fn line_chart_png(path: &Path, title: &str, y_label: &str, series: &[(&str, Vec<(f64, f64)>)], log_y: bool) -> Result<()> {
    let text = font_available();
    let keep = |p: &&(f64, f64)| p.0.is_finite() && p.1.is_finite() && (!log_y || p.1 > 0.0);
    let all: Vec<(f64, f64)> = series.iter().flat_map(|(_, s)| s.iter().filter(keep).copied()).collect();
    if all.is_empty() {
        bail!("{}: no finite points to plot", path.display());
    }
    let (x, y, log_y) = line_ranges(&all, log_y);
    draw_png(path, LINE_SIZE, |root| {
        let mut builder = ChartBuilder::on(root);
        builder.margin(CHART_MARGIN_PX);
        if text {
            builder.caption(title, ("sans-serif", TITLE_FONT_PX)).x_label_area_size(X_LABEL_AREA_PX).y_label_area_size(70);
        }
        macro_rules! finish {
            ($chart:expr) => {{
                let mut chart = $chart;
                let mut mesh = chart.configure_mesh();
                if text {
                    mesh.x_desc("step").y_desc(y_label).x_label_formatter(&tick_label).y_label_formatter(&tick_label);
                } else {
                    mesh.x_labels(0).y_labels(0);
                }
                mesh.draw().map_err(plot_err)?;
                for (i, (name, s)) in series.iter().enumerate() {
                    let c = colour(i);
                    let pts: Vec<(f64, f64)> = s.iter().filter(keep).copied().collect();
                    let drawn = chart.draw_series(LineSeries::new(pts, c.stroke_width(2))).map_err(plot_err)?;
                    if text {
                        drawn
                            .label(name.to_string())
                            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
                    }
                }
                if text {
                    draw_legend(&mut chart, SeriesLabelPosition::UpperRight)?;
                }
            }};
        }
        if log_y {
            finish!(builder.build_cartesian_2d(x, y.log_scale()).map_err(plot_err)?);
        } else {
            finish!(builder.build_cartesian_2d(x, y).map_err(plot_err)?);
        }
        Ok(())
    })
}

/// Smallest ratio of the largest to the smallest value that a log-scale chart is drawn for.
const MIN_LOG_SPAN: f64 = 3.0;
/// Half the width of an axis whose points all share one value.
const FLAT_AXIS_HALF_WIDTH: f64 = 0.5;
/// Blank band above and below a linear y range, as a fraction of it.
const Y_PAD_FRACTION: f64 = 0.05;

/// A line chart's x and y ranges over `points` (all finite), and whether its y axis is a log
/// one: within less than MIN_LOG_SPAN plotters' log axis has no ticks at all, so a narrower
/// log chart is drawn linearly (its non-positive values still dropped by the caller).
fn line_ranges(points: &[(f64, f64)], log_y: bool) -> (Range<f64>, Range<f64>, bool) {
    let (mut x0, mut x1) = points.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| (a.min(p.0), b.max(p.0)));
    let (mut y0, mut y1) = points.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| (a.min(p.1), b.max(p.1)));
    if x1 <= x0 {
        x0 -= FLAT_AXIS_HALF_WIDTH;
        x1 += FLAT_AXIS_HALF_WIDTH;
    }
    let log_y = log_y && y1 >= MIN_LOG_SPAN * y0;
    if !log_y {
        let pad = if y1 > y0 { Y_PAD_FRACTION * (y1 - y0) } else { FLAT_AXIS_HALF_WIDTH };
        y0 -= pad;
        y1 += pad;
    }
    (x0..x1, y0..y1, log_y)
}
/// Significant digits of an axis tick label.
const TICK_DIGITS: i32 = 3;

/// An axis tick as people write it: `200`, `0.3`, `0.0125`, `1.5e-5` (plotters prints the f64
/// as it is, `0.30000000000000004`, `200.0`).
fn tick_label(v: &f64) -> String {
    if *v == 0.0 || !v.is_finite() {
        return format!("{v}");
    }
    let magnitude = v.abs().log10().floor() as i32;
    if !(-4..6).contains(&magnitude) {
        return format!("{:.*e}", (TICK_DIGITS - 1) as usize, v);
    }
    let decimals = (TICK_DIGITS - 1 - magnitude).max(0) as usize;
    let s = format!("{v:.decimals$}");
    if s.contains('.') { s.trim_end_matches('0').trim_end_matches('.').to_string() } else { s }
}

/// Size of a scatter-plot PNG.
pub const SCATTER_SIZE: (u32, u32) = (800, 700);
/// Radius of a scatter point, pixels.
const SCATTER_POINT_PX: u32 = 3;
/// Quantile of |value| that bounds each scatter axis (the few points beyond it are drawn at the
/// edge), so that outliers do not squash the rest.
const SCATTER_RANGE_QUANTILE: f64 = 0.95;

/// A scatter plot of `series` (`(name, [(x, y)])`), one colour per series, axes centred on 0.
pub fn scatter_png(path: &Path, title: &str, x_label: &str, y_label: &str, series: &[(&str, Vec<(f64, f64)>)]) -> Result<()> {
    let finite = |p: &&(f64, f64)| p.0.is_finite() && p.1.is_finite();
    let xs: Vec<f64> = series.iter().flat_map(|(_, s)| s.iter().filter(finite).map(|p| p.0.abs())).collect();
    let ys: Vec<f64> = series.iter().flat_map(|(_, s)| s.iter().filter(finite).map(|p| p.1.abs())).collect();
    if xs.is_empty() {
        bail!("{}: no finite points to plot", path.display());
    }
    let bound = |v: &[f64]| {
        let b = quantile(v, SCATTER_RANGE_QUANTILE) * 1.1;
        if b > 0.0 { b } else { 1.0 }
    };
    let (bx, by) = (bound(&xs), bound(&ys));
    let text = font_available();
    draw_png(path, SCATTER_SIZE, |root| {
        let mut builder = ChartBuilder::on(root);
        builder.margin(CHART_MARGIN_PX);
        if text {
            builder.caption(title, ("sans-serif", TITLE_FONT_PX)).x_label_area_size(X_LABEL_AREA_PX).y_label_area_size(60);
        }
        let mut chart = builder.build_cartesian_2d(-bx..bx, -by..by).map_err(plot_err)?;
        let mut mesh = chart.configure_mesh();
        if text {
            mesh.x_desc(x_label).y_desc(y_label).x_label_formatter(&tick_label).y_label_formatter(&tick_label);
        } else {
            mesh.x_labels(0).y_labels(0);
        }
        mesh.draw().map_err(plot_err)?;
        for (i, (name, s)) in series.iter().enumerate() {
            let c = colour(i);
            let pts: Vec<(f64, f64)> = s.iter().filter(finite).map(|p| (p.0.clamp(-bx, bx), p.1.clamp(-by, by))).collect();
            let drawn = chart
                .draw_series(pts.into_iter().map(|p| Circle::new(p, SCATTER_POINT_PX, c.mix(0.7).filled())))
                .map_err(plot_err)?;
            if text {
                drawn.label(name.to_string()).legend(move |(x, y)| Circle::new((x + 10, y), SCATTER_POINT_PX, c.filled()));
            }
        }
        if text && !series.is_empty() {
            draw_legend(&mut chart, SeriesLabelPosition::UpperRight)?;
        }
        Ok(())
    })
}

/// Size of a bar-chart PNG (two panels side by side; 700 px a panel leaves eight labels such
/// as `W/o point (5)` room under their bars).
pub const BAR_SIZE: (u32, u32) = (1400, 500);
/// Gap on each side of a bar, pixels.
const BAR_GAP_PX: u32 = 8;

/// The x axis of a bar chart: `n` equal slots over [0, n], slot `i` spanning [i, i + 1], its
/// key point (tick and label) at the centre. plotters' `(0..n).into_segmented()` has n + 1
/// slots (the integer range is inclusive), which left an empty slot right of the last bar, and
/// `(0..n - 1)` maps a single row to the wrong pixel (its one-value range ignores the offset).
#[derive(Clone, Copy, Debug)]
struct BarSlots(usize);

impl plotters::coord::ranged1d::Ranged for BarSlots {
    type FormatOption = plotters::coord::ranged1d::NoDefaultFormatting;
    type ValueType = f64;

    fn map(&self, value: &f64, (lo, hi): (i32, i32)) -> i32 {
        lo + ((hi - lo) as f64 * value / self.0.max(1) as f64).round() as i32
    }

    fn key_points<H: plotters::coord::ranged1d::KeyPointHint>(&self, hint: H) -> Vec<f64> {
        // All slots or none: a subset of labels would name the wrong bars' neighbours.
        if hint.max_num_points() < self.0 {
            return Vec::new();
        }
        (0..self.0).map(|i| i as f64 + 0.5).collect()
    }

    fn range(&self) -> std::ops::Range<f64> {
        0.0..self.0 as f64
    }
}

impl plotters::coord::ranged1d::ValueFormatter<f64> for BarSlots {
    /// Unlabelled by default: the chart names its slots with `x_label_formatter`.
    fn format(_value: &f64) -> String {
        String::new()
    }
}

/// One bar of a [`bar_pairs_png`] chart: a label, its two values and, for a mean over several
/// runs (an ablation row over seeds), the range of the runs it averages, drawn as a whisker.
#[derive(Clone, Debug, PartialEq)]
pub struct Bar {
    pub label: String,
    pub t_cm: f64,
    pub r_deg: f64,
    /// (min, max) of the translation values averaged into `t_cm`; `None`: no whisker.
    pub t_range: Option<(f64, f64)>,
    /// (min, max) of the rotation values averaged into `r_deg`; `None`: no whisker.
    pub r_range: Option<(f64, f64)>,
    /// The (translation, rotation) values averaged into the bar, one dot each (e.g. one per
    /// seed); empty: none drawn.
    pub points: Vec<(f64, f64)>,
}

impl Bar {
    /// A bar without whiskers.
    pub fn new(label: impl Into<String>, t_cm: f64, r_deg: f64) -> Bar {
        Bar { label: label.into(), t_cm, r_deg, t_range: None, r_range: None, points: Vec::new() }
    }

    /// Panel `k`'s value (0: translation, 1: rotation), non-finite drawn as 0, and its range.
    fn panel(&self, k: usize) -> (f64, Option<(f64, f64)>) {
        let (v, range) = if k == 0 { (self.t_cm, self.t_range) } else { (self.r_deg, self.r_range) };
        let finite = |x: f64| if x.is_finite() { x } else { 0.0 };
        (finite(v), range.map(|(lo, hi)| (finite(lo), finite(hi))))
    }

    /// Panel `k`'s dots: (x within the bar's slot, 0 to 1; value), spread evenly across the
    /// middle of the slot so that equal values stay apart.
    fn panel_points(&self, k: usize) -> Vec<(f64, f64)> {
        let n = self.points.len();
        self.points
            .iter()
            .enumerate()
            .filter(|(_, p)| if k == 0 { p.0.is_finite() } else { p.1.is_finite() })
            .map(|(j, p)| {
                let x = if n < 2 { 0.5 } else { 0.5 - POINT_SPREAD_HALF_SLOT + 2.0 * POINT_SPREAD_HALF_SLOT * j as f64 / (n - 1) as f64 };
                (x, if k == 0 { p.0 } else { p.1 })
            })
            .collect()
    }
}

/// Half the width of a whisker's caps, as a fraction of a bar's slot.
const WHISKER_CAP_HALF_SLOT: f64 = 0.15;
/// Half the width over which a bar's dots are spread, as a fraction of its slot (inside the
/// bar, which leaves `BAR_GAP_PX` on each side).
const POINT_SPREAD_HALF_SLOT: f64 = 0.3;
/// Radius of a bar's dots (px).
const POINT_RADIUS_PX: i32 = 4;

/// Two bar panels, translation (cm) and rotation (deg), one bar per entry of `bars`, e.g. an
/// ablation table; labels are drawn under the bars, a bar's range (if any) as a black whisker,
/// its points (if any) as black dots.
pub fn bar_pairs_png(path: &Path, title: &str, bars: &[Bar]) -> Result<()> {
    if bars.is_empty() {
        bail!("{}: no rows to plot", path.display());
    }
    let text = font_available();
    draw_png(path, BAR_SIZE, |root| {
        let body = if text { root.titled(title, ("sans-serif", TITLE_FONT_PX)).map_err(plot_err)? } else { root.clone() };
        let panels = body.split_evenly((1, 2));
        for (k, (panel, unit)) in panels.iter().zip(["median translation error (cm)", "median rotation error (deg)"]).enumerate() {
            draw_bar_panel(panel, unit, bars, k, text)?;
        }
        Ok(())
    })
}

/// Panel `k` of [`bar_pairs_png`] (0: translation, 1: rotation).
fn draw_bar_panel(panel: &DrawingArea<BitMapBackend<'_>, Shift>, unit: &str, bars: &[Bar], k: usize, text: bool) -> Result<()> {
    let values: Vec<(f64, Option<(f64, f64)>)> = bars.iter().map(|b| b.panel(k)).collect();
    let highest = values.iter().map(|(v, range)| range.map_or(*v, |r| r.1.max(*v))).fold(0.0f64, f64::max);
    let top = highest.max(1e-6) * 1.1;
    let mut builder = ChartBuilder::on(panel);
    builder.margin(CHART_MARGIN_PX);
    if text {
        builder.caption(unit, ("sans-serif", 18)).x_label_area_size(X_LABEL_AREA_PX).y_label_area_size(60);
    }
    // One slot per bar, its label at the slot's centre.
    let mut chart = builder.build_cartesian_2d(BarSlots(bars.len()), 0.0..top).map_err(plot_err)?;
    let formatter = |x: &f64| bars.get(x.floor() as usize).map(|b| b.label.clone()).unwrap_or_default();
    let mut mesh = chart.configure_mesh();
    mesh.disable_x_mesh();
    if text {
        mesh.x_labels(bars.len()).x_label_formatter(&formatter);
    } else {
        mesh.x_labels(0).y_labels(0);
    }
    mesh.draw().map_err(plot_err)?;
    chart
        .draw_series(values.iter().enumerate().map(|(i, (v, _))| {
            let mut bar = Rectangle::new([(i as f64, 0.0), ((i + 1) as f64, *v)], colour(i).filled());
            bar.set_margin(0, 0, BAR_GAP_PX, BAR_GAP_PX);
            bar
        }))
        .map_err(plot_err)?;
    for (i, (_, range)) in values.iter().enumerate() {
        let Some((lo, hi)) = *range else { continue };
        let (x, half) = (i as f64 + 0.5, WHISKER_CAP_HALF_SLOT);
        let lines = [vec![(x, lo), (x, hi)], vec![(x - half, lo), (x + half, lo)], vec![(x - half, hi), (x + half, hi)]];
        chart.draw_series(lines.into_iter().map(|l| PathElement::new(l, BLACK.stroke_width(2)))).map_err(plot_err)?;
    }
    for (i, bar) in bars.iter().enumerate() {
        let dots = bar.panel_points(k).into_iter().map(|(x, v)| Circle::new((i as f64 + x, v.clamp(0.0, top)), POINT_RADIUS_PX, BLACK.filled()));
        chart.draw_series(dots).map_err(plot_err)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::{bar_pairs_png, colour, line_ranges, tick_label, Bar, BarSlots, BAR_SIZE};
    use plotters::style::RGBColor;
    use plotters::coord::ranged1d::Ranged;

    /// Ranges worked out by hand: 5 % padding on a linear y, none on a log one, a flat axis
    /// widened by 0.5 each side, and a log axis asked for over less than 3x drawn linearly.
    #[test]
    fn line_chart_ranges_match_a_hand_computation() {
        let close = |a: std::ops::Range<f64>, b: std::ops::Range<f64>| (a.start - b.start).abs() < 1e-12 && (a.end - b.end).abs() < 1e-12;
        let (x, y, log) = line_ranges(&[(1.0, 2.0), (3.0, 4.0)], false);
        assert!(close(x, 1.0..3.0) && close(y.clone(), 1.9..4.1) && !log, "{y:?}");
        let (_, y, log) = line_ranges(&[(1.0, 2.0), (3.0, 4.0)], true);
        assert!(!log && close(y, 1.9..4.1), "2x is too narrow for a log axis");
        let (_, y, log) = line_ranges(&[(0.0, 1.0), (1.0, 10.0)], true);
        assert!(log && close(y, 1.0..10.0));
        let (x, y, log) = line_ranges(&[(2.0, 5.0)], false);
        assert!(close(x, 1.5..2.5) && close(y, 4.5..5.5) && !log);
    }

    #[test]
    fn ticks_read_as_written_by_hand() {
        let cases = [(0.30000000000000004, "0.3"), (200.0, "200"), (1400.0, "1400"), (0.0125, "0.0125"), (0.1, "0.1"), (0.0, "0"), (-2.5, "-2.5"), (1.5e-5, "1.50e-5"), (2.0e7, "2.00e7")];
        for (v, want) in cases {
            assert_eq!(tick_label(&v), want, "{v}");
        }
    }

    #[test]
    fn bar_slots_split_the_axis_into_n_equal_slots() {
        for n in 1..=5usize {
            let slots = BarSlots(n);
            assert_eq!(slots.map(&0.0, (40, 540)), 40);
            assert_eq!(slots.map(&(n as f64), (40, 540)), 540, "n = {n}");
            let ticks = slots.key_points(n);
            assert_eq!(ticks.len(), n);
            for (i, t) in ticks.iter().enumerate() {
                assert_eq!(slots.map(t, (0, 100 * n as i32)), 100 * i as i32 + 50);
            }
            assert!(slots.key_points(0).is_empty());
        }
    }

    /// The columns of the left panel (translation) that hold bar `i`'s colour.
    fn bar_columns(img: &image::RgbImage, i: usize) -> (u32, u32) {
        let RGBColor(r, g, b) = colour(i);
        let cols: Vec<u32> = (0..img.width() / 2).filter(|&x| (0..img.height()).any(|y| img.get_pixel(x, y).0 == [r, g, b])).collect();
        (*cols.first().expect("bar drawn"), *cols.last().unwrap())
    }

    #[test]
    fn bars_are_equal_and_the_last_one_ends_at_the_plot_edge() {
        let dir = std::env::temp_dir().join(format!("grloc-bars-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for n in [1usize, 2, 5] {
            let rows: Vec<Bar> = (0..n).map(|i| Bar::new(format!("row {i}"), 10.0, 1.0 + i as f64)).collect();
            let path = dir.join(format!("bars-{n}.png"));
            bar_pairs_png(&path, "bars", &rows).unwrap();
            let img = image::open(&path).unwrap().to_rgb8();
            assert_eq!(img.dimensions(), BAR_SIZE);
            let spans: Vec<(u32, u32)> = (0..n).map(|i| bar_columns(&img, i)).collect();
            let width = |s: &(u32, u32)| s.1 - s.0;
            for s in &spans {
                assert!(width(s).abs_diff(width(&spans[0])) <= 2, "n = {n}: {spans:?}");
            }
            // The panel is BAR_SIZE.0 / 2 wide with a 15 px margin; the last bar stops one
            // gap (8 px) short of the plot's right edge, not one slot short.
            let right_gap = BAR_SIZE.0 / 2 - 1 - spans[n - 1].1;
            assert!(right_gap <= 15 + 8 + 3, "n = {n}: the last bar ends {right_gap} px from the panel edge ({spans:?})");
        }
        std::fs::remove_dir_all(&dir).ok();
    }

    /// The rows of column `x` whose pixel is `rgb`.
    fn rows_of(img: &image::RgbImage, x: u32, rgb: [u8; 3]) -> Vec<u32> {
        (0..img.height()).filter(|&y| img.get_pixel(x, y).0 == rgb).collect()
    }

    #[test]
    fn a_whisker_spans_its_range_at_the_bars_scale() {
        let dir = std::env::temp_dir().join(format!("grloc-whiskers-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        // Bar 0: mean 10 over runs from 6 to 14; bar 1: no range; the axis tops at 14 * 1.1.
        let bars = [Bar { t_range: Some((6.0, 14.0)), r_range: Some((1.0, 3.0)), ..Bar::new("mean", 10.0, 2.0) }, Bar::new("single", 5.0, 1.0)];
        let path = dir.join("whiskers.png");
        bar_pairs_png(&path, "whiskers", &bars).unwrap();
        let img = image::open(&path).unwrap().to_rgb8();
        std::fs::remove_dir_all(&dir).ok();
        let (left, right) = bar_columns(&img, 0);
        let centre = (left + right) / 2;
        // The bar's height, read a few columns beside the whisker, is 10 units.
        let RGBColor(r, g, b) = colour(0);
        let fill = rows_of(&img, centre + 4, [r, g, b]);
        let (bar_top, baseline) = (*fill.first().unwrap(), *fill.last().unwrap());
        let px_per_unit = (baseline - bar_top + 1) as f64 / 10.0;
        // The whisker: the run of black rows through the bar's top (6 < 10 < 14), which keeps
        // the caption's text above and the axis line below out of it, spans 6 to 14.
        let black = rows_of(&img, centre, [0, 0, 0]);
        assert!(black.contains(&bar_top), "no whisker through the bar's top");
        let (mut w_top, mut w_bottom) = (bar_top, bar_top);
        while black.contains(&(w_top - 1)) {
            w_top -= 1;
        }
        while black.contains(&(w_bottom + 1)) {
            w_bottom += 1;
        }
        let span = (w_bottom - w_top) as f64 / px_per_unit;
        assert!((span - 8.0).abs() < 0.15, "whisker spans {span} units, want 8");
        let hi = (baseline as f64 - w_top as f64) / px_per_unit;
        assert!((hi - 14.0).abs() < 0.15, "whisker top at {hi}, want 14");
        // No whisker on the bar without a range.
        let (l1, r1) = bar_columns(&img, 1);
        let RGBColor(r, g, b) = colour(1);
        let fill1 = rows_of(&img, (l1 + r1) / 2, [r, g, b]);
        let bar1 = *fill1.first().unwrap()..*fill1.last().unwrap();
        assert!(rows_of(&img, (l1 + r1) / 2, [0, 0, 0]).iter().all(|y| !bar1.contains(y) && !(bar_top..bar1.start).contains(y)), "a whisker on the bar without a range");
    }

    #[test]
    fn a_bars_points_are_dots_at_their_values_left_to_right() {
        let dir = std::env::temp_dir().join(format!("grloc-points-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        // One bar of 10 with dots at 4 and 8 (inside the bar, so black on the bar's colour).
        let bars = [Bar { points: vec![(4.0, 1.0), (8.0, 1.5)], ..Bar::new("seeds", 10.0, 2.0) }];
        let path = dir.join("points.png");
        bar_pairs_png(&path, "points", &bars).unwrap();
        let img = image::open(&path).unwrap().to_rgb8();
        std::fs::remove_dir_all(&dir).ok();
        let (left, right) = bar_columns(&img, 0);
        let RGBColor(r, g, b) = colour(0);
        let fill = rows_of(&img, left + 1, [r, g, b]);
        let (bar_top, baseline) = (*fill.first().unwrap(), *fill.last().unwrap());
        let px_per_unit = (baseline - bar_top + 1) as f64 / 10.0;
        // Each dot: the black pixels inside the bar, grouped by column runs.
        let black: Vec<(u32, u32)> = (left..=right)
            .flat_map(|x| ((bar_top + 2)..baseline.saturating_sub(2)).map(move |y| (x, y)))
            .filter(|&(x, y)| img.get_pixel(x, y).0 == [0, 0, 0])
            .collect();
        let mid = (left + right) / 2;
        let centre = |side: &dyn Fn(u32) -> bool| {
            let px: Vec<&(u32, u32)> = black.iter().filter(|(x, _)| side(*x)).collect();
            assert!(!px.is_empty(), "no dot on that side: {black:?}");
            let (sx, sy) = px.iter().fold((0.0, 0.0), |a, (x, y)| (a.0 + *x as f64, a.1 + *y as f64));
            (sx / px.len() as f64, (baseline as f64 - sy / px.len() as f64) / px_per_unit)
        };
        let (x0, v0) = centre(&|x| x < mid);
        let (x1, v1) = centre(&|x| x > mid);
        assert!((v0 - 4.0).abs() < 0.2 && (v1 - 8.0).abs() < 0.2, "dots at {v0} and {v1}, want 4 and 8");
        assert!(x0 < x1, "the first point is not left of the second");
    }
}
