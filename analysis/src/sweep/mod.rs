//! `cosim sweep`: many runs of one base scenario over axes of its keys, on every core, one row
//! per run; a summary per grid point; figures; shards for clusters and their merge.
//!
//! Owns: the sweep file ([`Sweep::from_file`]), the expansion of its axes into runs (a run is
//! a grid point and a Monte Carlo replicate), the scenario text of each run, the row statuses
//! ([`status`]), the tables ([`table`]) and the figures ([`figures`]).
//! Must not: run the runs (`cosim::sweep::exec` does, through the same node libraries as
//! `cosim run`), contain equations.
//!
//! # Runs, points and shards
//!
//! The points are the Cartesian product of the axes, the first axis outermost; each point
//! runs `seeds` replicates. Run i is point i / seeds, replicate i % seeds. Replicate r has the
//! seed `mix(seed ^ r) >> 1`, written into every seed key the run's scenario uses, so that the
//! points of one replicate share their random numbers (common random numbers: differences
//! between points are the points', not the noise's). Shard I of N runs the runs with
//! i mod N = I − 1: a deterministic slice, and costly regions of the grid are spread over the
//! shards.

pub mod figures;
pub mod table;

/// Statuses of a row.
pub mod status {
    pub const OK: &str = "ok";
    /// The point makes the scenario invalid (a key, a value).
    pub const INVALID: &str = "invalid";
    /// The state left the limits or became non-finite; the run was stopped there.
    pub const DIVERGED: &str = "diverged";
    /// The run could not finish (a node failed, the in-memory run gave up).
    pub const ERROR: &str = "error";
    /// The code panicked; caught.
    pub const PANIC: &str = "panic";
}

use scenario::keys::set_key;
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use toml_edit::DocumentMut;

/// A sweep file that cannot be used: where and what.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{origin}: {message}")]
pub struct SweepError {
    pub origin: String,
    pub message: String,
}

pub use scenario::keys::Value;

/// One axis: a scenario key and its values.
#[derive(Debug, Clone, PartialEq)]
pub struct Axis {
    /// Dotted key (`current.v_x`, `faults[0].probability`) or a polar current key
    /// ([`POLAR_KEYS`]).
    pub key: String,
    pub values: Vec<Value>,
}

/// Keys a sweep understands beyond the scenario's own: the current as speed and the direction
/// it flows towards (degrees from north, clockwise through east), written into
/// `current.v_x = speed cos(towards)`, `current.v_y = speed sin(towards)`. A key absent from a
/// run takes the base's.
pub const POLAR_KEYS: [&str; 2] = ["current.speed", "current.towards_deg"];

/// A bound of the success criterion on one metric.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Bound {
    pub below: Option<f64>,
    pub above: Option<f64>,
}

/// A figure asked for: a metric against one axis (percentile bands) or over two (heat map).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FigureSpec {
    /// A metric of the table, or `success_rate`.
    pub metric: String,
    pub x: String,
    pub y: Option<String>,
}

/// A checked sweep.
#[derive(Debug, Clone)]
pub struct Sweep {
    pub name: String,
    /// The sweep file's text (kept in the outputs, so a merge needs only the shards).
    pub text: String,
    /// The base scenario's file and text.
    pub base_path: PathBuf,
    pub base_text: String,
    /// `base_text` parsed once; each run edits a copy.
    base_doc: DocumentMut,
    pub seeds: u64,
    pub seed: u64,
    /// Fixed overrides, applied to every run before the axes.
    pub set: Vec<(String, Value)>,
    pub axes: Vec<Axis>,
    /// Success: every bound holds (a missing metric fails it), and the run did not fail.
    pub success: BTreeMap<String, Bound>,
    pub figures: Vec<FigureSpec>,
    /// A run whose |y_e| exceeds this is stopped as diverged, m.
    pub max_cross_track_m: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SweepFile {
    name: Option<String>,
    base: String,
    seeds: Option<u64>,
    seed: Option<u64>,
    #[serde(default)]
    set: BTreeMap<String, toml::Value>,
    #[serde(default)]
    axis: Vec<AxisSection>,
    #[serde(default)]
    success: BTreeMap<String, Bound>,
    #[serde(default)]
    figure: Vec<FigureSpec>,
    #[serde(default)]
    limits: LimitsSection,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct AxisSection {
    key: String,
    values: Option<Vec<toml::Value>>,
    grid: Option<GridSection>,
    uniform: Option<[f64; 2]>,
    normal: Option<[f64; 2]>,
    samples: Option<usize>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct GridSection {
    from: toml::Value,
    to: toml::Value,
    n: Option<usize>,
    step: Option<toml::Value>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct LimitsSection {
    #[serde(default = "default_max_cross_track")]
    max_cross_track_m: f64,
}

impl Default for LimitsSection {
    fn default() -> Self {
        LimitsSection {
            max_cross_track_m: default_max_cross_track(),
        }
    }
}

fn default_max_cross_track() -> f64 {
    1000.0
}

/// The largest number of runs a sweep may have.
pub const MAX_RUNS: u64 = 10_000_000;

/// A number of a grid written at 12 significant digits, so that 0.1 · 3 is written 0.3.
fn tidy(x: f64) -> f64 {
    if x == 0.0 || !x.is_finite() {
        return x;
    }
    format!("{x:.11e}").parse().unwrap_or(x)
}

/// A sweep file's text as its sections, with the line of a syntax error.
fn parse_sweep_file(text: &str) -> Result<SweepFile, String> {
    toml::from_str(text).map_err(|e| {
        let line = e
            .span()
            .map(|s| text[..s.start.min(text.len())].matches('\n').count() + 1);
        match line {
            Some(l) => format!("line {l}: {}", e.message().replace('\n', " ")),
            None => e.message().replace('\n', " "),
        }
    })
}

/// The `[set]` section's keys and values, in file order.
fn set_values<'a>(
    set: impl IntoIterator<Item = (&'a String, &'a toml::Value)>,
) -> Result<Vec<(String, Value)>, String> {
    set.into_iter()
        .map(|(key, v)| {
            Value::from_toml(v)
                .map(|value| (key.clone(), value))
                .ok_or_else(|| format!("set.\"{key}\": a number, string or boolean is needed"))
        })
        .collect()
}

/// The `[[axis]]` sections' values, each key once.
fn axes_of(file_axes: &[AxisSection], seed: u64) -> Result<Vec<Axis>, String> {
    let mut axes: Vec<Axis> = Vec::new();
    for (i, a) in file_axes.iter().enumerate() {
        let what = format!("axis {} (`{}`)", i + 1, a.key);
        let values = a.values(i, seed).map_err(|m| format!("{what}: {m}"))?;
        if axes.iter().any(|b| b.key == a.key) {
            return Err(format!("{what}: the key has an axis already"));
        }
        axes.push(Axis {
            key: a.key.clone(),
            values,
        });
    }
    Ok(axes)
}

impl Sweep {
    /// Read and check a sweep file; its `base` is relative to the sweep file's folder.
    pub fn from_file(path: &Path) -> Result<Sweep, SweepError> {
        let origin = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| SweepError {
            origin: origin.clone(),
            message: format!("cannot read the sweep file: {e}"),
        })?;
        let dir = path.parent().unwrap_or(Path::new("."));
        Sweep::from_toml(&text, &origin, dir)
    }

    /// Parse and check sweep text; `dir` is where `base` is looked up.
    pub fn from_toml(text: &str, origin: &str, dir: &Path) -> Result<Sweep, SweepError> {
        Sweep::build(text, origin, |base| {
            let base_path = dir.join(base);
            // With its `extends` chain resolved: the runs' texts stand alone.
            scenario::Source::read(&base_path)
                .map(|s| (base_path.clone(), s.toml))
                .map_err(|e| {
                    let whose = if e.origin == base_path.display().to_string() && e.line == 0 {
                        " (base is relative to the sweep file's folder)"
                    } else {
                        ""
                    };
                    format!("base = \"{base}\": {e}{whose}")
                })
        })
    }

    /// A sweep from its text and its base scenario's text (as a shard's manifest keeps
    /// them).
    pub fn from_texts(text: &str, base_text: &str, origin: &str) -> Result<Sweep, SweepError> {
        Sweep::build(text, origin, |base| {
            Ok((PathBuf::from(base), base_text.to_string()))
        })
    }

    fn build(
        text: &str,
        origin: &str,
        load_base: impl FnOnce(&str) -> Result<(PathBuf, String), String>,
    ) -> Result<Sweep, SweepError> {
        let err = |message: String| SweepError {
            origin: origin.to_string(),
            message,
        };
        let file = parse_sweep_file(text).map_err(&err)?;
        let (base_path, base_text) = load_base(&file.base).map_err(&err)?;
        scenario::Scenario::from_toml(&base_text, &base_path.display().to_string())
            .map_err(|e| err(format!("the base scenario: {e}")))?;
        let base_doc: DocumentMut = base_text
            .parse()
            .map_err(|e| err(format!("the base scenario: {e}")))?;
        let seed = file.seed.unwrap_or(1);
        let seeds = file.seeds.unwrap_or(1);
        if seeds == 0 {
            return Err(err("seeds = 0: a point needs at least 1 run".into()));
        }
        let set = set_values(&file.set).map_err(&err)?;
        let axes = axes_of(&file.axis, seed).map_err(&err)?;
        check_success(&file.success).map_err(&err)?;
        let mut success = file.success;
        if success.is_empty() {
            success.insert(
                "rms_y_e_m".into(),
                Bound {
                    below: Some(1.0),
                    above: None,
                },
            );
        }
        check_figures(&file.figure, &axes).map_err(&err)?;
        let max_cross_track_m = file.limits.max_cross_track_m;
        if max_cross_track_m.is_nan() || max_cross_track_m <= 0.0 {
            return Err(err("limits.max_cross_track_m must be > 0".into()));
        }
        let name = file.name.unwrap_or_else(|| {
            Path::new(origin)
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| "sweep".into())
        });
        let sweep = Sweep {
            name,
            text: text.to_string(),
            base_path,
            base_text,
            base_doc,
            seeds,
            seed,
            set,
            axes,
            success,
            figures: file.figure,
            max_cross_track_m,
        };
        let runs = sweep.points().saturating_mul(seeds);
        if runs > MAX_RUNS {
            return Err(err(format!(
                "{runs} runs is more than {MAX_RUNS}: split the sweep"
            )));
        }
        sweep.check_first_point().map_err(&err)?;
        Ok(sweep)
    }

    /// That every key is found where it is set and is a key of a scenario: the first point is
    /// tried now, not in run 1 000. (Other invalid values are rows of their points.)
    fn check_first_point(&self) -> Result<(), String> {
        let first = self
            .scenario_text(0, 0)
            .map_err(|m| format!("run 0: {m}"))?;
        if let Err(e) = scenario::Scenario::from_toml(&first, "run 0") {
            if e.message.contains("unknown field") {
                return Err(format!("{e} (a key of [set] or an axis is not a scenario key; see scenarios/paper-circle.toml)"));
            }
        }
        Ok(())
    }

    /// Number of grid points.
    pub fn points(&self) -> u64 {
        self.axes
            .iter()
            .fold(1u64, |n, a| n.saturating_mul(a.values.len() as u64))
    }

    /// Number of runs.
    pub fn runs(&self) -> u64 {
        self.points() * self.seeds
    }

    /// The axis values of a point (one per axis, in axis order).
    pub fn point_values(&self, point: u64) -> Vec<&Value> {
        let mut rest = point;
        let mut out: Vec<&Value> = self
            .axes
            .iter()
            .rev()
            .map(|a| {
                let n = a.values.len() as u64;
                let v = &a.values[(rest % n) as usize];
                rest /= n;
                v
            })
            .collect();
        out.reverse();
        out
    }

    /// The seed of replicate r, as written into the seed keys (63 bits: TOML integers are
    /// signed).
    pub fn replicate_seed(&self, replicate: u64) -> u64 {
        vessel::random::mix(self.seed ^ replicate) >> 1
    }

    /// The scenario text of a point with a replicate's seed: the base, the fixed overrides,
    /// the point's values, the seed in every seed key the scenario uses.
    pub fn scenario_text(&self, point: u64, replicate: u64) -> Result<String, String> {
        let mut doc = self.base_doc.clone();
        let values = self.point_values(point);
        let pairs = self.set.iter().map(|(k, v)| (k.as_str(), v)).chain(
            self.axes
                .iter()
                .zip(values)
                .map(|(a, v)| (a.key.as_str(), v)),
        );
        let mut polar: BTreeMap<&str, f64> = BTreeMap::new();
        let mut explicit = Vec::new();
        for (key, value) in pairs {
            if POLAR_KEYS.contains(&key) {
                let x = value
                    .as_f64()
                    .ok_or_else(|| format!("{key} = {value}: a number is needed"))?;
                polar.insert(key, x);
            } else {
                set_key(&mut doc, key, value)?;
                explicit.push(key);
            }
        }
        if !polar.is_empty() {
            let get = |k: &str| {
                let v = doc.get("current").and_then(|c| c.get(k))?;
                v.as_float().or_else(|| v.as_integer().map(|i| i as f64))
            };
            let (vx, vy) = (get("v_x").unwrap_or(0.0), get("v_y").unwrap_or(0.0));
            let speed = polar.get("current.speed").copied().unwrap_or(vx.hypot(vy));
            let towards = polar
                .get("current.towards_deg")
                .copied()
                .unwrap_or(vy.atan2(vx).to_degrees())
                .to_radians();
            set_key(
                &mut doc,
                "current.v_x",
                &Value::Float(tidy(speed * towards.cos())),
            )?;
            set_key(
                &mut doc,
                "current.v_y",
                &Value::Float(tidy(speed * towards.sin())),
            )?;
        }
        let seed = Value::Int(self.replicate_seed(replicate) as i64);
        let has = |doc: &DocumentMut, table: &str| doc.get(table).is_some_and(|t| t.is_table());
        let mut seed_keys = Vec::new();
        if has(&doc, "sensors") {
            seed_keys.push("sensors.seed");
        }
        if has(&doc, "disturbance") {
            seed_keys.push("disturbance.seed");
        }
        let kind = doc
            .get("current")
            .and_then(|c| c.get("kind"))
            .and_then(|k| k.as_str());
        if kind == Some("gauss_markov") {
            seed_keys.push("current.seed");
        }
        if doc.get("faults").is_some() {
            seed_keys.push("fault_layer.seed");
        }
        for k in seed_keys {
            if !explicit.contains(&k) {
                set_key(&mut doc, k, &seed)?;
            }
        }
        Ok(doc.to_string())
    }
}

impl AxisSection {
    /// The axis's values: listed, on a grid, or `samples` drawn from the seed (axis `i`).
    fn values(&self, i: usize, seed: u64) -> Result<Vec<Value>, String> {
        let kinds = [
            self.values.is_some(),
            self.grid.is_some(),
            self.uniform.is_some(),
            self.normal.is_some(),
        ];
        if kinds.iter().filter(|k| **k).count() != 1 {
            return Err("give exactly one of values = [..], grid = { from, to, n | step }, uniform = [low, high], normal = [mean, sd]".into());
        }
        let random = self.uniform.is_some() || self.normal.is_some();
        if random != self.samples.is_some() {
            return Err("samples = N goes with uniform or normal, and only with them".into());
        }
        let values = if let Some(v) = &self.values {
            v.iter()
                .map(|x| {
                    Value::from_toml(x)
                        .ok_or_else(|| "values must be numbers, strings or booleans".to_string())
                })
                .collect::<Result<Vec<_>, _>>()?
        } else if let Some(g) = &self.grid {
            grid(g)?
        } else {
            let n = self.samples.unwrap_or(0);
            (0..n as u64)
                .map(|j| {
                    let words = [seed, i as u64, j];
                    Value::Float(match (self.uniform, self.normal) {
                        (Some([lo, hi]), _) => lo + (hi - lo) * vessel::random::unit(&words),
                        (_, Some([mean, sd])) => {
                            mean + sd
                                * vessel::random::gaussian(vessel::random::mix(seed), i as u64, j)
                        }
                        _ => 0.0,
                    })
                })
                .collect()
        };
        if values.is_empty() {
            return Err("no values".into());
        }
        Ok(values)
    }
}

/// Every `[success]` bound is of a metric and bounds it.
fn check_success(success: &BTreeMap<String, Bound>) -> Result<(), String> {
    for (key, b) in success {
        if !table::METRICS.contains(&key.as_str()) {
            return Err(format!(
                "success.{key}: not a metric; use one of {}",
                table::METRICS.join(", ")
            ));
        }
        if b.below.is_none() && b.above.is_none() {
            return Err(format!("success.{key}: give below = x or above = x"));
        }
    }
    Ok(())
}

/// Every figure plots a metric over axes of the sweep.
fn check_figures(figures: &[FigureSpec], axes: &[Axis]) -> Result<(), String> {
    for f in figures {
        if f.metric != "success_rate" && !table::METRICS.contains(&f.metric.as_str()) {
            return Err(format!(
                "figure `{}`: not a metric; use success_rate or one of {}",
                f.metric,
                table::METRICS.join(", ")
            ));
        }
        for k in std::iter::once(&f.x).chain(&f.y) {
            if !axes.iter().any(|a| &a.key == k) {
                return Err(format!("figure of {}: `{k}` is not an axis", f.metric));
            }
        }
    }
    Ok(())
}

fn grid(g: &GridSection) -> Result<Vec<Value>, String> {
    let num = |v: &toml::Value, what: &str| match v {
        toml::Value::Integer(i) => Ok((*i as f64, true)),
        toml::Value::Float(f) if f.is_finite() => Ok((*f, false)),
        _ => Err(format!("grid.{what} must be a number")),
    };
    let (from, fi) = num(&g.from, "from")?;
    let (to, ti) = num(&g.to, "to")?;
    let (n, ints) = match (g.n, &g.step) {
        (Some(n), None) => (
            n,
            fi && ti && n >= 2 && (to - from) % (n as f64 - 1.0) == 0.0,
        ),
        (None, Some(step)) => {
            let (step, si) = num(step, "step")?;
            if step.is_nan() || step <= 0.0 {
                return Err("grid.step must be > 0".into());
            }
            let n = ((to - from).abs() / step).round() as usize + 1;
            if ((n - 1) as f64 * step - (to - from).abs()).abs() > 1e-9 * step.max(1.0) {
                return Err(format!(
                    "grid.step = {step} does not divide {from} … {to} into whole steps"
                ));
            }
            (n, fi && ti && si)
        }
        _ => return Err("grid needs n = count or step = size, not both".into()),
    };
    if n == 0 || n > 1_000_000 {
        return Err(format!("grid.n = {n}: 1 to 1 000 000 values"));
    }
    Ok((0..n)
        .map(|i| {
            let x = if n == 1 {
                from
            } else {
                from + (to - from) * i as f64 / (n - 1) as f64
            };
            if ints {
                Value::Int(x.round() as i64)
            } else {
                Value::Float(tidy(x))
            }
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sweep(extra: &str) -> Result<Sweep, SweepError> {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios");
        Sweep::from_toml(
            &format!("base = \"faults/drop.toml\"\n{extra}"),
            "test.toml",
            &dir,
        )
    }

    #[test]
    fn grids_lists_and_samples_expand_in_order() {
        let s = sweep(
            "seeds = 2\n[[axis]]\nkey = \"guidance.delta\"\ngrid = { from = 10, to = 30, step = 10 }\n[[axis]]\nkey = \"current.v_x\"\ngrid = { from = 0.0, to = 0.3, n = 4 }\n[[axis]]\nkey = \"controller.law\"\nvalues = [\"moe2014\", \"ilos\"]\n",
        )
        .unwrap();
        assert_eq!(s.points(), 3 * 4 * 2);
        assert_eq!(s.runs(), 48);
        assert_eq!(
            s.axes[0].values,
            vec![Value::Int(10), Value::Int(20), Value::Int(30)]
        );
        // 0.1 · 3 is written 0.3, not 0.30000000000000004.
        assert_eq!(s.axes[1].values[3].to_string(), "0.3");
        assert_eq!(s.axes[1].values[1].to_string(), "0.1");
        // The last axis turns fastest.
        let p = s.point_values(5);
        assert_eq!(
            (p[0].to_string(), p[1].to_string(), p[2].to_string()),
            ("10".into(), "0.2".into(), "ilos".into())
        );
        let text = s.scenario_text(5, 1).unwrap();
        let sc = scenario::Scenario::from_toml(&text, "t").unwrap();
        assert_eq!(sc.delta, 10.0);
        assert_eq!(sc.current_x, 0.2);
        assert_eq!(sc.law.name(), "ilos");
        // The replicate's seed went into the fault layer (the base has faults).
        assert_eq!(sc.faults.seed, s.replicate_seed(1));
        assert_ne!(s.replicate_seed(0), s.replicate_seed(1));
        // Random axes repeat with the seed and change with it.
        let r = |seed: u64| {
            sweep(&format!("seed = {seed}\n[[axis]]\nkey = \"guidance.delta\"\nuniform = [20.0, 60.0]\nsamples = 5\n"))
                .unwrap()
                .axes[0]
                .values
                .clone()
        };
        assert_eq!(r(3), r(3));
        assert_ne!(r(3), r(4));
        assert!(r(3)
            .iter()
            .all(|v| (20.0..60.0).contains(&v.as_f64().unwrap())));
    }

    #[test]
    fn fault_entries_and_the_polar_current_are_set() {
        let s = sweep(
            "[[axis]]\nkey = \"faults[0].probability\"\nvalues = [0.0, 0.25]\n[[axis]]\nkey = \"current.speed\"\nvalues = [2.0]\n[[axis]]\nkey = \"current.towards_deg\"\nvalues = [90.0]\n",
        )
        .unwrap();
        let sc = scenario::Scenario::from_toml(&s.scenario_text(1, 0).unwrap(), "t").unwrap();
        assert!(
            sc.current_x.abs() < 1e-12 && (sc.current_y - 2.0).abs() < 1e-12,
            "{} {}",
            sc.current_x,
            sc.current_y
        );
        let text = s.scenario_text(1, 0).unwrap();
        assert!(text.contains("probability = 0.25"), "{text}");
    }

    #[test]
    fn bad_sweeps_say_what_and_how() {
        let e = |extra: &str| sweep(extra).unwrap_err().message;
        assert!(
            e("[[axis]]\nkey = \"faults[3].probability\"\nvalues = [0.1]\n")
                .contains("has 1 `[[faults]]` entries")
        );
        assert!(e("[[axis]]\nkey = \"guidance.delta\"\n").contains("exactly one of"));
        assert!(
            e("[[axis]]\nkey = \"guidance.delta\"\nuniform = [1.0, 2.0]\n").contains("samples = N")
        );
        assert!(e("[success]\nrms = { below = 1.0 }\n").contains("not a metric"));
        assert!(e("seeds = 0\n").contains("at least 1 run"));
        assert!(e(
            "[[axis]]\nkey = \"guidance.delta\"\ngrid = { from = 0.0, to = 1.0, step = 0.3 }\n"
        )
        .contains("whole steps"));
        assert!(
            e("[[figure]]\nmetric = \"rms_y_e_m\"\nx = \"guidance.delta\"\n")
                .contains("is not an axis")
        );
        assert!(e("bogus = 1\n").contains("unknown field"));
        let e = Sweep::from_toml(
            "base = \"nope.toml\"\n",
            "t.toml",
            Path::new("/nonexistent"),
        )
        .unwrap_err();
        assert!(e.message.contains("relative to the sweep file"), "{e}");
    }
}
