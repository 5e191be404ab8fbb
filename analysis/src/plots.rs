//! PNG figures like the paper's Figs. 2–3, drawn from a recorded run; the scenario's fault
//! windows are shaded on every time axis.

use crate::record::StepRecord;
use plotters::prelude::*;
use protocol::Truth;
use scenario::Scenario;
use std::path::{Path, PathBuf};

static FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

/// A figure could not be drawn.
#[derive(Debug, thiserror::Error)]
#[error("cannot draw {file}: {reason}")]
pub struct PlotError {
    pub file: String,
    pub reason: String,
}

pub(crate) fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // The bundled font parses; if it did not, text would be missing, not the figure.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

struct Series<'a> {
    name: &'a str,
    points: Vec<(f64, f64)>,
    color: RGBColor,
}

fn bounds(series: &[Series]) -> (f64, f64, f64, f64) {
    let mut b = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for s in series {
        for &(x, y) in &s.points {
            if x.is_finite() && y.is_finite() {
                b = (b.0.min(x), b.1.max(x), b.2.min(y), b.3.max(y));
            }
        }
    }
    if !b.0.is_finite() {
        return (0.0, 1.0, 0.0, 1.0);
    }
    let pad = |lo: f64, hi: f64| {
        let d = (hi - lo).abs().max(1e-9) * 0.05;
        (lo - d, hi + d)
    };
    let (x0, x1) = pad(b.0, b.1);
    let (y0, y1) = pad(b.2, b.3);
    (x0, x1, y0, y1)
}

fn draw(
    file: &Path,
    title: &str,
    (x_label, y_label): (&str, &str),
    series: &[Series],
    range: Option<(f64, f64, f64, f64)>,
    size: (u32, u32),
    shade: &[(f64, f64)],
) -> Result<(), PlotError> {
    let err = |e: &dyn std::fmt::Display| PlotError {
        file: file.display().to_string(),
        reason: e.to_string(),
    };
    let root = BitMapBackend::new(file, size).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let (x0, x1, y0, y1) = range.unwrap_or_else(|| bounds(series));
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(|e| err(&e))?;
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc(y_label)
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(|e| err(&e))?;
    // Fault windows behind the curves.
    let fault = RGBColor(255, 190, 0).mix(0.25);
    for (i, &(a, b)) in shade.iter().enumerate() {
        let (a, b) = (a.max(x0), b.min(x1));
        if a >= b {
            continue;
        }
        let drawn = chart
            .draw_series(std::iter::once(Rectangle::new(
                [(a, y0), (b, y1)],
                fault.filled(),
            )))
            .map_err(|e| err(&e))?;
        if i == 0 {
            drawn.label("fault window").legend(move |(x, y)| {
                Rectangle::new([(x, y - 5), (x + 20, y + 5)], fault.filled())
            });
        }
    }
    for s in series {
        let c = s.color;
        chart
            .draw_series(LineSeries::new(s.points.iter().copied(), c.stroke_width(2)))
            .map_err(|e| err(&e))?
            .label(s.name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(|e| err(&e))?;
    root.present().map_err(|e| err(&e))?;
    Ok(())
}

const BLUE_: RGBColor = RGBColor(31, 119, 180);
const ORANGE: RGBColor = RGBColor(255, 127, 14);
const GREEN_: RGBColor = RGBColor(44, 160, 44);
const RED_: RGBColor = RGBColor(214, 39, 40);

/// Write track.png, errors.png, surge.png, heading.png, current.png, actuators.png into
/// `dir`; returns the files written.
pub fn write_all(
    dir: &Path,
    scenario: &Scenario,
    records: &[StepRecord],
    truths: &[Truth],
) -> Result<Vec<PathBuf>, PlotError> {
    register_font();
    std::fs::create_dir_all(dir).map_err(|e| PlotError {
        file: dir.display().to_string(),
        reason: e.to_string(),
    })?;
    let mut files = vec![track(dir, scenario, records)?];
    let shade: Vec<(f64, f64)> = scenario
        .faults
        .faults
        .iter()
        .map(|f| (f.start, f.end))
        .collect();
    for fig in time_figures(scenario, records, truths) {
        let file = dir.join(fig.file);
        draw(
            &file,
            fig.title,
            ("t [s]", fig.unit),
            &fig.lines,
            None,
            (900, fig.height),
            &shade,
        )?;
        files.push(file);
    }
    Ok(files)
}

/// The track, north up: east on the horizontal axis, north on the vertical, equal scales.
fn track(dir: &Path, scenario: &Scenario, records: &[StepRecord]) -> Result<PathBuf, PlotError> {
    let path = vessel::Path::new(&scenario.path).map_err(|e| PlotError {
        file: "track.png".into(),
        reason: e.to_string(),
    })?;
    let s_last = records.last().map(|r| r.guidance.s).unwrap_or(0.0);
    let s_first = records.first().map(|r| r.guidance.s).unwrap_or(0.0);
    let desired: Vec<(f64, f64)> = path
        .polyline(s_first.min(0.0) - 50.0, s_last + 100.0, 2.0)
        .into_iter()
        .map(|p| (p[1], p[0]))
        .collect();
    let track: Vec<(f64, f64)> = records
        .iter()
        .map(|r| (r.measurement.y, r.measurement.x))
        .collect();
    let all = [
        Series {
            name: "vessel",
            points: track,
            color: RED_,
        },
        Series {
            name: "desired path",
            points: desired,
            color: BLUE_,
        },
    ];
    let (x0, x1, y0, y1) = bounds(&all);
    let half = ((x1 - x0).max(y1 - y0)) / 2.0;
    let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
    let file = dir.join("track.png");
    draw(
        &file,
        "Track (north up)",
        ("east y [m]", "north x [m]"),
        &all,
        Some((cx - half, cx + half, cy - half, cy + half)),
        (800, 800),
        &[],
    )?;
    Ok(file)
}

/// A figure over time: its file, title, the unit of its vertical axis, its height in pixels
/// (900 wide), and its lines.
struct TimeFigure<'a> {
    file: &'static str,
    title: &'static str,
    unit: &'static str,
    height: u32,
    lines: Vec<Series<'a>>,
}

/// The report's figures over time, in the order they are written.
fn time_figures<'a>(
    scenario: &Scenario,
    records: &[StepRecord],
    truths: &[Truth],
) -> Vec<TimeFigure<'a>> {
    let t: Vec<f64> = records.iter().map(|r| r.t).collect();
    let series = |f: &dyn Fn(&StepRecord) -> f64| -> Vec<(f64, f64)> {
        records.iter().zip(&t).map(|(r, &t)| (t, f(r))).collect()
    };
    // The true current per step (it may vary: `[current] kind`), from the plant's truth.
    let true_current = |f: &dyn Fn(&Truth) -> f64, base: f64| -> Vec<(f64, f64)> {
        if truths.len() == records.len() {
            t.iter().zip(truths).map(|(&t, tr)| (t, f(tr))).collect()
        } else {
            t.iter().map(|&t| (t, base)).collect()
        }
    };
    let line = |name: &'a str, points: Vec<(f64, f64)>, color: RGBColor| Series {
        name,
        points,
        color,
    };
    vec![
        TimeFigure {
            file: "errors.png",
            title: "Serret-Frenet errors",
            unit: "[m]",
            height: 450,
            lines: vec![
                line("x_b/f", series(&|r| r.guidance.x_bf), BLUE_),
                line("y_b/f", series(&|r| r.guidance.y_bf), RED_),
            ],
        },
        TimeFigure {
            file: "surge.png",
            title: "Relative surge velocity",
            unit: "[m/s]",
            height: 450,
            lines: vec![
                line("u_r", series(&|r| r.measurement.u_r), BLUE_),
                line(
                    "U_rd",
                    t.iter().map(|&t| (t, scenario.u_rd)).collect(),
                    ORANGE,
                ),
            ],
        },
        TimeFigure {
            file: "heading.png",
            title: "Heading and its reference",
            unit: "[deg]",
            height: 450,
            lines: vec![
                line("ψ", series(&|r| r.measurement.psi.to_degrees()), BLUE_),
                line("ψ_d", series(&|r| r.guidance.psi_d.to_degrees()), ORANGE),
            ],
        },
        TimeFigure {
            file: "current.png",
            title: "Current estimate",
            unit: "[m/s]",
            height: 450,
            lines: vec![
                line(
                    "V_x true",
                    true_current(&|tr| tr.current_x, scenario.current_x),
                    GREEN_,
                ),
                line(
                    "V_y true",
                    true_current(&|tr| tr.current_y, scenario.current_y),
                    ORANGE,
                ),
                line("V_x estimate", series(&|r| r.estimate.vx_hat), BLUE_),
                line("V_y estimate", series(&|r| r.estimate.vy_hat), RED_),
            ],
        },
        TimeFigure {
            file: "thrust.png",
            title: "Thrust",
            unit: "T [N]",
            height: 350,
            lines: vec![line("T", series(&|r| r.command.thrust), BLUE_)],
        },
        TimeFigure {
            file: "rudder.png",
            title: "Rudder angle",
            unit: "δ [deg]",
            height: 350,
            lines: vec![line("δ", series(&|r| r.command.rudder.to_degrees()), RED_)],
        },
    ]
}

const PALETTE: [RGBColor; 6] = [
    BLUE_,
    ORANGE,
    GREEN_,
    RED_,
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];

/// Overlay figures of runs on the same path (`cosim compare`): compare-track.png (north up,
/// with the desired path), compare-cross-track.png (y_e, the distance to the nearest path
/// point) and compare-rudder.png, one colour per run. Returns the files written.
pub fn write_compare(
    dir: &Path,
    scenario: &Scenario,
    runs: &[crate::compare::Run],
) -> Result<Vec<PathBuf>, PlotError> {
    register_font();
    std::fs::create_dir_all(dir).map_err(|e| PlotError {
        file: dir.display().to_string(),
        reason: e.to_string(),
    })?;
    let path = vessel::Path::new(&scenario.path).map_err(|e| PlotError {
        file: "compare-track.png".into(),
        reason: e.to_string(),
    })?;
    let color = |i: usize| PALETTE[i % PALETTE.len()];
    let mut files = Vec::new();

    let (mut s0, mut s1) = (f64::INFINITY, f64::NEG_INFINITY);
    for run in runs {
        for (x, y) in run.positions() {
            let s = path.project(x, y);
            s0 = s0.min(s);
            s1 = s1.max(s);
        }
    }
    let (s0, s1) = if s0.is_finite() { (s0, s1) } else { (0.0, 1.0) };
    let mut track = vec![Series {
        name: "desired path",
        points: path
            .polyline(s0 - 50.0, s1 + 50.0, 2.0)
            .into_iter()
            .map(|p| (p[1], p[0]))
            .collect(),
        color: RGBColor(120, 120, 120),
    }];
    for (i, run) in runs.iter().enumerate() {
        track.push(Series {
            name: &run.name,
            points: run.positions().into_iter().map(|(x, y)| (y, x)).collect(),
            color: color(i),
        });
    }
    // Equal scales: a square range around everything.
    let (x0, x1, y0, y1) = bounds(&track);
    let half = (x1 - x0).max(y1 - y0) / 2.0;
    let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
    let file = dir.join("compare-track.png");
    draw(
        &file,
        "track (north up)",
        ("east y (m)", "north x (m)"),
        &track,
        Some((cx - half, cx + half, cy - half, cy + half)),
        (900, 900),
        &[],
    )?;
    files.push(file);

    let over_time = |f: &dyn Fn(&crate::compare::Run) -> Vec<f64>| -> Vec<Series> {
        runs.iter()
            .enumerate()
            .map(|(i, run)| Series {
                name: &run.name,
                points: run.rows.iter().map(|r| r.t).zip(f(run)).collect(),
                color: color(i),
            })
            .collect()
    };
    let file = dir.join("compare-cross-track.png");
    draw(
        &file,
        "cross-track error y_e",
        ("t (s)", "y_e (m)"),
        &over_time(&|run| crate::compare::cross_track_at(&path, &run.positions())),
        None,
        (1100, 500),
        &[],
    )?;
    files.push(file);
    let file = dir.join("compare-rudder.png");
    draw(
        &file,
        "rudder δ",
        ("t (s)", "δ (rad)"),
        &over_time(&|run| run.rows.iter().map(|r| r.command.rudder).collect()),
        None,
        (1100, 500),
        &[],
    )?;
    files.push(file);
    Ok(files)
}
