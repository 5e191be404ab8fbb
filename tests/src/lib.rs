//! Harness for process-level tests: finds the real binaries, gives each test a run id,
//! free ports and a scratch folder, and puts a timeout around every wait.

#![allow(clippy::unwrap_used)]

pub mod fuzz;
pub mod netns;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Output, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

static SERIAL: Mutex<()> = Mutex::new(());
static COUNTER: AtomicU32 = AtomicU32::new(0);

/// Process tests share two cores and some measure time: run them one at a time.
pub fn serial() -> MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

/// Folder of the workspace binaries (target/<profile>).
pub fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("test knows its path");
    exe.parent()
        .and_then(Path::parent)
        .map(Path::to_path_buf)
        .expect("tests live in target/<profile>/deps")
}

/// Path of a workspace binary; it must have been built (`cargo test --workspace` builds
/// them because each node package has an integration test; `cargo test -p cosim-tests`
/// alone does not, and says so in one line).
pub fn bin(name: &str) -> PathBuf {
    let p = bin_dir().join(name);
    if !p.is_file() {
        panic!(
            "binary `{name}` is not built ({}): `cargo test -p cosim-tests` builds no other package's binaries; run `cargo build --release --workspace` first, or `scripts/test`",
            p.display()
        );
    }
    p
}

pub fn scenario(name: &str) -> PathBuf {
    PathBuf::from(format!(
        "{}/../scenarios/{name}.toml",
        env!("CARGO_MANIFEST_DIR")
    ))
}

/// A unique run id per test.
pub fn run_id(tag: &str) -> String {
    format!(
        "t-{tag}-{}-{}",
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::SeqCst)
    )
}

pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free loopback port")
}

/// A scratch folder removed on drop.
pub struct Scratch(pub PathBuf);

impl Scratch {
    pub fn new(tag: &str) -> Scratch {
        let d = std::env::temp_dir().join(run_id(tag));
        std::fs::create_dir_all(&d).expect("scratch folder");
        Scratch(d)
    }

    pub fn path(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }

    /// Write a copy of a scenario, its `extends` chain resolved, with text replacements (of
    /// the resolved text, which keeps each line of the files as written).
    pub fn scenario(&self, name: &str, edits: &[(&str, &str)]) -> PathBuf {
        let mut text = scenario::Source::read(&scenario(name))
            .unwrap_or_else(|e| panic!("{e}"))
            .toml;
        for (from, to) in edits {
            assert!(text.contains(from), "{from:?} not in {name}");
            text = text.replacen(from, to, 1);
        }
        // `faults/drop` → `drop.toml` in the scratch folder.
        let file = name.rsplit('/').next().unwrap_or(name);
        let p = self.path(&format!("{file}.toml"));
        std::fs::write(&p, text).expect("write scenario");
        p
    }
}

impl Drop for Scratch {
    /// Removed, unless the test failed and `COSIM_KEEP_FAILED` is set, or `COSIM_KEEP_SCRATCH`
    /// is set (its logs and recordings are kept for a post-mortem; the folder is printed).
    fn drop(&mut self) {
        let keep = |var: &str| std::env::var_os(var).is_some();
        if (std::thread::panicking() && keep("COSIM_KEEP_FAILED")) || keep("COSIM_KEEP_SCRATCH") {
            eprintln!("kept the test's folder {}", self.0.display());
            return;
        }
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Wait for a child with a timeout; kills it (and fails) when the time is up.
pub fn wait_timeout(child: &mut Child, timeout: Duration) -> ExitStatus {
    wait_or_kill(child, timeout)
        .unwrap_or_else(|| panic!("process {} did not end within {timeout:?}", child.id()))
}

/// Wait for a child at most `timeout`; `None` (and the child killed) if it is still running.
fn wait_or_kill(child: &mut Child, timeout: Duration) -> Option<ExitStatus> {
    let start = Instant::now();
    loop {
        if let Some(s) = child.try_wait().expect("try_wait") {
            return Some(s);
        }
        if start.elapsed() > timeout {
            let _ = child.kill();
            let _ = child.wait();
            return None;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Run a command to completion with a timeout, capturing its output.
pub fn output(cmd: &mut Command, timeout: Duration) -> Output {
    let mut child = cmd
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn");
    let out = child.stdout.take().expect("stdout");
    let err = child.stderr.take().expect("stderr");
    let read = |mut r: Box<dyn std::io::Read + Send>| {
        std::thread::spawn(move || {
            let mut v = Vec::new();
            let _ = r.read_to_end(&mut v);
            v
        })
    };
    let (o, e) = (read(Box::new(out)), read(Box::new(err)));
    let status = wait_timeout(&mut child, timeout);
    Output {
        status,
        stdout: o.join().unwrap_or_default(),
        stderr: e.join().unwrap_or_default(),
    }
}

/// Assert a process exited 0, showing its output otherwise.
pub fn assert_ok(out: &Output, what: &str) {
    assert_eq!(
        out.status.code(),
        Some(0),
        "{what} failed: {}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// `cosim` command.
pub fn cosim() -> Command {
    Command::new(bin("cosim"))
}

/// `cosim trace`: the standalone trace sink of run `run`, connecting to `connect`, writing
/// the lockstep trace to `trace` (quietly).
pub fn trace_sink(run: &str, connect: &str, trace: &Path) -> Command {
    let mut c = cosim();
    c.args([
        "trace",
        "--run-id",
        run,
        "--connect",
        connect,
        "--quiet",
        "--trace",
    ])
    .arg(trace);
    c
}

/// Parse a summary JSON file.
pub fn summary(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).expect("summary JSON")
}

/// Processes whose parent is `ppid`: (pid, command name).
pub fn children_of(ppid: u32) -> Vec<(u32, String)> {
    let mut out = Vec::new();
    let Ok(dir) = std::fs::read_dir("/proc") else {
        return out;
    };
    for e in dir.flatten() {
        let Some(pid) = e.file_name().to_str().and_then(|s| s.parse::<u32>().ok()) else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
            continue;
        };
        // pid (comm) state ppid …
        let (Some(open), Some(close)) = (stat.find('('), stat.rfind(')')) else {
            continue;
        };
        let comm = stat[open + 1..close].to_string();
        let rest: Vec<&str> = stat[close + 2..].split(' ').collect();
        if rest.len() > 1 && rest[1].parse::<u32>().ok() == Some(ppid) && rest[0] != "Z" {
            out.push((pid, comm));
        }
    }
    out
}

/// Wait until `ppid` has children with all of `names`; returns all its children.
pub fn wait_for_children(ppid: u32, names: &[&str], timeout: Duration) -> Vec<(u32, String)> {
    let start = Instant::now();
    loop {
        let kids = children_of(ppid);
        if names.iter().all(|n| kids.iter().any(|(_, k)| k == n)) {
            return kids;
        }
        assert!(
            start.elapsed() < timeout,
            "children {names:?} of {ppid} did not start: {kids:?}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Wait until something accepts TCP connections on 127.0.0.1:`port`.
pub fn wait_for_port(port: u16, timeout: Duration, what: &str) -> std::net::TcpStream {
    let start = Instant::now();
    loop {
        if let Ok(s) = std::net::TcpStream::connect(("127.0.0.1", port)) {
            return s;
        }
        assert!(
            start.elapsed() < timeout,
            "{what} did not listen on port {port} within {timeout:?}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// The python with the eclipse-zenoh client: `COSIM_PYTHON` (set by `scripts/test` to its
/// virtual environment), else that virtual environment if it exists (a plain `cargo test`
/// after one `scripts/test`), else `python3`.
pub fn python() -> String {
    if let Ok(p) = std::env::var("COSIM_PYTHON") {
        return p;
    }
    let venv = std::env::var("HOME")
        .map(|h| PathBuf::from(h).join(".cache/moe2014-cosim/venv/bin/python3"))
        .ok()
        .filter(|p| p.is_file());
    venv.map(|p| p.display().to_string())
        .unwrap_or_else(|| "python3".into())
}

/// Start `scripts/subscribe.py` (the eclipse-zenoh Python client) listening on
/// `tcp/127.0.0.1:<port>` with `args`, and wait until it listens.
pub fn python_client(port: u16, args: &[&str], stdout: Stdio) -> Child {
    python_script("subscribe.py", port, args, stdout)
}

/// Start `scripts/<script>` (an eclipse-zenoh Python peer) listening on
/// `tcp/127.0.0.1:<port>` with `args`, and wait until it listens.
pub fn python_script(script: &str, port: u16, args: &[&str], stdout: Stdio) -> Child {
    let path = format!("{}/../scripts/{script}", env!("CARGO_MANIFEST_DIR"));
    // stderr goes to a file: a pipe nobody reads fills at 64 KiB and then blocks the peer.
    let log = std::fs::File::create(python_stderr(port)).expect("stderr file of the python peer");
    let child = Command::new(python())
        .arg(path)
        .args(["--listen", &format!("tcp/127.0.0.1:{port}")])
        .args(args)
        .stdout(stdout)
        .stderr(log)
        .spawn()
        .expect("python3");
    wait_for_port(
        port,
        Duration::from_secs(20),
        "the python zenoh client (scripts/test installs eclipse-zenoh==1.10.2 into a venv and sets COSIM_PYTHON)",
    );
    child
}

/// Where [`python_script`] on `port` writes its stderr.
pub fn python_stderr(port: u16) -> PathBuf {
    std::env::temp_dir().join(format!("cosim-python-{port}.stderr"))
}

/// Wait for a python peer started on `port`; on a timeout the panic shows the end of its stderr.
pub fn wait_python(child: &mut Child, port: u16, timeout: Duration) -> ExitStatus {
    if let Some(s) = wait_or_kill(child, timeout) {
        return s;
    }
    let err = std::fs::read_to_string(python_stderr(port)).unwrap_or_default();
    let tail: String = err
        .chars()
        .rev()
        .take(4000)
        .collect::<Vec<_>>()
        .into_iter()
        .rev()
        .collect();
    panic!(
        "python peer on port {port} did not end within {timeout:?}; its stderr ends with:\n{tail}"
    );
}

/// Is a process alive (and not a zombie)?
pub fn alive(pid: u32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Ok(stat) => stat
            .rfind(')')
            .map(|i| !stat[i + 2..].starts_with('Z'))
            .unwrap_or(false),
        Err(_) => false,
    }
}

/// Send a signal (SIGINT = 2, SIGTERM = 15) with the system's `kill`.
pub fn signal(pid: u32, sig: i32) {
    let st = Command::new("kill")
        .arg(format!("-{sig}"))
        .arg(pid.to_string())
        .status()
        .expect("kill");
    assert!(st.success());
}

/// Command-line checks every node binary passes (called from each node crate's
/// `tests/cli.rs`, which is also what makes `cargo test` build that binary).
pub mod node_cli {
    use std::process::Command;

    /// Options every node takes.
    pub const NODE_FLAGS: &[&str] = &[
        "--run-id",
        "--scenario",
        "--connect",
        "--listen",
        "--zenoh-config",
        "--multicast-scouting",
    ];

    /// `--help` exits 0 and lists `flags`.
    pub fn help_lists(bin: &str, flags: &[&str]) {
        let out = Command::new(bin)
            .arg("--help")
            .output()
            .expect("run --help");
        assert_eq!(out.status.code(), Some(0));
        let text = String::from_utf8_lossy(&out.stdout);
        for flag in flags {
            assert!(text.contains(flag), "{flag} missing from:\n{text}");
        }
    }

    /// A run id that is not one key-expression chunk is refused with one line (`extra`:
    /// arguments the node requires besides these).
    pub fn bad_run_id(bin: &str, node: &str, extra: &[&str]) {
        let out = Command::new(bin)
            .args(["--run-id", "a/b", "--scenario", "x.toml"])
            .args(extra)
            .output()
            .expect("run");
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{err}");
        assert_eq!(
            err.trim_end(),
            format!("{node}: error: run id \"a/b\" is not usable: use 1 to 64 characters from A-Z a-z 0-9 _ -")
        );
    }

    /// A scenario file that does not exist is named.
    pub fn missing_scenario(bin: &str, node: &str, extra: &[&str]) {
        let out = Command::new(bin)
            .args([
                "--run-id",
                "cli-missing",
                "--scenario",
                "/nonexistent/s.toml",
            ])
            .args(extra)
            .output()
            .expect("run");
        assert_eq!(out.status.code(), Some(1));
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.starts_with(&format!(
                "{node}: error: /nonexistent/s.toml: cannot read the scenario file"
            )),
            "{err}"
        );
    }
}

/// Where two traces (CSV text) differ, for a failure message: how many lines differ, and the
/// first such line of each with its number (1 is the header).
pub fn trace_difference(got: &[u8], want: &[u8]) -> String {
    let (g, w) = (String::from_utf8_lossy(got), String::from_utf8_lossy(want));
    let (gl, wl): (Vec<&str>, Vec<&str>) = (g.lines().collect(), w.lines().collect());
    let differ: Vec<usize> = (0..gl.len().max(wl.len()))
        .filter(|&i| gl.get(i) != wl.get(i))
        .collect();
    match differ.first() {
        None => "the same lines".into(),
        Some(&i) => format!(
            "{} of {} lines differ; the first is line {}:\n  got:  {}\n  want: {}",
            differ.len(),
            wl.len(),
            i + 1,
            gl.get(i).copied().unwrap_or("(none)"),
            wl.get(i).copied().unwrap_or("(none)")
        ),
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_trace_difference_names_the_first_line_and_the_count() {
        let want = b"t,x\n0,1\n0.05,2\n0.1,3\n";
        let got = b"t,x\n0,1\n0.05,2.5\n0.1,3\n";
        assert_eq!(
            super::trace_difference(got, want),
            "1 of 4 lines differ; the first is line 3:\n  got:  0.05,2.5\n  want: 0.05,2"
        );
        assert_eq!(super::trace_difference(want, want), "the same lines");
        assert!(super::trace_difference(b"t,x\n", want)
            .starts_with("3 of 4 lines differ; the first is line 2:"));
    }
}
