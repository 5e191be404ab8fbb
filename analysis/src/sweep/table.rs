//! The sweep's tables: one row per run (`runs.csv`), percentiles and the success rate per
//! grid point (`summary.csv`), the manifest (`sweep.json`), and the merge of shards.
//!
//! Numbers are written in Rust's shortest form that reads back to the same f64, so a table
//! read back from its CSV is the table that was written: the summary and the figures of a
//! merge are computed from the same numbers as those of a single run, and equal them byte
//! for byte.

use super::{status, Sweep, SweepError};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The metric columns of `runs.csv`, in order.
pub const METRICS: [&str; 10] = [
    // Control steps run.
    "steps",
    // First time after which |y_e| < 1 m for the rest of the run, s (empty: never).
    "time_to_path_s",
    // RMS and max |y_e| over the last 100 s, m.
    "rms_y_e_m",
    "max_y_e_m",
    // |V̂ − V_c| at the end, m/s.
    "current_error_m_s",
    // Mean ground speed along the path's tangent over the last 100 s, m/s (negative: the
    // current pushes the vessel backwards along the path).
    "along_track_speed_m_s",
    // Steps with a saturated thrust or rudder command.
    "saturated_steps",
    // ∫|δ̇| dt, rad.
    "rudder_travel_rad",
    // Messages the fault layer acted on (events of kind fault).
    "fault_events",
    // Commands that missed their deadline and were held by the plant.
    "deadline_misses",
];

/// The metrics the summary gives percentiles of.
pub const SUMMARY_METRICS: [&str; 5] = [
    "time_to_path_s",
    "rms_y_e_m",
    "max_y_e_m",
    "current_error_m_s",
    "rudder_travel_rad",
];

/// The percentiles of the summary.
pub const PERCENTILES: [(&str, f64); 3] = [("p05", 0.05), ("p50", 0.50), ("p95", 0.95)];

/// One run's row.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    pub run: u64,
    pub point: u64,
    pub replicate: u64,
    /// The seed written into the run's seed keys.
    pub seed: u64,
    /// The axis values, as written.
    pub params: Vec<String>,
    pub status: String,
    /// The success criterion held.
    pub success: bool,
    /// Why a run failed (empty when ok).
    pub reason: String,
    /// The first assumption of the paper the run's scenario breaks (empty: none).
    pub assumption: String,
    /// In the order of [`METRICS`].
    pub metrics: Vec<Option<f64>>,
}

impl Row {
    /// A run's row before it runs: its point, replicate, seed and axis values, status ok,
    /// no metrics.
    pub fn new(sweep: &Sweep, run: u64) -> Row {
        let point = run / sweep.seeds;
        let replicate = run % sweep.seeds;
        Row {
            run,
            point,
            replicate,
            seed: sweep.replicate_seed(replicate),
            params: sweep
                .point_values(point)
                .iter()
                .map(|v| v.to_string())
                .collect(),
            status: status::OK.into(),
            success: false,
            reason: String::new(),
            assumption: String::new(),
            metrics: vec![None; METRICS.len()],
        }
    }

    /// The row of a run whose worker did not return one (it cannot happen unless a worker
    /// thread died outside the caught panic).
    pub fn lost(sweep: &Sweep, run: u64) -> Row {
        Row {
            status: status::PANIC.into(),
            reason: "the worker thread died".into(),
            ..Row::new(sweep, run)
        }
    }

    pub fn metric(&self, name: &str) -> Option<f64> {
        let i = METRICS.iter().position(|m| *m == name)?;
        self.metrics.get(i).copied().flatten()
    }
}

impl Sweep {
    /// The run did not fail and every bound of `[success]` holds.
    pub fn succeeded(&self, row: &Row) -> bool {
        row.status == status::OK
            && self.success.iter().all(|(m, b)| {
                row.metric(m)
                    .is_some_and(|v| b.below.is_none_or(|x| v < x) && b.above.is_none_or(|x| v > x))
            })
    }

    /// The criterion in words, e.g. `rms_y_e_m < 1`.
    pub fn criterion(&self) -> String {
        let mut parts = Vec::new();
        for (m, b) in &self.success {
            if let Some(x) = b.below {
                parts.push(format!("{m} < {x}"));
            }
            if let Some(x) = b.above {
                parts.push(format!("{m} > {x}"));
            }
        }
        parts.join(" and ")
    }
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

fn num(v: Option<f64>) -> String {
    v.map(|x| format!("{x}")).unwrap_or_default()
}

/// Split CSV text into records (RFC 4180 quoting).
fn parse_csv(text: &str) -> Vec<Vec<String>> {
    let mut out = Vec::new();
    let mut record = Vec::new();
    let mut field = String::new();
    let mut quoted = false;
    let mut chars = text.chars().peekable();
    while let Some(c) = chars.next() {
        match (quoted, c) {
            (true, '"') if chars.peek() == Some(&'"') => {
                chars.next();
                field.push('"');
            }
            (true, '"') => quoted = false,
            (true, c) => field.push(c),
            (false, '"') => quoted = true,
            (false, ',') => record.push(std::mem::take(&mut field)),
            (false, '\n') => {
                record.push(std::mem::take(&mut field));
                out.push(std::mem::take(&mut record));
            }
            (false, '\r') => {}
            (false, c) => field.push(c),
        }
    }
    if !field.is_empty() || !record.is_empty() {
        record.push(field);
        out.push(record);
    }
    out
}

/// `runs.csv`: a header and one line per row.
pub fn runs_csv(sweep: &Sweep, rows: &[Row]) -> String {
    let mut head = vec!["run", "point", "replicate", "seed"];
    head.extend(sweep.axes.iter().map(|a| a.key.as_str()));
    head.extend(["status", "success"]);
    head.extend(METRICS);
    head.extend(["assumption", "reason"]);
    let mut out = head
        .iter()
        .map(|h| csv_field(h))
        .collect::<Vec<_>>()
        .join(",");
    out.push('\n');
    for r in rows {
        let mut f = vec![
            r.run.to_string(),
            r.point.to_string(),
            r.replicate.to_string(),
            r.seed.to_string(),
        ];
        f.extend(r.params.iter().map(|p| csv_field(p)));
        f.push(r.status.clone());
        f.push(r.success.to_string());
        f.extend(r.metrics.iter().map(|m| num(*m)));
        f.push(csv_field(&r.assumption));
        f.push(csv_field(&r.reason));
        out.push_str(&f.join(","));
        out.push('\n');
    }
    out
}

/// Read `runs.csv` back.
pub fn parse_runs(sweep: &Sweep, text: &str, origin: &str) -> Result<Vec<Row>, SweepError> {
    let err = |line: usize, m: String| SweepError {
        origin: origin.to_string(),
        message: format!("line {line}: {m}"),
    };
    let records = parse_csv(text);
    let n_axes = sweep.axes.len();
    let width = 4 + n_axes + 2 + METRICS.len() + 2;
    let expected = runs_csv(sweep, &[]);
    let mut rows = Vec::new();
    for (i, rec) in records.iter().enumerate() {
        if i == 0 {
            let head = rec
                .iter()
                .map(|h| csv_field(h))
                .collect::<Vec<_>>()
                .join(",");
            if head != expected.trim_end() {
                return Err(err(
                    1,
                    "the header is not this sweep's (another sweep file, or another version of cosim)".into(),
                ));
            }
            continue;
        }
        if rec.len() != width {
            return Err(err(
                i + 1,
                format!("{} fields, {width} expected (a truncated file?)", rec.len()),
            ));
        }
        let int = |j: usize| {
            rec[j]
                .parse::<u64>()
                .map_err(|e| err(i + 1, format!("field {}: {e}", j + 1)))
        };
        let mut metrics = Vec::new();
        for j in 0..METRICS.len() {
            let f = &rec[4 + n_axes + 2 + j];
            metrics.push(if f.is_empty() {
                None
            } else {
                Some(
                    f.parse::<f64>()
                        .map_err(|e| err(i + 1, format!("{}: {e}", METRICS[j])))?,
                )
            });
        }
        rows.push(Row {
            run: int(0)?,
            point: int(1)?,
            replicate: int(2)?,
            seed: int(3)?,
            params: rec[4..4 + n_axes].to_vec(),
            status: rec[4 + n_axes].clone(),
            success: rec[4 + n_axes + 1] == "true",
            metrics,
            assumption: rec[width - 2].clone(),
            reason: rec[width - 1].clone(),
        });
    }
    Ok(rows)
}

/// The value at quantile q of sorted values (linear between the closest ranks).
pub fn percentile(sorted: &[f64], q: f64) -> Option<f64> {
    let n = sorted.len();
    if n == 0 {
        return None;
    }
    let pos = q * (n - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = pos.ceil() as usize;
    let w = pos - lo as f64;
    Some(sorted[lo] + (sorted[hi] - sorted[lo]) * w)
}

/// One grid point of the summary.
#[derive(Debug, Clone, PartialEq)]
pub struct PointSummary {
    pub point: u64,
    pub params: Vec<String>,
    pub runs: u64,
    pub failed: u64,
    pub successes: u64,
    /// Per [`SUMMARY_METRICS`], per [`PERCENTILES`], over the rows that have the metric.
    pub percentiles: Vec<Vec<Option<f64>>>,
}

impl PointSummary {
    pub fn success_rate(&self) -> f64 {
        if self.runs == 0 {
            0.0
        } else {
            self.successes as f64 / self.runs as f64
        }
    }
}

/// Per grid point: runs, failures, successes and the percentiles (rows sorted by run).
pub fn summarize(rows: &[Row]) -> Vec<PointSummary> {
    let mut out: Vec<PointSummary> = Vec::new();
    let mut i = 0;
    while i < rows.len() {
        let point = rows[i].point;
        let j = rows[i..]
            .iter()
            .position(|r| r.point != point)
            .map_or(rows.len(), |d| i + d);
        let group = &rows[i..j];
        let percentiles = SUMMARY_METRICS
            .iter()
            .map(|m| {
                let mut v: Vec<f64> = group.iter().filter_map(|r| r.metric(m)).collect();
                v.sort_by(f64::total_cmp);
                PERCENTILES
                    .iter()
                    .map(|(_, q)| percentile(&v, *q))
                    .collect()
            })
            .collect();
        out.push(PointSummary {
            point,
            params: rows[i].params.clone(),
            runs: group.len() as u64,
            failed: group.iter().filter(|r| r.status != status::OK).count() as u64,
            successes: group.iter().filter(|r| r.success).count() as u64,
            percentiles,
        });
        i = j;
    }
    out
}

/// `summary.csv`.
pub fn summary_csv(sweep: &Sweep, points: &[PointSummary]) -> String {
    let mut head: Vec<String> = vec!["point".into()];
    head.extend(sweep.axes.iter().map(|a| csv_field(&a.key)));
    head.extend(["runs", "failed", "successes", "success_rate"].map(String::from));
    for m in SUMMARY_METRICS {
        for (p, _) in PERCENTILES {
            head.push(format!("{m}_{p}"));
        }
    }
    let mut out = head.join(",");
    out.push('\n');
    for p in points {
        let mut f = vec![p.point.to_string()];
        f.extend(p.params.iter().map(|x| csv_field(x)));
        f.extend([
            p.runs.to_string(),
            p.failed.to_string(),
            p.successes.to_string(),
            format!("{}", p.success_rate()),
        ]);
        for m in &p.percentiles {
            f.extend(m.iter().map(|v| num(*v)));
        }
        out.push_str(&f.join(","));
        out.push('\n');
    }
    out
}

/// `sweep.json`: what the outputs are, and the sweep and base texts a merge needs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub name: String,
    pub runs: u64,
    pub points: u64,
    pub seeds: u64,
    pub seed: u64,
    pub axes: Vec<String>,
    pub criterion: String,
    /// `[I, N]` for a shard's outputs; absent for a whole sweep.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub shard: Option<[u64; 2]>,
    /// Rows in this folder's runs.csv.
    pub rows: u64,
    /// The sweep file and the base scenario, as they were.
    pub sweep_file: String,
    pub base_scenario: String,
}

/// A shard `I/N` (1 ≤ I ≤ N).
pub fn parse_shard(s: &str) -> Result<[u64; 2], String> {
    let (i, n) = s
        .split_once('/')
        .ok_or_else(|| format!("--shard {s}: write I/N, e.g. 2/8"))?;
    let (i, n): (u64, u64) = (
        i.trim()
            .parse()
            .map_err(|_| format!("--shard {s}: I is not a number"))?,
        n.trim()
            .parse()
            .map_err(|_| format!("--shard {s}: N is not a number"))?,
    );
    if n == 0 || i == 0 || i > n {
        return Err(format!("--shard {s}: needs 1 ≤ I ≤ N"));
    }
    Ok([i, n])
}

/// The runs of shard `[I, N]` (all runs with `None`).
pub fn shard_runs(sweep: &Sweep, shard: Option<[u64; 2]>) -> Vec<u64> {
    let all = 0..sweep.runs();
    match shard {
        None => all.collect(),
        Some([i, n]) => all.filter(|r| r % n == i - 1).collect(),
    }
}

/// What `write` wrote.
#[derive(Debug, Clone)]
pub struct Written {
    pub files: Vec<PathBuf>,
    pub points: Vec<PointSummary>,
}

/// Write a sweep's outputs into `dir`: runs.csv and sweep.json; for a whole sweep (not a
/// shard) also summary.csv and the figures.
pub fn write(
    dir: &Path,
    sweep: &Sweep,
    rows: &[Row],
    shard: Option<[u64; 2]>,
) -> Result<Written, SweepError> {
    let err = |m: String| SweepError {
        origin: dir.display().to_string(),
        message: m,
    };
    std::fs::create_dir_all(dir)
        .map_err(|e| err(format!("cannot create the output folder: {e}")))?;
    let mut files = Vec::new();
    let mut put = |name: &str, text: &str| -> Result<(), SweepError> {
        let p = dir.join(name);
        crate::record::write_atomic(&p, text.as_bytes())
            .map_err(|e| err(format!("cannot write {name}: {e}")))?;
        files.push(p);
        Ok(())
    };
    put("runs.csv", &runs_csv(sweep, rows))?;
    let manifest = Manifest {
        name: sweep.name.clone(),
        runs: sweep.runs(),
        points: sweep.points(),
        seeds: sweep.seeds,
        seed: sweep.seed,
        axes: sweep.axes.iter().map(|a| a.key.clone()).collect(),
        criterion: sweep.criterion(),
        shard,
        rows: rows.len() as u64,
        sweep_file: sweep.text.clone(),
        base_scenario: sweep.base_text.clone(),
    };
    let json = serde_json::to_string_pretty(&manifest).map_err(|e| err(e.to_string()))?;
    put("sweep.json", &format!("{json}\n"))?;
    if shard.is_some() {
        return Ok(Written {
            files,
            points: Vec::new(),
        });
    }
    let points = summarize(rows);
    put("summary.csv", &summary_csv(sweep, &points))?;
    for f in super::figures::write(dir, sweep, rows, &points).map_err(|e| err(e.to_string()))? {
        files.push(f);
    }
    Ok(Written { files, points })
}

fn merge_err(origin: &Path, m: String) -> SweepError {
    SweepError {
        origin: origin.display().to_string(),
        message: m,
    }
}

/// A shard's manifest (its `sweep.json`) and which shard it is.
fn read_shard_manifest(dir: &Path) -> Result<(Manifest, [u64; 2]), SweepError> {
    let mpath = dir.join("sweep.json");
    let text = std::fs::read_to_string(&mpath).map_err(|e| {
        merge_err(
            &mpath,
            format!("cannot read: {e} (is this a shard's output folder?)"),
        )
    })?;
    let m: Manifest = serde_json::from_str(&text)
        .map_err(|e| merge_err(&mpath, format!("not a sweep manifest: {e}")))?;
    let Some(shard) = m.shard else {
        return Err(merge_err(
            &mpath,
            "a whole sweep's output, not a shard's".into(),
        ));
    };
    Ok((m, shard))
}

/// That a shard's manifest `m` (in `dir`) is of the sweep and the split of the first shard's,
/// `first` (in `first_dir`).
fn check_same_split(
    first: &Manifest,
    first_dir: &Path,
    m: &Manifest,
    dir: &Path,
) -> Result<(), SweepError> {
    let mpath = dir.join("sweep.json");
    if first.sweep_file != m.sweep_file || first.base_scenario != m.base_scenario {
        return Err(merge_err(
            &mpath,
            format!(
                "another sweep than {} (its sweep file or base scenario differ)",
                first_dir.display()
            ),
        ));
    }
    let shard = m.shard.unwrap_or([0, 0]);
    if first.shard.map(|s| s[1]) != Some(shard[1]) {
        return Err(merge_err(
            &mpath,
            format!(
                "shard {}/{} of another split than {}",
                shard[0],
                shard[1],
                first_dir.display()
            ),
        ));
    }
    Ok(())
}

/// A shard's rows (its `runs.csv`), checked to be exactly the runs that shard is due.
fn read_shard_rows(dir: &Path, sweep: &Sweep, shard: [u64; 2]) -> Result<Vec<Row>, SweepError> {
    let rpath = dir.join("runs.csv");
    let text = std::fs::read_to_string(&rpath)
        .map_err(|e| merge_err(&rpath, format!("cannot read: {e}")))?;
    let part = parse_runs(sweep, &text, &rpath.display().to_string())?;
    let due = shard_runs(sweep, Some(shard));
    let got: Vec<u64> = part.iter().map(|r| r.run).collect();
    if got != due {
        return Err(merge_err(
            &rpath,
            format!(
                "{} rows where shard {}/{} has {} runs (an unfinished shard? run it again)",
                got.len(),
                shard[0],
                shard[1],
                due.len()
            ),
        ));
    }
    Ok(part)
}

/// Read the outputs of shards and check that together they are the whole sweep, once: the
/// sweep, its rows in run order.
pub fn merge(dirs: &[PathBuf]) -> Result<(Sweep, Vec<Row>), SweepError> {
    let mut first: Option<(Manifest, Sweep)> = None;
    let mut seen_shards = Vec::new();
    let mut rows = Vec::new();
    for dir in dirs {
        let (m, shard) = read_shard_manifest(dir)?;
        let sweep = match &first {
            None => {
                let s = Sweep::from_texts(
                    &m.sweep_file,
                    &m.base_scenario,
                    &dir.join("sweep.json").display().to_string(),
                )?;
                first = Some((m, s.clone()));
                s
            }
            Some((fm, s)) => {
                check_same_split(fm, &dirs[0], &m, dir)?;
                s.clone()
            }
        };
        if seen_shards.contains(&shard[0]) {
            return Err(merge_err(
                &dir.join("sweep.json"),
                format!("shard {}/{} is given twice", shard[0], shard[1]),
            ));
        }
        seen_shards.push(shard[0]);
        rows.extend(read_shard_rows(dir, &sweep, shard)?);
    }
    let Some((m, sweep)) = first else {
        return Err(SweepError {
            origin: "cosim sweep merge".into(),
            message: "no shard folders given".into(),
        });
    };
    let n = m.shard.map_or(1, |s| s[1]);
    let missing: Vec<String> = (1..=n)
        .filter(|i| !seen_shards.contains(i))
        .map(|i| format!("{i}/{n}"))
        .collect();
    if !missing.is_empty() {
        return Err(SweepError {
            origin: "cosim sweep merge".into(),
            message: format!(
                "shards {} are missing: run them and give their folders too",
                missing.join(", ")
            ),
        });
    }
    rows.sort_by_key(|r| r.run);
    Ok((sweep, rows))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_interpolate_between_ranks() {
        let v = [1.0, 2.0, 3.0, 4.0, 5.0];
        assert_eq!(percentile(&v, 0.5), Some(3.0));
        assert_eq!(percentile(&v, 0.05), Some(1.2));
        assert_eq!(percentile(&v, 0.95), Some(4.8));
        assert_eq!(percentile(&[7.0], 0.95), Some(7.0));
        assert_eq!(percentile(&[], 0.5), None);
    }

    #[test]
    fn quoted_fields_read_back() {
        let recs = parse_csv("a,\"b, \"\"c\"\"\",\n1,2,3\n");
        assert_eq!(recs, vec![vec!["a", "b, \"c\"", ""], vec!["1", "2", "3"]]);
        assert_eq!(csv_field("x, y"), "\"x, y\"");
    }

    #[test]
    fn shards_partition_the_runs() {
        assert_eq!(parse_shard("2/3"), Ok([2, 3]));
        assert!(parse_shard("0/3").unwrap_err().contains("1 ≤ I ≤ N"));
        assert!(parse_shard("4/3").is_err());
        assert!(parse_shard("x").unwrap_err().contains("I/N"));
    }
}
