//! `cosim campaign N --seed S`: a generated fault campaign (Jepsen's generators are the
//! model). From one seed it draws N mixtures of the whole fault catalogue — link faults on
//! random links with random parameters, value faults, at most one process fault, overlapping
//! windows — runs each between real processes, and checks every invariant the project
//! promises ([`Invariant`]). A mixture that breaks one is kept as a scenario file, ready to
//! run again with `cosim run`, beside the stderr of its runs.
//!
//! A draw is a function of (seed, mixture, draw number) ([`vessel::random::unit`]): the same
//! seed gives the same mixtures on any machine, whatever ran before.
//!
//! The traces compared are the launcher's trace sink's (`cosim run --trace-from-sink`), not
//! the recording's: a process killed while the recorder lagged can take its last messages with
//! it (no `Done` says they were due, no cache is left), which `docs/deployment.md` describes.

use protocol::Node;
use std::fmt::Write as _;

/// Simulated duration of one mixture, s (the paper circle, shortened).
pub const DURATION_S: f64 = 200.0;

/// What every run of a mixture must satisfy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Invariant {
    /// The run ends cleanly: `cosim run` exits 0.
    EndsCleanly,
    /// Without process faults, the lockstep trace between processes equals the in-memory run
    /// of the same mixture byte for byte.
    TraceEqualsInMemory,
    /// The recording is complete against every node's `Done`: on every key a tally covers,
    /// received = due, 0 missing, 0 duplicates.
    RecordingComplete,
    /// Every fault a node's layer applied is an event in the recording (`fault` events =
    /// the `Done` tally's count, per node).
    FaultsCounted,
    /// No node process of the run is left once `cosim run` returned.
    NoProcessLeft,
    /// With process faults (no in-memory run to compare with), a second lockstep run
    /// between processes gives the same trace byte for byte.
    Repeatable,
}

impl Invariant {
    pub fn name(self) -> &'static str {
        match self {
            Invariant::EndsCleanly => "ends cleanly",
            Invariant::TraceEqualsInMemory => "trace equals the in-memory run",
            Invariant::RecordingComplete => "recording complete against every Done",
            Invariant::FaultsCounted => "every fault event counted",
            Invariant::NoProcessLeft => "no process left behind",
            Invariant::Repeatable => "a second run gives the same trace",
        }
    }
}

/// One drawn mixture: the scenario's fault blocks.
#[derive(Debug, Clone, PartialEq)]
pub struct Mixture {
    pub index: u64,
    /// `[fault_layer] seed` of the mixture.
    pub layer_seed: u64,
    /// The `[[faults]]` blocks, TOML.
    pub faults: Vec<String>,
    /// It has a kill, restart or pause.
    pub process: bool,
}

/// Draws of one mixture: draw `n` is `unit(seed, index, n)`.
struct Draws {
    seed: u64,
    index: u64,
    n: u64,
}

impl Draws {
    fn unit(&mut self) -> f64 {
        self.n += 1;
        vessel::random::unit(&[self.seed, self.index, self.n])
    }
    /// Uniform in [lo, hi], rounded to `step`.
    fn range(&mut self, lo: f64, hi: f64, step: f64) -> f64 {
        ((lo + (hi - lo) * self.unit()) / step).round() * step
    }
    fn pick<'a, T>(&mut self, items: &'a [T]) -> &'a T {
        let i = ((self.unit() * items.len() as f64) as usize).min(items.len() - 1);
        &items[i]
    }
    fn chance(&mut self, p: f64) -> bool {
        self.unit() < p
    }
}

/// The link fault kinds a mixture draws from (every one of the catalogue).
pub const LINK_KINDS: [&str; 8] = [
    "drop",
    "burst_drop",
    "delay",
    "duplicate",
    "reorder",
    "corrupt",
    "freeze",
    "partition",
];
/// The value fault kinds (on measured quantities).
pub const VALUE_KINDS: [&str; 4] = ["bias", "stuck", "spikes", "dropout"];

/// The link faults: kind and its parameters (TOML lines), drawn.
fn link_fault(d: &mut Draws) -> String {
    let kind = *d.pick(&LINK_KINDS);
    let mut s = format!("kind = \"{kind}\"\n");
    match kind {
        "drop" => writeln!(s, "probability = {:.2}", d.range(0.01, 0.5, 0.01)),
        "burst_drop" => writeln!(
            s,
            "p = {:.2}\nr = {:.2}\nloss_bad = {:.2}",
            d.range(0.01, 0.2, 0.01),
            d.range(0.1, 0.6, 0.01),
            d.range(0.5, 1.0, 0.01)
        ),
        "delay" => writeln!(s, "steps = {}", d.range(1.0, 10.0, 1.0) as u64),
        "duplicate" => writeln!(
            s,
            "probability = {:.2}\ncopies = {}",
            d.range(0.05, 0.5, 0.01),
            d.range(1.0, 3.0, 1.0) as u64
        ),
        "reorder" => writeln!(s, "probability = {:.2}", d.range(0.05, 0.5, 0.01)),
        "corrupt" => writeln!(
            s,
            "probability = {:.2}\nbits = {}",
            d.range(0.01, 0.3, 0.01),
            d.range(1.0, 8.0, 1.0) as u64
        ),
        "partition" => writeln!(s, "both_ways = {}", d.chance(0.5)),
        _ => Ok(()),
    }
    .ok();
    // A random link: a topic of the loop, and all its receivers or one of them.
    let (topic, receivers): (&str, &[&str]) = *d.pick(&[
        ("plant/measurement", &["observer", "controller"][..]),
        ("observer/estimate", &["controller"][..]),
        ("controller/command", &["plant"][..]),
    ]);
    writeln!(s, "topic = \"{topic}\"").ok();
    if d.chance(0.5) {
        writeln!(s, "to = \"{}\"", d.pick(receivers)).ok();
    }
    s
}

/// A value fault on a measured quantity, drawn.
fn value_fault(d: &mut Draws) -> String {
    let q = *d.pick(&["x", "y", "psi", "u_r", "v_r", "r"]);
    let scale = match q {
        "x" | "y" => 5.0,
        "psi" => 0.1,
        "r" => 0.01,
        _ => 0.3,
    };
    match *d.pick(&VALUE_KINDS) {
        "bias" => format!(
            "kind = \"bias\"\nquantity = \"{q}\"\nvalue = {:.4}\n",
            d.range(-scale, scale, scale / 100.0)
        ),
        "spikes" => format!(
            "kind = \"spikes\"\nquantity = \"{q}\"\nprobability = {:.2}\nmagnitude = {:.4}\n",
            d.range(0.01, 0.2, 0.01),
            d.range(scale, 4.0 * scale, scale / 100.0)
        ),
        kind => format!("kind = \"{kind}\"\nquantity = \"{q}\"\n"),
    }
}

/// A process fault, drawn (simulated-time windows start inside the run).
fn process_fault(d: &mut Draws, start: f64) -> String {
    let node = |d: &mut Draws, nodes: &[&'static str]| *d.pick(nodes);
    match *d.pick(&["kill", "restart", "restart", "pause"]) {
        "kill" => format!(
            "kind = \"kill\"\nnode = \"{}\"\nstart = {start:.2}\n",
            node(d, &["observer", "controller"])
        ),
        "restart" => match node(d, &["observer", "controller", "plant", "recorder"]) {
            n @ ("plant" | "recorder") => {
                format!("kind = \"restart\"\nnode = \"{n}\"\nstart = {start:.2}\n")
            }
            n => format!(
                "kind = \"restart\"\nnode = \"{n}\"\nstart = {start:.2}\nseconds = {:.2}\n",
                d.range(0.5, 10.0, 0.05)
            ),
        },
        _ => format!(
            "kind = \"pause\"\nnode = \"{}\"\nstart = {start:.2}\nseconds = {:.2}\n",
            node(d, &["plant", "observer", "controller", "recorder"]),
            d.range(0.1, 1.5, 0.05)
        ),
    }
}

/// Mixture `index` of campaign `seed`: 1 to 4 link or value faults with windows anywhere in
/// the run (they may overlap), and with probability 0.4 one process fault.
pub fn draw(seed: u64, index: u64) -> Mixture {
    let mut d = Draws { seed, index, n: 0 };
    let layer_seed = (d.unit() * 1e6) as u64 + 1;
    let mut faults = Vec::new();
    let n = d.range(1.0, 4.0, 1.0) as usize;
    for _ in 0..n {
        let body = if d.chance(0.7) {
            link_fault(&mut d)
        } else {
            value_fault(&mut d)
        };
        let start = d.range(5.0, DURATION_S - 60.0, 0.05);
        let end = start + d.range(1.0, 40.0, 0.05);
        faults.push(format!("{body}start = {start:.2}\nend = {end:.2}\n"));
    }
    let process = d.chance(0.4);
    if process {
        let start = d.range(20.0, DURATION_S - 60.0, 0.05);
        faults.push(process_fault(&mut d, start));
    }
    Mixture {
        index,
        layer_seed,
        faults,
        process,
    }
}

impl Mixture {
    /// The mixture as a scenario: `base` (the paper circle) cut to [`DURATION_S`], its own
    /// fault-layer seed, and the fault blocks.
    pub fn scenario(&self, base: &str, campaign_seed: u64) -> String {
        let mut s = String::new();
        writeln!(
            s,
            "# cosim campaign --seed {campaign_seed}: mixture {} (rerun: cosim run THIS_FILE)",
            self.index
        )
        .ok();
        let mut body = base.to_string();
        if let Some(i) = body.find("\nduration = ") {
            let end = body[i + 1..].find('\n').map_or(body.len(), |e| i + 1 + e);
            body.replace_range(i + 1..end, &format!("duration = {DURATION_S:.1}"));
        }
        if let Some(i) = body.find("\nname = ") {
            let end = body[i + 1..].find('\n').map_or(body.len(), |e| i + 1 + e);
            body.replace_range(
                i + 1..end,
                &format!("name = \"campaign-{campaign_seed}-{}\"", self.index),
            );
        }
        s.push_str(&body);
        write!(
            s,
            "\n[fault_layer]\nseed = {}\nhold_steps = 20\n",
            self.layer_seed
        )
        .ok();
        for f in &self.faults {
            write!(s, "\n[[faults]]\n{f}").ok();
        }
        s
    }
}

/// The recording's side of the invariants, from its report: what breaks
/// [`Invariant::RecordingComplete`] and [`Invariant::FaultsCounted`], in words.
pub fn check_recording(report: &crate::report::Report) -> Vec<(Invariant, String)> {
    let mut broken = Vec::new();
    for t in &report.topics {
        let Some(due) = t.due else { continue };
        if t.missing > 0 || t.duplicates > 0 || t.received != due {
            broken.push((
                Invariant::RecordingComplete,
                format!(
                    "{}: received {} of {due} due, {} missing, {} duplicates",
                    t.key, t.received, t.missing, t.duplicates
                ),
            ));
        }
    }
    if let Some(f) = &report.faults {
        for (node, n) in &f.nodes {
            if let (Some(applied), Some(events)) = (n.applied_reported, n.tallied_events) {
                if applied != events {
                    broken.push((
                        Invariant::FaultsCounted,
                        format!(
                            "{node}: its layer applied {applied} faults, {events} fault events of that process recorded"
                        ),
                    ));
                }
            }
        }
    }
    broken
}

/// The processes of run `run_id` left behind, as a broken [`Invariant::NoProcessLeft`];
/// they are ended (a campaign must not leave them either).
fn reap(run_id: &str) -> Option<(Invariant, String)> {
    let left = processes_of(run_id);
    if left.is_empty() {
        return None;
    }
    let _ = std::process::Command::new("pkill")
        .args(["-KILL", "-f", run_id])
        .status();
    Some((Invariant::NoProcessLeft, left.join(", ")))
}

/// Node processes whose command line names `run_id` (left behind by a run that returned).
pub fn processes_of(run_id: &str) -> Vec<String> {
    let Ok(dir) = std::fs::read_dir("/proc") else {
        return Vec::new();
    };
    let nodes: Vec<&str> = Node::ALL.iter().map(|n| n.name()).collect();
    dir.flatten()
        .filter_map(|e| {
            let pid = e.file_name().to_string_lossy().parse::<u32>().ok()?;
            let cmd = std::fs::read(e.path().join("cmdline")).ok()?;
            let args: Vec<String> = cmd
                .split(|&b| b == 0)
                .map(|a| String::from_utf8_lossy(a).into_owned())
                .collect();
            let exe = args.first()?.rsplit('/').next()?.to_string();
            (nodes.contains(&exe.as_str()) && args.iter().any(|a| a == run_id))
                .then(|| format!("{exe} (pid {pid})"))
        })
        .collect()
}

/// How long one `cosim run` of a mixture may take before it counts as hung.
pub const RUN_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(180);

/// How a campaign runs.
pub struct Options {
    /// The `cosim` binary that runs each mixture (this one).
    pub cosim: std::path::PathBuf,
    /// Where the mixtures, traces and recordings go; `violations/` holds the broken ones.
    pub out: std::path::PathBuf,
    /// The base scenario's text (the paper circle).
    pub base: String,
    pub seed: u64,
    /// Keep the traces and recordings of mixtures that broke nothing.
    pub keep: bool,
}

/// What one mixture did.
#[derive(Debug)]
pub struct Outcome {
    pub index: u64,
    pub kinds: Vec<String>,
    pub process: bool,
    pub broken: Vec<(Invariant, String)>,
    pub wall_s: f64,
}

/// `cosim …` with a timeout: (exit code, stderr); `None` for the code when it hung and was
/// killed.
fn cosim(opts: &Options, args: &[&str]) -> std::io::Result<(Option<i32>, String)> {
    use std::process::{Command, Stdio};
    let mut child = Command::new(&opts.cosim)
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()?;
    let mut stderr = child.stderr.take();
    let reader = std::thread::spawn(move || {
        let mut s = String::new();
        if let Some(e) = stderr.as_mut() {
            let _ = std::io::Read::read_to_string(e, &mut s);
        }
        s
    });
    let deadline = std::time::Instant::now() + RUN_TIMEOUT;
    let code = loop {
        if let Some(status) = child.try_wait()? {
            break status.code();
        }
        if std::time::Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            break None;
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    };
    Ok((code, reader.join().unwrap_or_default()))
}

/// The last line of a run's stderr that says why it failed.
fn last_error(stderr: &str) -> String {
    stderr
        .lines()
        .rev()
        .find(|l| l.contains("error"))
        .or_else(|| stderr.lines().last())
        .unwrap_or("")
        .to_string()
}

/// The files of one mixture's runs in the campaign's folder.
struct Files {
    scenario: std::path::PathBuf,
    csv: std::path::PathBuf,
    mcap: std::path::PathBuf,
    /// The trace of the second run (in memory, or between processes again).
    again_csv: std::path::PathBuf,
    again_mcap: std::path::PathBuf,
}

impl Files {
    fn of(opts: &Options, index: u64) -> Files {
        let path = |ext: &str| opts.out.join(format!("mixture-{index}{ext}"));
        Files {
            scenario: path(".toml"),
            csv: path(".csv"),
            mcap: path(".mcap"),
            again_csv: path("-again.csv"),
            again_mcap: path("-again.mcap"),
        }
    }
}

/// The faults of a mixture, as `kind [node]`.
fn fault_kinds(text: &str, origin: &str) -> Vec<String> {
    scenario::Scenario::from_toml(text, origin)
        .map(|s| {
            s.faults
                .faults
                .iter()
                .map(|f| match f.node {
                    Some(n) => format!("{} {n}", f.kind.name()),
                    None => f.kind.name().to_string(),
                })
                .collect()
        })
        .unwrap_or_default()
}

/// After a first run that ended cleanly: its recording checked, and its trace against a
/// second run (in memory without process faults, else between processes again). What broke
/// is added to `broken`, the second run's words to `log`.
fn check_clean_run(
    opts: &Options,
    m: &Mixture,
    files: &Files,
    run_id: &str,
    run_id_again: &str,
    broken: &mut Vec<(Invariant, String)>,
    log: &mut String,
) -> std::io::Result<()> {
    match crate::report::open(&files.mcap) {
        Ok(rec) => broken.extend(check_recording(&crate::report::build(&rec))),
        Err(e) => broken.push((Invariant::RecordingComplete, e.to_string())),
    }
    // (Recorded as the first: a recorder fault needs a recorder.)
    let again_mcap = files.again_mcap.display().to_string();
    let (again, invariant, what) = if m.process {
        (
            vec![
                "--run-id",
                run_id_again,
                "--out",
                &again_mcap,
                "--trace-from-sink",
            ],
            Invariant::Repeatable,
            "the second run",
        )
    } else {
        (
            vec!["--in-memory", "--no-record", "--run-id", run_id],
            Invariant::TraceEqualsInMemory,
            "the in-memory run",
        )
    };
    let (f, again_csv) = (
        files.scenario.display().to_string(),
        files.again_csv.display().to_string(),
    );
    let mut args = vec!["run", f.as_str(), "--quiet", "--trace", &again_csv];
    args.extend(again);
    let (code, stderr) = cosim(opts, &args)?;
    broken.extend(reap(run_id_again));
    let first = std::fs::read(&files.csv).ok();
    let same = code == Some(0) && first.is_some() && first == std::fs::read(&files.again_csv).ok();
    if !same {
        let why = match code {
            Some(0) => "the traces differ".to_string(),
            _ => format!("{what} failed: {}", last_error(&stderr)),
        };
        log.push_str(&stderr);
        broken.push((invariant, why));
    }
    Ok(())
}

/// A mixture that held every invariant leaves nothing (unless `--keep`); one that broke
/// some is kept as a scenario file, with what broke in comments, and its log.
fn keep_or_clean(
    opts: &Options,
    index: u64,
    text: &str,
    files: &Files,
    broken: &[(Invariant, String)],
    log: &str,
) -> std::io::Result<()> {
    if broken.is_empty() {
        if !opts.keep {
            for p in [&files.csv, &files.again_csv] {
                let _ = std::fs::remove_file(p);
            }
            for p in recorder::segments(&files.mcap)
                .into_iter()
                .chain(recorder::segments(&files.again_mcap))
            {
                let _ = std::fs::remove_file(p);
            }
        }
        return Ok(());
    }
    let dir = opts.out.join("violations");
    std::fs::create_dir_all(&dir)?;
    let mut kept = text.to_string();
    for (inv, why) in broken {
        kept.push_str(&format!(
            "\n# broke: {}: {}",
            inv.name(),
            why.replace('\n', " ")
        ));
    }
    kept.push('\n');
    std::fs::write(dir.join(format!("mixture-{index}.toml")), kept)?;
    std::fs::write(dir.join(format!("mixture-{index}.log")), log)?;
    Ok(())
}

/// Run mixture `index` between processes and check every invariant.
pub fn run_one(opts: &Options, index: u64) -> std::io::Result<Outcome> {
    let started = std::time::Instant::now();
    let m = draw(opts.seed, index);
    let text = m.scenario(&opts.base, opts.seed);
    let files = Files::of(opts, index);
    std::fs::write(&files.scenario, &text)?;
    let f = files.scenario.display().to_string();
    let kinds = fault_kinds(&text, &f);
    // The run id is in every message's bytes, and a corruption's bit positions depend on a
    // message's length: the runs compared share one id length (the in-memory run the same
    // id), or the same mixture would corrupt other bits.
    let run_id = format!(
        "campaign-{}-{index}-{:010}-a",
        opts.seed,
        std::process::id()
    );
    let (code, stderr) = cosim(
        opts,
        &[
            "run",
            &f,
            "--quiet",
            "--run-id",
            &run_id,
            "--out",
            &files.mcap.display().to_string(),
            "--trace",
            &files.csv.display().to_string(),
            "--trace-from-sink",
        ],
    )?;
    let run_id_again = format!("{}b", &run_id[..run_id.len() - 1]);
    let mut log = stderr.clone();
    let mut broken = Vec::new();
    // Left behind: counted, then ended (a campaign must not leave them either).
    broken.extend(reap(&run_id));
    match code {
        Some(0) => check_clean_run(
            opts,
            &m,
            &files,
            &run_id,
            &run_id_again,
            &mut broken,
            &mut log,
        )?,
        Some(c) => broken.push((
            Invariant::EndsCleanly,
            format!("exit {c}: {}", last_error(&stderr)),
        )),
        None => broken.push((
            Invariant::EndsCleanly,
            format!("no end within {} s (killed)", RUN_TIMEOUT.as_secs()),
        )),
    }
    keep_or_clean(opts, index, &text, &files, &broken, &log)?;
    Ok(Outcome {
        index,
        kinds,
        process: m.process,
        broken,
        wall_s: started.elapsed().as_secs_f64(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const BASE: &str = include_str!("../../scenarios/paper-circle.toml");

    /// The same seed gives the same mixtures; every mixture is a valid scenario; over 200
    /// mixtures every fault kind of the catalogue is drawn, and process faults on every node.
    #[test]
    fn mixtures_repeat_parse_and_cover_the_catalogue() {
        let mut kinds = std::collections::BTreeSet::new();
        let mut process = 0;
        for i in 0..200 {
            let m = draw(7, i);
            assert_eq!(m, draw(7, i));
            let text = m.scenario(BASE, 7);
            let s = scenario::Scenario::from_toml(&text, "mixture")
                .unwrap_or_else(|e| panic!("mixture {i}: {e}\n{text}"));
            assert_eq!(s.steps(), 4000);
            assert_eq!(s.faults.process_faults().is_empty(), !m.process);
            process += usize::from(m.process);
            for f in &s.faults.faults {
                let node = f.node.map(|n| n.name()).unwrap_or("");
                kinds.insert(format!("{}{node}", f.kind.name()));
            }
        }
        for k in LINK_KINDS.iter().chain(&VALUE_KINDS) {
            assert!(kinds.contains(*k), "{k} never drawn: {kinds:?}");
        }
        for k in [
            "killobserver",
            "killcontroller",
            "restartplant",
            "restartrecorder",
            "restartcontroller",
            "restartobserver",
            "pauseplant",
        ] {
            assert!(kinds.contains(k), "{k} never drawn: {kinds:?}");
        }
        assert!(
            (50..110).contains(&process),
            "{process} of 200 with a process fault"
        );
        assert_ne!(draw(7, 0), draw(8, 0));
    }
}
