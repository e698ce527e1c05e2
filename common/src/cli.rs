//! The edge of every AcousticFusion binary: how it writes its results, how it ends when the reader of its
//! output goes away, and how it reports an error.

use std::io::Write;
use std::process::ExitCode;

/// Exit status of a binary that failed.
pub const FAILURE: u8 = 2;

/// Writes to standard output (and a newline if `newline`). When the reader has gone (`af-agent vo ... |
/// head -1`) the process ends quietly with success, as C tools do on SIGPIPE: Rust ignores SIGPIPE, so the
/// write fails instead, and `println!` would turn that failure into a panic. (Restoring SIGPIPE instead would
/// also kill the server and the agent whenever a network peer hangs up.) Any other write error ends it with
/// [`FAILURE`].
pub fn write_out(args: std::fmt::Arguments<'_>, newline: bool) {
    let mut out = std::io::stdout().lock();
    let end: &[u8] = if newline { b"\n" } else { b"" };
    if let Err(e) = out.write_fmt(args).and_then(|()| out.write_all(end)).and_then(|()| out.flush()) {
        if e.kind() == std::io::ErrorKind::BrokenPipe {
            std::process::exit(0);
        }
        eprintln!("error: writing to standard output: {e}");
        std::process::exit(FAILURE.into());
    }
}

/// `println!` for results on standard output, through [`write_out`].
#[macro_export]
macro_rules! outln {
    ($($arg:tt)*) => {
        $crate::cli::write_out(format_args!($($arg)*), true)
    };
}

/// `print!` through [`write_out`].
#[macro_export]
macro_rules! out {
    ($($arg:tt)*) => {
        $crate::cli::write_out(format_args!($($arg)*), false)
    };
}

/// Reports the outcome of a binary's body: an error as one line, `NAME: error: ...` with its causes, and
/// status [`FAILURE`]. A backtrace helps a developer, not someone whose config has a typo.
pub fn exit_code(name: &str, result: anyhow::Result<()>) -> ExitCode {
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("{name}: error: {}", one_line(&e));
            ExitCode::from(FAILURE)
        }
    }
}

/// An error and its causes joined by `: `, leaving out a cause whose text the message already holds (the
/// library errors name their source in their own message and also return it as `source()`).
pub fn one_line(e: &anyhow::Error) -> String {
    let mut line = e.to_string();
    for cause in e.chain().skip(1) {
        let c = cause.to_string();
        if !line.contains(&c) {
            line.push_str(": ");
            line.push_str(&c);
        }
    }
    line
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, thiserror::Error)]
    #[error("{path}: {source}")]
    struct Wrapped {
        path: String,
        #[source]
        source: std::io::Error,
    }

    #[test]
    fn causes_are_named_once() {
        let io = std::io::Error::new(std::io::ErrorKind::NotFound, "no such file");
        let e = anyhow::Error::new(Wrapped { path: "a.toml".into(), source: io }).context("loading the scenario");
        assert_eq!(one_line(&e), "loading the scenario: a.toml: no such file");
        let plain = anyhow::anyhow!("bad key").context("configs/vo.toml");
        assert_eq!(one_line(&plain), "configs/vo.toml: bad key");
    }
}
