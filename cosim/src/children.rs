//! Child supervision: the nodes of a run as processes (distributed runs) or loops taking
//! turns on the launcher's thread (in-memory runs), behind one [`Supervisor`] interface that
//! the run's state machine polls.

use anyhow::{bail, Context, Result};
use bus::coop::{Ended, Scheduler};
use protocol::Node;
use std::path::{Path, PathBuf};
use std::process::{Child, ExitStatus, Stdio};

/// How a child ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChildStatus {
    pub success: bool,
    /// `exit status: 0`, `signal: 9 (SIGKILL)`, or a loop's error.
    pub text: String,
    /// It ended by itself, on an error: a node that does says why first (its last words, a
    /// `degraded` event). Not so for a signal, a panic or a success.
    pub ended_on_error: bool,
}

/// Of the failures one poll sees at once (a busy launcher polls late), the one to name: the
/// first, unless a later one died of a signal and it did not — the others that ended on an
/// error may well have ended on its death (the plant on the recorder's).
fn name_first(failed: &mut Option<(Node, ChildStatus)>, node: Node, s: &ChildStatus) {
    let by_signal = |s: &ChildStatus| !s.success && !s.ended_on_error;
    if !s.success
        && failed
            .as_ref()
            .is_none_or(|(_, f)| by_signal(s) && !by_signal(f))
    {
        *failed = Some((node, s.clone()));
    }
}

impl ChildStatus {
    fn of_process(s: ExitStatus) -> ChildStatus {
        ChildStatus {
            success: s.success(),
            text: s.to_string(),
            ended_on_error: s.code().is_some_and(|c| c != 0),
        }
    }
}

/// `plant: exit status: 0, …` for an error message (`killed` for a child that did not end).
pub fn status_report(statuses: &[(Node, Option<ChildStatus>)]) -> String {
    statuses
        .iter()
        .map(|(n, s)| {
            format!(
                "{n}: {}",
                s.as_ref()
                    .map(|s| s.text.clone())
                    .unwrap_or_else(|| "killed".into())
            )
        })
        .collect::<Vec<_>>()
        .join(", ")
}

/// The nodes a run started, as the run's state machine sees them.
pub trait Supervisor {
    /// Poll; the first child that failed since the last poll.
    fn poll(&mut self) -> Option<(Node, ChildStatus)>;
    /// Every child has ended (true when there are none).
    fn all_exited(&self) -> bool;
    /// No child at all (nodes started by hand).
    fn is_empty(&self) -> bool;
    /// End every child still running (processes are killed; loops end by their own
    /// timeouts and are given turns until they have).
    fn kill_all(&mut self);
    /// Status per child, in start order (`None`: killed or not ended).
    fn statuses(&self) -> Vec<(Node, Option<ChildStatus>)>;
    /// Send a process fault to a node (`[[faults]] kind = "kill"` / `"pause"`); a node killed
    /// this way is not a failure of the run.
    fn signal(&mut self, node: Node, signal: ProcessSignal) -> Result<(), String>;
    /// A node's failure that the run goes on without (`[supervisor] on_node_loss =
    /// "degrade"`): its status says so and no longer counts as a failure.
    fn excuse(&mut self, node: Node, why: &str);
}

/// What the launcher does to a node's process.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ProcessSignal {
    /// SIGKILL.
    Kill,
    /// SIGSTOP.
    Stop,
    /// SIGCONT.
    Continue,
    /// SIGKILL (if still running), then the same node started again with `--rejoin-step K`
    /// (a scheduled restart) or `--rejoin` (after a failure: it joins at the first step it
    /// sees).
    Restart { rejoin_step: Option<u64> },
}

/// Find a node binary next to the launcher (or in `bin_dir`).
pub fn node_binary(bin_dir: &Path, name: &str) -> Result<PathBuf> {
    let path = bin_dir.join(format!("{name}{}", std::env::consts::EXE_SUFFIX));
    if path.is_file() {
        Ok(path)
    } else {
        bail!(
            "node binary `{name}` not found in {}: build the workspace first (`cargo build --release`) or pass --bin-dir",
            bin_dir.display()
        )
    }
}

/// Default folder of the node binaries: the launcher's own.
pub fn default_bin_dir() -> PathBuf {
    std::env::current_exe()
        .ok()
        .and_then(|p| p.parent().map(Path::to_path_buf))
        .unwrap_or_else(|| PathBuf::from("."))
}

/// Is a program on the PATH?
fn which(program: &str) -> bool {
    std::env::var_os("PATH")
        .is_some_and(|paths| std::env::split_paths(&paths).any(|d| d.join(program).is_file()))
}

/// Mark `node`'s failed status as one the run went on without.
fn excuse<T>(list: &mut [(Node, T, Option<ChildStatus>)], node: Node, why: &str) {
    for (n, _, status) in list.iter_mut() {
        if let (true, Some(s)) = (*n == node, status.as_mut()) {
            s.success = true;
            s.text = format!("{} ({why})", s.text);
        }
    }
}

/// Child processes, each in its own process group; killed on drop, whatever path led there.
#[derive(Default)]
pub struct Processes {
    list: Vec<(Node, Child, Option<ChildStatus>)>,
    /// Nodes killed by a process fault: their exit is planned.
    killed: Vec<Node>,
    /// How each node was started (binary, arguments), to start it again.
    commands: Vec<(Node, PathBuf, Vec<String>)>,
}

impl Processes {
    pub fn spawn(&mut self, node: Node, binary: &Path, args: &[String]) -> Result<()> {
        // The recorder is off the critical path of the lockstep loop and loses nothing when it
        // runs late (publishers block rather than drop): give it a lower CPU priority so that
        // on a small machine it takes the idle time rather than the loop's.
        let mut cmd = if node == Node::Recorder && which("nice") {
            let mut c = std::process::Command::new("nice");
            c.arg("-n").arg("19").arg(binary);
            c
        } else {
            std::process::Command::new(binary)
        };
        cmd.args(args).stdin(Stdio::null());
        #[cfg(unix)]
        {
            // Own process group: a terminal's Ctrl-C reaches the launcher only, which stops
            // the children cleanly.
            use std::os::unix::process::CommandExt;
            cmd.process_group(0);
        }
        let child = cmd
            .spawn()
            .with_context(|| format!("cannot start {}", binary.display()))?;
        self.list.push((node, child, None));
        if !self.commands.iter().any(|(n, _, _)| *n == node) {
            self.commands
                .push((node, binary.to_path_buf(), args.to_vec()));
        }
        Ok(())
    }
}

impl Supervisor for Processes {
    fn poll(&mut self) -> Option<(Node, ChildStatus)> {
        let mut failed = None;
        for (node, child, status) in &mut self.list {
            if status.is_none() {
                if let Ok(Some(s)) = child.try_wait() {
                    let mut s = ChildStatus::of_process(s);
                    if self.killed.contains(node) {
                        s = ChildStatus {
                            success: true,
                            text: format!("killed by the scenario ({})", s.text),
                            ended_on_error: false,
                        };
                    }
                    name_first(&mut failed, *node, &s);
                    *status = Some(s);
                }
            }
        }
        failed
    }

    fn signal(&mut self, node: Node, signal: ProcessSignal) -> Result<(), String> {
        let Some((_, child, status)) = self.list.iter_mut().find(|(n, _, _)| *n == node) else {
            return Err(format!(
                "no {node} process to {signal:?}: the launcher did not start it"
            ));
        };
        if status.is_some() && !matches!(signal, ProcessSignal::Restart { .. }) {
            return Err(format!("{node} has already exited"));
        }
        match signal {
            ProcessSignal::Kill => {
                self.killed.push(node);
                child.kill().map_err(|e| format!("kill {node}: {e}"))
            }
            ProcessSignal::Restart { rejoin_step } => {
                if status.is_none() {
                    child.kill().map_err(|e| format!("kill {node}: {e}"))?;
                    let _ = child.wait();
                }
                let (_, binary, args) = self
                    .commands
                    .iter()
                    .find(|(n, _, _)| *n == node)
                    .cloned()
                    .ok_or_else(|| format!("no command line to restart {node}"))?;
                let mut args = args;
                match rejoin_step {
                    Some(k) => args.extend(["--rejoin-step".to_string(), k.to_string()]),
                    None => args.push("--rejoin".to_string()),
                }
                // The old process is gone for good: its entry goes, the new one takes over.
                self.list.retain(|(n, _, _)| *n != node);
                self.spawn(node, &binary, &args)
                    .map_err(|e| format!("restart {node}: {e:#}"))
            }
            ProcessSignal::Stop | ProcessSignal::Continue => {
                let sig = if signal == ProcessSignal::Stop {
                    "-STOP"
                } else {
                    "-CONT"
                };
                let ok = std::process::Command::new("kill")
                    .arg(sig)
                    .arg(child.id().to_string())
                    .status()
                    .map_err(|e| format!("kill {sig} {node}: {e}"))?
                    .success();
                if ok {
                    Ok(())
                } else {
                    Err(format!("kill {sig} {node} failed"))
                }
            }
        }
    }

    fn all_exited(&self) -> bool {
        self.list.iter().all(|(_, _, s)| s.is_some())
    }

    fn excuse(&mut self, node: Node, why: &str) {
        excuse(&mut self.list, node, why);
    }

    fn is_empty(&self) -> bool {
        self.list.is_empty()
    }

    fn kill_all(&mut self) {
        for (_, child, status) in &mut self.list {
            if status.is_none() {
                let _ = child.kill();
                *status = child.wait().ok().map(ChildStatus::of_process);
            }
        }
    }

    fn statuses(&self) -> Vec<(Node, Option<ChildStatus>)> {
        self.list.iter().map(|(n, _, s)| (*n, s.clone())).collect()
    }
}

impl Drop for Processes {
    fn drop(&mut self) {
        self.kill_all();
    }
}

/// Node loops taking turns on this thread (in-memory runs, [`bus::coop`]): the launcher's
/// own waits give them their turns.
pub struct Loops {
    turns: Scheduler,
    /// Per node: its loop's number, and its status once it ended.
    list: Vec<(Node, usize, Option<ChildStatus>)>,
}

impl Loops {
    /// The loops of this thread (one set a thread).
    pub fn new() -> Result<Loops> {
        Ok(Loops {
            turns: Scheduler::install().map_err(anyhow::Error::msg)?,
            list: Vec::new(),
        })
    }

    pub fn spawn(
        &mut self,
        node: Node,
        body: impl FnOnce() -> Result<(), String> + 'static,
    ) -> Result<()> {
        let i = self
            .turns
            .spawn(node.name(), body)
            .map_err(|e| anyhow::anyhow!("cannot start the {node} loop: {e}"))?;
        self.list.push((node, i, None));
        Ok(())
    }

    fn status(ended: Ended) -> ChildStatus {
        match ended {
            Ended::Done => ChildStatus {
                success: true,
                text: "ended".into(),
                ended_on_error: false,
            },
            Ended::Failed(e) => ChildStatus {
                success: false,
                text: format!("failed: {e}"),
                ended_on_error: true,
            },
            Ended::Panicked(what) => ChildStatus {
                success: false,
                ended_on_error: false,
                text: format!("panicked: {what}"),
            },
        }
    }
}

impl Supervisor for Loops {
    fn poll(&mut self) -> Option<(Node, ChildStatus)> {
        let mut failed = None;
        for (node, i, status) in &mut self.list {
            if status.is_none() {
                if let Some(ended) = self.turns.ended(*i) {
                    let s = Loops::status(ended);
                    name_first(&mut failed, *node, &s);
                    *status = Some(s);
                }
            }
        }
        failed
    }

    fn all_exited(&self) -> bool {
        self.list.iter().all(|(_, _, s)| s.is_some())
    }

    fn excuse(&mut self, node: Node, why: &str) {
        excuse(&mut self.list, node, why);
    }

    fn signal(&mut self, node: Node, signal: ProcessSignal) -> Result<(), String> {
        Err(format!(
            "cannot {signal:?} {node}: process faults act on processes, and this run's nodes are loops of one thread (run without --in-memory)"
        ))
    }

    fn is_empty(&self) -> bool {
        self.list.is_empty()
    }

    fn kill_all(&mut self) {
        // Loops end by their own timeouts, as joined threads do: turns until they have.
        self.turns.run_to_end();
        self.poll();
    }

    fn statuses(&self) -> Vec<(Node, Option<ChildStatus>)> {
        self.list.iter().map(|(n, _, s)| (*n, s.clone())).collect()
    }
}
