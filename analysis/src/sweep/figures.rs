//! The sweep's figures: a metric against one axis with percentile bands (5–95 % light,
//! 25–75 % dark, the median as a line), and a heat map of a metric's median (or the success
//! rate) over two axes. Values of the other axes are pooled.
//!
//! Without `[[figure]]` entries: each axis with more than one value against the first metric
//! of `[success]`, and the success rate over the first two axes.

use super::table::{percentile, PointSummary, Row};
use super::{FigureSpec, Sweep};
use crate::plots::PlotError;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

/// The figures the sweep asks for (or the default ones).
pub fn specs(sweep: &Sweep) -> Vec<FigureSpec> {
    if !sweep.figures.is_empty() {
        return sweep.figures.clone();
    }
    let metric = sweep
        .success
        .keys()
        .next()
        .cloned()
        .unwrap_or_else(|| "rms_y_e_m".into());
    let mut out: Vec<FigureSpec> = sweep
        .axes
        .iter()
        .filter(|a| a.values.len() > 1)
        .map(|a| FigureSpec {
            metric: metric.clone(),
            x: a.key.clone(),
            y: None,
        })
        .collect();
    let varied: Vec<&str> = sweep
        .axes
        .iter()
        .filter(|a| a.values.len() > 1)
        .map(|a| a.key.as_str())
        .collect();
    if varied.len() >= 2 {
        out.push(FigureSpec {
            metric: "success_rate".into(),
            x: varied[1].into(),
            y: Some(varied[0].into()),
        });
    }
    out
}

fn file_name(f: &FigureSpec) -> String {
    let clean = |s: &str| -> String {
        s.chars()
            .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
            .collect()
    };
    match &f.y {
        None => format!("band-{}-vs-{}.png", clean(&f.metric), clean(&f.x)),
        Some(y) => format!("heat-{}-{}-{}.png", clean(&f.metric), clean(y), clean(&f.x)),
    }
}

/// The distinct values of an axis as they appear (in axis order), and whether all are numbers.
fn levels(sweep: &Sweep, key: &str) -> (usize, Vec<String>, Vec<Option<f64>>) {
    let i = sweep.axes.iter().position(|a| a.key == key).unwrap_or(0);
    let mut names: Vec<String> = Vec::new();
    let mut nums = Vec::new();
    for v in &sweep.axes[i].values {
        let s = v.to_string();
        if !names.contains(&s) {
            names.push(s);
            nums.push(v.as_f64());
        }
    }
    (i, names, nums)
}

/// Write every figure into `dir`.
pub fn write(
    dir: &Path,
    sweep: &Sweep,
    rows: &[Row],
    points: &[PointSummary],
) -> Result<Vec<PathBuf>, PlotError> {
    crate::plots::register_font();
    let mut out = Vec::new();
    for f in specs(sweep) {
        let file = dir.join(file_name(&f));
        match &f.y {
            None => band(&file, sweep, rows, points, &f)?,
            Some(y) => heat(&file, sweep, rows, points, &f, y)?,
        }
        out.push(file);
    }
    Ok(out)
}

/// The values of `metric` at each level of axis `i` (pooled over the other axes); for
/// `success_rate`, one value per level.
fn pooled(
    rows: &[Row],
    points: &[PointSummary],
    metric: &str,
    pick: impl Fn(&[String]) -> Option<usize>,
    levels: usize,
) -> Vec<Vec<f64>> {
    let mut v = vec![Vec::new(); levels];
    if metric == "success_rate" {
        let mut n = vec![(0u64, 0u64); levels];
        for p in points {
            if let Some(l) = pick(&p.params) {
                n[l].0 += p.successes;
                n[l].1 += p.runs;
            }
        }
        for (l, (s, r)) in n.iter().enumerate() {
            if *r > 0 {
                v[l].push(*s as f64 / *r as f64);
            }
        }
    } else {
        for r in rows {
            if let (Some(l), Some(x)) = (pick(&r.params), r.metric(metric)) {
                v[l].push(x);
            }
        }
        for l in &mut v {
            l.sort_by(f64::total_cmp);
        }
    }
    v
}

fn err(file: &Path) -> impl Fn(&dyn std::fmt::Display) -> PlotError + '_ {
    move |e| PlotError {
        file: file.display().to_string(),
        reason: e.to_string(),
    }
}

/// One level of a band figure: its x position, and the 5, 25, 50, 75 and 95 % percentiles of
/// the metric there (none where the level has no value).
type Level = (f64, [Option<f64>; 5]);

/// A chart of the sweep's figures: both coordinates are plain numbers.
type Chart<'a, 'b> =
    ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// The smallest and the largest of `values` (infinite if there are none).
fn min_max(values: impl Iterator<Item = f64>) -> (f64, f64) {
    values.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
        (a.min(v), b.max(v))
    })
}

/// A band figure's levels, the axis' level names, and whether all levels are numbers (where
/// not, the levels sit at 0, 1, 2, …).
fn band_levels(
    sweep: &Sweep,
    rows: &[Row],
    points: &[PointSummary],
    f: &FigureSpec,
) -> (Vec<Level>, Vec<String>, bool) {
    let (i, names, nums) = levels(sweep, &f.x);
    let numeric = nums.iter().all(|n| n.is_some());
    let xs: Vec<f64> = if numeric {
        nums.iter().map(|n| n.unwrap_or(0.0)).collect()
    } else {
        (0..names.len()).map(|j| j as f64).collect()
    };
    let values = pooled(
        rows,
        points,
        &f.metric,
        |p| names.iter().position(|n| *n == p[i]),
        names.len(),
    );
    let q = |l: &Vec<f64>, p: f64| percentile(l, p);
    let bands = xs
        .iter()
        .zip(&values)
        .map(|(x, l)| {
            (
                *x,
                [q(l, 0.05), q(l, 0.25), q(l, 0.5), q(l, 0.75), q(l, 0.95)],
            )
        })
        .collect();
    (bands, names, numeric)
}

fn band(
    file: &Path,
    sweep: &Sweep,
    rows: &[Row],
    points: &[PointSummary],
    f: &FigureSpec,
) -> Result<(), PlotError> {
    let err = err(file);
    let (bands, names, numeric) = band_levels(sweep, rows, points, f);
    let (mut y0, mut y1) = min_max(bands.iter().flat_map(|(_, b)| b.iter().flatten().copied()));
    if !y0.is_finite() {
        (y0, y1) = (0.0, 1.0);
    }
    let pad = (y1 - y0).abs().max(1e-9) * 0.05;
    let (x0, x1) = min_max(bands.iter().map(|(x, _)| *x));
    let xpad = (x1 - x0).abs().max(1.0) * 0.03;
    let root = BitMapBackend::new(file, (900, 560)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!("{}: {} against {}", sweep.name, f.metric, f.x),
            ("sans-serif", 20),
        )
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d((x0 - xpad)..(x1 + xpad), (y0 - pad)..(y1 + pad))
        .map_err(|e| err(&e))?;
    let label = |x: &f64| -> String {
        if numeric {
            format!("{x}")
        } else {
            names
                .get(x.round().max(0.0) as usize)
                .cloned()
                .unwrap_or_default()
        }
    };
    let mut mesh = chart.configure_mesh();
    mesh.x_desc(f.x.as_str())
        .y_desc(f.metric.as_str())
        .label_style(("sans-serif", 14))
        .x_label_formatter(&label);
    if !numeric {
        mesh.x_labels(names.len());
    }
    mesh.draw().map_err(|e| err(&e))?;
    draw_bands(&mut chart, &bands, &err)?;
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .position(SeriesLabelPosition::UpperLeft)
        .draw()
        .map_err(|e| err(&e))?;
    root.present().map_err(|e| err(&e))?;
    Ok(())
}

/// The bands (5–95 % light, 25–75 % dark) and the median as a line with its points, each
/// with its legend entry.
fn draw_bands(
    chart: &mut Chart,
    bands: &[Level],
    err: &impl Fn(&dyn std::fmt::Display) -> PlotError,
) -> Result<(), PlotError> {
    let blue = RGBColor(31, 119, 180);
    for (lo, hi, alpha, name) in [(0, 4, 0.18, "5–95 %"), (1, 3, 0.35, "25–75 %")] {
        let upper: Vec<(f64, f64)> = bands
            .iter()
            .filter_map(|(x, b)| Some((*x, b[hi]?)))
            .collect();
        let lower: Vec<(f64, f64)> = bands
            .iter()
            .rev()
            .filter_map(|(x, b)| Some((*x, b[lo]?)))
            .collect();
        if upper.len() < 2 {
            continue;
        }
        let poly: Vec<(f64, f64)> = upper.into_iter().chain(lower).collect();
        chart
            .draw_series(std::iter::once(Polygon::new(
                poly,
                blue.mix(alpha).filled(),
            )))
            .map_err(|e| err(&e))?
            .label(name)
            .legend(move |(x, y)| {
                Rectangle::new([(x, y - 5), (x + 20, y + 5)], blue.mix(alpha).filled())
            });
    }
    let median: Vec<(f64, f64)> = bands
        .iter()
        .filter_map(|(x, b)| Some((*x, b[2]?)))
        .collect();
    chart
        .draw_series(LineSeries::new(
            median.iter().copied(),
            blue.stroke_width(2),
        ))
        .map_err(|e| err(&e))?
        .label("median")
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], blue.stroke_width(2)));
    chart
        .draw_series(median.iter().map(|p| Circle::new(*p, 3, blue.filled())))
        .map_err(|e| err(&e))?;
    Ok(())
}

/// Blue (low) through green to yellow (high), roughly viridis.
fn colour(t: f64) -> RGBColor {
    let stops = [
        (68.0, 1.0, 84.0),
        (59.0, 82.0, 139.0),
        (33.0, 145.0, 140.0),
        (94.0, 201.0, 98.0),
        (253.0, 231.0, 37.0),
    ];
    let t = t.clamp(0.0, 1.0) * (stops.len() - 1) as f64;
    let i = (t.floor() as usize).min(stops.len() - 2);
    let w = t - i as f64;
    let (a, b) = (stops[i], stops[i + 1]);
    let m = |x: f64, y: f64| (x + (y - x) * w).round() as u8;
    RGBColor(m(a.0, b.0), m(a.1, b.1), m(a.2, b.2))
}

/// A heat map's cells: the median of the metric (or the success rate) in each cell, row
/// by row from the first level of the y axis, and the colour scale's bottom and span.
struct Cells {
    x: Vec<String>,
    y: Vec<String>,
    z: Vec<Option<f64>>,
    z0: f64,
    span: f64,
}

fn heat_cells(
    sweep: &Sweep,
    rows: &[Row],
    points: &[PointSummary],
    f: &FigureSpec,
    y_key: &str,
) -> Cells {
    let (ix, xnames, _) = levels(sweep, &f.x);
    let (iy, ynames, _) = levels(sweep, y_key);
    let (nx, ny) = (xnames.len(), ynames.len());
    let cell = |p: &[String]| -> Option<usize> {
        let x = xnames.iter().position(|n| *n == p[ix])?;
        let y = ynames.iter().position(|n| *n == p[iy])?;
        Some(y * nx + x)
    };
    let values = pooled(rows, points, &f.metric, cell, nx * ny);
    let z: Vec<Option<f64>> = values.iter().map(|v| percentile(v, 0.5)).collect();
    let (z0, z1) = if f.metric == "success_rate" {
        (0.0, 1.0)
    } else {
        min_max(z.iter().flatten().copied())
    };
    let span = if z1 > z0 { z1 - z0 } else { 1.0 };
    Cells {
        x: xnames,
        y: ynames,
        z,
        z0,
        span,
    }
}

fn heat(
    file: &Path,
    sweep: &Sweep,
    rows: &[Row],
    points: &[PointSummary],
    f: &FigureSpec,
    y_key: &str,
) -> Result<(), PlotError> {
    let err = err(file);
    let cells = heat_cells(sweep, rows, points, f, y_key);
    let (nx, ny) = (cells.x.len(), cells.y.len());
    let what = if f.metric == "success_rate" {
        "success rate".to_string()
    } else {
        format!("median {}", f.metric)
    };
    let root = BitMapBackend::new(file, (960, 640)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let (main, legend) = root.split_horizontally(860);
    let mut chart = ChartBuilder::on(&main)
        .caption(format!("{}: {what}", sweep.name), ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(-0.5..(nx as f64 - 0.5), -0.5..(ny as f64 - 0.5))
        .map_err(|e| err(&e))?;
    let name = |names: &[String], v: &f64| {
        names
            .get(v.round().max(0.0) as usize)
            .cloned()
            .unwrap_or_default()
    };
    let xl = |v: &f64| name(&cells.x, v);
    let yl = |v: &f64| name(&cells.y, v);
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc(f.x.as_str())
        .y_desc(y_key)
        .x_labels(nx.min(13))
        .y_labels(ny.min(13))
        .x_label_formatter(&xl)
        .y_label_formatter(&yl)
        .label_style(("sans-serif", 13))
        .draw()
        .map_err(|e| err(&e))?;
    let grey = RGBColor(200, 200, 200);
    chart
        .draw_series(
            (0..ny)
                .flat_map(|y| (0..nx).map(move |x| (x, y)))
                .map(|(x, y)| {
                    let c = match cells.z[y * nx + x] {
                        Some(v) => colour((v - cells.z0) / cells.span),
                        None => grey,
                    };
                    Rectangle::new(
                        [
                            (x as f64 - 0.5, y as f64 - 0.5),
                            (x as f64 + 0.5, y as f64 + 0.5),
                        ],
                        c.filled(),
                    )
                }),
        )
        .map_err(|e| err(&e))?;
    draw_scale(&legend, cells.z0, cells.span, &err)?;
    root.present().map_err(|e| err(&e))?;
    Ok(())
}

/// The colour scale beside a heat map: `z0` at the bottom, `z0 + span` at the top.
fn draw_scale(
    area: &DrawingArea<BitMapBackend, plotters::coord::Shift>,
    z0: f64,
    span: f64,
    err: &impl Fn(&dyn std::fmt::Display) -> PlotError,
) -> Result<(), PlotError> {
    let mut scale = ChartBuilder::on(area)
        .margin_top(50)
        .margin_bottom(52)
        .margin_right(45)
        .y_label_area_size(0)
        .right_y_label_area_size(40)
        .build_cartesian_2d(0.0..1.0, z0..(z0 + span))
        .map_err(|e| err(&e))?;
    scale
        .configure_mesh()
        .disable_mesh()
        .disable_x_axis()
        .label_style(("sans-serif", 12))
        .draw()
        .map_err(|e| err(&e))?;
    let steps = 64;
    scale
        .draw_series((0..steps).map(|k| {
            let a = z0 + span * k as f64 / steps as f64;
            let b = z0 + span * (k + 1) as f64 / steps as f64;
            Rectangle::new(
                [(0.0, a), (1.0, b)],
                colour(k as f64 / (steps - 1) as f64).filled(),
            )
        }))
        .map_err(|e| err(&e))?;
    Ok(())
}
