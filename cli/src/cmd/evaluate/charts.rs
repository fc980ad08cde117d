//! Charts of the evaluation, rendered in memory (PNG bytes) so that nothing is written before
//! the whole suite has succeeded.

use anyhow::{anyhow, Result};
use plotters::prelude::*;

static FONT: &[u8] = include_bytes!("../../../assets/DejaVuSans.ttf");
static REGISTER: std::sync::Once = std::sync::Once::new();

pub fn register_font() {
    REGISTER.call_once(|| {
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

/// One series: points joined by a line (`line`) or markers only.
#[derive(Debug, Clone)]
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
    pub line: bool,
}

impl Series {
    pub fn line(name: impl Into<String>, points: Vec<(f64, f64)>) -> Self {
        Self {
            name: name.into(),
            points,
            line: true,
        }
    }
    pub fn points(name: impl Into<String>, points: Vec<(f64, f64)>) -> Self {
        Self {
            name: name.into(),
            points,
            line: false,
        }
    }
}

/// A line / scatter chart.
#[derive(Debug, Clone, Default)]
pub struct LineChart {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
    pub log_x: bool,
    pub log_y: bool,
    /// Horizontal reference lines (label, y), drawn dashed.
    pub hlines: Vec<(String, f64)>,
}

pub fn png_bytes(buf: Vec<u8>, w: u32, h: u32) -> Result<Vec<u8>> {
    let img = image::RgbImage::from_raw(w, h, buf).ok_or_else(|| anyhow!("chart buffer size"))?;
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png)?;
    Ok(out.into_inner())
}

fn tr(v: f64, log: bool) -> f64 {
    if log {
        v.max(1e-300).log10()
    } else {
        v
    }
}

fn trim(s: String) -> String {
    if s.contains('.') && !s.contains('e') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

fn fmt_tick(v: f64, log: bool) -> String {
    let x = if log { 10f64.powf(v) } else { v };
    let a = x.abs();
    trim(if a == 0.0 {
        "0".into()
    } else if !(0.01..1000.0).contains(&a) {
        format!("{x:.1e}")
    } else if a >= 100.0 {
        format!("{x:.0}")
    } else if a >= 10.0 {
        format!("{x:.1}")
    } else if a >= 1.0 {
        format!("{x:.2}")
    } else {
        format!("{x:.3}")
    })
}

/// Render `c` to PNG bytes (900 x 560).
pub fn line_chart(c: &LineChart) -> Result<Vec<u8>> {
    register_font();
    let (w, h) = (900u32, 560u32);
    let mut buf = vec![255u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE)?;
        let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        let ok = |x: f64, y: f64| {
            x.is_finite() && y.is_finite() && (!c.log_x || x > 0.0) && (!c.log_y || y > 0.0)
        };
        for s in &c.series {
            for &(x, y) in &s.points {
                if ok(x, y) {
                    x0 = x0.min(tr(x, c.log_x));
                    x1 = x1.max(tr(x, c.log_x));
                    y0 = y0.min(tr(y, c.log_y));
                    y1 = y1.max(tr(y, c.log_y));
                }
            }
        }
        for (_, y) in &c.hlines {
            if y.is_finite() && (!c.log_y || *y > 0.0) {
                y0 = y0.min(tr(*y, c.log_y));
                y1 = y1.max(tr(*y, c.log_y));
            }
        }
        if x0 > x1 {
            (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
        }
        if x1 - x0 < 1e-12 {
            x0 -= 0.5;
            x1 += 0.5;
        }
        if y1 - y0 < 1e-12 {
            y0 -= 0.5;
            y1 += 0.5;
        }
        let px = 0.04 * (x1 - x0);
        let py = 0.06 * (y1 - y0);
        let mut chart = ChartBuilder::on(&root)
            .caption(&c.title, ("sans-serif", 22))
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(75)
            .build_cartesian_2d((x0 - px)..(x1 + px), (y0 - py)..(y1 + py))?;
        let (lx, ly) = (c.log_x, c.log_y);
        chart
            .configure_mesh()
            .x_desc(&c.x_label)
            .y_desc(&c.y_label)
            .x_label_formatter(&|v| fmt_tick(*v, lx))
            .y_label_formatter(&|v| fmt_tick(*v, ly))
            .label_style(("sans-serif", 14))
            .draw()?;
        for (i, (name, y)) in c.hlines.iter().enumerate() {
            let yy = tr(*y, ly);
            let color = BLACK.mix(0.6);
            let n = 60;
            let segs: Vec<_> = (0..n)
                .step_by(2)
                .map(|k| {
                    let a = x0 - px + (x1 - x0 + 2.0 * px) * k as f64 / n as f64;
                    let b = x0 - px + (x1 - x0 + 2.0 * px) * (k + 1) as f64 / n as f64;
                    PathElement::new(vec![(a, yy), (b, yy)], color.stroke_width(2))
                })
                .collect();
            let anno = chart.draw_series(segs)?;
            if i == 0 || !name.is_empty() {
                anno.label(name.clone()).legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], BLACK.mix(0.6).stroke_width(2))
                });
            }
        }
        for (i, s) in c.series.iter().enumerate() {
            let color = Palette99::pick(i).to_rgba();
            let pts: Vec<(f64, f64)> = s
                .points
                .iter()
                .filter(|&&(x, y)| ok(x, y))
                .map(|&(x, y)| (tr(x, lx), tr(y, ly)))
                .collect();
            if s.line {
                chart
                    .draw_series(LineSeries::new(pts.clone(), color.stroke_width(2)))?
                    .label(s.name.clone())
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                    });
                chart.draw_series(pts.iter().map(|&p| Circle::new(p, 3, color.filled())))?;
            } else {
                chart
                    .draw_series(pts.iter().map(|&p| Circle::new(p, 5, color.filled())))?
                    .label(s.name.clone())
                    .legend(move |(x, y)| Circle::new((x + 10, y), 5, color.filled()));
            }
        }
        if c.series.len() + c.hlines.len() > 1 {
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperRight)
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .label_font(("sans-serif", 13))
                .draw()?;
        }
        root.present()?;
    }
    png_bytes(buf, w, h)
}

/// One panel of a heat map: `values[row][col]`, `fail[row][col]` marked with a cross.
#[derive(Debug, Clone)]
pub struct Panel {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub x_ticks: Vec<String>,
    pub y_ticks: Vec<String>,
    pub values: Vec<Vec<f64>>,
    pub fail: Vec<Vec<bool>>,
}

/// Heat maps side by side, colour from `vmin` (green) to `vmax` (red), clamped; crosses mark
/// failures. The value of every cell is printed in it.
pub fn heatmaps(title: &str, panels: &[Panel], vmin: f64, vmax: f64) -> Result<Vec<u8>> {
    register_font();
    let pw = 330u32;
    let (w, h) = (pw * panels.len().max(1) as u32 + 20, 400u32);
    let mut buf = vec![255u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE)?;
        let root = root.titled(title, ("sans-serif", 20))?;
        let areas = root.split_evenly((1, panels.len().max(1)));
        for (p, area) in panels.iter().zip(areas.iter()) {
            let rows = p.values.len();
            let cols = p.values.first().map(|r| r.len()).unwrap_or(0);
            let xt = p.x_ticks.clone();
            let yt = p.y_ticks.clone();
            let mut chart = ChartBuilder::on(area)
                .caption(&p.title, ("sans-serif", 15))
                .margin(8)
                .x_label_area_size(40)
                .y_label_area_size(60)
                .build_cartesian_2d(0.0..cols as f64, 0.0..rows as f64)?;
            chart
                .configure_mesh()
                .disable_mesh()
                .x_desc(&p.x_label)
                .y_desc(&p.y_label)
                .x_labels(cols * 2 + 1)
                .y_labels(rows * 2 + 1)
                .x_label_formatter(&|v| {
                    let i = (v - 0.5).round();
                    if (v - 0.5 - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < xt.len() {
                        xt[i as usize].clone()
                    } else {
                        String::new()
                    }
                })
                .y_label_formatter(&|v| {
                    let i = (v - 0.5).round();
                    if (v - 0.5 - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < yt.len() {
                        yt[i as usize].clone()
                    } else {
                        String::new()
                    }
                })
                .label_style(("sans-serif", 12))
                .draw()?;
            for r in 0..rows {
                for col in 0..cols {
                    let v = p.values[r][col];
                    let t = if v.is_finite() {
                        ((v - vmin) / (vmax - vmin)).clamp(0.0, 1.0)
                    } else {
                        1.0
                    };
                    let color = RGBColor(
                        (60.0 + 195.0 * t) as u8,
                        (200.0 - 150.0 * t) as u8,
                        (90.0 - 40.0 * t) as u8,
                    );
                    let (x, y) = (col as f64, r as f64);
                    chart.draw_series(std::iter::once(Rectangle::new(
                        [(x, y), (x + 1.0, y + 1.0)],
                        color.filled(),
                    )))?;
                    if p.fail[r][col] {
                        chart.draw_series(std::iter::once(PathElement::new(
                            vec![(x + 0.1, y + 0.1), (x + 0.9, y + 0.9)],
                            BLACK.stroke_width(2),
                        )))?;
                        chart.draw_series(std::iter::once(PathElement::new(
                            vec![(x + 0.1, y + 0.9), (x + 0.9, y + 0.1)],
                            BLACK.stroke_width(2),
                        )))?;
                    }
                    chart.draw_series(std::iter::once(Text::new(
                        format!("{v:.2}"),
                        (x + 0.3, y + 0.6),
                        ("sans-serif", 12).into_font().color(&BLACK),
                    )))?;
                }
            }
        }
        root.present()?;
    }
    png_bytes(buf, w, h)
}
