//! A node's words on standard error: one write per line (the nodes share the launcher's
//! standard error), its exit code from its `run()`, and the warning of a node that closed
//! before the sinks left.

use crate::Bus;
use protocol::Node;

/// Print `line` and a newline on standard error in one write (`eline!` formats): the nodes
/// share the launcher's standard error, and `eprintln!` writes a line in pieces that
/// interleave with another process's (`plantrecorder: error: …`).
pub fn write_stderr_line(line: &str) {
    use std::io::Write as _;
    let mut text = String::with_capacity(line.len() + 1);
    text.push_str(line);
    text.push('\n');
    let _ = std::io::stderr().lock().write_all(text.as_bytes());
}

/// `eprintln!` in one write ([`write_stderr_line`]).
#[macro_export]
macro_rules! eline {
    ($($arg:tt)*) => {
        $crate::write_stderr_line(&format!($($arg)*))
    };
}

/// A node binary's exit code from its `run()`: on failure, one line `<node>: error: …`
/// (the error and its causes) on stderr and exit code 1.
pub fn exit_code(
    node: &str,
    result: anyhow::Result<std::process::ExitCode>,
) -> std::process::ExitCode {
    match result {
        Ok(code) => code,
        Err(e) => {
            write_stderr_line(&format!("{node}: error: {e:#}"));
            std::process::ExitCode::from(1)
        }
    }
}

/// Say on stderr that a node closed before these sinks left (their last messages may be
/// missing from them).
pub fn warn_sinks_left(node: Node, left: &[Node]) {
    if !left.is_empty() {
        let names: Vec<&str> = left.iter().map(|n| n.name()).collect();
        crate::eline!(
            "{node}: warning: closed after {:.0} s while {} had not left",
            Bus::SINK_LINGER.as_secs_f64(),
            names.join(", ")
        );
    }
}
