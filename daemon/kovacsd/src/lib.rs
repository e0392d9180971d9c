//! `kovacsd`: the command line's subcommands that are more than a call into the run core, the
//! HTTP service and its panel, the figures of a run, and the emulated lab rig.

pub mod budget_cli;
pub mod emulate;
pub mod md_cli;
pub mod plot;
pub mod progress_cli;
pub mod serve;
pub mod track_cli;

/// `println!` that returns the write's error instead of panicking: when the reader of a pipe
/// goes away (`kovacsd inspect FILE | head`), the command ends quietly (see `main`).
#[macro_export]
macro_rules! outln {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        writeln!(std::io::stdout(), $($arg)*)
    }};
}

/// `print!` likewise.
#[macro_export]
macro_rules! out {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        write!(std::io::stdout(), $($arg)*)
    }};
}

/// Whether `e` is a write to a pipe whose reader has gone: not a failure of the command.
pub fn is_closed_pipe(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        c.downcast_ref::<std::io::Error>()
            .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
    })
}
