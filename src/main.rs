//! The `florarch` binary: parse arguments, set up logging, run the command, exit with its status.

use clap::Parser;

fn main() {
    // A closed pipe (`florarch query ... | head`) ends the program quietly, as for other
    // Unix tools, instead of a panic in the next print.
    #[cfg(unix)]
    // SAFETY: restoring the default action of a signal before any thread starts.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    florarch::util::reuse_freed_memory();
    let argv: Vec<String> = std::env::args().collect();
    let cli = florarch::cli::Cli::parse();
    let level = match cli.global.verbose {
        0 => "warn",
        1 => "info",
        _ => "debug",
    };
    let filter = tracing_subscriber::EnvFilter::try_from_env("FLORARCH_LOG")
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(format!("florarch={level}")));
    // With -vv, each timed step (a span) logs its duration when it closes.
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_span_events(tracing_subscriber::fmt::format::FmtSpan::CLOSE)
        .with_writer(std::io::stderr)
        .init();
    // Tables printed for people show up to 50 rows unless the user chose otherwise.
    if std::env::var_os("POLARS_FMT_MAX_ROWS").is_none() {
        // SAFETY: single-threaded here, before any other thread starts.
        unsafe { std::env::set_var("POLARS_FMT_MAX_ROWS", "50") };
    }
    std::process::exit(florarch::cli::run(cli, &argv));
}
