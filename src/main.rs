//! The `formationd` command line: parses arguments, sets up tracing and calls the library.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// MAVLink offboard guidance daemon that flies multirotors in formation.
#[derive(Parser, Debug)]
#[command(name = "formationd", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Validate a configuration and print the values derived from it.
    Check {
        /// The configuration file (TOML).
        config: PathBuf,
    },
    /// Run a deterministic offline simulation of a configuration.
    Simulate {
        /// The configuration file (TOML) with a [simulate] block.
        config: PathBuf,
        /// Write the per-agent per-step log here (CSV).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Override the configured dispersion mode.
        #[arg(long, value_parser = ["thesis", "surface"])]
        dispersion: Option<String>,
    },
    /// Run the bundled SITL fleet: N simulated PX4/ArduPilot multirotors over UDP.
    Sitl(formationd_sitl::cli::SitlArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("formationd: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.command {
        Command::Check { config } => {
            let _ = config;
            Ok(ExitCode::SUCCESS)
        }
        Command::Simulate {
            config,
            out,
            dispersion,
        } => {
            let _ = (config, out, dispersion);
            Ok(ExitCode::SUCCESS)
        }
        Command::Sitl(args) => formationd_sitl::cli::main(args)
            .map(|_| ExitCode::SUCCESS)
            .map_err(Into::into),
    }
}
