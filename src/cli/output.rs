//! Printing a command's result to stdout so that it behaves in pipes.
//!
//! `scaredc dag --tasks | head -1` closes stdout after one line. `println!`
//! panics on that (exit 101, "failed printing to stdout"); here a closed
//! stdout simply ends the output, as ripgrep does: nothing on stderr, and
//! the command exits with the status it has anyway (0 unless it found a
//! problem, such as a failed task or a corrupt object).
//!
//! Commands compute first and print last, through [`emit`], so the only
//! broken pipe that can reach it is stdout's own.

use std::io::{self, BufWriter, Write};
use std::process::ExitCode;

/// Runs `print` with a buffered stdout and returns `code`, also when the
/// reader has closed stdout part-way (the rest of the output is dropped).
/// Any other write error is returned.
pub fn emit(
    code: ExitCode,
    print: impl FnOnce(&mut dyn Write) -> anyhow::Result<()>,
) -> anyhow::Result<ExitCode> {
    emit_to(&mut io::stdout().lock(), code, print)
}

fn emit_to(
    sink: &mut dyn Write,
    code: ExitCode,
    print: impl FnOnce(&mut dyn Write) -> anyhow::Result<()>,
) -> anyhow::Result<ExitCode> {
    let mut out = BufWriter::new(sink);
    let printed = print(&mut out).and_then(|()| Ok(out.flush()?));
    match printed {
        Ok(()) => Ok(code),
        Err(e) if is_broken_pipe(&e) => {
            // Dropping the buffer would try to flush it again: discard it.
            let _ = out.into_parts();
            Ok(code)
        }
        Err(e) => Err(e),
    }
}

/// Whether `e` is (or was caused by) a write to a closed pipe.
pub fn is_broken_pipe(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        c.downcast_ref::<io::Error>()
            .is_some_and(|io| io.kind() == io::ErrorKind::BrokenPipe)
    })
}

/// Writes `value` as pretty JSON and a newline.
pub fn json_line(out: &mut dyn Write, value: &impl serde::Serialize) -> anyhow::Result<()> {
    // Through io::Error: serde_json's own error hides a broken pipe from
    // `source()`, the conversion gives the io error back.
    serde_json::to_writer_pretty(&mut *out, value).map_err(io::Error::from)?;
    writeln!(out)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Accepts `room` bytes, then fails like a pipe whose reader is gone.
    struct ClosingPipe {
        room: usize,
        got: Vec<u8>,
    }

    impl Write for ClosingPipe {
        fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
            if self.room == 0 {
                return Err(io::Error::from(io::ErrorKind::BrokenPipe));
            }
            let n = buf.len().min(self.room);
            self.room -= n;
            self.got.extend_from_slice(&buf[..n]);
            Ok(n)
        }

        fn flush(&mut self) -> io::Result<()> {
            Ok(())
        }
    }

    fn many_lines(out: &mut dyn Write) -> anyhow::Result<()> {
        for i in 0..100_000 {
            writeln!(out, "line {i}")?;
        }
        Ok(())
    }

    #[test]
    fn a_closed_pipe_ends_the_output_with_the_commands_status() {
        let mut pipe = ClosingPipe {
            room: 20,
            got: Vec::new(),
        };
        let code = emit_to(&mut pipe, ExitCode::from(1), many_lines).unwrap();
        assert_eq!(code, ExitCode::from(1));
        assert_eq!(pipe.got, b"line 0\nline 1\nline 2");
        let mut pipe = ClosingPipe {
            room: 0,
            got: Vec::new(),
        };
        assert_eq!(
            emit_to(&mut pipe, ExitCode::SUCCESS, many_lines).unwrap(),
            ExitCode::SUCCESS
        );
    }

    #[test]
    fn other_errors_are_returned() {
        let mut sink = Vec::new();
        let e = emit_to(&mut sink, ExitCode::SUCCESS, |out| {
            writeln!(out, "partial")?;
            Err(io::Error::from(io::ErrorKind::PermissionDenied).into())
        })
        .unwrap_err();
        assert!(!is_broken_pipe(&e), "{e}");
        let e = emit_to(&mut sink, ExitCode::SUCCESS, |_| {
            anyhow::bail!("no such task")
        })
        .unwrap_err();
        assert_eq!(e.to_string(), "no such task");
    }

    #[test]
    fn broken_pipe_is_found_below_context() {
        use anyhow::Context;
        let e: anyhow::Error = Err::<(), _>(io::Error::from(io::ErrorKind::BrokenPipe))
            .context("printing the graph")
            .unwrap_err();
        assert!(is_broken_pipe(&e));
        assert!(!is_broken_pipe(&anyhow::anyhow!("broken pipe")));
    }

    #[test]
    fn a_closed_pipe_under_json_is_a_broken_pipe() {
        let mut pipe = ClosingPipe {
            room: 10,
            got: Vec::new(),
        };
        let big: Vec<u32> = (0..100_000).collect();
        let code = emit_to(&mut pipe, ExitCode::SUCCESS, |out| json_line(out, &big)).unwrap();
        assert_eq!(code, ExitCode::SUCCESS);
        assert_eq!(pipe.got, b"[\n  0,\n  1");
    }

    #[test]
    fn complete_output_is_written() {
        let mut sink = Vec::new();
        let v = serde_json::json!({"b": 1, "a": [true]});
        emit_to(&mut sink, ExitCode::SUCCESS, |out| json_line(out, &v)).unwrap();
        assert_eq!(
            String::from_utf8(sink).unwrap(),
            "{\n  \"a\": [\n    true\n  ],\n  \"b\": 1\n}\n"
        );
    }
}
