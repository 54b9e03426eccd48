//! The one logging setup every handful process uses: tracing to stderr,
//! as text or JSON lines, verbosity from -v or RUST_LOG.

use tracing_subscriber::EnvFilter;

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum LogFormat {
    Text,
    Json,
}

/// Logging flags, global to every subcommand.
#[derive(Clone, Debug, PartialEq, Eq, clap::Args)]
pub struct LogArgs {
    /// More log output: -v debug, -vv trace (RUST_LOG overrides).
    #[arg(short = 'v', long = "verbose", action = clap::ArgAction::Count, global = true)]
    pub verbose: u8,
    /// Log line format on stderr.
    #[arg(long, value_enum, default_value_t = LogFormat::Text, global = true)]
    pub log_format: LogFormat,
}

/// The binary's and the library crates' log targets.
const OUR_CRATES: [&str; 9] = [
    "handful",
    "handful_core",
    "handful_bus",
    "handful_bridge",
    "handful_recorder",
    "handful_collect",
    "handful_estimator",
    "handful_viewer",
    "handful_bench",
];

impl LogArgs {
    /// The filter directive for the verbosity: handful's own crates at the
    /// chosen level, everything else one step quieter.
    pub fn directive(&self) -> String {
        let (ours, theirs) = match self.verbose {
            0 => ("info", "warn"),
            1 => ("debug", "info"),
            _ => ("trace", "debug"),
        };
        // The rerun SDK warns of every out-of-order timeline (a live view's
        // estimates come after newer readings): noise below -v.
        let rerun = if self.verbose == 0 {
            ",re_chunk=error"
        } else {
            ""
        };
        let own: String = OUR_CRATES.iter().map(|c| format!(",{c}={ours}")).collect();
        format!("{theirs}{own}{rerun}")
    }

    /// Installs the global subscriber. Call once, first thing in main.
    pub fn init(&self) -> anyhow::Result<()> {
        let filter = match std::env::var("RUST_LOG") {
            Ok(v) if !v.is_empty() => EnvFilter::try_new(&v)
                .map_err(|e| anyhow::anyhow!("RUST_LOG={v:?} is not a valid filter: {e}"))?,
            _ => EnvFilter::new(self.directive()),
        };
        // iceoryx2 logs to stderr itself; its warnings (e.g. that no config
        // file exists: we configure it in code) are noise unless asked for
        // with IOX2_LOG_LEVEL or -vv.
        iceoryx2::prelude::set_log_level_from_env_or(if self.verbose >= 2 {
            iceoryx2::prelude::LogLevel::Debug
        } else {
            iceoryx2::prelude::LogLevel::Error
        });
        // Colours only on a terminal: a log file (`handful up`'s
        // processes.log) or a pipe gets plain text.
        let builder = tracing_subscriber::fmt()
            .with_env_filter(filter)
            .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
            .with_writer(std::io::stderr);
        let result = match self.log_format {
            LogFormat::Text => builder.try_init(),
            LogFormat::Json => builder.json().try_init(),
        };
        result.map_err(|e| anyhow::anyhow!("logging already set up: {e}"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn verbosity_raises_our_level_first() {
        let mut a = LogArgs {
            verbose: 0,
            log_format: LogFormat::Text,
        };
        assert!(a.directive().starts_with("warn,handful=info"));
        a.verbose = 1;
        assert!(a.directive().starts_with("info,handful=debug"));
        a.verbose = 5;
        assert!(a.directive().contains("handful_core=trace"));
        assert!(a.directive().contains("handful_bus=trace"));
        // Every directive is a valid filter.
        for v in 0..3 {
            a.verbose = v;
            EnvFilter::try_new(a.directive()).unwrap();
        }
    }
}
